"""Bno085Imu: the real Adafruit driver against fake BNO085s, faults and recovery."""

from __future__ import annotations

import asyncio
import math
import threading
import time

import pytest

from texplor_fw.config import ImuConfig
from texplor_fw.drivers.imu.bno085 import Bno085Imu
from texplor_fw.sim.fake_bno085 import FakeBno085
from texplor_fw.sim.fake_bus import FakeI2CBus

TRUTH = ((0.8, 0.0, 0.6, 0.0), (0.5, -1.25, 9.5), (0.25, -0.125, 1.5))


class Rig:
    """Two fake chips on one bus, two readers, and everything their listeners got."""

    def __init__(self, **cfg):
        self.chips = [FakeBno085(0x4A, source=lambda t: TRUTH), FakeBno085(0x4B)]
        self.bus = FakeI2CBus(self.chips)
        self.imus = [Bno085Imu(ImuConfig(arc=i + 1, address=c.address, **cfg), self.bus)
                     for i, c in enumerate(self.chips)]
        self.got: dict[int, list] = {1: [], 2: []}
        self.threads: set[int] = set()
        for imu in self.imus:
            imu.add_listener(self._listener(imu.imu))

    def _listener(self, n):
        def on_batch(batch):
            self.threads.add(threading.get_ident())
            assert isinstance(batch, list)
            self.got[n].extend(batch)
        return on_batch

    async def start(self):
        for imu in self.imus:
            await imu.start()
        for imu in self.imus:
            assert await imu.wait_ready(10.0), imu.health()

    async def close(self):
        for imu in self.imus:
            await imu.close()

    def count(self, n):
        return len(self.got[n])


