"""BNO085 over I2C through the real Adafruit driver, on a worker thread, with recovery.

The Adafruit driver (``adafruit_bno08x.i2c.BNO08X_I2C``) does what it does well: probing,
soft reset, product id, Set Feature. For streaming, its property reads are not enough:
``.quaternion``, ``.acceleration`` and ``.gyro`` each poll the bus again, each packet costs
three reads, only the latest value per report survives a backlog, and a chip reset or an
unknown report id raises out of its parser. So after init this reader pumps packets
itself, through the driver's own framing (``_read_header``, ``_read``, ``Packet``):

* one header read, then one header+payload read per packet (the driver's header re-read
  is skipped: a header-only read does not consume anything on the chip);
* one ImuSample per orientation report, so nothing queued is dropped;
* the channel-0 advertisement / channel-1 "reset complete" mean the chip reset: build a
  new driver (init + Set Feature again);
* unknown report ids and garbled headers are counted (``bad_packets``) and skipped; a
  continuation whose start was lost is read out and dropped;
* 0x7B as the first byte of a sensor cargo is the 0xFB base timestamp with bit 7 lost (the
  Pi's clock-stretch fault, Adafruit_CircuitPython_BNO08x issues #9, #36): it is parsed as
  0xFB and counted, so the cargo's reports keep their time base;
* no sample for ``stall_timeout_s``: re-initialise, with exponential backoff capped at
  ``max_backoff_s`` while attempts keep failing.

Rates: the chip may grant a period other than the one asked for, and says so in its Get
Feature Response (0xFC), also unsolicited when the hub changes a rate later (sh2.c
``sensorhubControlHdlr``). Every 0xFC, during init or while streaming, sets that report's
period; ``granted_rate_hz`` in health is the orientation report's.

Threads: one worker thread per IMU. The driver's init sleeps ~1 s and ``enable_feature``
blocks up to 2 s; with one thread per bus, re-initialising one IMU would stop the other
for that long. Transfers from the two threads are serialised by the bus object's lock.

Timestamps: ``ImuSample.t`` is when the chip *measured* the sample, on the host's
``time.monotonic()`` scale, not when the read happened to run. A read can come late (the
worker thread waits for a CPU, the GIL or the shared bus), but the chip queues reports in
its FIFO and samples on its own steady clock. Each report gives (sh2.c
``sensorhubInputHdlr``):

* an upper bound: the report existed by the time the header read that found its cargo
  returned, less the cargo's 0xFB base delta, plus any 0xFA rebases before it in the
  cargo, plus the report's own 14-bit delay (all in 100 us ticks);
* its 8-bit report sequence number, i.e. how many chip periods passed since the last one.

``ChipClock`` (one per report kind: orientation, accelerometer, gyroscope) predicts each
report one (or, after lost reports, n) granted periods after the previous one and never
later than its bound: a prediction past the bound is pulled down to it; one below the bound
creeps up by at most ``CREEP_FRACTION`` of a period, and jumps up when a whole block shows
it too early. The corrections also trim the period estimate, so a chip clock that runs a
few per cent off is followed.

Pairing: each sample carries the accelerometer and gyroscope reports measured nearest to
its orientation report. An orientation report waits until an accel and
a gyro report at or past half their period before it have been read, since none read later
could be nearer, or until it is older than both periods, the polling interval and
``PAIR_WAIT_S`` (a report lost in the chip); the cargo order does not matter.

Polling is phase-locked to the chip, reading ``poll_periods`` reports a poll: after a poll
that found that many, the next is scheduled that many periods minus 2 % after this one's
*scheduled* time, so the schedule creeps earlier until a poll finds fewer (it came before
the newest cargo was formed); then polls retry an eighth of a period apart until the newest
arrives, and lock there. So every poll's newest cargo is read within ~P/8 of its forming
and its bound is tight.

    imu = Bno085Imu(cfg.imus[0], SMBusI2C(1))
    imu.add_listener(on_batch)      # runs on the event loop thread
    await imu.start()
"""

from __future__ import annotations

import collections
import logging
import math
import struct
import time

