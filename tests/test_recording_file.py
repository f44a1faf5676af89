"""The recording file's writer thread: limits that end a file cleanly, a failing card, repair."""

from __future__ import annotations

import errno
import os
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

from texplor_fw.recording import mcap_file
from texplor_fw.recording.mcap_channels import topics_for
from texplor_fw.recording.mcap_file import (FileLimits, McapFileWriter, WriterOptions, is_finished,
                                            repair)
from texplor_fw.drivers.imu.base import ImuSample


def samples(n: int, start: float = 100.0) -> list[ImuSample]:
    return [ImuSample(imu=1 + i % 2, t=start + i * 0.0025, quat=(1.0, 0.0, 0.0, 0.0),
                      accel=(0.01 * i, 0.0, 9.81), gyro=(0.0, float("nan"), 0.0)) for i in range(n)]


class Ended:
    def __init__(self):
        self.outcome = None
        self.done = threading.Event()

    def __call__(self, outcome):
        self.outcome = outcome
        self.done.set()


def writer(path: Path, ended: Ended, quota=10**9, floor=0, flush_s=0.05, **kw) -> McapFileWriter:
    topics = {t: k for t, k in topics_for([1, 2]).items() if k in ("imu", "events")}
    w = McapFileWriter(path, topics, {"texplor": {"name": "unit"}}, offset_ns=10**18,
                       limits=FileLimits(quota, floor), opts=WriterOptions(flush_s=flush_s, **kw),
                       context={}, on_end=ended)
    w.start()
    return w


def test_items_become_messages_with_wall_times_and_nan_as_null(tmp_path):
    ended = Ended()
    w = writer(tmp_path / "a.mcap", ended)
    w.put([("imus", samples(10)), ("event", {"type": "mode", "t": 100.01, "mode": "idle"})])
    w.finish()
    assert ended.done.wait(5)
    assert ended.outcome.reason == "requested" and ended.outcome.messages == 11
    with open(tmp_path / "a.mcap", "rb") as f:
        msgs = [(c.topic, m) for _, c, m in make_reader(f).iter_messages()]
    first_imu = next(m for t, m in msgs if t == "/imu/1")
    assert first_imu.log_time == 100 * 10**9 + 10**18
    assert b'"y":null' in first_imu.data  # JSON has no NaN


def test_the_quota_ends_the_file_before_it_is_exceeded(tmp_path):
    ended = Ended()
    quota = 60_000
    w = writer(tmp_path / "q.mcap", ended, quota=quota)
    for i in range(100):
        w.put([("imus", samples(100, start=100 + i))])
        if ended.done.is_set():
            break
    assert ended.done.wait(5)
    assert ended.outcome.reason == "quota"
    assert 0.5 * quota < os.path.getsize(tmp_path / "q.mcap") <= quota
    assert is_finished(tmp_path / "q.mcap")


