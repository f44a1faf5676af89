"""A byte-level fake BNO085: speaks SHTP over the bus seam, so the real Adafruit driver runs.

Sources: the BNO08x datasheet (1000-3927: SHTP chapter 1.3, SH-2 chapter 1.4) and the SH-2
reference manual it points to, CEVA's host library ceva-dsp/sh2 (shtp.c, sh2.c,
sh2_SensorValue.c), the Adafruit driver (adafruit_bno08x) and its issues, as collected in
docs/hardware-facts (shared). What the chip does, and so the fake:

* **SHTP transfers** (shtp.c ``rxAssemble``): every read starts with a 4-byte header
  (length LE with bit 15 = continuation, channel, per-channel sequence number). A
  header-only read consumes nothing; a longer read consumes payload, and the next read of a
  part-read cargo carries a continuation header with the remaining length *and the next
  sequence number* (``nextInSeq = seq + 1`` on every fragment). No data = all-zero header.
* **Boot/reset** (datasheet 1.3.1, sh2.c ``executableDeviceHdlr``): the advertisement on
  channel 0, "reset complete" on channel 1, the unsolicited initialize response on 2.
* **Product id** (sh2.c ``getProdIdStart``: "most products supply 4 product ids"): one
  request 0xF9 gets four 0xF8 records, in one cargo.
* **Rates** (SH-2 Get Feature Response 0xFC; sh2.c ``sensorhubControlHdlr`` passes every
  0xFC to the host as ``SH2_GET_FEATURE_RESP``, solicited or not): Set Feature is answered
  with the period the hub *granted*, which ``grant`` may make differ from the request;
  ``regrant()`` changes a running rate on the hub's own account and sends the unsolicited
  0xFC that announces it.
* **Sensor cargos** (sh2.c ``sensorhubInputHdlr``): 0xFB base timestamp first (the base is
  ``timebase`` 100 us ticks before the interrupt), then reports whose own 14-bit delay
  (status byte bits 7..2 high, byte 3 low; ``sh2_SensorValue.c``/sh2.c) places each one
  after the base, and 0xFA rebases that move the base for what follows
  (``referenceDelta += timebase``). Each sensor runs at its own phase (``phases_s``), the
  reports in a cargo come in an order that varies (each sensor's own stay in order, so its
  8-bit report sequence numbers still count up), and the fake rebases whenever a delay
  would fall outside 0..``rebase_after_s`` (the 14-bit field forces one before 1.6383 s;
  how much sooner the hub does it is not documented, so the fake does it often) and when
  asked (``rebase()``).
* **When a cargo forms**: the hub raises INTN ``report_latency_s`` after the first pending
  report is ready (or when the previous cargo has been read, if that is later) and the
  cargo holds every report ready by then, up to ``max_cargo_bytes``. A host that reads late
  gets the cargo formed at INTN time; its 0xFB still counts from then.
* **Output buffer**: reports not yet in a cargo wait in a buffer of ``fifo_bytes``; when it
  is full the oldest are dropped and counted in ``dropped`` (so tests know the truth).
  The depth and the drop policy of the real chip are not found in any source: the values
  here are chosen, and hil/test_imu.py measures the robot's.
* **Faults**: ``nack``, ``spontaneous_reset``, ``inject_unknown_report``, ``garble``
  (0xFF or noise), ``drop_bit`` (0xFB read as 0x7B: the single-bit clock-stretch failure
  of Adafruit_CircuitPython_BNO08x issues #9 and #36), ``stall``, ``regrant``, ``rebase``.

The truth comes from ``source(t) -> (quat_wxyz, accel_xyz, gyro_xyz)`` at each report's own
measurement time (default: at rest, level). With ``i2c_timing`` each transfer sleeps as long
as it would take at 400 kHz (9 bits a byte, address byte included).

    >>> from texplor_fw.sim.fake_bus import FakeI2CBus
    >>> bus = FakeI2CBus([FakeBno085(0x4A), FakeBno085(0x4B)])
    >>> sorted(bus.devices)
    [74, 75]

    # then: adafruit_bno08x.i2c.BNO08X_I2C(bus, address=0x4A) initialises against it
"""