from adafruit_bno08x import (BNO_REPORT_ACCELEROMETER, BNO_REPORT_GAME_ROTATION_VECTOR,
                             BNO_REPORT_GYROSCOPE, BNO_REPORT_ROTATION_VECTOR, Packet)
from adafruit_bno08x.i2c import BNO08X_I2C

from texplor_fw.config import ImuConfig
from texplor_fw.drivers.imu.base import NAN3, ImuSample, ThreadedImuSource, unavailable_cause

log = logging.getLogger(__name__)

ORIENTATION_REPORTS = {"rotation_vector": BNO_REPORT_ROTATION_VECTOR,
                       "game_rotation_vector": BNO_REPORT_GAME_ROTATION_VECTOR}

# report id -> length in bytes (SH-2 reference manual, section 6.5; sh2.c sh2ReportLens);
# a report we cannot size ends the parse of its cargo
REPORT_SIZE = {0x01: 10, 0x02: 10, 0x03: 10, 0x04: 10, 0x05: 14, 0x06: 10, 0x07: 16,
               0x08: 12, 0x09: 14, 0x0A: 14, 0x0B: 12, 0x0F: 16, 0x11: 12, 0x13: 6,
               0x14: 16, 0x15: 16, 0x16: 16, 0x19: 6, 0x1E: 16,
               0xFA: 5, 0xFB: 5, 0xFC: 17, 0xF1: 16, 0xF8: 16}
BASE_TIMESTAMP = 0xFB
TIMESTAMP_REBASE = 0xFA
GET_FEATURE_RESPONSE = 0xFC
BIT7_LOST_BASE = BASE_TIMESTAMP & 0x7F  # 0x7B

MAX_PACKET = 2048            # a longer SHTP length field is a garbled read
PACKETS_PER_POLL = 32        # bound one poll, so a babbling chip cannot starve close()
LOCK_FACTOR = 0.98           # next poll after one that found data, in polling intervals
RETRY_FACTOR = 0.125         # next poll after an empty one, in periods
QUAT_NORM_TOLERANCE = 0.05   # |q| further from 1 than this is a garbled report
FIRST_BACKOFF_S = 0.05
CREEP_FRACTION = 0.01        # how far (in periods) a stamp may move later than predicted
PERIOD_GAIN = 0.02           # share of each small correction folded into the period
PERIOD_TOLERANCE = 0.05      # the chip period estimate stays within 5 % of nominal
BLOCK = 32                   # samples over which a too-early estimate is noticed
RESYNC_PERIODS = 100         # no sample for this long: the sequence count cannot be trusted
PAIR_WAIT_S = 0.003          # beyond the periods, how long a sample waits for accel/gyro
SETTLE_SAMPLES = 4           # samples after a resync held back and stamped together
_TICK_S = 1e-4               # SH-2 timestamps and delays are in 100 us ticks

_Q8 = 2.0 ** -8
_Q9 = 2.0 ** -9
_Q14 = 2.0 ** -14
_VEC3 = struct.Struct("<hhh")
_QUAT = struct.Struct("<hhhh")
_INT32 = struct.Struct("<i")
_UINT32 = struct.Struct("<I")


