"""The one typed config of texplor-fw: a TOML file whose defaults are TeXploR2's values.

Every layer reads its settings from here; this module is the one place a default lives.
Arcs, motors, switches and IMUs are lists (the design grows to more arcs); each motor,
switch and IMU names the arc it belongs to by its 1-based number.

    >>> cfg = load_config(None)          # the TeXploR2 defaults
    >>> cfg.motors[0].microsteps_per_deg
    106.66666666666667
"""

from __future__ import annotations

import math
import socket
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, model_validator

from texplor_fw.errors import ConfigError

MICROSTEP_MODES = (1, 2, 4, 8, 16, 32, 64, 128)
# The slowest speed any move may ask for: a whole-arc move at 0.1 deg/s already takes 30
# min (at 1/16 a step every 94 ms), and slower ones hold the motors for hours. The pulse
# plan does not grow with a move's duration (slow moves are cut per step: measured on the
# 2-core development VM, 6 MB at 1/16 and 49 MB at 1/128 for 180 deg on two axes, the same
# at 0.1 as at 0.001 deg/s), so the floor bounds time, not memory.
MIN_SPEED_DEG_S = 0.1
Pin = Annotated[int, Field(ge=0, le=27, description="BCM GPIO number")]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class ArcConfig(_Section):
    """One semicircular arc and the shifting mass that rides it."""

    arc: int = Field(ge=1, description="arc number, 1-based")
    radius_m: float = Field(0.2725, gt=0, le=5)
    mass_kg: float = Field(1.30, gt=0, le=100, description="the arc's own mass")
    shifting_mass_kg: float = Field(1.15, gt=0, le=100)


class MotorPins(_Section):
    """TB67S128FTG carrier pins (clock mode). Optional pins are those not wired."""

    step: Pin
    dir: Pin
    enable: Pin
    standby: Pin
    mode: list[Pin] = Field(min_length=3, max_length=3, description="MODE0, MODE1, MODE2")
    agc: Pin | None = None
    lo0: Pin | None = None
    lo1: Pin | None = None


class MotorConfig(_Section):
    """A stepper motor and its TB67S128FTG driver, moving one arc's mass."""

    arc: int = Field(ge=1)
    pins: MotorPins
    steps_per_rev: int = Field(200, ge=1, le=10_000)
    revs_per_arc: float = Field(6.0, gt=0, le=1000, description="motor revolutions per 180 deg of arc")
    microsteps: int = Field(16, description="1, 2, 4, 8, 16, 32, 64 or 128")
    invert_dir: bool = False
    max_speed_deg_s: float = Field(90.0, gt=0, le=3600)
    min_speed_deg_s: float = Field(MIN_SPEED_DEG_S, ge=MIN_SPEED_DEG_S, le=3600,
                                   description="slowest speed a move may ask for")
    max_accel_deg_s2: float = Field(360.0, gt=0, le=100_000)
    step_pulse_us: float = Field(5.0, ge=1, le=1000, description="STEP high time")
    max_step_hz: float = Field(50_000, gt=0, le=500_000, description="conservative CLK limit")
    agc_enabled: bool = True
    enable_active_high: bool = True
    standby_active_low: bool = True

    @model_validator(mode="after")
    def _check(self) -> "MotorConfig":
        if self.microsteps not in MICROSTEP_MODES:
            raise ValueError(f"microsteps = {self.microsteps}: must be one of {list(MICROSTEP_MODES)}")
        top = self.max_speed_deg_s * self.microsteps_per_deg
        if top > self.max_step_hz:
            raise ValueError(
                f"max_speed_deg_s = {self.max_speed_deg_s} needs {top:.0f} steps/s, above "
                f"max_step_hz = {self.max_step_hz:.0f}: lower the speed or the microstep mode")
        if self.min_speed_deg_s > self.max_speed_deg_s:
            raise ValueError(f"min_speed_deg_s = {self.min_speed_deg_s} is above max_speed_deg_s = "
                             f"{self.max_speed_deg_s}: the floor must not exceed the top speed")
        return self

    @property
    def top_step_hz(self) -> float:
        """The fastest step rate any move of this motor plans (at max_speed_deg_s)."""
        return self.max_speed_deg_s * self.microsteps_per_deg

    @property
    def microsteps_per_arc(self) -> int:
        """Microsteps across the whole 180 deg arc (an exact integer)."""
        return round(self.steps_per_rev * self.revs_per_arc * self.microsteps)

    @property
    def microsteps_per_deg(self) -> float:
        return self.microsteps_per_arc / 180.0


