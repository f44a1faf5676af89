"""The recording file itself: an MCAP writer thread, crash repair, and a file's description.

The writer runs in a thread of its own: JSON encoding, chunk compression and every write and
fsync happen there, never on the event loop. The loop hands it one list of raw items per
tick. Messages collect in one chunk in memory; the chunk goes to disk (compressed, then
fsync'd) every ``flush_s`` or ``chunk_kb``, whichever comes first, so nothing per sample
touches the SD card and a SIGKILL loses at most that much. Before every message the writer
checks that the file, its summary and everything still in memory fit the quota; after every
chunk it checks the disk's free space. Either limit ends the recording cleanly.

A file killed mid-recording has no footer. :func:`repair` copies every record up to the last
complete chunk into a new, finished file (with an index) and replaces the old one.

Of this package, imports ``recording.mcap_channels`` only.
"""

from __future__ import annotations

import logging
import os
import queue
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from texplor_fw.recording import mcap_channels as mc

log = logging.getLogger("texplor_fw.recorder")

MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # JSON channels follow no ROS profile
LIBRARY = "texplor-fw"
STOP = object()  # the sentinel that asks the writer thread to finish
# Bounds on what the mcap library adds around our bytes (mcap specification, "Records"):
MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, two times
INDEX_ENTRY = 16  # one (log_time, offset) pair in a MessageIndex
CHUNK_RECORD = 1 + 8 + 8 + 8 + 8 + 4 + 4 + 4 + 8  # a Chunk's fixed fields, "zstd" included
CHUNK_INDEX = 100  # a ChunkIndex with its fixed fields and compression name
SUMMARY_FIXED = 8192  # statistics, summary offsets, footer, data end, stop metadata, magic
COMPRESS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class StopWriting(Exception):
    """Raised inside the writer thread when a limit ends the recording."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


@dataclass
class FileLimits:
    quota_bytes: int
    min_free_bytes: int
    used_elsewhere: int = 0  # the other recordings in the directory


@dataclass
class WriterOptions:
    compression: str = "zstd"
    chunk_bytes: int = 512 * 1024
    flush_s: float = 2.0
    fsync: bool = True


@dataclass
class Outcome:
    """How a file ended: reason is requested, quota, disk_low, write_error, ..."""

    reason: str = "requested"
    detail: str = ""
    messages: int = 0
    bytes: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)


class McapFileWriter:
    """One recording file, written by its own thread from items the loop queues."""

    def __init__(self, path: Path, topics: dict[str, str], metadata: dict[str, dict[str, str]],
                 offset_ns: int, limits: FileLimits, opts: WriterOptions, context: dict[str, Any],
                 on_end: Callable[[Outcome], None]):
        self.path = path
        self.topics = topics  # topic -> kind
        self.offset_ns = offset_ns  # wall = monotonic + offset, fixed for the file
        self.limits = limits
        self.opts = opts
        self.context = context  # model, radius, mounts: what the encoders need
        self.messages = 0
        self.per_topic: dict[str, int] = {t: 0 for t in topics}
        self.bytes_written = 0
        self.skipped = 0  # items that could not be encoded (logged once)
        self._metadata = metadata
        self._on_end = on_end
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._channels: dict[str, int] = {}
        self._pending_bytes = 0
        self._pending_msgs = 0
        self._chunks = 0
        self._schema_bytes = 0
        self._last_flush = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"recorder {path.name}", daemon=True)
        self._opened = threading.Event()
        self._open_error: BaseException | None = None
        self._stop_meta: dict[str, str] = {}

    # -- loop side -------------------------------------------------------------------------
    def start(self) -> None:
        """Open the file in the thread; raise the open error here if there is one."""
        self._thread.start()
        self._opened.wait()
        if self._open_error is not None:
            raise self._open_error

    def put(self, items: list) -> None:
        if items:
            self._queue.put(items)

    def backlog(self) -> int:
        return self._queue.qsize()

    def finish(self, reason: str = "requested", **stop_meta: str) -> None:
        """Ask the thread to write what is queued, the summary, and close (returns at once)."""
        self._stop_meta.update(stop_meta)
        self._queue.put((STOP, reason))

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    # -- thread side -----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._open()
        except BaseException as exc:  # reported to start() on the loop
            self._open_error = exc
            self._opened.set()
            return
        self._opened.set()
        outcome = Outcome()
        try:
            self._loop(outcome)
        except StopWriting as stop:
            outcome.reason, outcome.detail = stop.reason, stop.detail
        except OSError as exc:  # a full or failing card: end the file, keep the daemon
            outcome.reason, outcome.detail = "write_error", f"{exc.strerror or exc}"
            log.error("recording %s: write failed: %s", self.path.name, exc)
        except Exception as exc:
            outcome.reason, outcome.detail = "internal", f"{type(exc).__name__}: {exc}"
            log.exception("recording %s: writer failed", self.path.name)
        self._close(outcome)
        self._on_end(outcome)

    def _open(self) -> None:
        self._file = open(self.path, "xb")
        self._writer = Writer(self._file, chunk_size=1 << 40,  # we close chunks ourselves
                              compression=COMPRESS[self.opts.compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        for name, data in self._metadata.items():
            self._writer.add_metadata(name, data)
        schemas: dict[str, int] = {}
        for topic, kind in self.topics.items():
            schema_name, schema = mc.KINDS[kind]
            if schema_name not in schemas:
                data = mc.encode(schema)
                self._schema_bytes += len(data) + len(schema_name) + 64
                schemas[schema_name] = self._writer.register_schema(schema_name, "jsonschema", data)
            self._channels[topic] = self._writer.register_channel(topic, "json", schemas[schema_name])
            self._schema_bytes += len(topic) + 64
        self._flush()

    def _loop(self, outcome: Outcome) -> None:
        while True:
            try:
                batch = self._queue.get(timeout=self.opts.flush_s)
            except queue.Empty:
                batch = []
            if isinstance(batch, tuple) and batch and batch[0] is STOP:
                outcome.reason = batch[1]
                return
            for item in batch:
                self._item(item)
            if self._pending_msgs and (time.monotonic() - self._last_flush >= self.opts.flush_s
                                       or self._pending_bytes >= self.opts.chunk_bytes):
                self._flush()

    def _item(self, item: tuple) -> None:
        try:
            messages = list(expand(item, self.offset_ns, self.context, "/tf" in self._channels))
        except (ValueError, TypeError, KeyError, ArithmeticError) as exc:
            self.skipped += 1  # one bad item must not end the file
            if self.skipped == 1:
                log.error("recording %s: cannot encode a %s item (%s); skipping such items",
                          self.path.name, item[0], exc)
            return
        for topic, ns, payload in messages:
            self._add(topic, ns, payload)

    def _add(self, topic: str, ns: int, payload: dict | bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            return
        data = mc.encoded(payload)
        self._check_quota(len(data))
        self._writer.add_message(channel, log_time=ns, data=data, publish_time=ns)
        self._pending_bytes += len(data) + MESSAGE_OVERHEAD
        self._pending_msgs += 1
        self.messages += 1
        self.per_topic[topic] += 1

    def _bound(self, extra: int = 0) -> int:
        """The most bytes the file can take once finished, counting what is in memory."""
        raw = self._pending_bytes + extra + MESSAGE_OVERHEAD
        chunk = raw + raw // 100 + 64 + CHUNK_RECORD  # zstd and lz4 grow incompressible data < 1 %
        index = (self._pending_msgs + 1) * INDEX_ENTRY + 15 * len(self._channels)
        summary = (SUMMARY_FIXED + self._schema_bytes
                   + (self._chunks + 1) * (CHUNK_INDEX + 10 * len(self._channels)))
        return self.bytes_written + chunk + index + summary

    def _check_quota(self, size: int) -> None:
        over = self.limits.used_elsewhere + self._bound(size) > self.limits.quota_bytes
        if over and self._pending_msgs:  # the bound assumes no compression: write, then look
            self._flush()
            over = self.limits.used_elsewhere + self._bound(size) > self.limits.quota_bytes
        if over:
            raise StopWriting("quota", f"the recordings reached the quota of "
                              f"{self.limits.quota_bytes / 1e6:.1f} MB")

    def _flush(self) -> None:
        self._writer.flush()  # closes the chunk: compress and write it
        if self.opts.fsync:
            os.fsync(self._file.fileno())
        self.bytes_written = self._file.tell()
        self._chunks += 1
        self._pending_bytes = self._pending_msgs = 0
        self._last_flush = time.monotonic()
        free = shutil.disk_usage(self.path.parent).free
        if free < self.limits.min_free_bytes:
            raise StopWriting("disk_low", f"the disk has {free / 1e6:.1f} MB free, below the floor "
                              f"of {self.limits.min_free_bytes / 1e6:.1f} MB")

    def _close(self, outcome: Outcome) -> None:
        try:
            self._writer.add_metadata("stop", {"reason": outcome.reason, "detail": outcome.detail,
                                               "stopped_ns": str(time.time_ns()), **self._stop_meta})
            self._writer.finish()
            self._file.flush()
            if self.opts.fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:  # left without a footer: repaired at the next start
            outcome.reason, outcome.detail = "write_error", f"{exc.strerror or exc}"
            log.error("recording %s: could not finish the file: %s", self.path.name, exc)
        finally:
            try:
                self._file.close()
            except OSError:
                pass
        outcome.messages = self.messages
        outcome.per_topic = dict(self.per_topic)
        outcome.bytes = self.path.stat().st_size if self.path.exists() else 0


def expand(item: tuple, offset_ns: int, context: dict[str, Any], tf: bool = True):
    """The (topic, wall ns, payload) messages of one raw item from the recorder's tick."""
    def ns_of(t_mono: float) -> int:
        return int(round(t_mono * 1e9)) + offset_ns

    kind = item[0]
    if kind == "imus":
        for s in item[1]:
            ns = ns_of(s.t)
            yield f"/imu/{s.imu}", ns, mc.imu_message(s, ns)
    elif kind == "event":
        ev = item[1]
        yield "/events", ns_of(ev.get("t", 0.0)), mc.finite(ev)
    elif kind == "log":
        ns = ns_of(item[1])
        yield "/log", ns, mc.log_payload(item[2], ns)
    elif kind in ("state", "arcs", "status"):
        ns = ns_of(item[1])
        yield f"/{kind}", ns, {"timestamp": mc.stamp(ns), **mc.finite(item[2])}
    elif kind == "pose":
        _, t, o_sb, R_sb, imus = item
        ns = ns_of(t)
        yield "/odometry", ns, mc.odometry_payload(o_sb, R_sb, ns)
        if tf:
            for payload in mc.tf_payloads(o_sb, R_sb, imus, context["radius_m"], ns):
                yield "/tf", ns, payload
    elif kind == "model":
        _, t, R_sb, state, views = item
        ns = ns_of(t)
        yield "/model", ns, mc.model_payload(context["model"], R_sb, state, views, ns)


