"""Pulse backends: exact records, halts that count what went out, lgpio pulse conversion."""

import asyncio
import threading

import numpy as np
import pytest

from texplor_fw.drivers.pins import mock_pin_factory
from texplor_fw.drivers.stepper.backend import StepTrain
from texplor_fw.drivers.stepper.fake_lgpio import FakeLgpio
from texplor_fw.drivers.stepper.fake_lgpio import IDLE_TICK_S
from texplor_fw.drivers.stepper.lgpio_wave import LEAD_US, PULSE_BYTES, LgpioWaveBackend, wave_plan
from texplor_fw.drivers.stepper.planner import CoordinatedMove, AxisLimits, Trapezoid
from texplor_fw.drivers.stepper.recorded import RecordedBackend


# Tests that need a move played to its end: 180 ms of queued pulses ride out a loaded
# machine's event-loop stalls (a dry queue ends the move: see the underrun tests).
ROOMY = {"chunk_s": 0.02, "queue_waves": 9}


def ramp(n, v=20000.0, a=400000.0):
    return Trapezoid.plan(n, v, a).step_times()


async def test_recorded_backend_records_every_step_time_and_direction():
    backend = RecordedBackend(realtime=False)
    t1, t2 = ramp(3000), ramp(500)
    result = await backend.play([StepTrain(1, t1, +1), StepTrain(2, t2, -1)])
    assert result.steps == {1: 3000, 2: 500} and not result.halted
    start = backend.log[-1].t_start
    assert np.array_equal(backend.record(1).times - start, t1)
    assert backend.record(2).net_steps == -500
    assert set(backend.record(2).directions.tolist()) == {-1}


async def test_listeners_hear_every_step_chunk_by_chunk():
    backend = RecordedBackend(realtime=False, chunk_s=0.002)
    heard = []
    backend.listeners.append(lambda moved: heard.append(moved))
    await backend.play([StepTrain(1, ramp(2000), -1)])
    assert sum(m[1] for m in heard) == -2000
    assert len(heard) > 5


async def test_halt_from_another_thread_stops_and_counts_exactly():
    backend = RecordedBackend(realtime=True)
    pb = backend.play([StepTrain(1, ramp(20000, v=10000), +1)])
    await asyncio.sleep(0.05)
    threading.Thread(target=backend.halt).start()
    result = await pb
    assert result.halted
    assert 0 < result.steps[1] < 20000
    assert len(backend.record(1).times) == result.steps[1]


async def test_recorded_backend_mirrors_step_edges_into_mock_pins():
    factory = mock_pin_factory()
    pin = factory.pin(17)
    pin.function = "output"
    pin.clear_states()
    backend = RecordedBackend(realtime=False, mirror_pins={1: pin})
    await backend.play([StepTrain(1, ramp(25), +1)])
    assert sum(1 for s in pin.states[1:] if s.state) == 25


async def test_replace_after_keeps_handed_steps():
    backend = RecordedBackend(realtime=False)
    pb = backend.play([StepTrain(1, ramp(1000, v=2000, a=4000), +1)])
    await asyncio.sleep(0)
    t = pb.replace_after(0.0, {1: np.array([])})
    result = await pb
    assert t >= 0 and result.steps[1] == pb.handed[1] < 1000


def _row_times(pulses):
    return np.concatenate([[0], np.cumsum(pulses[:, 2].astype(np.int64))[:-1]])


def test_wave_plan_merges_axes_and_cuts_at_chunk_boundaries():
    bits = {1: 1, 2: 2}
    rising = {1: np.array([0, 100, 4998]), 2: np.array([100, 7000])}
    plan = wave_plan(rising, bits, 5, 0.005)
    assert plan.first == 0 and len(plan) == 2 and plan.end_us == 7006
    pulses = plan.pulses()
    rows = {int(t): (int(b), int(m)) for t, (b, m, _) in zip(_row_times(pulses), pulses)}
    assert rows[0] == (1, 1)            # axis 1 rises at 0
    assert rows[5] == (0, 1)            # and falls 5 us later
    assert rows[100] == (3, 3)          # both axes rise together: one record
    assert rows[4998] == (1, 1)
    assert rows[5000] == (0, 0)         # chunk 1 starts with an empty record
    assert rows[5003] == (0, 1)         # the fall of chunk 0's last step, in chunk 1
    assert rows[7005] == (0, 2)
    first, second = plan.pulses(0), plan.pulses(1)
    assert int(first[:, 2].sum()) == 5000               # a chunk lasts exactly its length
    assert int(second[:, 2].sum()) == 7006 - 5000       # the last one ends 1 us after its last edge
    assert len(plan.chunk(0)) == len(first) * PULSE_BYTES
    assert plan.handed == {1: [3, 3], 2: [1, 2]}


