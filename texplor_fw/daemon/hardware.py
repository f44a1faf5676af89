"""What the daemon drives: one facade over the drive system and the IMUs, robot or twin.

``build_hardware(cfg, sim=...)`` is the only place that knows which one it is; the daemon
calls the same methods either way.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import logging
from pathlib import Path

from texplor_fw.config import Config
from texplor_fw.drivers.step_lines import drive_steps_low
from texplor_fw.drivers.stepper.motion import MoveRejected
from texplor_fw.errors import AlarmCode, AlarmError

log = logging.getLogger("texplor_fw.hardware")

IMU_READY_TIMEOUT_S = 5.0
SIM_RECORD_CHUNKS = 2000  # about 10 s of step record kept by the twin's pulse backend


def on_robot() -> bool:
    """True on a Pi with a GPIO character device and lgpio installed."""
    return Path("/dev/gpiochip0").exists() and importlib.util.find_spec("lgpio") is not None


class Hardware:
    """Motors, switches and IMUs behind the few calls the daemon makes."""

    def __init__(self, cfg: Config, drives, imus: list, sim=None, buses: dict | None = None):
        self.cfg = cfg
        self.drives = drives
        self.motion = drives.motion
        self.axes = drives.axes
        self.imus = imus
        self.sim = sim
        self._buses = buses or {}
        self.arcs = sorted(self.axes)

    # -- life cycle ------------------------------------------------------------------------
    async def start(self) -> None:
        self.drives.attach_loop(asyncio.get_running_loop())
        for axis in self.axes.values():
            axis.enable()  # hold the masses from the start: a released mass slides
        for arc, switch in self.drives.switches.items():
            if switch.normally_closed and switch.pressed:
                log.warning("the normally-closed switch of arc %s reads pressed at start: the carriage is "
                            "at it, or its wire is broken (homing tells which: switch_wire_broken)", arc)
        if self.sim is not None:
            self.sim.start()  # the fake chips' own thread, before the readers' init reads
        for imu in self.imus:
            await imu.start()
        # Ready means streaming: give the chips their init time (about 1 s for a BNO085),
        # but a missing IMU must not keep the motors' API from coming up; health shows it.
        ready = await asyncio.gather(*(imu.wait_ready(IMU_READY_TIMEOUT_S) for imu in self.imus))
        for imu, ok in zip(self.imus, ready):
            if not ok:
                log.warning("IMU %s sent nothing within %.0f s: %s", imu.health().imu,
                            IMU_READY_TIMEOUT_S, imu.health().last_error)

    async def close(self) -> None:
        for imu in self.imus:
            await imu.close()
        for bus in self._buses.values():
            bus.close()
        if self.sim is not None:
            self.sim.close()
            self.drives.close()
        # On the robot the output lines stay driven as they are: closing gpiozero devices
        # would let them float until ExecStopPost's safe-stop drives them safe.

    # -- state -----------------------------------------------------------------------------
    def theta(self, arc: int) -> float:
        return self.motion.theta_deg(arc)

    def homed(self, arc: int) -> bool:
        return self.axes[arc].homed

    def enabled(self, arc: int) -> bool:
        return self.axes[arc].enabled

    def position(self, arc: int) -> str:
        """What theta is worth: "homed" (counted from the switch), "homing" (seeking it: the
        count runs from the power-on guess down to wherever the switch is) or "assumed" (counted
        from 0 at power-on, never checked), as grbl and Klipper hold a position
        unknown until homed."""
        if self.axes[arc].homed:
            return "homed"
        return "homing" if arc in self.drives.homer.homing else "assumed"

    def moving(self, arc: int) -> bool:
        return self.motion.is_moving(arc)

    def uncertainty(self, arc: int) -> float:
        """Degrees the arc's position may be off by (0 when exact)."""
        return self.motion.uncertainty_deg(arc)

    # -- motion ----------------------------------------------------------------------------
    async def home(self, arc: int) -> None:
        axis = self.axes[arc]
        if not axis.enabled:
            axis.enable()
        with _refusal_is_an_alarm():
            await self.drives.homer.home(arc)

    async def move_to(self, targets: dict[int, float], speed_deg_s: float | None) -> None:
        with _refusal_is_an_alarm():
            await self.motion.move_to(targets, speed_deg_s)

    async def stop(self) -> None:
        await self.motion.stop()

    def latch_stop(self) -> None:
        """From now until clear_stop(), every move of the current motion ends as 'stopped'."""
        self.motion.latch_stop("stopped")

    def clear_stop(self) -> None:
        self.motion.clear_stop()

    @property
    def stop_latched(self) -> bool:
        return self.motion.stop_latched

    def halt(self) -> None:
        self.motion.halt()

    def halt_or_cut(self) -> str | None:
        """Halt the pulses; if the backend's halt raises, drive STEP low and EN off through
        the pins instead and say what that did (None: the halt worked)."""
        try:
            self.halt()
            return None
        except Exception as exc:  # noqa: BLE001 - the pulses must stop anyway
            log.exception("the pulse backend's halt failed: driving STEP low and EN off directly")
            return f"the pulse halt failed ({type(exc).__name__}: {exc}): " + self.cut_off()

    def cut_off(self) -> str:
        """The halt raised: drive every STEP line low and every driver's EN off through the
        pins, each pin on its own try, and say what was done and what failed."""
        steps = drive_steps_low(self.drives.backend, self.drives.pin_factory,
                                {m.arc: m.pins.step for m in self.cfg.motors})
        enables = {arc: self._disable(axis) for arc, axis in self.axes.items()}
        return describe_cut(steps, enables)

    @staticmethod
    def _disable(axis) -> str | None:
        axis.homed = False  # first: whatever the EN line does, the count is no longer trusted
        try:
            axis.release()   # EN off: a disabled driver ignores STEP, the coils let go
            return None
        except Exception as exc:  # noqa: BLE001 - the next driver must still be disabled
            log.exception("could not disable the driver of arc %s", axis.arc)
            return f"{type(exc).__name__}: {exc}"

    def release(self) -> None:
        self.motion.clear_halt()
        for axis in self.axes.values():
            axis.release()

    def unhome(self) -> None:
        for axis in self.axes.values():
            axis.homed = False

    def reset(self) -> None:
        """Leave e-stop or fault: clear the halt latch and any driver fault (raises if it stays)."""
        self.motion.clear_halt()
        for axis in self.axes.values():
            if axis.fault is not None:
                axis.clear_fault()  # raises AlarmError when the fault persists
            if not axis.enabled:
                axis.enable()

    def on_alarm(self, callback) -> None:
        self.motion.on_alarm.append(callback)