# -- reading and repairing --------------------------------------------------------------------
def is_finished(path: Path) -> bool:
    """True when the file ends with the MCAP magic (its footer was written)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 2 * len(MAGIC):
                return False
            f.seek(-len(MAGIC), os.SEEK_END)
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def read_partial(path: Path):
    """The records of an unfinished file, up to the last complete one (a generator)."""
    with open(path, "rb") as f:
        try:
            yield from StreamReader(f, skip_magic=False, emit_chunks=False).records
        except (McapError, EOFError, ValueError, MemoryError) as exc:
            log.debug("%s: records end at %s", path.name, exc)


def repair(path: Path, compression: str = "zstd") -> dict[str, int]:
    """Rewrite an unfinished file with every complete record and a summary; returns counts."""
    tmp = path.with_name(path.name + ".repair")
    counts = {"messages": 0, "dropped_bytes": 0}
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with open(tmp, "wb") as out:
        w = Writer(out, chunk_size=1024 * 1024, compression=COMPRESS[compression])
        started = False
        for rec in read_partial(path):
            if isinstance(rec, Header):
                w.start(profile=rec.profile, library=rec.library)
                started = True
            elif not started:
                break
            elif isinstance(rec, Schema):
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), rec.metadata)
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data,
                              rec.publish_time, rec.sequence)
                counts["messages"] += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, rec.metadata)
        if not started:
            w.start(profile=PROFILE, library=LIBRARY)
        w.add_metadata("repair", {"repaired_ns": str(time.time_ns()),
                                  "messages": str(counts["messages"]),
                                  "original_bytes": str(path.stat().st_size)})
        w.add_metadata("stop", {"reason": "crashed", "detail": "the daemon died while recording; "
                                "repaired up to the last complete chunk", "stopped_ns": ""})
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, path)
    return counts


def describe(path: Path) -> dict[str, Any]:
    """What a finished file holds, from its summary and metadata (no message is read)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    stats = summary.statistics if summary is not None else None
    info = meta.get("texplor", {})
    stop = meta.get("stop", {})
    topics = {}
    if summary is not None:
        counts = stats.channel_message_counts if stats is not None else {}
        topics = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
    stopped_ns = stop.get("stopped_ns") or (str(stats.message_end_time) if stats else "")
    return {"name": info.get("name") or path.stem, "started_ns": int(info.get("wall_start_ns") or 0),
            "stopped_ns": int(stopped_ns) if stopped_ns else None,
            "messages": stats.message_count if stats else 0, "topics": topics,
            "stop_reason": stop.get("reason"), "repaired": "repair" in meta,
            "imu_dropped": int(stop["imu_dropped"]) if stop.get("imu_dropped") else None,
            "max_tick_late_ms": float(stop["max_tick_late_ms"]) if stop.get("max_tick_late_ms") else None,
            "imu_published": int(stop["imu_published"]) if stop.get("imu_published") else None}
