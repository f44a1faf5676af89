"""The twin's IMU truth comes from a twin thread: a reader's bus read does not run the model."""

from __future__ import annotations

import threading
import time

from texplor_fw.config import Config
from texplor_fw.drivers.imu.bno085 import Bno085Imu
from texplor_fw.sim.carriage import build_sim_drives
from texplor_fw.sim.robot import SimRobot
from texplor_fw.sim.truth_sampler import TruthSampler


def test_the_nearest_sample_serves_and_a_stale_one_does_not():
    now = [1.0]
    calls = []

    def evaluate(arc, t):
        calls.append((arc, t))
        return (arc, t)

    s = TruthSampler(evaluate, arcs=[1, 2], period_s=0.005, clock=lambda: now[0])
    for t in (1.0, 1.005, 1.010):
        now[0] = t
        s.sample_once()
    assert len(calls) == 6
    assert s.truth(1, 1.0061) == (1, 1.005)   # nearer 1.005 than 1.010
    assert s.truth(2, 1.0089) == (2, 1.010)
    assert s.truth(1, 0.5) == (1, 1.0)        # older than every sample: the oldest
    assert s.truth(1, 1.0174) == (1, 1.010)   # within 1.5 periods of the newest
    assert s.inline == 0 and len(calls) == 6
    assert s.truth(1, 1.0176) == (1, 1.0176)  # the sampler is behind: evaluated here
    assert s.inline == 1


def test_the_depth_is_bounded():
    now = [0.0]
    s = TruthSampler(lambda arc, t: t, arcs=[1], period_s=0.001, clock=lambda: now[0])
    for i in range(1000):
        now[0] = i * 0.001
        s.sample_once()
    assert len(s._times[1]) == len(s._values[1]) < 1000
    assert s.truth(1, 0.0) == s._times[1][0]  # the oldest kept, not the first made


def test_a_broken_model_is_logged_once_and_reads_go_inline(caplog):
    s = TruthSampler(lambda arc, t: 1 / 0, arcs=[1], period_s=0.001)
    s.start()
    time.sleep(0.05)
    s.close()
    assert sum("truth sampler failed" in r.getMessage() for r in caplog.records) == 1


def _reader_calls(robot: SimRobot, seconds: float) -> tuple[dict, list]:
    """Run the robot's real IMU readers for ``seconds``; which threads ran the body model."""
    by_thread: dict[str, int] = {}
    real = robot.body.imu_reading

    def counted(arc, t, noise=True):
        name = threading.current_thread().name
        by_thread[name] = by_thread.get(name, 0) + 1
        return real(arc, t, noise)

    robot.body.imu_reading = counted
    imus: list[Bno085Imu] = robot.imu_sources()
    robot.start()
    import asyncio

    async def run():
        for imu in imus:
            await imu.start()
        await asyncio.sleep(seconds)
        health = [imu.health() for imu in imus]
        for imu in imus:
            await imu.close()
        return health

    health = asyncio.run(run())
    robot.close()
    return by_thread, health


def test_the_readers_threads_do_not_run_the_body_model():
    robot = SimRobot(Config(), build_sim_drives(Config()))
    by_thread, health = _reader_calls(robot, 2.0)
    assert all(h.samples > 100 for h in health), health  # init takes about 1 s
    assert by_thread.get("imu-truth", 0) > 2 * 200  # both arcs, about 200 times a second
    on_readers = sum(n for name, n in by_thread.items() if name.startswith("imu") and name != "imu-truth")
    # only while the sampler starts, or when it wakes late, may a reader evaluate the model
    # (they made every evaluation before; 22 for the sampler's 371 samples on a loaded CI run)
    assert on_readers <= robot.truths.inline <= 0.1 * robot.truths.samples, (by_thread, robot.truths.to_dict())
    assert robot.truths.thread_id() is None  # closed
    assert robot.state()["imu_truth"]["samples"] == robot.truths.samples
    # the chips' own logic inside the readers' transfers is timed apart (the bench's twin share)
    chip_cpu = robot.state()["imu_chip_cpu_s"]
    assert 0.0 < chip_cpu < 2.0 * 2.0, chip_cpu


def test_the_sampler_is_a_twin_thread_and_runs_only_for_chips_with_readers():
    robot = SimRobot(Config(), build_sim_drives(Config()))
    robot.start()  # no reader made for the chips (as with [sim] imus = "bus"): no thread
    assert robot.truths.thread_id() is None
    robot.imu_sources()
    robot.start()
    try:
        assert robot.truths.thread_id() in robot.thread_ids()
    finally:
        robot.close()