class ChipClock:
    """Maps one report kind's samples (8-bit sequence number + upper bound) to host time.

        clock = ChipClock(0.005)
        clock.stamp(seq=7, bound=10.0012)    # first sample: its bound
        clock.stamp(seq=8, bound=10.0170)    # read late: 10.0050 + a little creep

    The estimate never exceeds a sample's bound (the host cannot see a sample before the
    chip made it) and follows the lower envelope of the bounds, which prompt reads make
    tight. ``lost`` counts reports the sequence numbers say were skipped, and across a
    resync (a gap the 8-bit count cannot span, or a chip reset) the periods the gap held.
    """

    def __init__(self, period: float):
        self.nominal = period
        self.lost = 0
        self.t: float | None = None
        self._gap_from: float | None = None
        self._rephase = 0
        self._floor = -math.inf   # stamps already handed out end here
        self.settling = 0         # samples still to come before a resync's stamps are final
        self.resynced = False     # this stamp began a resync
        self.reset()

    def reset(self) -> None:
        """A new chip session: sequence numbers restart; the gap to the last sample counts."""
        if self.t is not None:
            self._gap_from = self.t
        self.period = self.nominal
        self.t = None
        self.seq = 0
        self._block_n = 0
        self._block_min = math.inf

    def set_period(self, period: float) -> None:
        """The chip granted a new period: predict with it from now on. The hub restarts
        the sensor on the new period's grid, so its phase is new: the next samples are
        settled together, as after a resync (``envelope``)."""
        if period != self.nominal:
            self.nominal = self.period = period
            if self.t is not None:  # mid-session; a new session resyncs anyway
                self._rephase = 1

    def stamp(self, seq: int, bound: float) -> float:
        t = self.t
        period = self.period
        if t is None or bound - t > RESYNC_PERIODS * period:
            self._resync(bound)
            self._begin_settle(t)
            self.t, self.seq = bound, seq
            return bound
        self.resynced = False
        if self.settling:
            self.settling -= 1
        steps = (seq - self.seq) % 256 or 256
        self.seq = seq
        if steps > 1:
            self.lost += steps - 1
        if self._rephase:  # the hub restarted this sensor on the new period's grid
            self._rephase = 0
            self._begin_settle(t)
            self.t = t = bound if bound > t + 1e-6 else t + 1e-6
            return t
        predicted = t + steps * period
        correction = bound - predicted  # the slack: above 0, creep up by at most a little
        if correction > 0:
            creep = CREEP_FRACTION * period
            if correction > creep:
                correction = creep
        if -period < correction < period:  # a garbled sequence number teaches nothing
            nominal = self.nominal
            period += PERIOD_GAIN * correction / steps
            low, high = nominal * (1 - PERIOD_TOLERANCE), nominal * (1 + PERIOD_TOLERANCE)
            self.period = high if period > high else low if period < low else period
        t_new = predicted + correction
        # every bound in a block well above the estimate: the estimate is early, catch up
        margin = bound - t_new
        if margin < self._block_min:
            self._block_min = margin
        self._block_n += 1
        if self._block_n >= BLOCK:
            if self._block_min > CREEP_FRACTION * period:
                t_new += self._block_min
            self._block_n, self._block_min = 0, math.inf
        if t_new <= t:
            t_new = t + 1e-6
        self.t = t_new
        return t_new

    def _begin_settle(self, before: float | None) -> None:
        """A stamp taken from its bound alone is only as good as that read was prompt:
        the next few samples' bounds, taken together, say more (see ``envelope``)."""
        self._floor = -math.inf if before is None else before
        self.settling = SETTLE_SAMPLES - 1
        self.resynced = True
        self._block_n, self._block_min = 0, math.inf

    def envelope(self, marks: list[tuple[int, float]]) -> list[float]:
        """Stamps for the samples since a resync, ``marks`` = [(seq, bound)], together: one
        period apart (by their sequence numbers) and no later than any of their bounds."""
        offsets, n, prev = [0], 0, marks[0][0]
        for seq, _ in marks[1:]:
            n += (seq - prev) % 256 or 256
            prev = seq
            offsets.append(n)
        period = self.period
        first = min(b - k * period for (_, b), k in zip(marks, offsets))
        first = max(first, self._floor + 1e-6)
        stamps = [first + k * period for k in offsets]
        self.t = stamps[-1]
        return stamps

    def _resync(self, bound: float) -> None:
        last = self.t if self.t is not None else self._gap_from
        if last is not None and bound > last:
            self.lost += max(0, round((bound - last) / self.period) - 1)
        self._gap_from = None
        self._block_n, self._block_min = 0, math.inf


class ChipReset(Exception):
    """The chip announced a reset (advertisement on channel 0 or reset complete on 1)."""


class GarbledPacket(Exception):
    """A read came back with an impossible or inconsistent SHTP header."""