def test_the_free_space_floor_ends_the_file_mid_recording(tmp_path, monkeypatch):
    ended = Ended()
    w = writer(tmp_path / "f.mcap", ended, floor=10**6)
    w.put([("imus", samples(50))])
    real = mcap_file.shutil.disk_usage

    def low(path):
        return real(path)._replace(free=1000)

    monkeypatch.setattr(mcap_file.shutil, "disk_usage", low)
    w.put([("imus", samples(50, start=101))])
    assert ended.done.wait(5)
    assert ended.outcome.reason == "disk_low" and "below the floor" in ended.outcome.detail
    with open(tmp_path / "f.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == ended.outcome.messages


def test_a_card_that_refuses_writes_ends_the_file_and_repair_saves_it(tmp_path, monkeypatch):
    ended = Ended()
    path = tmp_path / "e.mcap"
    w = writer(path, ended)
    w.put([("imus", samples(40))])
    w.join(0.3)  # the first chunk reaches the file

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(mcap_file.os, "fsync", full)
    w.put([("imus", samples(40, start=101))])
    assert ended.done.wait(5)
    assert ended.outcome.reason == "write_error" and "No space" in ended.outcome.detail
    monkeypatch.undo()
    if not is_finished(path):
        repair(path)
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count >= 40


def test_repair_keeps_every_complete_chunk_of_a_cut_file(tmp_path):
    ended = Ended()
    path = tmp_path / "c.mcap"
    w = writer(path, ended, flush_s=60)
    for i in range(5):
        w.put([("imus", samples(100, start=100 + i))])
    w.finish()
    assert ended.done.wait(5)
    data = path.read_bytes()
    with open(path, "rb") as f:
        total = make_reader(f).get_summary().statistics.message_count
    assert total == 500
    path.write_bytes(data[: len(data) * 2 // 3])  # a kill in the middle of the summary/data
    assert not is_finished(path)
    counts = repair(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        kept = reader.get_summary().statistics.message_count
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert kept == counts["messages"] and kept <= total
    assert meta["texplor"]["name"] == "unit" and meta["stop"]["reason"] == "crashed"


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_compression_reads_back(tmp_path, compression):
    ended = Ended()
    w = writer(tmp_path / f"{compression}.mcap", ended, compression=compression)
    w.put([("imus", samples(20))])
    w.finish()
    assert ended.done.wait(5)
    with open(tmp_path / f"{compression}.mcap", "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 20


def test_the_plot_example_reads_a_recording(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "plot_recording", Path(__file__).parent.parent / "examples" / "plot_recording.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    ended = Ended()
    topics = {t: k for t, k in topics_for([1]).items() if k in ("imu", "state")}
    w = McapFileWriter(tmp_path / "p.mcap", topics, {}, offset_ns=10**18, limits=FileLimits(10**9, 0),
                       opts=WriterOptions(), context={}, on_end=ended)
    w.start()
    w.put([("state", 100.0, {"mode": "idle", "hybrid_state": None}), ("imus", samples(40)),
           ("state", 100.05, {"mode": "sequence", "hybrid_state": 1})])
    w.finish()
    assert ended.done.wait(5)
    imu, states, _ = example.load(str(tmp_path / "p.mcap"), 1)
    assert len(imu) == 20 and [s[1] for s in states] == ["idle", "sequence"]
    example.plot(str(tmp_path / "p.mcap"), 1, str(tmp_path / "p.png"))
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_an_item_that_cannot_be_encoded_is_skipped_not_fatal(tmp_path):
    from texplor_fw.config import Config
    from texplor_fw.model import TwoArcModel

    ended = Ended()
    model = TwoArcModel.from_config(Config())
    topics = {t: k for t, k in topics_for([1, 2]).items() if k in ("imu", "model")}
    w = McapFileWriter(tmp_path / "m.mcap", topics, {}, offset_ns=10**18, limits=FileLimits(10**9, 0),
                       opts=WriterOptions(), context={"model": model, "radius_m": 0.2725},
                       on_end=ended)
    w.start()
    pose = model.follower(10.0, 20.0).pose
    off_arc = [(1, -3.0, [0.0, 0.0, 0.0], None, None)]  # a theta the model refuses
    w.put([("model", 100.0, pose.R_sb, 1, off_arc), ("imus", samples(10))])
    w.finish()
    assert ended.done.wait(5)
    assert ended.outcome.reason == "requested" and w.skipped == 1
    assert ended.outcome.messages == 10


class _QuietDaemon:
    """What Sampler.start/stop read of a daemon when only the log is taken."""

    def __init__(self):
        from texplor_fw.daemon.fanout import Topic
        self.events, self.imu = Topic(), Topic()

    def status(self):
        return {"mode": "idle", "hybrid_state": 1}


def test_the_log_channel_carries_masked_text(tmp_path):
    """The recording's and the live Foxglove server's /log (both fed by the Sampler's tap on
    the texplor_fw logger) mask the token like the journal does, traceback text included."""
    import logging

    from texplor_fw.config import Config
    from texplor_fw.recording.sampler import Sampler
    from texplor_fw.redact import register_secret

    register_secret("Zq9-log-secret")
    sampler = Sampler(Config(), _QuietDaemon(), {"/log": "log"})
    sampler.start(lambda items: None)
    try:
        logging.getLogger("texplor_fw.api").warning("client sent %s and ?token=%s",
                                                    "Zq9-log-secret", "other-secret")
    finally:
        sampler.stop()
    logs = [item for item in sampler.logs if item[0] == "log"]
    assert logs and "Zq9-log-secret" not in logs[0][2].getMessage()
    ended = Ended()
    w = McapFileWriter(tmp_path / "log.mcap", {"/log": "log"}, {"texplor": {"name": "unit"}},
                       offset_ns=10**18, limits=FileLimits(10**9, 0),
                       opts=WriterOptions(flush_s=0.05), context={}, on_end=ended)
    w.start()
    w.put(logs)
    w.finish()
    assert ended.done.wait(5)
    with open(tmp_path / "log.mcap", "rb") as f:
        (text,) = [m.data.decode() for _, c, m in make_reader(f).iter_messages() if c.topic == "/log"]
    assert "Zq9-log-secret" not in text and "other-secret" not in text
    assert "client sent *** and ?token=***" in text


def test_the_fast_imu_message_is_the_same_bytes_as_the_dict_encoded():
    import math
    import random

    import numpy as np

    from texplor_fw.drivers.imu.base import ImuSample
    from texplor_fw.recording import mcap_channels as mc

    rng = random.Random(3)
    odd = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, 5e-324, 1, np.float64(0.5), np.float32(0.1)]
    for i in range(2000):
        pick = (lambda: rng.choice(odd)) if i % 4 == 0 else (lambda: rng.uniform(-1e3, 1e3))
        s = ImuSample(1 + i % 2, rng.uniform(0, 1e5), tuple(pick() for _ in range(4)),
                      tuple(pick() for _ in range(3)), tuple(pick() for _ in range(3)))
        ns = rng.randrange(0, 2**63)
        assert mc.imu_message(s, ns) == mc.encode(mc.imu_payload(s, ns)), s
