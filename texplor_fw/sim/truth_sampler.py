"""What each simulated IMU feels, sampled on a twin thread of its own.

On the robot the BNO085 measures and fuses on its own silicon (a SiP: the sensors and a
Cortex-M0+ running CEVA's SH-2 firmware, datasheet 1000-3927 section 1): the Pi only reads
bytes. The
fake chip asks the body model what its sensor feels (``SimBody.imu_reading``, ~0.1 ms of
numpy a call), and it used to ask from inside each bus read, on the daemon's IMU reader
thread. That charged the chip's silicon to the daemon: under ``--pi-speed`` the readers'
share of the quota went to the body model, the chips got ahead of their readers, and the
IMUs never finished their init.

So the twin samples the body on its own thread, once a sensor period, and the fake chip
takes the sample nearest each report's measurement time. A read finds its truth made; only
when the sampler has fallen behind (its newest sample 1.5 periods older than the asked time:
stopped, or starved) does the caller evaluate the model itself, and ``inline`` counts those.

    >>> s = TruthSampler(lambda arc, t: (t,), arcs=[1], period_s=0.005, clock=lambda: 1.0)
    >>> s.sample_once(); s.truth(1, 1.002)      # the sample made at 1.0
    (1.0,)
    >>> s.truth(1, 1.5), s.inline               # nothing near: evaluated here
    ((1.5,), 1)
"""

from __future__ import annotations

import bisect
import logging
import threading
import time
from collections import deque
from typing import Callable, Iterable

log = logging.getLogger(__name__)

# Samples kept per arc: a reader late by up to this many periods still finds one near its
# reports (the fake's output buffer holds ~0.6 s; older reports are dropped there anyway).
DEPTH = 128
# A report measured this many periods after the newest sample still takes it: the sampler's
# own wake-ups come a little late (timer slack, a busy core), and a report due in that gap
# would otherwise run the model on the reader's thread.
LATE_PERIODS = 1.5


class TruthSampler:
    """``evaluate(arc, t)`` for every arc, every ``period_s``, on a thread of the twin."""

    def __init__(self, evaluate: Callable[[int, float], tuple], arcs: Iterable[int],
                 period_s: float, clock: Callable[[], float] = time.monotonic):
        self._evaluate, self._clock, self.period_s = evaluate, clock, period_s
        self._times = {a: deque(maxlen=DEPTH) for a in arcs}
        self._values = {a: deque(maxlen=DEPTH) for a in arcs}
        self._lock = threading.Lock()  # one writer, several reader threads
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.samples = 0
        self.inline = 0  # truths the caller evaluated itself (the sampler was behind)

    # -- the thread ------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="imu-truth", daemon=True)
            self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=1.0)
            self._thread = None

    def thread_id(self) -> int | None:
        t = self._thread
        return t.native_id if t is not None else None

    def _run(self) -> None:
        due = self._clock()
        failed = False
        while not self._stop.wait(max(0.0, due - self._clock())):
            try:
                self.sample_once()
            except Exception:  # noqa: BLE001 - a broken model must say so, once; reads go inline
                if not failed:
                    log.exception("the IMU truth sampler failed; the fake chips evaluate the model themselves")
                failed = True
            # a late wake-up skips the missed samples rather than bunching them
            due = max(due + self.period_s, self._clock())

    def sample_once(self) -> None:
        now = self._clock()
        made = [(arc, self._evaluate(arc, now)) for arc in self._times]
        with self._lock:
            for arc, value in made:
                self._times[arc].append(now)
                self._values[arc].append(value)
        self.samples += 1

    # -- the chips' side -------------------------------------------------------------------
    def truth(self, arc: int, t: float) -> tuple:
        """The sample nearest ``t``; the model evaluated here if the newest is more than
        ``LATE_PERIODS`` periods older than ``t``."""
        with self._lock:
            times, values = self._times[arc], self._values[arc]
            if times and t <= times[-1] + LATE_PERIODS * self.period_s:
                i = bisect.bisect_left(times, t)
                if i == len(times) or (i > 0 and t - times[i - 1] <= times[i] - t):
                    i -= 1
                return values[i]
        self.inline += 1
        return self._evaluate(arc, t)

    def to_dict(self) -> dict:
        return {"period_ms": round(self.period_s * 1e3, 3), "samples": self.samples,
                "inline": self.inline, "running": self._thread is not None}