async def wait_until(predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


async def more_samples(rig, n, extra=40):
    target = rig.count(n) + extra
    await wait_until(lambda: rig.count(n) >= target)


@pytest.fixture
async def rig():
    r = Rig()
    await r.start()
    yield r
    await r.close()


async def test_streams_both_imus_with_values_round_tripped(rig):
    await more_samples(rig, 1, 100)
    await more_samples(rig, 2, 100)
    assert rig.threads == {threading.get_ident()}  # listeners ran on the loop thread
    assert [c.intervals_us for c in rig.chips] == [{1: 5000, 2: 5000, 5: 5000}] * 2
    s = rig.got[1][-1]
    assert s.imu == 1
    assert s.quat == pytest.approx(TRUTH[0], abs=1e-4)
    assert s.accel == pytest.approx(TRUTH[1], abs=2 ** -8)
    assert s.gyro == pytest.approx(TRUTH[2], abs=2 ** -9)
    assert rig.got[2][-1].accel == pytest.approx((0, 0, 9.80665), abs=2 ** -8)
    ts = [x.t for x in rig.got[1]]
    assert ts == sorted(ts)
    h = rig.imus[0].health()
    assert h.state == "ok" and h.healthy and h.errors == 0 and h.resets == 0
    # health counts a sample when it is read; the listener has it after the hand-off
    # (handoff_ms): what the listener lacks is at most what one hand-off holds
    cfg = rig.imus[0].cfg
    assert 0 <= h.samples - rig.count(1) <= cfg.poll_periods + cfg.handoff_ms / 1000 * cfg.rate_hz
    latest = rig.imus[0].latest()  # the newest read: delivered, or newer and in the hand-off
    assert latest is rig.got[1][-1] or latest.t > rig.got[1][-1].t
    assert set(h.to_dict()) >= {"rate_hz", "age_s", "errors", "resets", "state", "healthy", "last_error"}


async def test_no_packet_is_lost_in_the_pipeline(rig):
    await more_samples(rig, 1, 20)
    made0, got0 = rig.chips[0].made[0x05], rig.count(1)
    await more_samples(rig, 1, 200)
    # every rotation vector the chip made since is a sample, but those in flight: up to a
    # polling interval, a hand-off interval and a pairing wait, at the end (more made than
    # delivered) or at the start (one made before and delivered since)
    cfg = rig.imus[0].cfg
    in_flight = cfg.poll_periods + cfg.handoff_ms / 1000 * cfg.rate_hz + 2
    assert -in_flight <= rig.chips[0].made[0x05] - made0 - (rig.count(1) - got0) <= in_flight
    assert rig.chips[0].packets_lost == 0 and rig.imus[0].health().lost_samples == 0


async def test_spontaneous_reset_reinitialises_while_the_other_imu_streams(rig):
    chip_resets = rig.chips[0].resets
    rig.chips[0].spontaneous_reset()
    await wait_until(lambda: rig.imus[0].health().resets == 1)
    during = rig.count(2)
    await wait_until(lambda: rig.chips[0].resets >= chip_resets + 2)  # the driver's soft reset
    await more_samples(rig, 1, 40)
    assert rig.chips[0].intervals_us == {1: 5000, 2: 5000, 5: 5000}
    assert rig.count(2) > during + 100  # imu 2 kept streaming through ~1 s of re-init
    assert rig.imus[1].health().resets == 0
    assert rig.imus[0].health().state == "ok"


async def test_short_nack_burst_is_ridden_out_without_reinit(rig):
    resets = rig.chips[0].resets
    rig.chips[0].nack(10)
    await wait_until(lambda: rig.imus[0].health().errors >= 10)
    await more_samples(rig, 1, 40)
    assert rig.chips[0].resets == resets
    assert "bus error" in rig.imus[0].health().last_error


async def test_long_nack_burst_leads_to_reinit_with_backoff():
    r = Rig(stall_timeout_s=0.2, max_backoff_s=0.4)
    await r.start()
    try:
        resets = r.chips[0].resets
        r.chips[0].nack(10**9)
        await wait_until(lambda: r.imus[0].health().state in ("stalled", "recovering"))
        await asyncio.sleep(1.0)
        assert not r.imus[0].health().healthy
        assert r.imus[0]._backoff == pytest.approx(0.4)  # doubled to the cap
        during = r.count(2)
        r.chips[0].nack(-r.chips[0]._nacks)  # the bus comes back
        await wait_until(lambda: r.chips[0].resets > resets, timeout=5)
        await more_samples(r, 1, 40)
        assert r.imus[0].health().state == "ok"
        assert r.count(2) > during
    finally:
        await r.close()


@pytest.mark.parametrize("kind", ["ones", "noise"])
async def test_garbled_reads_are_counted_and_skipped(rig, kind):
    rig.chips[0].garble(5, kind)
    await wait_until(lambda: rig.imus[0].health().errors >= 1)
    await more_samples(rig, 1, 40)
    assert rig.imus[0].health().state == "ok"
    assert rig.got[1][-1].quat == pytest.approx(TRUTH[0], abs=1e-4)


async def test_unknown_report_id_drops_one_packet_only(rig):
    resets = rig.chips[0].resets
    rig.chips[0].inject_unknown_report(0x2F, 8)
    await wait_until(lambda: rig.imus[0].health().errors == 1)
    assert "0x2f" in rig.imus[0].health().last_error
    await more_samples(rig, 1, 40)
    assert rig.chips[0].resets == resets


async def test_stall_is_noticed_and_cured_by_reinit():
    r = Rig(stall_timeout_s=0.2)
    await r.start()
    try:
        resets = r.chips[0].resets
        r.chips[0].stall()
        await wait_until(lambda: r.imus[0].health().state == "stalled")
        h = r.imus[0].health()
        assert not h.healthy and h.age_s > 0.2
        await wait_until(lambda: r.chips[0].resets > resets)
        await more_samples(r, 1, 40)
        assert r.imus[0].health().state == "ok"
    finally:
        await r.close()


async def test_missing_chip_keeps_retrying_until_it_appears():
    bus = FakeI2CBus()
    imu = Bno085Imu(ImuConfig(arc=1, address=0x4A, max_backoff_s=0.2), bus)
    await imu.start()
    try:
        await wait_until(lambda: imu.health().errors >= 3)
        h = imu.health()
        assert h.state == "starting" and not h.healthy and "0x4a" in h.last_error
        bus.add(FakeBno085(0x4A))
        assert await imu.wait_ready(10.0)
        assert imu.health().state == "ok"
    finally:
        await imu.close()
    assert imu.health().state == "closed"


async def test_game_rotation_vector_when_configured():
    chip = FakeBno085(0x4A, source=lambda t: TRUTH)
    imu = Bno085Imu(ImuConfig(arc=1, orientation_report="game_rotation_vector", rate_hz=100), FakeI2CBus([chip]))
    await imu.start()
    try:
        assert await imu.wait_ready(10.0)
        assert chip.intervals_us == {1: 10000, 2: 10000, 8: 10000}
        assert imu.latest().quat == pytest.approx(TRUTH[0], abs=1e-4)
        assert not any(math.isnan(v) for v in imu.latest().gyro)
    finally:
        await imu.close()


# -- sample timestamps: when the chip measured, not when the host read ---------------------
from texplor_fw.drivers.imu.bno085 import ChipClock  # noqa: E402


def test_chip_clock_gives_late_reads_the_chip_spacing():
    clock = ChipClock(0.005)
    assert clock.stamp(10, 1.0002) == 1.0002
    assert clock.stamp(11, 1.0051) == pytest.approx(1.0051)       # prompt read: its bound
    # the next three were read together 12 ms late: one period apart, not at the read time
    late = [clock.stamp(s, 1.0270) for s in (12, 13, 14)]
    assert [b - a for a, b in zip([1.0051] + late, late)] == pytest.approx([0.005] * 3, abs=1e-4)
    assert clock.stamp(16, 1.0301) == pytest.approx(1.0301)       # 15 was lost; bound wins
    assert clock.lost == 1
    assert clock.stamp(17, 1.0305) <= 1.0305                      # never after its bound


def test_chip_clock_follows_a_chip_running_off_nominal():
    for ratio in (0.97, 1.03):
        clock, rng = ChipClock(0.005), __import__("random").Random(1)
        errs = []
        for k in range(2000):
            truth = 50.0 + k * 0.005 * ratio
            t = clock.stamp(k % 256, truth + rng.uniform(0.0001, 0.003))  # read up to 3 ms late
            errs.append(t - truth)
        errs = sorted(errs[500:])
        # never before the truth, and near the lower envelope of the read times
        assert errs[0] >= 0.0 and errs[len(errs) // 2] < 0.0007 and errs[-1] < 0.002, ratio
        assert clock.period == pytest.approx(0.005 * ratio, rel=2e-3)