def test_wave_plan_from_a_later_chunk_leaves_out_what_is_handed():
    rising = {1: np.array([100, 4998, 6000])}
    whole = wave_plan(rising, {1: 1}, 5, 0.005)
    tail = wave_plan({1: rising[1][1:]}, {1: 1}, 5, 0.005, first=1, lo={1: 1})
    assert tail.first == 1 and len(tail) == len(whole) - 1
    assert bytes(tail.chunk(0)) == bytes(whole.chunk(1))
    assert tail.handed == {1: [3]}


def test_wave_plan_of_nothing():
    plan = wave_plan({1: np.array([], np.int64)}, {1: 1}, 5, 0.01)
    assert len(plan) == plan.first == 0 and plan.handed == {1: []}
    handed = wave_plan({1: np.array([9000])}, {1: 1}, 5, 0.005, first=2, lo={1: 7})
    assert len(handed) == 0 and handed.first == 2 and not len(handed.data)


def test_a_slow_moves_plan_grows_with_its_steps_not_its_duration():
    # 10 steps over 100 s: one chunk per step (plus the first), never 10,000 empty 10 ms ones.
    rising = {1: np.arange(1, 11) * 10_000_000}
    plan = wave_plan(rising, {1: 1}, 5, 0.01)
    assert len(plan) == 11 and len(plan.pulses()) <= 3 * 10 + 1
    assert plan.handed[1] == list(range(0, 11))
    assert int(plan.pulses()[:, 2].sum()) == plan.end_us == 100_000_006


async def test_lgpio_backend_hands_lgpio_the_ideal_schedule():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17, 2: 18}, step_pulse_us=5, **ROOMY)
    t1, t2 = ramp(4000), ramp(1000, v=5000) * 1.5
    result = await backend.play([StepTrain(1, t1, +1), StepTrain(2, t2, -1)])
    assert result.steps == {1: 4000, 2: 1000}
    edges = lg.edges(17)
    assert len(edges[0]) == 4000 and len(edges[1]) == 1000
    assert np.abs(edges[0][:, 0] - LEAD_US - t1 * 1e6).max() <= 0.5   # after the lead wave
    assert np.all(edges[0][:, 1] - edges[0][:, 0] == 5)
    assert backend.underruns == 0


async def test_lgpio_backend_keeps_the_queue_shallow():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17}, queue_waves=2)
    depths = []
    real_tx = lg._lgpio._tx_wave

    def tx(h, g, data):
        depths.append(lg.slots - lg.tx_room(h, g, lg.TX_WAVE))
        return real_tx(h, g, data)

    lg._lgpio._tx_wave = tx
    backend._raw_tx = tx
    await backend.play([StepTrain(1, ramp(3000, v=20000), +1)])
    assert max(depths) <= 2


async def test_lgpio_halt_frees_the_group_and_counts_the_emitted_steps():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17})
    pb = backend.play([StepTrain(1, ramp(20000), +1)])
    await asyncio.sleep(0.1)
    backend.halt()
    result = await pb
    assert "group_free" in lg.calls and 17 in lg.groups   # freed, then claimed again
    played = len(lg.edges(17)[0])
    assert result.halted and 0 < result.steps[1] < 20000
    # The count is trusted to its reported uncertainty.
    assert abs(result.steps[1] - played) <= result.uncertainty[1]


async def test_one_playback_at_a_time():
    backend = RecordedBackend(realtime=False)
    pb = backend.play([StepTrain(1, ramp(100), +1)])
    with pytest.raises(RuntimeError, match="still playing"):
        backend.play([StepTrain(2, ramp(100), +1)])
    await pb


