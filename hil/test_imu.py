"""On the robot: every configured IMU at its rate for 30 s, and what the twin had to guess.

Skipped off the robot by hil/conftest.py. Figures land in the hil report:

* ``test_imus_stream_at_rate``: rate, gaps between sample stamps (measurement time),
  ``lost_samples``, ``bad_packets`` (0x7B repairs among them), ``granted_rate_hz``, and
  ``driver_cpu_us_per_sample``: this process's CPU over the run per sample, the robot's
  figure for what bench/imu.py measures on the replay chips (here the real smbus2 transfers
  are included, so it is the upper one), and ``wakes_per_sample`` (the readers' and the
  event loop's wake-ups per sample, which bench/imu.py prices with ``wake_us``).
* ``test_output_buffer_depth``: the chip's FIFO depth and INTN latency, not found in any
  source (the twin chose FIFO_BYTES = 2048 and REPORT_LATENCY_S = 1 ms,
  texplor_fw/sim/fake_bno085.py): the rotation vector at 200 Hz is left unread for 1 s,
  then read out; the report sequence numbers say how many survived, which is the depth.
"""

from __future__ import annotations

import asyncio
import struct
import time

from texplor_fw.drivers.imu.bno085 import _Driver
from texplor_fw.drivers.imu.bus import SMBusI2C
from texplor_fw.drivers.imu.factory import build_robot_imus

RUN_S = 30.0


async def _stream(cfg) -> tuple[dict, dict, float]:
    imus, buses = build_robot_imus(cfg)
    times = {imu.imu: [] for imu in imus}
    try:
        for imu in imus:
            imu.add_listener(lambda batch, n=imu.imu: times[n].extend(s.t for s in batch))
            await imu.start()
        for imu in imus:
            assert await imu.wait_ready(15.0), f"IMU {imu.imu} never streamed: {imu.health()}"
        for t in times.values():
            t.clear()
        polls0, deliveries0 = sum(i.polls for i in imus), imus[0]._hub.deliveries
        start, cpu0 = time.monotonic(), time.process_time()
        await asyncio.sleep(RUN_S)
        wall, cpu = time.monotonic() - start, time.process_time() - cpu0
        wakes = sum(i.polls for i in imus) - polls0 + imus[0]._hub.deliveries - deliveries0
        health = {imu.imu: imu.health().to_dict() for imu in imus}
        snap = {n: list(t) for n, t in times.items()}
    finally:
        for imu in imus:
            await imu.close()
        for bus in buses.values():
            bus.close()
    samples = sum(len(t) for t in snap.values())
    return ({n: (len(t) / wall, _max_gap_ms(t)) for n, t in snap.items()}, health,
            cpu / max(1, samples) * 1e6, wakes / max(1, samples))


def _max_gap_ms(times: list[float]) -> float:
    return max((b - a for a, b in zip(times, times[1:])), default=float("inf")) * 1e3


def test_imus_stream_at_rate(robot_config, hil_report):
    figures, health, cpu_us, wakes = asyncio.run(_stream(robot_config))
    hil_report(
        rate_hz={n: round(r, 2) for n, (r, _) in figures.items()},
        max_gap_ms={n: round(g, 2) for n, (_, g) in figures.items()},
        lost_samples={n: h["lost_samples"] for n, h in health.items()},
        bad_packets={n: h["bad_packets"] for n, h in health.items()},
        granted_rate_hz={n: h["granted_rate_hz"] for n, h in health.items()},
        errors={n: h["errors"] for n, h in health.items()},
        resets={n: h["resets"] for n, h in health.items()},
        last_error={n: h["last_error"] for n, h in health.items()},
        driver_cpu_us_per_sample=round(cpu_us, 1),
        wakes_per_sample=round(wakes, 3),
    )
    for cfg in robot_config.imus:
        rate, gap = figures[cfg.arc]
        granted = health[cfg.arc]["granted_rate_hz"] or cfg.rate_hz
        assert rate >= 0.975 * granted, f"IMU {cfg.arc}: {rate:.1f} Hz of {granted} granted"
        assert gap <= 4000.0 / granted, f"IMU {cfg.arc}: a {gap:.1f} ms gap"


def test_output_buffer_depth(robot_config, hil_report):
    cfg = next(c for c in robot_config.imus if c.transport == "i2c")
    bus = SMBusI2C(cfg.bus)
    try:
        driver = _Driver(bus, address=cfg.address)
        driver.enable_feature(0x05, 5000)
        while driver.next_packet() is not None:  # start empty
            pass
        time.sleep(1.0)                           # 200 reports made meanwhile
        seqs, first_wait = [], None
        t0 = time.monotonic()
        while (packet := driver.next_packet()) is not None:
            channel, data = packet
            if channel != 3:
                continue
            i = 4
            while i < len(data):
                rid = data[i]
                size = {0x05: 14, 0xFA: 5, 0xFB: 5}.get(rid)
                if size is None:
                    break
                if rid == 0x05:
                    seqs.append(data[i + 1])
                i += size
        if seqs:
            first_wait = time.monotonic() - t0
        # INTN latency: from a report's measurement to its cargo being readable
        latencies = []
        for _ in range(50):
            while (packet := driver.next_packet()) is None:
                pass
            channel, data = packet
            if channel == 3 and data[4] == 0xFB:
                latencies.append(struct.unpack_from("<i", data, 5)[0] * 0.1)  # ms, base delta
    finally:
        bus.close()
    hil_report(fifo_rotation_vectors=len(seqs), fifo_bytes_estimate=len(seqs) * 14,
               read_out_s=None if first_wait is None else round(first_wait, 4),
               base_delta_ms_p50=sorted(latencies)[len(latencies) // 2] if latencies else None)
    assert seqs, "nothing came out of the chip after a second unread"