from __future__ import annotations

import errno
import math
import random
import struct
import threading
import time
from collections import deque
from typing import Callable

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Truth = tuple[Quat, Vec3, Vec3]

ACCELEROMETER = 0x01
GYROSCOPE = 0x02
ROTATION_VECTOR = 0x05
GAME_ROTATION_VECTOR = 0x08
SENSOR_REPORTS = (ACCELEROMETER, GYROSCOPE, ROTATION_VECTOR, GAME_ROTATION_VECTOR)
REPORT_BYTES = {ACCELEROMETER: 10, GYROSCOPE: 10, ROTATION_VECTOR: 14, GAME_ROTATION_VECTOR: 12}
BASE_TIMESTAMP = 0xFB
TIMESTAMP_REBASE = 0xFA
TICK_S = 1e-4            # SH-2 timestamps and delays are in 100 us ticks
MAX_DELAY_TICKS = 0x3FFF  # the report delay is 14 bits

# Four product-id records (sh2.c getProdIdStart: "most products supply 4"). The layout is
# sh2.c ProdIdResp_t; the part numbers are the application and its companions as a BNO085
# reports them (the exact builds vary with the firmware and are not load-bearing).
PRODUCT_IDS = ((10003608, (3, 2, 13), 376), (10003606, (1, 2, 4), 230),
               (10004135, (5, 1, 0), 110), (10004149, (5, 0, 0), 60))
PART_NUMBER = PRODUCT_IDS[0][0]
RESET_CAUSE_POWER_ON = 1
ACCURACY_RAD = 0.0349  # the rotation vector's own accuracy estimate (2 deg)
STATUS_HIGH_ACCURACY = 3

# Chosen, not found (see the module docstring): the output buffer, the largest cargo
# (the Adafruit driver's DATA_BUFFER_SIZE, so it never has to grow its buffer), the
# hub's INTN latency, and each sensor's phase within a period (accel and gyro run on
# their own clocks, the fused orientation follows the gyro sample it integrates).
FIFO_BYTES = 2048
MAX_CARGO_BYTES = 512
REPORT_LATENCY_S = 0.001
REBASE_AFTER_S = 0.005
SENSOR_PHASE_S = {ACCELEROMETER: 0.0, GYROSCOPE: 0.0003,
                  ROTATION_VECTOR: 0.0007, GAME_ROTATION_VECTOR: 0.0007}


def level_at_rest(t: float) -> Truth:
    """The default truth: level, still, gravity on +z."""
    return (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)


def q_point(value: float, q: int) -> int:
    """Encode a float in SH-2 Q-point fixed point (int16, saturating)."""
    raw = round(value * (1 << q))
    return max(-32768, min(32767, raw))


def _advertisement() -> bytes:
    """A plausible SHTP advertisement: TLV entries (tag, length, value), starting at tag 0."""
    entries = [(0x00, b"\x01"), (0x80, b"1.0.1\x00"), (0x01, struct.pack("<I", 0)),
               (0x02, struct.pack("<H", 256)), (0x03, struct.pack("<H", 256)),
               (0x04, struct.pack("<H", 256)), (0x05, struct.pack("<H", 256))]
    for channel, app, name in ((0, b"SHTP", b"command"), (1, b"executable", b"device"),
                               (2, b"sensorhub", b"control"), (3, b"sensorhub", b"inputNormal"),
                               (4, b"sensorhub", b"inputWake"), (5, b"sensorhub", b"inputGyroRv")):
        entries += [(0x06, bytes([channel])), (0x08, app + b"\x00"), (0x09, name + b"\x00")]
    return b"".join(bytes([tag, len(value)]) + value for tag, value in entries)


ADVERTISEMENT = _advertisement()


