"""Recorded BNO085 sensor cargos served back from memory: the driver's cost without the fake's.

``record()`` runs a FakeBno085 on virtual time and keeps every sensor cargo with the time
its INTN would have been asserted (``FakeBno085.intn_at``). ``ReplayBno085`` answers the
driver's init like the fake (reset, product ids, Set Feature) and then, instead of
measuring and encoding reports, hands out the recorded cargos at their recorded times
after an epoch (the last Set Feature; the recording's quaternion encodes its own time
mod 1 s, so ``t - epoch`` against it is the stamp error). Its output buffer
holds ``fifo_cargos`` cargos; older ones are dropped and counted in ``dropped`` like the
fake's.

    rec = record(30.0)                                   # about 6000 cargos, ~1 s to make
    bus = FakeI2CBus([ReplayBno085(0x4A, rec), ReplayBno085(0x4B, rec)])
"""

from __future__ import annotations

import bisect
import math
import struct

from texplor_fw.sim.fake_bno085 import (ACCELEROMETER, FIFO_BYTES, GYROSCOPE, ROTATION_VECTOR,
                                        FakeBno085, _Packet)


class _VClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def clock_truth(t: float):
    """Level, but turned about z half a turn per second: the quaternion tells ``t`` mod 1 s."""
    a = math.pi * (t % 1.0)
    return (math.cos(a), 0.0, 0.0, math.sin(a)), (0.0, 0.0, 9.80665), (0.0, 0.0, 0.0)


def record(seconds: float, interval_us: int = 5000, step_s: float = 0.0005,
           **fake_kw) -> list[tuple[float, bytes]]:
    """``seconds`` of sensor cargos of a fake with accel, gyro and rotation vector enabled,
    read promptly every ``step_s``: [(INTN time, payload)], times from 0."""
    clock = _VClock()
    chip = FakeBno085(source=fake_kw.pop("source", clock_truth), clock=clock, **fake_kw)
    while _packet(chip) is not None:  # boot
        pass
    for rid in (ACCELEROMETER, GYROSCOPE, ROTATION_VECTOR):
        body = bytearray(17)
        body[0], body[1] = 0xFD, rid
        struct.pack_into("<I", body, 5, interval_us)
        chip.i2c_write(struct.pack("<HBB", 21, 2, 0) + bytes(body))
        _packet(chip)
    out = []
    while clock.t < seconds:
        clock.t += step_s
        while (packet := _packet(chip)) is not None:
            if packet[0] == 3:
                out.append((chip.intn_at, packet[1]))
    return out


def _packet(chip: FakeBno085) -> tuple[int, bytes] | None:
    head = chip.i2c_read(4)
    length = struct.unpack_from("<H", head)[0] & 0x7FFF
    if not length:
        return None
    data = chip.i2c_read(length)
    return data[2], data[4:length]


class ReplayBno085(FakeBno085):
    """A FakeBno085 whose sensor cargos come from a recording (see the module docstring)."""

    def __init__(self, address: int, recording: list[tuple[float, bytes]], *,
                 fifo_cargos: int | None = None, **kw):
        super().__init__(address, **kw)
        self.recording = recording
        self._times = [t for t, _ in recording]
        size = max(1, len(recording[0][1])) if recording else 1
        self.fifo_cargos = fifo_cargos or max(1, FIFO_BYTES // size)
        self.epoch: float | None = None
        self.index = 0
        self.skipped = 0  # cargos the output buffer dropped

    def _set_feature(self, feature: int, interval_us: int) -> None:
        super()._set_feature(feature, interval_us)
        self.epoch = self.clock()
        self.index = 0
        self._frame = None

    _frame: bytes | None = None  # the transfer of the cargo being served (fast path)

    def i2c_read(self, length: int) -> bytes:
        """Streaming, with no fault or control packet pending: serve the recorded transfer
        straight from memory (the figure is the driver's, so this costs ~1 us, not the fake's
        ~5); anything else takes the fake's own path."""
        if (self.epoch is None or self._control or self._current is not None or self._nacks
                or self._garbles or self._bit_drops or self._stalled_until is not None
                or self.i2c_timing):
            return super().i2c_read(length)
        self.reads += 1
        self.bytes_moved += length
        frame = self._frame
        if frame is None:
            frame = self._frame = self._due_frame()
            if frame is None:
                return bytes(length)
        if length == 4:
            return frame[:4]  # a header-only read consumes nothing
        if length < len(frame):  # a part read: the fake's own continuation rules
            self._current = _Packet(3, frame[3], frame[4:])
            self._frame = None
            return super().i2c_read(length)
        self._frame = None
        return frame + bytes(length - len(frame)) if length > len(frame) else frame

    def _due_frame(self) -> bytes | None:
        index, times = self.index, self._times
        if index >= len(times) or times[index] > self.clock() - self.epoch:
            return None
        due = bisect.bisect_right(times, self.clock() - self.epoch, index)
        if due - index > self.fifo_cargos:  # the host is too late: the oldest are gone
            self.skipped += due - index - self.fifo_cargos
            index = due - self.fifo_cargos
        payload = self.recording[index][1]
        self.intn_at = self.epoch + times[index]
        self.index = index + 1
        self.packets_made += 1
        return struct.pack("<HBB", len(payload) + 4, 3, self._next_seq(3)) + payload

    def _produce(self, now: float) -> None:
        pass  # the recording was measured already

    def _next_cargo(self, now: float):
        if self._control:
            return self._control.popleft()
        if self.epoch is None or self.index >= len(self._times):
            return None
        due = bisect.bisect_right(self._times, now - self.epoch, self.index)
        if due - self.index > self.fifo_cargos:  # the host is too late: the oldest are gone
            self.skipped += due - self.index - self.fifo_cargos
            self.index = due - self.fifo_cargos
        if due == self.index:
            return None
        payload = self.recording[self.index][1]
        self.intn_at = self.epoch + self._times[self.index]
        self.index += 1
        self.packets_made += 1
        return _Packet(3, self._next_seq(3), payload)