async def test_lgpio_backend_listeners_hear_every_step_signed():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17, 2: 18}, **ROOMY)
    heard = []
    backend.listeners.append(heard.append)
    result = await backend.play([StepTrain(1, ramp(3000), -1), StepTrain(2, ramp(1000, v=5000), +1)])
    assert sum(m.get(1, 0) for m in heard) == -3000 and sum(m.get(2, 0) for m in heard) == 1000
    assert result.steps == {1: 3000, 2: 1000}
    assert len(heard) > 5                          # told as the move goes, not only at the end


async def test_lgpio_backend_stop_replans_the_tail_only():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17, 2: 18}, **ROOMY)
    move = CoordinatedMove.plan({1: 40000, 2: -10000}, {1: AxisLimits(20000, 200000), 2: AxisLimits(20000, 200000)})
    times = move.step_times()
    pb = backend.play([StepTrain(1, times[1], +1), StepTrain(2, times[2], -1)])
    await asyncio.sleep(0.3)
    t = pb.replace_after(pb.committed_until, move.stop_tails(pb.committed_until))
    assert backend._plan.first > 0                 # rebuilt from the next chunk, not from 0
    result = await pb
    assert not result.halted
    for axis, leader_bit in ((1, 0), (2, 1)):
        played = lg.edges(17, as_handed=True)[leader_bit]
        want = pb.trains[axis].times
        assert result.steps[axis] == len(want) == len(played) < len(times[axis])
        assert np.abs(played[:, 0] - LEAD_US - want * 1e6).max() <= 0.5   # old head + new tail, exact
        assert np.all(played[:, 1] - played[:, 0] == 5)
    gaps = np.diff(pb.trains[1].times[-40:])
    assert t >= 0.3 - 0.05 and np.all(np.diff(gaps) > 0)        # slowing down to the end


async def test_lgpio_halt_wakes_the_feeder_at_once():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17}, chunk_s=0.05)
    pb = backend.play([StepTrain(1, ramp(40000), +1)])
    await asyncio.sleep(0.12)
    t0 = asyncio.get_running_loop().time()
    threading.Thread(target=backend.halt).start()
    result = await pb
    assert result.halted and asyncio.get_running_loop().time() - t0 < 0.02   # not a whole chunk
    assert abs(result.steps[1] - len(lg.edges(17)[0])) <= result.uncertainty[1]


async def test_lgpio_backend_without_the_raw_call_uses_pulse_objects():
    lg = FakeLgpio()
    backend = LgpioWaveBackend(lg, lg.gpiochip_open(0), {1: 17})
    backend._raw_tx = None
    t1 = ramp(500)
    result = await backend.play([StepTrain(1, t1, +1)])
    assert result.steps == {1: 500}
    assert np.abs(lg.edges(17)[0][:, 0] - LEAD_US - t1 * 1e6).max() <= 0.5


def test_the_fake_follows_lgpio_queue_and_claim_rules():
    lg = FakeLgpio()
    h = lg.gpiochip_open(0)
    lg.group_claim_output(h, [17, 18], [0, 0])
    with pytest.raises(lg.error, match="GPIO busy"):
        lg.group_claim_output(h, [17, 18], [0, 0])
    statuses = [lg.tx_wave(h, 17, [lg.pulse(0, 1, 20000)]) for _ in range(11)]
    assert statuses == list(range(9, -1, -1)) + [-96]       # 10 waves, the playing one included
    assert lg.tx_wave(h, 4, [lg.pulse(1, 1, 5), lg.pulse(0, 1, 5)]) == 9   # auto-claimed
    assert lg.groups[4] == [4]


def test_the_fake_starts_a_wave_at_the_transmit_threads_next_tick():
    lg = FakeLgpio()
    h = lg.gpiochip_open(0)
    lg.group_claim_output(h, [17], [0])
    import time
    for _ in range(3):
        before = time.monotonic()
        lg.tx_wave(h, 17, [lg.pulse(1, 1, 5), lg.pulse(0, 1, 5)])
        start = lg.waves[-1].start
        assert before <= start <= before + IDLE_TICK_S
        time.sleep(0.003)