class SwitchConfig(_Section):
    """A limit switch at the theta = 0 end of an arc (a gpiozero Button)."""

    arc: int = Field(ge=1)
    pin: Pin
    pull_up: bool = True
    normally_closed: bool = Field(
        False, description="the contact is closed until the carriage presses it (NC wiring): "
        "a broken wire then reads as pressed, which homing and the hard-limit guard detect")
    bounce_ms: float = Field(5.0, ge=0, le=1000, description="homing waits at least this long for the "
                             "contact to settle (in software: the hard-limit guard halts on the first edge)")


class PulsesConfig(_Section):
    """How the robot's STEP pulses are fed to lgpio (the twin on the simulated gpiochip too)."""

    chunk_ms: float = Field(10.0, ge=1, le=100, description="pulses per lgpio wave; a halt's count "
                            "is uncertain by about half a wave's steps")
    queue_waves: int = Field(6, ge=2, le=9, description="waves queued in lgpio (10 slots, one is "
                             "the lead): more rides out a slower feeder; a decelerating stop "
                             "starts after them")
    lag_allowance_ms: float = Field(2.0, ge=0, le=100, description="how late lgpio's thread is "
                                    "trusted to write an edge, for a halt's count")
    feeder: Literal["auto", "c", "python"] = Field("auto", description="what keeps lgpio's queue "
                                                   "full: a C thread (wavefeed.c, needs no interpreter "
                                                   "lock), a Python thread, or auto: C where it builds")


class HomingConfig(_Section):
    """grbl/Klipper-style homing: fast seek, pull off, slow approach, final pull-off."""

    direction: Literal[-1, 1] = Field(-1, description="-1 seeks toward theta = 0")
    fast_speed_deg_s: float = Field(30.0, gt=0, le=3600)
    slow_speed_deg_s: float = Field(5.0, gt=0, le=3600)
    pull_off_deg: float = Field(5.0, gt=0, le=90)
    final_pull_off_deg: float = Field(2.0, ge=0, le=90)
    zero_offset_deg: float = Field(0.0, le=90, description="theta assigned after final pull-off "
                                   "(0 to 90: the model knows theta 0 to 180 only)")
    seek_margin_deg: float = Field(10.0, ge=0, le=90, description="the fast seek gives up this far "
                                   "past the farthest the carriage can be from its switch (the whole "
                                   "arc, or a homed arc's theta plus its uncertainty)")
    debounce_ms: float = Field(10.0, ge=0, le=1000)
    retries: int = Field(1, ge=0, le=10, description="extra attempts after a failed approach")
    timeout_s: float = Field(60.0, gt=0, le=3600)

    @model_validator(mode="after")
    def _offset_inside_the_model(self) -> "HomingConfig":
        if self.zero_offset_deg < 0:
            raise ValueError(
                f"zero_offset_deg = {self.zero_offset_deg}: a homed carriage would sit at a negative "
                "theta, which the model does not cover (theta 0 to 180), so every homing would end "
                "in an internal alarm; use 0 to 90 and set final_pull_off_deg to place the zero")
        return self