def product_id_records(reset_cause: int = RESET_CAUSE_POWER_ON) -> bytes:
    """The 0xF8 records answering one 0xF9 (sh2.c ProdIdResp_t, 16 bytes each)."""
    out = b""
    for k, (part, (major, minor, patch), build) in enumerate(PRODUCT_IDS):
        cause = reset_cause if k == 0 else 0
        out += struct.pack("<BBBBIIHH", 0xF8, cause, major, minor, part, build, patch, 0)
    return out


class _Packet:
    __slots__ = ("channel", "seq", "payload", "offset")

    def __init__(self, channel: int, seq: int, payload: bytes):
        self.channel = channel
        self.seq = seq
        self.payload = payload
        self.offset = 0


class _Report:
    """One measured report waiting in the output buffer (its delay is set in the cargo)."""

    __slots__ = ("t", "rid", "seq", "body")

    def __init__(self, t: float, rid: int, seq: int, body: bytes):
        self.t = t
        self.rid = rid
        self.seq = seq
        self.body = body


class FakeBno085:
    """One fake BNO085 at ``address``; put it on a FakeI2CBus (or FakeSMBus).

        chip = FakeBno085(0x4A, source=lambda t: ((1, 0, 0, 0), (0, 0, 9.81), (0, 0, 0.1)),
                          grant=lambda rid, us: us * 9 // 10)   # grants 10 % shorter periods
        chip.nack(5)                 # the next 5 transfers raise OSError (EREMOTEIO)
        chip.drop_bit(1)             # the next sensor cargo reads 0x7B where 0xFB was sent
        chip.regrant(0x05, 4000)     # the hub moves the rotation vector to 250 Hz, says so
        chip.spontaneous_reset()     # advertisement on channel 0, features dropped
        chip.stall()                 # no more reports until the host resets the chip

    ``made`` and ``dropped`` count reports per report id (dropped: lost in the output
    buffer or never made during a stall), so a test can check the host's loss count.
    """

    def __init__(self, address: int = 0x4A, source: Callable[[float], Truth] | None = None, *,
                 clock: Callable[[], float] = time.monotonic, i2c_timing: bool = False,
                 bus_hz: float = 400_000, fifo_bytes: int = FIFO_BYTES,
                 max_cargo_bytes: int = MAX_CARGO_BYTES,
                 grant: Callable[[int, int], int] | None = None,
                 phases_s: dict[int, float] | None = None, shuffle: bool = True,
                 rebase_after_s: float = REBASE_AFTER_S,
                 report_latency_s: float = REPORT_LATENCY_S, truth_reuse_s: float = 0.0,
                 seed: int = 0):
        self.address = address
        self.source = source or level_at_rest
        self.clock = clock
        self.i2c_timing = i2c_timing
        self.bus_hz = bus_hz
        self.fifo_bytes = fifo_bytes
        self.max_cargo_bytes = max_cargo_bytes
        self.grant = grant or (lambda rid, requested_us: requested_us)
        self.phases_s = dict(SENSOR_PHASE_S if phases_s is None else phases_s)
        self.shuffle = shuffle
        self.rebase_after_ticks = max(1, min(MAX_DELAY_TICKS, round(rebase_after_s / TICK_S)))
        self.report_latency_s = report_latency_s  # INTN this long after the first report
        # an expensive source (the twin's body) may be evaluated once for reports this
        # close together in time instead of once per report
        self.truth_reuse_s = truth_reuse_s
        self._truth_at = (-math.inf, None)
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._control: deque[_Packet] = deque()
        self._ready: deque[_Report] = deque()
        self._ready_bytes = 0
        self._current: _Packet | None = None
        self._consumed_at = -math.inf
        self._seq = [0] * 6
        self._report_seq: dict[int, int] = {}
        self.intervals_us: dict[int, int] = {}   # report id -> granted interval
        self.requested_us: dict[int, int] = {}   # report id -> what the host asked for
        self._next_due: dict[int, float] = {}
        self._nacks = 0
        self._garbles: list[str] = []
        self._bit_drops = 0
        self._rebases: list[int] = []
        self._unknown: list[tuple[int, int]] = []
        self._stalled_until: float | None = None
        # counters a test may look at
        self.resets = 0
        self.reads = 0
        self.writes = 0
        self.bytes_moved = 0
        # CPU the chip's own logic took inside transfers, on the caller's thread: on the robot
        # that is the hub's silicon, so a budget of the host's CPU leaves it out
        self.cpu_s = 0.0
        self.packets_made = 0
        self.intn_at = -math.inf  # when the newest sensor cargo's INTN was asserted
        self.made: dict[int, int] = {}
        self.dropped: dict[int, int] = {}
        # set to a list to record (rid, t) per report made, (-rid, t) per report dropped
        self.log: list[tuple[int, float]] | None = None
        self._reset_locked()  # the chip boots and advertises on its own

    @property
    def packets_lost(self) -> int:
        """Reports the output buffer dropped (or a stall never made), all report ids."""
        return sum(self.dropped.values())

    # -- fault injection ----------------------------------------------------------------
    def nack(self, count: int) -> None:
        """The next ``count`` transfers (read or write, probes too) raise OSError."""
        with self._lock:
            self._nacks += count

    def spontaneous_reset(self) -> None:
        """The chip resets on its own: pending data and configured features are gone."""
        with self._lock:
            self._reset_locked()

    def inject_unknown_report(self, report_id: int = 0x2F, length: int = 8) -> None:
        """The next sensor cargo carries a report id the host does not know, after 0xFB."""
        with self._lock:
            self._unknown.append((report_id, length))

    def garble(self, count: int = 1, kind: str = "ones") -> None:
        """The next ``count`` reads that carry data come back corrupted.

        ``kind`` "ones": every byte 0xFF (SDA stuck high); "noise": the header survives but
        the payload bytes are random.
        """
        if kind not in ("ones", "noise"):
            raise ValueError(f"garble kind {kind!r}: use 'ones' or 'noise'")
        with self._lock:
            self._garbles += [kind] * count

    def drop_bit(self, count: int = 1) -> None:
        """The next ``count`` sensor cargos read 0x7B for their first byte 0xFB.

        On a Pi, a clock-stretch failure loses bit 7 of the first cargo byte
        (Adafruit_CircuitPython_BNO08x issues #9, #36: KeyError 0x7B); the rest arrives intact.
        """
        with self._lock:
            self._bit_drops += count

    def rebase(self, ticks: int | None = None) -> None:
        """The next sensor cargo carries a 0xFA rebase of ``ticks`` (default: random, signed)."""
        with self._lock:
            self._rebases.append(self._rng.randint(-40, 40) if ticks is None else ticks)

    def regrant(self, report_id: int, interval_us: int) -> None:
        """The hub changes an enabled report's period on its own and announces it with an
        unsolicited Get Feature Response (SH-2 0xFC; sh2.c sensorhubControlHdlr)."""
        with self._lock:
            if report_id in self.intervals_us:
                self._apply_interval(report_id, interval_us)
                self._send(2, self._feature_response(report_id))

    def stall(self, seconds: float | None = None) -> None:
        """Stop producing reports for ``seconds`` of the fake's clock (None: until a reset)."""
        with self._lock:
            self._stalled_until = math.inf if seconds is None else self.clock() + seconds

    @property
    def stalled(self) -> bool:
        return self._stalled_until is not None and self.clock() < self._stalled_until

    # -- the bus side -------------------------------------------------------------------
    def probe(self) -> None:
        """An address-only transfer: ACK, or NACK while a NACK burst lasts."""
        with self._lock:
            self._take_nack()

    def i2c_read(self, length: int) -> bytes:
        with self._lock:
            cpu = time.thread_time()
            try:
                self._take_nack()
                self.reads += 1
                now = self.clock()
                self._produce(now)
                data = self._read_locked(length, now)
            finally:
                self.cpu_s += time.thread_time() - cpu
        self._transfer_time(length)
        return data

    def i2c_write(self, data: bytes) -> None:
        with self._lock:
            cpu = time.thread_time()
            try:
                self._take_nack()
                self.writes += 1
                self._handle_write(bytes(data))
            finally:
                self.cpu_s += time.thread_time() - cpu
        self._transfer_time(len(data))

    # -- transfers ----------------------------------------------------------------------
    def _take_nack(self) -> None:
        if self._nacks > 0:
            self._nacks -= 1
            raise OSError(errno.EREMOTEIO, "Remote I/O error (fake BNO085 NACK)")

    def _transfer_time(self, nbytes: int) -> None:
        self.bytes_moved += nbytes
        if self.i2c_timing:
            time.sleep((nbytes + 1) * 9 / self.bus_hz)

    def _read_locked(self, length: int, now: float) -> bytes:
        if self._current is None:
            self._current = self._next_cargo(now)
        pkt = self._current
        if pkt is None:
            return bytes(length)
        remaining = len(pkt.payload) - pkt.offset
        count = (remaining + 4) | (0x8000 if pkt.offset else 0)
        header = struct.pack("<HBB", count, pkt.channel, pkt.seq)
        take = max(0, min(length - 4, remaining))
        body = pkt.payload[pkt.offset:pkt.offset + take]
        out = (header + body + bytes(max(0, length - 4 - take)))[:length]
        if length > 4:
            if pkt.offset == 0 and take and pkt.channel == 3 and self._bit_drops:
                self._bit_drops -= 1
                out = out[:4] + bytes([out[4] & 0x7F]) + out[5:]
            pkt.offset += take
            if pkt.offset >= len(pkt.payload):
                self._current = None
                self._consumed_at = now
            else:  # the continuation is the next transfer: it takes the next number (shtp.c)
                pkt.seq = self._next_seq(pkt.channel)
        if self._garbles:
            out = self._corrupt(out, self._garbles.pop(0))
        return out

    def _corrupt(self, out: bytes, kind: str) -> bytes:
        if kind == "ones":
            return b"\xff" * len(out)
        noise = bytes(self._rng.randrange(256) for _ in range(max(0, len(out) - 4)))
        return out[:4] + noise

    def _next_seq(self, channel: int) -> int:
        seq = self._seq[channel]
        self._seq[channel] = (seq + 1) % 256
        return seq

    def _send(self, channel: int, payload: bytes) -> None:
        self._control.append(_Packet(channel, self._next_seq(channel), payload))

    # -- control ------------------------------------------------------------------------
    def _reset_locked(self) -> None:
        self.resets += 1
        self._control.clear()
        self._ready.clear()
        self._ready_bytes = 0
        self._current = None
        self._seq = [0] * 6
        self._report_seq.clear()
        self.intervals_us.clear()
        self.requested_us.clear()
        self._next_due.clear()
        self._stalled_until = None
        self._send(0, ADVERTISEMENT)
        self._send(1, b"\x01")  # reset complete
        # unsolicited initialize response: command 0x84, status 0 (success)
        self._send(2, bytes([0xF1, 0, 0x84, 0, 0, 0, 1]) + bytes(9))

    def _handle_write(self, data: bytes) -> None:
        if len(data) < 4:
            return
        count = struct.unpack_from("<H", data)[0] & 0x7FFF
        channel = data[2]
        payload = data[4:count]
        if not payload:
            return
        if channel == 1 and payload[0] == 0x01:
            self._reset_locked()
        elif channel == 2:
            self._handle_control(payload)

    def _handle_control(self, payload: bytes) -> None:
        report_id = payload[0]
        if report_id == 0xF9:
            self._send(2, product_id_records())
        elif report_id == 0xFD and len(payload) >= 9:
            feature = payload[1]
            interval = struct.unpack_from("<I", payload, 5)[0]
            self._set_feature(feature, interval)
            self._send(2, self._feature_response(feature))
        elif report_id == 0xFE and len(payload) >= 2:
            self._send(2, self._feature_response(payload[1]))

    def _feature_response(self, feature: int) -> bytes:
        # sh2.c GetFeatureResp_t: id, feature, flags, sensitivity, interval, batch, specific
        return struct.pack("<BBBHIII", 0xFC, feature, 0, 0, self.intervals_us.get(feature, 0), 0, 0)

    def _set_feature(self, feature: int, interval_us: int) -> None:
        if feature not in SENSOR_REPORTS:
            return
        if interval_us == 0:
            self.intervals_us.pop(feature, None)
            self.requested_us.pop(feature, None)
            self._next_due.pop(feature, None)
            return
        self.requested_us[feature] = interval_us
        self._apply_interval(feature, max(1, int(self.grant(feature, interval_us))))

    def _apply_interval(self, feature: int, granted_us: int) -> None:
        self.intervals_us[feature] = granted_us
        period = granted_us * 1e-6
        # one hub timebase: a sensor's samples fall on its period's grid plus its phase
        now = self.clock()
        phase = self.phases_s.get(feature, 0.0)
        self._next_due[feature] = (math.floor((now - phase) / period) + 1) * period + phase

    # -- reports ------------------------------------------------------------------------
    def _produce(self, now: float) -> None:
        """Measure every report due by ``now`` into the output buffer."""
        if not self._next_due:
            return
        if self._stalled_until is not None:
            if now < self._stalled_until:
                self._skip_to(now)
                return
            self._stalled_until = None
        # what would only fall out of a full buffer again need not be made at all
        self._skip_to(now - self._buffer_span_s())
        due_of = self._next_due
        while True:
            rid = min(due_of, key=due_of.get)
            due = due_of[rid]
            if due > now:
                return
            self._measure(rid, due)
            due_of[rid] = due + self.intervals_us[rid] * 1e-6

    def _buffer_span_s(self) -> float:
        """How much time the output buffer can hold, doubled for margin."""
        rate_bytes = sum(REPORT_BYTES[r] / (us * 1e-6) for r, us in self.intervals_us.items())
        return 2.0 * self.fifo_bytes / rate_bytes + 0.05

    def _skip_to(self, horizon: float) -> None:
        """Reports due before ``horizon`` are never made (stall, or lost to a full buffer)."""
        for rid, due in self._next_due.items():
            if due < horizon:
                period = self.intervals_us[rid] * 1e-6
                n = math.ceil((horizon - due) / period)
                self._next_due[rid] = due + n * period
                self._report_seq[rid] = (self._report_seq.get(rid, 0) + n) % 256
                self.dropped[rid] = self.dropped.get(rid, 0) + n
                self.made[rid] = self.made.get(rid, 0) + n  # due, so counted as made

    def _truth(self, t: float) -> Truth:
        at, truth = self._truth_at
        if truth is None or abs(t - at) > self.truth_reuse_s:
            truth = self.source(t)
            self._truth_at = (t, truth)
        return truth

    def _measure(self, rid: int, t: float) -> None:
        quat, accel, gyro = self._truth(t)
        seq = self._report_seq.get(rid, 0)
        self._report_seq[rid] = (seq + 1) % 256
        self.made[rid] = self.made.get(rid, 0) + 1
        if self.log is not None:
            self.log.append((rid, t))
        report = _Report(t, rid, seq, _report_body(rid, quat, accel, gyro))
        self._ready.append(report)
        self._ready_bytes += REPORT_BYTES[rid]
        while self._ready_bytes > self.fifo_bytes:  # the buffer overflows: the oldest go
            old = self._ready.popleft()
            self._ready_bytes -= REPORT_BYTES[old.rid]
            self.dropped[old.rid] = self.dropped.get(old.rid, 0) + 1
            if self.log is not None:
                self.log.append((-old.rid, old.t))

    def _next_cargo(self, now: float) -> _Packet | None:
        if self._control:
            return self._control.popleft()
        if not self._ready:
            return None
        formed = max(self._ready[0].t + self.report_latency_s, self._consumed_at)
        if formed > now:
            return None  # INTN not yet asserted
        room = self.max_cargo_bytes - 5 * (len(self._rebases) + 1)
        batch: list[_Report] = []
        while self._ready and self._ready[0].t <= formed:
            size = REPORT_BYTES[self._ready[0].rid] + 5  # room for a rebase before each
            if batch and size > room:
                break
            room -= size
            report = self._ready.popleft()
            self._ready_bytes -= REPORT_BYTES[report.rid]
            batch.append(report)
        self.packets_made += 1
        self.intn_at = formed
        return _Packet(3, self._next_seq(3), self._cargo(formed, batch))

    def _cargo(self, formed: float, batch: list[_Report]) -> bytes:
        """0xFB, then the reports in a varying order, rebased where their delays need it."""
        first = min(r.t for r in batch)
        base_ticks = math.ceil((formed - first) / TICK_S - 1e-6)  # the base is at or before
        base = formed - base_ticks * TICK_S
        parts = [struct.pack("<Bi", BASE_TIMESTAMP, base_ticks)]
        while self._unknown:
            rid, length = self._unknown.pop(0)
            parts.append(bytes([rid]) + bytes(length - 1))
        for k, report in enumerate(self._order(batch)):
            if k == 1 and self._rebases or len(batch) == 1 and self._rebases:
                ticks = self._rebases.pop(0)
                parts.append(struct.pack("<Bi", TIMESTAMP_REBASE, ticks))
                base += ticks * TICK_S
            delay = round((report.t - base) / TICK_S)
            if not 0 <= delay <= self.rebase_after_ticks:
                parts.append(struct.pack("<Bi", TIMESTAMP_REBASE, delay))
                base += delay * TICK_S
                delay = 0
            head = struct.pack("<BBBB", report.rid, report.seq,
                               (delay >> 8) << 2 | STATUS_HIGH_ACCURACY, delay & 0xFF)
            parts.append(head + report.body)
        return b"".join(parts)

    def _order(self, batch: list[_Report]) -> list[_Report]:
        """Interleave the sensors at random; each sensor's reports stay in time order."""
        if not self.shuffle:
            return sorted(batch, key=lambda r: (r.t, r.rid))
        queues: dict[int, deque[_Report]] = {}
        for r in batch:
            queues.setdefault(r.rid, deque()).append(r)
        out = []
        while queues:
            rid = self._rng.choice(list(queues))
            out.append(queues[rid].popleft())
            if not queues[rid]:
                del queues[rid]
        return out