class _Driver(BNO08X_I2C):
    """The Adafruit driver plus a packet pump that costs two bus reads per packet, and a
    record of the periods the chip granted (``granted_us``, from every 0xFC)."""

    # host time when the last header read returned: the chip had the packet by then
    header_time = 0.0
    clock = staticmethod(time.monotonic)

    def __init__(self, *args, **kwargs):
        self.granted_us: dict[int, int] = {}
        self._head = bytearray(4)
        super().__init__(*args, **kwargs)
        # the streaming pump's bus object and address, looked up once
        self._bus = self.bus_device_obj.i2c
        self._address = self.bus_device_obj.device_address

    def _handle_control_report(self, report_id: int, report_bytes: bytearray) -> None:
        if report_id == GET_FEATURE_RESPONSE and len(report_bytes) >= 9:
            self.granted_us[report_bytes[1]] = _UINT32.unpack_from(report_bytes, 5)[0]
        super()._handle_control_report(report_id, report_bytes)

    def _handle_packet(self, packet: Packet) -> None:
        # Sensor cargos that arrive while features are being enabled are dropped here:
        # the stream starts after init, and the unchanged parser raises on a 0x7B.
        if packet.channel_number == 3:
            return
        super()._handle_packet(packet)

    def next_packet(self) -> tuple[int, bytearray] | None:
        """(channel, payload) of the next cargo, or None when the chip has nothing.

        Straight on the bus object (the driver's I2CDevice and Packet cost more than the
        transfer itself on the streaming path); the same two transfers the driver makes."""
        bus, address, head = self._bus, self._address, self._head
        try_lock, read = bus.try_lock, bus.readfrom_into
        while not try_lock():
            pass
        try:
            read(address, head)
        finally:
            bus.unlock()
        self.header_time = self.clock()
        length = (head[0] | head[1] << 8) & 0x7FFF
        if length <= 4:
            return None
        channel = head[2]
        if channel > 5 or length > MAX_PACKET:
            raise GarbledPacket(f"impossible SHTP header {bytes(head).hex()}")
        data = bytearray(length)
        while not try_lock():
            pass
        try:
            read(address, data)
        finally:
            bus.unlock()
        if data[:4] != head:
            raise GarbledPacket(f"header changed between reads: {bytes(head).hex()} then {bytes(data[:4]).hex()}")
        if head[1] & 0x80:  # read out (so the chip moves on) and dropped
            raise GarbledPacket("continuation of a packet whose start was lost")
        self._sequence_number[channel] = head[3]
        return channel, data

    _head = None


class _Stream:
    """One report kind's clock and its recent readings, ``[t, value, seq, bound]``."""

    __slots__ = ("clock", "recent", "half_period", "_since")

    def __init__(self, period: float):
        self.clock = ChipClock(period)
        # a backlog read in one poll pairs against all of it
        self.recent: collections.deque[list] = collections.deque(maxlen=2 * PACKETS_PER_POLL)
        self.half_period = period / 2
        self._since: int | None = None  # readings since a resync still to settle

    def set_period(self, period: float) -> None:
        self.clock.set_period(period)
        self.half_period = period / 2

    def add(self, seq: int, bound: float, value: tuple) -> None:
        clock = self.clock
        self.recent.append([clock.stamp(seq, bound), value, seq, bound])
        if clock.resynced:
            self._since = 0
        if self._since is not None:
            self._since += 1
            if not clock.settling:
                items = list(self.recent)[-self._since:]
                for item, t in zip(items, clock.envelope([(i[2], i[3]) for i in items])):
                    item[0] = t
                self._since = None

    def nearest(self, t: float):
        best, best_d = NAN3, math.inf
        for item in reversed(self.recent):  # newest first; times only grow
            d = abs(item[0] - t)
            if d >= best_d:
                break
            best, best_d = item[1], d
        return best

    def covered_until(self) -> float:
        """The latest time for which no report still to come can be nearer than one
        already read (everything, while this kind has sent nothing: nothing to wait for)."""
        recent = self.recent
        if not recent:
            return math.inf
        if self._since is not None:  # the newest stamps are not settled yet
            return -math.inf
        return recent[-1][0] + self.half_period


