"""Configs and requests that would lose steps or plan unbounded pulses are refused up front."""

import asyncio

import numpy as np
import inspect

import pytest

from texplor_fw.cli import main
from texplor_fw.config import (MIN_SPEED_DEG_S, Config, ConfigError, max_step_high_us, step_high_us,
                               validate_config)
from texplor_fw.daemon.core import BadRequest, Daemon
from texplor_fw.daemon.hardware import build_hardware
from texplor_fw.drivers.stepper.fake_lgpio import FakeLgpio
from texplor_fw.drivers.stepper.lgpio_wave import LgpioWaveBackend, wave_plan
from texplor_fw.drivers.stepper.motion import MoveRejected
from texplor_fw.drivers.stepper.planner import Trapezoid
from texplor_fw.model.two_arc import TwoArcModel
from texplor_fw.sim.carriage import build_sim_drives


def data(**motor0):
    d = Config().model_dump(mode="json")
    d["motors"][0].update(motor0)
    return d


# -- step_pulse_us against the fastest step period ----------------------------------------

def test_a_pulse_longer_than_the_period_allows_is_a_config_error():
    # 1/128 at 90 deg/s is 76800 steps/s: a 13.0 us period.
    with pytest.raises(ConfigError) as err:
        validate_config(data(microsteps=128, max_step_hz=100_000, step_pulse_us=20))
    text = str(err.value)
    for words in ("motors[arc 1].step_pulse_us = 20", "microsteps = 128", "max_speed_deg_s = 90",
                  "76800 steps/s", "13.0 us period", "13 us apart", "at most 6"):
        assert words in text


def test_the_longest_pulse_that_fits_is_accepted_and_one_more_is_not():
    assert validate_config(data(microsteps=128, max_step_hz=100_000, step_pulse_us=6))
    assert validate_config(data(microsteps=128, max_step_hz=100_000, step_pulse_us=6.4))  # rounds to 6
    with pytest.raises(ConfigError, match="at most 6"):
        validate_config(data(microsteps=128, max_step_hz=100_000, step_pulse_us=7))


def test_the_shared_wave_gives_every_line_the_longest_pulse():
    d = data(microsteps=128, max_step_hz=100_000)
    d["motors"][1]["step_pulse_us"] = 8  # motor 2 is slow enough for 8 us, motor 1 is not
    with pytest.raises(ConfigError) as err:
        validate_config(d)
    assert "motors[arc 2].step_pulse_us = 8" in str(err.value)
    assert "motor 1 steps at up to 76800" in str(err.value)
    assert "longest step_pulse_us" in str(err.value)


def test_the_config_rounds_the_pulse_as_the_robot_backend_does():
    for us in (1, 2.5, 5, 5.5, 6.49, 20):
        cfg = Config(motors=[m.model_copy(update={"step_pulse_us": us}) for m in Config().motors])
        lg = FakeLgpio()
        backend = LgpioWaveBackend.from_config(cfg, lg, lg.gpiochip_open(0))
        assert backend.high_us == step_high_us(us)


def _levels(pulses: np.ndarray, bit: int) -> tuple[np.ndarray, np.ndarray]:
    """The (time us, level) of every write that touches ``bit`` in lgpio pulse records."""
    t = np.concatenate([[0], np.cumsum(pulses[:, 2].astype(np.int64))[:-1]])
    touch = (pulses[:, 1] & np.uint64(bit)) != 0
    return t[touch], (pulses[touch, 0] & np.uint64(bit)) != 0


@pytest.mark.parametrize("microsteps, speed", [(128, 90.0), (64, 171.0), (16, 360.0), (32, 287.0)])
def test_at_the_limit_every_step_is_its_own_pulse_on_the_real_plan(microsteps, speed):
    m = Config().motors[0].model_copy(update={"microsteps": microsteps, "max_speed_deg_s": speed,
                                              "max_step_hz": 500_000})
    steps = round(20 * m.microsteps_per_deg)
    times = Trapezoid.plan(steps, m.top_step_hz, 1e9).step_times()  # cruise at the top rate at once
    rising = np.rint(times * 1e6).astype(np.int64)

    def pulses_seen(high_us: int) -> tuple[int, int]:
        plan = wave_plan({1: rising}, {1: 1}, high_us, chunk_s=0.01)
        t, level = _levels(plan.pulses(), 1)
        rises = np.flatnonzero(level[1:] & ~level[:-1]) + 1
        lows = t[rises[1:]] - t[rises[:-1] + 1] if len(rises) > 1 else np.array([0])
        return int(level[0]) + len(rises), int(lows.min())

    limit = max_step_high_us(m.top_step_hz)
    count, shortest_low = pulses_seen(limit)
    assert count == steps and shortest_low >= limit
    # Without the rule: a high time as long as the edge gap leaves no low time, steps merge.
    assert pulses_seen(2 * limit + 2)[0] < steps


