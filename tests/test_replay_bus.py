"""The replay chip (texplor_fw/sim/replay_bus.py) that bench/imu.py measures the driver on:
its fast path serves exactly the transfers the fake's own path would, and the real reader
on it stamps every sample within 1 ms of the recording's truth."""

from __future__ import annotations

import math
import struct

from texplor_fw.config import ImuConfig
from texplor_fw.drivers.imu.bno085 import Bno085Imu
from texplor_fw.sim.fake_bno085 import FakeBno085
from texplor_fw.sim.fake_bus import FakeI2CBus
from texplor_fw.sim.replay_bus import ReplayBno085, record


class VClock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def _enable(chip) -> None:
    body = bytearray(17)
    body[0], body[1] = 0xFD, 0x05
    struct.pack_into("<I", body, 5, 5000)
    chip.i2c_write(struct.pack("<HBB", 21, 2, 0) + bytes(body))


def _drain_boot(chip) -> None:
    while n := (chip.i2c_read(4)[0] | chip.i2c_read(4)[1] << 8) & 0x7FFF:
        chip.i2c_read(n)


def test_the_fast_path_serves_what_the_fakes_own_path_would():
    recording = record(5.0)
    clock = VClock()
    fast = ReplayBno085(0x4A, recording, clock=clock)
    slow = ReplayBno085(0x4A, recording, clock=clock)
    slow.i2c_read = FakeBno085.i2c_read.__get__(slow)  # the fake's path, every time
    for chip in (fast, slow):
        _drain_boot(chip)
        _enable(chip)
    transfers = 0
    for step in range(2000):
        clock.t += 0.00077 if step % 7 else 0.011   # prompt reads, and now and then a late one
        for _ in range(3):  # a header, then the cargo it announces (up to three a step)
            heads = [chip.i2c_read(4) for chip in (fast, slow)]
            assert heads[0] == heads[1]
            n = (heads[0][0] | heads[0][1] << 8) & 0x7FFF
            if not n:
                break
            assert fast.i2c_read(n) == slow.i2c_read(n)
            transfers += 1
    assert transfers > 800 and fast.reads == slow.reads and fast.packets_made == slow.packets_made


def test_the_reader_on_replay_chips_stamps_every_sample_within_1_ms():
    recording = record(6.0)
    clock = VClock()
    cfg = ImuConfig(arc=1, address=0x4A, poll_periods=4)
    chip = ReplayBno085(0x4A, recording, clock=clock)
    imu = Bno085Imu(cfg, FakeI2CBus([chip]), clock=clock)
    assert imu._connect()
    got = []
    imu._emit = got.extend
    scheduled = clock.t
    while clock.t < chip.epoch + 5.0:
        clock.t = max(clock.t, scheduled)
        scheduled = imu._poll(scheduled)
    assert len(got) > 900 and imu.health().lost_samples == 0
    for s in got[10:]:
        w, _, _, z = s.quat
        truth = (math.atan2(z, w) / math.pi) % 1.0          # the recording's time, mod 1 s
        err = abs((s.t - chip.epoch - truth + 0.5) % 1.0 - 0.5)
        assert err <= 0.001, (s.t, err)
