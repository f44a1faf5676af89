"""Live Foxglove: the recording's channels served over Foxglove's WebSocket protocol.

With ``[recording] foxglove_port`` set (and the ``texplor-fw[foxglove]`` extra installed), the
Foxglove app connects to ``ws://ROBOT:PORT`` and sees the same channels, schemas and messages
a recording holds, live. The sampling is the recorder's (see sampler.Sampler); encoding and
handing the messages to ``foxglove-sdk`` (a Rust server with its own threads) happen in a
thread of this part, off the event loop. The protocol has no authentication: the server
listens on ``foxglove_host`` (127.0.0.1 unless you open it up). Imports ``config``, ``errors``,
``daemon.timing`` and this package's sampler and file encoders.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time

from texplor_fw.config import Config
from texplor_fw.daemon.timing import SUPERVISE_PERIOD_S
from texplor_fw.errors import ConfigError
from texplor_fw.recording import mcap_channels as mc
from texplor_fw.recording.bounded import DropOldestQueue
from texplor_fw.recording.mcap_file import STOP, expand
from texplor_fw.recording.sampler import Sampler

log = logging.getLogger("texplor_fw.foxglove")

# Batches waiting for the sending thread: 5 s of 50 Hz ticks. A thread that far behind (the
# machine is starved) sends the newest and drops the oldest, counted in ``dropped``.
MAX_QUEUED = 250


class FoxgloveLive:
    def __init__(self, cfg: Config, daemon) -> None:
        self.cfg = cfg
        self.daemon = daemon
        self.port: int | None = None
        self._queue = DropOldestQueue(MAX_QUEUED)
        self._task: asyncio.Task | None = None
        self._thread: threading.Thread | None = None
        self._server = None

    async def start(self) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("[recording] foxglove_port is set but foxglove-sdk is not installed: "
                              "pip install 'texplor-fw[foxglove]', or set foxglove_port = 0") from None
        rc = self.cfg.recording
        topics = mc.topics_for([i.arc for i in self.cfg.imus])
        ctx = self._context_keepalive = foxglove.Context()  # channels close with their context
        try:
            self._server = foxglove.start_server(host=rc.foxglove_host, port=rc.foxglove_port,
                                                 name=rc.robot_name or socket.gethostname(),
                                                 context=ctx)
        except Exception as exc:
            raise ConfigError(f"cannot serve Foxglove on {rc.foxglove_host}:{rc.foxglove_port}: "
                              f"{exc}") from None
        self.port = self._server.port
        self._channels = {t: foxglove.Channel(t, schema=mc.KINDS[k][1], context=ctx)
                          for t, k in topics.items()}
        self._offset_ns = time.time_ns() - time.monotonic_ns()
        self._context = {"model": self.daemon.model, "radius_m": self.cfg.arcs[0].radius_m}
        self._sampler = Sampler(self.cfg, self.daemon, topics)
        self._thread = threading.Thread(target=self._run, name="foxglove live", daemon=True)
        self._thread.start()
        self._sampler.start(self._queue.put)
        self._task = asyncio.create_task(self._pump(), name="foxglove live")
        log.info("Foxglove live on ws://%s:%d (%d channels)", rc.foxglove_host, self.port,
                 len(self._channels))

    @property
    def dropped(self) -> int:
        """Batches dropped because the sending thread fell behind."""
        return self._queue.dropped

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._sampler.stop()
        if self._thread is not None:
            self._queue.put((STOP, "shutdown"))
            await asyncio.to_thread(self._thread.join, 5)
        if self._server is not None:
            self._server.stop()

    async def _pump(self) -> None:
        while True:
            await asyncio.sleep(SUPERVISE_PERIOD_S)
            try:
                self._queue.put(self._sampler.tick(time.monotonic()))
            except Exception:
                log.exception("Foxglove live: tick failed")

    def _run(self) -> None:
        while True:
            batch = self._queue.get()
            if isinstance(batch, tuple) and batch and batch[0] is STOP:
                return
            for item in batch:
                try:
                    for topic, ns, payload in expand(item, self._offset_ns, self._context):
                        channel = self._channels.get(topic)
                        if channel is not None:
                            channel.log(mc.encoded(payload), log_time=ns)
                except Exception:
                    log.exception("Foxglove live: cannot send a %s item", item[0])