# The accelerometer's range: "The SH-2 software within the BNO080 configures the accelerometer
# for a range of +/- 8g and the gyroscope with a range of +/- 2000 deg/s" (Hillcrest BNO080
# Datasheet 1000-3927, Oct 2017, section 6.6 Mechanical Characteristics; the BNO085 is the
# same part here, CEVA BNO080/85/86 Datasheet rev 1.11). The chip reports at most this on an
# axis, far inside the Q8 encoding's +-128 m/s^2.
ACCEL_RANGE_M_S2 = 8 * 9.80665
GYRO_RANGE_RAD_S = math.radians(2000.0)


def _saturated(v: Vec3, limit: float) -> Vec3:
    return tuple(max(-limit, min(limit, x)) for x in v)


def _report_body(rid: int, quat: Quat, accel: Vec3, gyro: Vec3) -> bytes:
    """The bytes after a report's 4-byte head (SH-2 6.5; Q points per hardware-facts)."""
    w, x, y, z = quat
    if rid == ACCELEROMETER:
        return struct.pack("<hhh", *(q_point(v, 8) for v in _saturated(accel, ACCEL_RANGE_M_S2)))
    if rid == GYROSCOPE:
        return struct.pack("<hhh", *(q_point(v, 9) for v in _saturated(gyro, GYRO_RANGE_RAD_S)))
    if rid == ROTATION_VECTOR:
        return struct.pack("<hhhhh", q_point(x, 14), q_point(y, 14), q_point(z, 14),
                           q_point(w, 14), q_point(ACCURACY_RAD, 12))
    return struct.pack("<hhhh", q_point(x, 14), q_point(y, 14), q_point(z, 14), q_point(w, 14))