class ImuConfig(_Section):
    """A BNO085 on one shifting mass."""

    arc: int = Field(ge=1)
    transport: Literal["i2c", "uart"] = "i2c"
    bus: int = Field(1, ge=0, le=20, description="/dev/i2c-N")
    address: int = Field(0x4A, ge=0x08, le=0x77)
    uart_port: str = "/dev/serial0"
    uart_baud: int = Field(115200, gt=0)
    rate_hz: float = Field(200.0, gt=0, le=1000)
    orientation_report: Literal["rotation_vector", "game_rotation_vector"] = "rotation_vector"
    mount_rpy_deg: list[float] = Field(
        default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3,
        description="fixed rotation from the carriage frame to the IMU frame (roll, pitch, yaw)")
    stall_timeout_s: float = Field(0.5, gt=0, le=60, description="no sample for this long = stalled")
    # The Pi's budget sets these two: a read per period and a loop wake per read cost the
    # reader ~2.6 times the CPU (bench/imu.py, bench/pi_budget.py), for ~35 ms less latency.
    poll_periods: int = Field(4, ge=1, le=20, description=(
        "read the chip every this many report periods (its buffer holds the rest): fewer "
        "thread wake-ups, samples up to this much later; 1: a read per report"))
    handoff_ms: float = Field(20.0, ge=0, le=200, description=(
        "hand samples to the event loop at most this often (all IMUs together); 0: every read"))
    max_backoff_s: float = Field(5.0, gt=0, le=600)