class Bno085Imu(ThreadedImuSource):
    """One BNO085 on an I2C bus object (SMBusI2C on the robot, FakeI2CBus in the sim).

        imu = Bno085Imu(ImuConfig(arc=1, address=0x4A), bus)
        imu.add_listener(lambda batch: print(batch[-1]))
        await imu.start()
        await imu.wait_ready(5.0)
        print(imu.health().to_dict())
        await imu.close()

    ``driver_class`` is for tests and benchmarks that need another BNO08X_I2C subclass.
    """

    def __init__(self, cfg: ImuConfig, bus, *, driver_class=_Driver,
                 clock=time.monotonic):
        super().__init__(cfg.arc, cfg.stall_timeout_s, name=f"imu{cfg.arc}-bno085",
                         handoff_s=cfg.handoff_ms / 1000.0)
        self.poll_periods = cfg.poll_periods
        self.cfg = cfg
        self.bus = bus
        self.period = 1.0 / cfg.rate_hz
        self.interval_us = round(1e6 / cfg.rate_hz)
        self.orientation_id = ORIENTATION_REPORTS[cfg.orientation_report]
        self._driver_class = driver_class
        self._clock = clock
        self._driver: _Driver | None = None
        self._backoff = 0.0
        self._last_data = 0.0
        self._batch: list[ImuSample] = []
        self._orient = _Stream(self.period)
        self._accel = _Stream(self.period)
        self._gyro = _Stream(self.period)
        self._streams = {self.orientation_id: self._orient, BNO_REPORT_ACCELEROMETER: self._accel,
                         BNO_REPORT_GYROSCOPE: self._gyro}
        # orientation reports waiting for their accel/gyro: [t, quat, unused, seq, bound]
        self._waiting: list[list] = []
        self._settle_from: int | None = None  # index in _waiting where a resync began
        self._chip_clock = self._orient.clock
        self._fresh = 0     # orientation reports read in this poll
        self._catching = False  # the last poll came early: retrying for the newest cargo
        self._grants: dict[int, int] = {}  # periods granted while streaming, for the next poll
        self.polls = 0  # times the worker woke to read the chip (bench/imu.py counts wakes)

    # -- the worker thread ---------------------------------------------------------------
    def _run(self) -> None:
        scheduled = self._clock()
        while not self._stop.is_set():
            if self._driver is None:
                self._stop.wait(self._take_backoff())
                if self._stop.is_set() or not self._connect():
                    continue
                scheduled = self._clock()
            self._stop.wait(max(0.0, scheduled - self._clock()))
            scheduled = self._poll(scheduled)
        self._driver = None

    def _take_backoff(self) -> float:
        """The wait before this (re)connect; doubles until data flows again."""
        wait = self._backoff
        self._backoff = min(self.cfg.max_backoff_s, max(FIRST_BACKOFF_S, 2 * self._backoff))
        return wait

    def _connect(self) -> bool:
        if self._tracker.state == "ok":
            self._tracker.set_state("recovering")
        try:
            if hasattr(self.bus, "open"):
                self.bus.open()  # a missing or forbidden /dev/i2c-N says so here
            driver = self._driver_class(self.bus, address=self.cfg.address)
            driver.clock = self._clock
            for report in self._streams:
                driver.enable_feature(report, self.interval_us)
        except Exception as exc:  # the driver raises OSError, ValueError, RuntimeError, KeyError
            self._failed_init(exc)
            return False
        self._tracker.unavailable = None
        self._waiting.clear()
        for rid, stream in self._streams.items():
            stream.recent.clear()
            stream.clock.reset()
            self._apply_grant(rid, driver.granted_us.get(rid, self.interval_us))
        try:
            self._flush(driver)
        except (OSError, ChipReset) as exc:
            self._tracker.error(f"init at 0x{self.cfg.address:02x} failed: {exc!r}")
            return False
        self._driver = driver
        self._last_data = self._clock()
        return True

    def _failed_init(self, exc: Exception) -> None:
        cause = unavailable_cause(exc, getattr(self.bus, "path", "the I2C bus"), self.cfg.address)
        self._tracker.error(cause or f"init at 0x{self.cfg.address:02x} failed: {exc!r}")
        if cause != self._tracker.unavailable:
            log.warning("IMU %d: %s; retrying", self.imu, cause or f"init failed ({exc!r})")
        self._tracker.unavailable = cause

    def _flush(self, driver: _Driver) -> None:
        """Read out what queued during init: its read time says nothing of when it was
        measured, so the stream starts with a prompt read (the gap counts as lost)."""
        for _ in range(4 * PACKETS_PER_POLL):
            try:
                packet = driver.next_packet()
            except GarbledPacket:
                continue
            if packet is None:
                return
            if packet[0] != 3:
                self._handle(packet, driver.header_time)

    def _apply_grant(self, rid: int, interval_us: int) -> None:
        stream = self._streams.get(rid)
        if stream is None:
            return
        if interval_us <= 0:
            self._tracker.error(f"the chip turned report 0x{rid:02x} off (granted interval 0)")
            return
        stream.set_period(interval_us * 1e-6)
        if rid == self.orientation_id:
            self._tracker.granted(1e6 / interval_us)
            if interval_us != self.interval_us:
                log.info("IMU %d: asked for %d us, the chip granted %d us", self.imu,
                         self.interval_us, interval_us)

    def _poll(self, scheduled: float) -> float:
        """Read what the chip has; returns when to poll next."""
        self.polls += 1
        try:
            self._drain()
        except ChipReset as exc:
            self._tracker.reset(str(exc))
            self._tracker.set_state("recovering")
            log.warning("IMU %d: %s; re-initialising", self.imu, exc)
            self._driver = None
        except OSError as exc:
            self._tracker.error(f"bus error: {exc}")
            if self._tracker.state == "ok":
                self._tracker.set_state("recovering")
        finally:
            self._pair(final=self._driver is None)
            batch, self._batch = self._batch, []
            self._tracker.lost_total(self._orient.clock.lost)
            self._emit(batch)
        now = self._clock()
        fresh, self._fresh = self._fresh, 0
        if batch or fresh:
            self._last_data = now
            self._backoff = 0.0
            self._tracker.set_state("ok")
        period = self._orient.clock.period
        if fresh >= self.poll_periods or fresh and self._catching:
            # locked: the newest cargo was read promptly; creep earlier until a poll is early
            self._catching = False
            return max(scheduled, now - period) + LOCK_FACTOR * period * self.poll_periods
        if fresh:  # early: the newest cargo is not formed yet; catch it within P/8
            self._catching = True
        if not batch and self._driver is not None and now - self._last_data > self.cfg.stall_timeout_s:
            self._tracker.error(f"no data for {now - self._last_data:.2f} s")
            self._tracker.set_state("stalled")
            log.warning("IMU %d: stalled; re-initialising", self.imu)
            self._driver = None
        return now + RETRY_FACTOR * self._orient.clock.period

    def _drain(self) -> None:
        if self._grants:
            grants, self._grants = self._grants, {}
            for rid, interval_us in grants.items():
                self._apply_grant(rid, interval_us)
        driver = self._driver
        for _ in range(PACKETS_PER_POLL):
            try:
                packet = driver.next_packet()
            except GarbledPacket as exc:
                self._tracker.bad_packet(str(exc))
                continue
            if packet is None:
                return
            self._handle(packet, driver.header_time)

    def _handle(self, packet: tuple[int, bytearray], t: float) -> None:
        """``packet``: (channel, the transfer with its 4-byte header); ``t``: a host time by
        which the packet was already on the chip."""
        channel, data = packet
        if channel == 3:
            self._parse_reports(data, t)
        elif channel == 2:
            self._parse_control(data)
        elif channel == 0:
            raise ChipReset("chip reset (advertisement on channel 0)")
        elif channel == 1 and data[4:5] == b"\x01":
            raise ChipReset("chip reset (reset complete on channel 1)")

    def _parse_control(self, data: bytearray) -> None:
        """Unsolicited control reports: a Get Feature Response announces a new rate."""
        i, n = 4, len(data)
        while i < n:
            size = REPORT_SIZE.get(data[i])
            if size is None or i + size > n:
                return
            if data[i] == GET_FEATURE_RESPONSE:
                # reports read with it were queued under the old period: apply it next poll
                self._grants[data[i + 1]] = _UINT32.unpack_from(data, i + 5)[0]
            i += size

    def _parse_reports(self, data: bytearray, t: float) -> None:
        # One loop with everything in locals: this runs for every report the chip sends
        # (600 a second per IMU), and on a Cortex-A53 each Python call counts.
        n = len(data)
        if n > 4 and data[4] == BIT7_LOST_BASE:
            self._tracker.bad_packet("0x7B for 0xFB at the start of a sensor cargo (bit 7 lost): repaired")
            data[4] = BASE_TIMESTAMP
        i, base = 4, t
        sizes, orientation_id = REPORT_SIZE, self.orientation_id
        accel, gyro = self._accel, self._gyro
        vec3, int32 = _VEC3.unpack_from, _INT32.unpack_from
        while i < n:
            rid = data[i]
            size = sizes.get(rid)
            if size is None or i + size > n:
                self._tracker.bad_packet(f"unknown or cut report id 0x{rid:02x} at byte {i - 4}: rest of packet dropped")
                return
            if rid == BASE_TIMESTAMP:  # the base: this many ticks before the interrupt
                base = t - int32(data, i + 1)[0] * _TICK_S
            elif rid == TIMESTAMP_REBASE:  # sh2.c: referenceDelta += timebase
                base += int32(data, i + 1)[0] * _TICK_S
            elif rid == orientation_id or rid == BNO_REPORT_ACCELEROMETER or rid == BNO_REPORT_GYROSCOPE:
                # report delay: status bits 7..2 are its high 6 bits, byte 3 the low 8
                bound = base + ((data[i + 2] >> 2) << 8 | data[i + 3]) * _TICK_S
                if rid == orientation_id:
                    self._orientation(data, i, bound)
                else:
                    x, y, z = vec3(data, i + 4)
                    if rid == BNO_REPORT_ACCELEROMETER:
                        accel.add(data[i + 1], bound, (x * _Q8, y * _Q8, z * _Q8))
                    else:
                        gyro.add(data[i + 1], bound, (x * _Q9, y * _Q9, z * _Q9))
            i += size

    def _orientation(self, data: bytearray, i: int, bound: float) -> None:
        x, y, z, w = _QUAT.unpack_from(data, i + 4)
        w, x, y, z = w * _Q14, x * _Q14, y * _Q14, z * _Q14
        norm2 = w * w + x * x + y * y + z * z
        if abs(norm2 - 1.0) > 2 * QUAT_NORM_TOLERANCE:
            self._tracker.bad_packet(f"garbled orientation report (|q| = {math.sqrt(norm2):.3f})")
            return
        seq = data[i + 1]
        self._fresh += 1
        clock = self._orient.clock
        t = clock.stamp(seq, bound)  # when the chip measured it, in host monotonic time
        if clock.resynced:
            self._settle_from = len(self._waiting)
        self._waiting.append([t, (w, x, y, z), False, seq, bound])

    def _pair(self, final: bool = False) -> None:
        """Samples for the orientation reports whose nearest accel and gyro are known."""
        waiting = self._waiting
        if not waiting:
            return
        if self._settle_from is not None:
            if self._orient.clock.settling and not final:
                return  # hold until the resync's stamps can be settled together
            self._settle(waiting[self._settle_from:])
            self._settle_from = None
        accel, gyro, imu = self._accel, self._gyro, self.imu
        # past this, a report not yet read is lost or off: pair with what there is
        overdue = (self._clock() - 2 * (accel.half_period + gyro.half_period) - PAIR_WAIT_S
                   - self.poll_periods * self._orient.clock.period)
        covered = math.inf if final else min(accel.covered_until(), gyro.covered_until())
        keep, batch = [], self._batch
        for item in waiting:
            t = item[0]
            if t <= covered or t < overdue:
                batch.append(ImuSample(imu, t, item[1], accel.nearest(t), gyro.nearest(t)))
            else:
                keep.append(item)
        self._waiting = keep

    def _settle(self, items: list[list]) -> None:
        stamps = self._orient.clock.envelope([(item[3], item[4]) for item in items])
        for item, t in zip(items, stamps):
            item[0] = t