def describe_cut(steps: dict[int, str | None], enables: dict[int, str | None]) -> str:
    """What ``cut_off`` did, for the alarm and the e-stop's reply."""
    low = [a for a in sorted(steps) if steps[a] is None]
    off = [a for a in sorted(enables) if enables[a] is None]
    if low == off:
        parts = [f"STEP driven low and drivers disabled (EN off) on arcs {low}"]
    else:
        parts = [f"STEP driven low on arcs {low}", f"drivers disabled (EN off) on arcs {off}"]
    parts += [f"STEP of arc {a} not driven low ({err})" for a, err in sorted(steps.items()) if err]
    parts += [f"EN of arc {a} not turned off ({err})" for a, err in sorted(enables.items()) if err]
    advice = "home again after the reset"
    if len(off) < len(enables):
        advice = "cut the motor power now: a driver still enabled may step; " + advice
    return "; ".join(parts) + "; " + advice


@contextlib.contextmanager
def _refusal_is_an_alarm():
    """A move refused inside an accepted motion (the API checked it) is the motion_refused alarm."""
    try:
        yield
    except MoveRejected as exc:
        raise AlarmError(AlarmCode.MOTION_REFUSED, str(exc)) from exc


def build_hardware(cfg: Config, *, sim: bool, realtime: bool = True) -> Hardware:
    from texplor_fw.sim import gpiochip

    if sim or gpiochip.loaded():
        from texplor_fw.sim.carriage import build_sim_drives
        from texplor_fw.sim.robot import SimRobot

        if gpiochip.loaded() or cfg.sim.pins == "gpiochip":
            # The robot's drive code (gpiozero + lgpio) down to the kernel uAPI, on the
            # simulated gpiochip; carriages, switches and the I2C bus's IMUs are simulated.
            # (`serve --robot` in a process on the shim ends here too.)
            from texplor_fw.sim.shim_carriage import build_shim_drives

            if not sim:
                log.warning("running on the simulated gpiochip (LD_PRELOAD shim): carriages, "
                            "switches and IMUs are simulated")
            drives = build_shim_drives(cfg)
        else:
            drives = build_sim_drives(cfg, realtime=realtime, retain=SIM_RECORD_CHUNKS)
        robot = SimRobot(cfg, drives)
        if cfg.sim.imus == "bus":
            from texplor_fw.drivers.imu.factory import build_robot_imus

            imus, buses = build_robot_imus(cfg)
            return Hardware(cfg, drives, imus, sim=robot, buses=buses)
        return Hardware(cfg, drives, robot.imu_sources(), sim=robot)
    from texplor_fw.drivers.imu.factory import build_robot_imus
    from texplor_fw.drivers.stepper.drives import build_robot_drives

    drives = build_robot_drives(cfg)
    imus, buses = build_robot_imus(cfg)
    return Hardware(cfg, drives, imus, buses=buses)


__all__ = ["Hardware", "build_hardware", "on_robot", "AlarmError"]