class ApiConfig(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    token: SecretStr | None = None
    imu_queue: int = Field(400, ge=1, le=100_000, description="per-client WebSocket queue, samples")
    stream_behind_s: float = Field(5.0, gt=0, le=600, description="a stream client losing frames "
                                   "this long without catching up is disconnected (close 4408)")
    stream_clients_max: int = Field(32, ge=1, le=1000, description="WebSocket stream clients at once")
    estop_udp: bool = Field(True, description="'ESTOP <token>' datagrams on UDP port `port` halt from "
                            "a thread of their own, not waiting for the event loop")
    ws_compression: bool = Field(False, description="permessage-deflate on WebSockets, for clients that "
                                 "offer it: each client's compressor costs more CPU than its frame's "
                                 "JSON (bench/costs.py), for less Wi-Fi")


class DaemonConfig(_Section):
    heartbeat_s: float = Field(2.0, ge=0, le=600, description="0 turns the client heartbeat off")
    mismatch_angle_deg: float = Field(20.0, gt=0, le=180)
    mismatch_time_s: float = Field(1.0, ge=0, le=600)
    imu_lost_s: float = Field(1.0, gt=0, le=600,
                              description="an IMU silent this long while the masses move is imu_lost")
    rehome_uncertainty_deg: float = Field(
        1.0, ge=0, le=180, description="an arc whose position uncertainty exceeds this is re-homed "
        "before closed-loop work (halts lgpio cannot time add to it)")
    safe_state: Literal["disable", "standby", "hold"] = Field(
        "disable", description="the drivers once the daemon is gone (a stop, a crash): 'disable' "
        "(EN off) or 'standby' (STBY on) de-energise the coils, a mass may slide; 'hold' keeps them "
        "energised (see safe-stop for what holds the lines then)")

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "release_on_shutdown" in data:
            raise ValueError("release_on_shutdown is gone: systemd's safe-stop decides the coils after every "
                             "stop, so say it there: safe_state = \"disable\" or \"standby\" (released) "
                             "or \"hold\" (held)")
        return data
    state_dir: str = "/var/lib/texplor-fw"


class RecordingConfig(_Section):
    """MCAP recordings on the robot's SD card (``POST /api/v1/recordings/start``)."""

    dir: str = Field("", description="where recordings go; empty: <daemon.state_dir>/recordings")
    quota_mb: float = Field(2048.0, gt=0, description="all recordings together stay below this")
    min_free_mb: float = Field(200.0, ge=0, description="recording stops when the disk has less free")
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_kb: int = Field(512, ge=16, le=65536, description="largest chunk, uncompressed")
    flush_s: float = Field(2.0, gt=0, le=60, description="a chunk is written at least this often")
    arcs_rate_hz: float = Field(50.0, gt=0, le=1000, description="/arcs while a mass moves")
    status_rate_hz: float = Field(2.0, gt=0, le=100, description="/status snapshots (for replay)")
    robot_name: str = Field("", description="the robot's name in each file; empty: the host name")
    foxglove_port: int = Field(0, ge=0, le=65535,
                               description="serve the channels live to the Foxglove app here; 0: off "
                                           "(needs the texplor-fw[foxglove] extra)")
    foxglove_host: str = Field("127.0.0.1", description="where the live Foxglove server listens (no auth)")


MQTT_WILDCARDS = ("+", "#", "/")


class MqttConfig(_Section):
    """The fleet link to a lab's MQTT broker (texplor_fw/fleet). No url: no MQTT at all."""

    url: str = Field("", description="mqtt://host:1883 or mqtts://host:8883; empty: MQTT off")
    robot_id: str = Field("", max_length=64, description="this robot in the topics "
                          "texplor/v1/<robot_id>/...; empty: the host name")
    username: str = Field("", description="the broker account (by convention the robot_id)")
    password_file: str = Field("", description="a file holding the broker password (never the "
                               "password in the config)")
    ca_file: str = Field("", description="the lab CA for mqtts:// (empty: the system's CAs)")
    keepalive_s: int = Field(15, ge=5, le=3600, description="the broker sends the last will "
                             "about 1.5 x this after the robot goes silent")
    telemetry_hz: float = Field(10.0, ge=0, le=50, description="P/telemetry rate; 0: none")
    state_interval_s: float = Field(1.0, ge=0.25, le=60, description="P/state at least this often")
    commands: bool = Field(True, description="false: publish only, no JSON-RPC, no fleet e-stop")

    @model_validator(mode="before")
    @classmethod
    def _no_password(cls, data: Any) -> Any:
        if isinstance(data, dict) and "password" in data:
            raise ValueError("password: the config never holds the broker password; put it in a "
                             "file readable by the daemon only and set password_file to its path")
        return data

    @model_validator(mode="after")
    def _check(self) -> "MqttConfig":
        bad = [c for c in MQTT_WILDCARDS if c in self.robot_id]
        if bad:
            raise ValueError(f"robot_id = {self.robot_id!r} holds {' '.join(bad)}: MQTT wildcards "
                             "and '/' cannot name a robot in a topic; use letters, digits, - and _")
        if self.url and not self.url.startswith(("mqtt://", "mqtts://")):
            raise ValueError(f"url = {self.url!r}: give mqtt://host:1883 or mqtts://host:8883")
        if self.url and not self.host:
            raise ValueError(f"url = {self.url!r}: names no host (mqtt://host:1883)")
        if self.url:
            self.port  # noqa: B018 - refuses a bad port at load, not at the first connect
        return self

    @property
    def host(self) -> str:
        return self.url.split("://", 1)[-1].split(":", 1)[0].strip("/")

    @property
    def port(self) -> int:
        rest = self.url.split("://", 1)[-1]
        tail = rest.split(":", 1)[1].strip("/") if ":" in rest else ""
        if not tail:
            return 8883 if self.tls else 1883
        if not tail.isdigit() or not 1 <= int(tail) <= 65535:
            raise ValueError(f"url = {self.url!r}: the port must be 1 to 65535")
        return int(tail)

    @property
    def tls(self) -> bool:
        return self.url.startswith("mqtts://")

    @property
    def robot(self) -> str:
        """The robot's id in the topics: robot_id, else the host name made topic-safe."""
        if self.robot_id:
            return self.robot_id
        name = socket.gethostname() or "texplor"
        return "".join("_" if c in MQTT_WILDCARDS else c for c in name)


class SimConfig(_Section):
    """The digital twin: where the carriages start, switch positions, sensor noise."""

    realtime: bool = True
    pins: Literal["mock", "gpiochip"] = Field(
        "mock", description="mock: gpiozero MockFactory and the recorded pulse backend; gpiochip: the "
        "robot's real gpiozero + lgpio path on a simulated /dev/gpiochip0 (needs a C compiler)")
    imus: Literal["twin", "bus"] = Field(
        "twin", description="twin: simulated BNO085s driven by the model; bus: the robot's own "
        "readers on /dev/i2c-N ([[imus]] bus), as `serve --robot` would open them (a missing bus "
        "shows as the imu_unavailable alarm)")
    seed: int = 0
    start_theta_deg: list[float] = Field(default_factory=lambda: [20.0, 35.0])
    switch_at_deg: float = Field(-2.0, le=0, ge=-20, description="true angle where a switch closes")
    hard_stop_deg: float = Field(-6.0, le=0, ge=-30, description="true angle the carriage cannot pass")
    accel_noise: float = Field(0.02, ge=0, description="m/s^2, 1 sigma")
    gyro_noise: float = Field(0.002, ge=0, description="rad/s, 1 sigma")
    quat_noise_deg: float = Field(0.1, ge=0)
    i2c_timing: bool = Field(False, description="model 400 kHz bus transfer time")
    # A BNO085 board glued to a carriage is off by a few degrees, and the chip's frame is not
    # the board's outline: the twin's IMUs are too, so the model check meets what the robot
    # meets and the mounting calibration has something to find.
    imu_mount_error_deg: list[list[float]] = Field(
        default_factory=lambda: [[2.0, -1.5, 3.0], [-2.5, 2.0, -1.0]], description=(
            "per [[imus]] entry, in order: the true mounting's (roll, pitch, yaw) error, "
            "applied in the IMU's own frame: R(mount_rpy_deg) @ R(error)"))

    @model_validator(mode="after")
    def _mount_errors(self) -> "SimConfig":
        for triple in self.imu_mount_error_deg:
            if len(triple) != 3 or not all(math.isfinite(v) and abs(v) <= 45 for v in triple):
                raise ValueError(f"imu_mount_error_deg: {triple!r} must be three finite angles "
                                 "(roll, pitch, yaw) of at most 45 deg")
        return self


def _default_arcs() -> list[ArcConfig]:
    return [ArcConfig(arc=1), ArcConfig(arc=2)]


def _default_motors() -> list[MotorConfig]:
    return [
        MotorConfig(arc=1, pins=MotorPins(step=17, dir=27, enable=22, standby=23,
                                          mode=[5, 6, 13], agc=24, lo0=19, lo1=26)),
        MotorConfig(arc=2, pins=MotorPins(step=18, dir=12, enable=16, standby=20,
                                          mode=[7, 8, 25], agc=21, lo0=9, lo1=10)),
    ]


def _default_switches() -> list[SwitchConfig]:
    return [SwitchConfig(arc=1, pin=4), SwitchConfig(arc=2, pin=11)]


def _default_imus() -> list[ImuConfig]:
    return [ImuConfig(arc=1, address=0x4A), ImuConfig(arc=2, address=0x4B)]


class Config(_Section):
    """The whole config. ``Config()`` is TeXploR2 as built."""

    body_length_m: float = Field(0.585, gt=0, description="outer diameter, for BL/s figures")
    gravity_m_s2: float = Field(9.80665, gt=0)
    arcs: list[ArcConfig] = Field(default_factory=_default_arcs, min_length=1)
    motors: list[MotorConfig] = Field(default_factory=_default_motors, min_length=1)
    switches: list[SwitchConfig] = Field(default_factory=_default_switches)
    imus: list[ImuConfig] = Field(default_factory=_default_imus)
    homing: HomingConfig = Field(default_factory=HomingConfig)
    pulses: PulsesConfig = Field(default_factory=PulsesConfig)
    api: ApiConfig = Field(default_factory=ApiConfig)
    daemon: DaemonConfig = Field(default_factory=DaemonConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)
    mqtt: MqttConfig = Field(default_factory=MqttConfig)
    sim: SimConfig = Field(default_factory=SimConfig)

    @model_validator(mode="after")
    def _cross_check(self) -> "Config":
        arcs = [a.arc for a in self.arcs]
        if sorted(arcs) != list(range(1, len(arcs) + 1)):
            raise ValueError(f"arcs are numbered {arcs}: number them 1..{len(arcs)}, once each")
        for kind, items in (("motors", self.motors), ("switches", self.switches), ("imus", self.imus)):
            seen = [i.arc for i in items]
            bad = [a for a in seen if a not in arcs]
            if bad:
                raise ValueError(f"{kind} name arc(s) {bad}, but the arcs are {arcs}")
            if len(set(seen)) != len(seen):
                raise ValueError(f"{kind} name an arc twice: {seen}")
        if len({m.arc for m in self.motors}) != len(arcs):
            raise ValueError(f"every arc needs one motor: arcs {arcs}, motors on {[m.arc for m in self.motors]}")
        errors = self.sim.imu_mount_error_deg
        if "imu_mount_error_deg" in self.sim.model_fields_set and len(errors) != len(self.imus):
            raise ValueError(f"[sim] imu_mount_error_deg has {len(errors)} triple(s) for "
                             f"{len(self.imus)} [[imus]]: give one [r, p, y] per IMU, in order")
        self._check_pins()
        self._check_step_pulses()
        self._check_homing_speeds()
        return self

    def _check_step_pulses(self) -> None:
        # The STEP lines share one lgpio wave, so every line gets the longest high time.
        widest = max(self.motors, key=lambda m: m.step_pulse_us)
        high = step_high_us(widest.step_pulse_us)
        for m in self.motors:
            limit = max_step_high_us(m.top_step_hz)
            if high > limit:
                shared = "" if m is widest else (
                    f" (every STEP line gets the longest step_pulse_us, that of motors[arc {widest.arc}])")
                raise ValueError(
                    f"motors[arc {widest.arc}].step_pulse_us = {widest.step_pulse_us:g}: with microsteps = "
                    f"{m.microsteps} and max_speed_deg_s = {m.max_speed_deg_s:g}, motor {m.arc} steps at up "
                    f"to {m.top_step_hz:.0f} steps/s, a {1e6 / m.top_step_hz:.1f} us period; on lgpio's whole "
                    f"microseconds its rising edges can come {_edge_gap_us(m.top_step_hz)} us apart, and the "
                    f"STEP low time must be at least the high time{shared}, so step_pulse_us "
                    f"must be at most {limit} (or lower max_speed_deg_s or microsteps)")

    def _check_homing_speeds(self) -> None:
        floor = max(m.min_speed_deg_s for m in self.motors)
        top = min(m.max_speed_deg_s for m in self.motors)
        for key in ("fast_speed_deg_s", "slow_speed_deg_s"):
            v = getattr(self.homing, key)
            if not floor <= v <= top:
                raise ValueError(f"homing.{key} = {v:g}: must be from {floor:g} (min_speed_deg_s) "
                                 f"up to {top:g} (max_speed_deg_s of the motors)")

    def _check_pins(self) -> None:
        used: dict[int, str] = {}
        for m in self.motors:
            p = m.pins
            named = [("step", p.step), ("dir", p.dir), ("enable", p.enable), ("standby", p.standby),
                     ("mode0", p.mode[0]), ("mode1", p.mode[1]), ("mode2", p.mode[2]),
                     ("agc", p.agc), ("lo0", p.lo0), ("lo1", p.lo1)]
            for name, pin in named:
                if pin is not None:
                    _claim(used, pin, f"motors[arc {m.arc}].pins.{name}")
        for s in self.switches:
            _claim(used, s.pin, f"switches[arc {s.arc}].pin")

    # -- look-ups by arc number ------------------------------------------------------------
    def arc(self, n: int) -> ArcConfig:
        return _by_arc(self.arcs, n, "arc")

    def motor(self, n: int) -> MotorConfig:
        return _by_arc(self.motors, n, "motor")

    def switch(self, n: int) -> SwitchConfig | None:
        return next((s for s in self.switches if s.arc == n), None)

    def imu_mount_error(self, n: int) -> tuple[float, float, float]:
        """The twin's mounting error of arc ``n``'s IMU (zero where none is given)."""
        for imu, error in zip(self.imus, self.sim.imu_mount_error_deg):
            if imu.arc == n:
                return tuple(float(v) for v in error)
        return (0.0, 0.0, 0.0)

    def imu(self, n: int) -> ImuConfig | None:
        return next((i for i in self.imus if i.arc == n), None)

    @property
    def arc_numbers(self) -> list[int]:
        return [a.arc for a in self.arcs]

    def redacted(self) -> dict[str, Any]:
        """The effective config as plain data, the token hidden."""
        data = self.model_dump(mode="json")
        if data["api"].get("token"):
            data["api"]["token"] = "***"
        return data


def step_high_us(step_pulse_us: float) -> int:
    """The STEP high time in whole microseconds, rounded as the robot's pulse backend does."""
    return max(1, round(step_pulse_us))


def _edge_gap_us(step_hz: float) -> int:
    # Rising edges are the planned times rounded to whole microseconds, so two edges one
    # period P apart can land ceil(P) - 1 us apart (floor(P) when P is not whole).
    return math.ceil(1e6 / step_hz) - 1


def max_step_high_us(step_hz: float) -> int:
    """The longest STEP high time whose pulses stay apart at ``step_hz``.

    Edges closer than 1 us merge into one lgpio pulse record, which loses the step; and as
    the driver's minimum CLK low time is not known, the low time is held to at least the
    high time (step_pulse_us is the width the config trusts the driver to need).
    """
    return _edge_gap_us(step_hz) // 2


def _claim(used: dict[int, str], pin: int, owner: str) -> None:
    if pin in used:
        raise ValueError(f"GPIO {pin} is used twice: by {used[pin]} and by {owner}")
    used[pin] = owner


def _by_arc(items, n: int, what: str):
    for item in items:
        if item.arc == n:
            return item
    raise KeyError(f"no {what} for arc {n}")


def _describe(err: dict) -> str:
    loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        return f"unknown key '{loc}'"
    value = err.get("input")
    msg = err["msg"].removeprefix("Value error, ")
    if kind == "value_error" or not isinstance(value, (int, float, str, bool)):
        return f"{loc}: {msg}"
    return f"{loc} = {value!r}: {msg}"


def validate_config(data: dict[str, Any], source: str = "config") -> Config:
    """Build a Config from plain data; raise ConfigError naming every bad key and value."""
    try:
        cfg = Config.model_validate(data)
    except ValidationError as exc:
        lines = [_describe(e) for e in exc.errors()]
        raise ConfigError(f"{source}: " + "; ".join(lines)) from None
    _reject_non_finite(cfg.model_dump(), source, "")
    return cfg


def _reject_non_finite(node: Any, source: str, path: str) -> None:
    if isinstance(node, float) and not math.isfinite(node):
        raise ConfigError(f"{source}: {path.lstrip('.')} = {node}: must be a finite number")
    if isinstance(node, dict):
        for k, v in node.items():
            _reject_non_finite(v, source, f"{path}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _reject_non_finite(v, source, f"{path}[{i}]")


def load_config(path: str | Path | None) -> Config:
    """Read and validate a TOML config; ``None`` gives the TeXploR2 defaults."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return validate_config(data, str(p))


def dump_toml(cfg: Config) -> str:
    """The config as TOML text (for `config show` and the installer)."""
    return _to_toml(cfg.redacted())


def _to_toml(data: dict[str, Any]) -> str:
    out: list[str] = []
    _emit_table(out, data, "")
    return "\n".join(out).strip() + "\n"


def _emit_table(out: list[str], table: dict[str, Any], prefix: str) -> None:
    scalars = {k: v for k, v in table.items() if not _is_table(v) and not _is_table_list(v)}
    for k, v in scalars.items():
        if v is not None:
            out.append(f"{k} = {_toml_value(v)}")
    for k, v in table.items():
        name = f"{prefix}{k}"
        if _is_table(v):
            out.append(f"\n[{name}]")
            _emit_table(out, v, f"{name}.")
        elif _is_table_list(v):
            for item in v:
                out.append(f"\n[[{name}]]")
                _emit_table(out, item, f"{name}.")


def _is_table(v: Any) -> bool:
    return isinstance(v, dict)


def _is_table_list(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(i, dict) for i in v)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(i) for i in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")