# -- the speed floor ----------------------------------------------------------------------

@pytest.mark.parametrize("d, words", [
    (data(min_speed_deg_s=0.01), ["motors.0.min_speed_deg_s = 0.01", str(MIN_SPEED_DEG_S)]),
    (data(min_speed_deg_s=120), ["min_speed_deg_s = 120", "max_speed_deg_s = 90"]),
    ({"homing": {"slow_speed_deg_s": 0.05}}, ["homing.slow_speed_deg_s = 0.05", "from 0.1 (min_speed_deg_s)"]),
    ({"homing": {"fast_speed_deg_s": 200}}, ["homing.fast_speed_deg_s = 200", "up to 90 (max_speed_deg_s"]),
])
def test_config_speeds_outside_the_floor_and_top_are_errors(d, words):
    with pytest.raises(ConfigError) as err:
        validate_config(d)
    for w in words:
        assert w in str(err.value)


def test_a_raised_floor_applies_to_the_homing_speeds(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text("[homing]\nslow_speed_deg_s = 5.0\n[[motors]]\narc = 1\nmin_speed_deg_s = 8.0\n"
                    "[motors.pins]\nstep = 17\ndir = 27\nenable = 22\nstandby = 23\nmode = [5, 6, 13]\n"
                    "[[motors]]\narc = 2\n[motors.pins]\nstep = 18\ndir = 12\nenable = 16\nstandby = 20\n"
                    "mode = [7, 8, 25]\n")
    assert main(["config", "check", str(path)]) == 2
    assert "homing.slow_speed_deg_s = 5: must be from 8 (min_speed_deg_s)" in capsys.readouterr().err


def test_the_motion_layer_refuses_a_speed_below_the_floor():
    d = build_sim_drives(Config(), realtime=False)
    try:
        d.axes[1].enable()
        d.axes[1].homed = True
        with pytest.raises(MoveRejected, match=r"speed 0\.05 deg/s must be from min_speed_deg_s = 0\.1"):
            asyncio.run(d.motion.move_steps({1: 10}, 0.05))
        assert d.backend.record(1).net_steps == 0
    finally:
        d.close()


@pytest.fixture
def daemon_with_floor():
    motors = [m.model_copy(update={"min_speed_deg_s": 2.0}) for m in Config().motors]
    cfg = Config(motors=motors)
    d = Daemon(cfg, build_hardware(cfg, sim=True, realtime=False), TwoArcModel.from_config(cfg))
    yield d


@pytest.mark.parametrize("call", [
    lambda d: d.move({1: 10.0}, 1.5),
    lambda d: d.move({1: 10.0, 2: 10.0}, 1.5),
    lambda d: d.run_sequence("roll", {"speed_deg_s": 1.5}),
])
async def test_every_command_with_a_speed_checks_the_configured_floor(daemon_with_floor, call):
    with pytest.raises(BadRequest, match=r"speed_deg_s = 1\.5: allowed from min_speed_deg_s = 2 up to max_speed_deg_s = 90"):
        result = call(daemon_with_floor)
        if inspect.isawaitable(result):  # a sequence run is planned before it is accepted
            await result


async def test_a_step_speed_below_the_floor_is_refused_before_the_run(daemon_with_floor):
    """A document's own per-step speed meets the same floor as a parameter (planning checks
    it, so the run is refused before its 202, not by the motion layer halfway through)."""
    from texplor_fw.daemon.gaits import SequenceError, parse_document

    slow = parse_document({"name": "slow", "steps": [{"move": {"theta1_deg": 20}, "speed_deg_s": 1.5}]})
    with pytest.raises(SequenceError, match=r"steps\[0\]\.speed_deg_s = 1\.5 is below the motors' "
                                            r"min_speed_deg_s = 2 .*allowed from that up to 90"):
        await daemon_with_floor.plan(slow, slow.parse({}), (0.0, 0.0))
    fast = parse_document({"name": "fast", "steps": [{"move": {"theta1_deg": 20}, "speed_deg_s": 95}]})
    with pytest.raises(SequenceError, match=r"is above the motors' max_speed_deg_s = 90: allowed from 2 up"):
        await daemon_with_floor.plan(fast, fast.parse({}), (0.0, 0.0))
    ok = parse_document({"name": "ok", "steps": [{"move": {"theta1_deg": 20}, "speed_deg_s": 2.0}]})
    assert (await daemon_with_floor.plan(ok, ok.parse({}), (0.0, 0.0))).ops
