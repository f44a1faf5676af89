"""The e-stop as a datagram: ``ESTOP <token>`` to UDP port ``api.port`` (the HTTP port's
number; UDP's port space is its own) halts the pulses without waiting for Python.

``POST /api/v1/estop`` waits for the event loop to read it: a loop busy for 50 ms delays it
50 ms. The datagram does not. Where the C pulse feeder builds (``cfeeder``, the robot's
path), a C thread blocked in ``recvmsg`` wakes when it arrives, halts every playing pulse
train at once, latches (a train that starts later halts at its first pass), and replies;
neither the interpreter lock nor the loop is on that path. Only then does this module's
thread hear of it: it halts through the daemon's hardware (the motion latch; STEP low and
EN off if that halt raises) and asks the loop to latch the alarm, cancel the motion and tell
the clients. The daemon's reset clears the C latch with the motion's.

Without the C library (no compiler on a laptop) a Python thread receives instead: it wakes
as quickly but needs the interpreter lock, which a loop running Python hands over within
one switch interval (``sys.getswitchinterval()``, 5 ms), and a C call that keeps it longer.

The reply (one datagram back to the sender) is ``OK <what was done>``, ``DENIED wrong token``
or ``ERROR <what to send>``. ``texplor estop`` and ``TexplorClient.estop()`` send the datagram
first and then the POST, which answers with the final state.

    port = EstopPort(daemon, token, "0.0.0.0", 8000, loop)
    port.start()            # False, with the reason logged, if the port cannot be bound
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct
import threading
import time

from texplor_fw.api.auth import TokenCheck
from texplor_fw.daemon.protocol import DaemonAPI

log = logging.getLogger(__name__)

WORD = "ESTOP"
MAX_DATAGRAM = 512
_WAKE = b"\x00close"  # sent to itself by close(): a blocked recvfrom does not wake on close
# The kernel's arrival time of each datagram (socket(7) SO_TIMESTAMPNS, a struct timespec of
# two C longs on CLOCK_REALTIME): the time the datagram waited for its thread is the wake-up
# (and, in Python, the interpreter lock), told apart from the halt itself.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@ll")


class EstopPort:
    def __init__(self, daemon: DaemonAPI, token: str, host: str, port: int,
                 loop: asyncio.AbstractEventLoop) -> None:
        self.daemon, self.host, self.port, self.loop = daemon, host, port, loop
        self.token, self.check = token, TokenCheck(token)
        self.estops = self.denied = self.malformed = 0
        self.error: str | None = None
        self.receiver: str | None = None  # "C" or "Python", once started
        self.last: dict | None = None     # the last e-stop's times (see _timed)
        self._sock: socket.socket | None = None
        self._listener = None             # cfeeder.EstopListener: the C receiver
        self._halted_at = 0.0
        self._closing = False
        self._thread: threading.Thread | None = None

    def start(self) -> bool:
        sock = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            self.error = f"UDP port {self.port} on {self.host}: {exc.strerror or exc}"
            log.warning("the datagram e-stop is off (%s): POST /api/v1/estop still works, after the "
                        "event loop; free the port or set [api] estop_udp = false", self.error)
            return False
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            pass  # no arrival times: the e-stop works all the same
        self._sock = sock
        self._listener = _c_listener(sock, self.token)
        self.receiver = "Python" if self._listener is None else "C"
        target = self._serve if self._listener is None else self._follow_c
        self._thread = threading.Thread(target=target, name="estop-udp-py", daemon=True)
        self._thread.start()
        return True

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is None:
            return
        self._closing = True
        if self._listener is not None:
            self.status()   # the C thread's last counts, kept
            self._listener.close(lambda: _wake(sock))
        else:
            _wake(sock)
        self._thread.join(timeout=2.0)
        sock.close()

    def status(self) -> dict:
        counts = self._listener.counts() if self._listener is not None else None
        if counts is not None:  # the C thread's: counted before it replied
            self.estops, self.denied, self.malformed = counts
        # records the C thread could not hand this thread (its pipe full): each halt was
        # made in C all the same, only its follow-up (the alarm, the timings) was lost
        dropped = self._listener.dropped if self._listener is not None else 0
        return {"port": self.port if self.error is None else None, "receiver": self.receiver,
                "estops": self.estops, "denied": self.denied, "malformed": self.malformed,
                "records_dropped": dropped, "error": self.error, "last": self.last}

    # -- the C receiver: this thread follows up ----------------------------------------
    def _follow_c(self) -> None:
        from texplor_fw.drivers.stepper import cfeeder

        for verdict, in_c, arrived, woke, halted in self._listener.records():
            if verdict == cfeeder.OK:  # (the counts are the C thread's: see status)
                self._halt()
                self._timed(arrived, woke, halted, in_c)

    # -- the Python receiver -----------------------------------------------------------
    def _serve(self) -> None:
        sock = self._sock
        while sock is not None and not self._closing:
            try:
                data, ancdata, _, sender = sock.recvmsg(MAX_DATAGRAM, socket.CMSG_SPACE(_TIMESPEC.size))
            except OSError:
                return
            woke = time.monotonic()
            if self._closing:
                return
            reply = self._handle(data)
            if reply.startswith("OK"):
                self._timed(_arrival(ancdata), woke, self._halted_at, None)
            try:
                sock.sendto(reply.encode(), sender)
            except OSError:
                pass  # the sender went: the halt is done all the same

    def _handle(self, data: bytes) -> str:
        word, _, token = data.decode("ascii", "replace").strip().partition(" ")
        if word != WORD:
            self.malformed += 1
            return f"ERROR send '{WORD} <token>' (the API token)"
        if not self.check.valid(token.strip()):
            self.denied += 1
            return "DENIED wrong token"
        detail = self._halt()
        self.estops += 1
        return f"OK {detail}"

    # -- both ------------------------------------------------------------------------
    def _timed(self, arrived: float | None, woke: float, halted: float | None,
               in_c: int | None) -> None:
        """``last``: the kernel's arrival, the receiving thread's wake-up and the halt's end
        (monotonic seconds), the two spans between them in ms, and (C receiver) how many
        playing pulse trains it halted itself."""
        self.last = {"arrived_t": arrived, "woke_t": woke, "halted_t": halted,
                     "wake_ms": None if arrived is None else round((woke - arrived) * 1e3, 3),
                     "halt_ms": None if halted is None else round((halted - woke) * 1e3, 3),
                     "halted_in_c": in_c}

    def _halt(self) -> str:
        """Halt through the daemon's hardware; the loop latches the alarm when it runs (it
        halts again, harmless)."""
        detail = "halted; coils held"
        try:
            detail = self.daemon.hw.halt_or_cut() or detail
        except Exception:  # noqa: BLE001 - logged; the loop's latch below halts again
            log.exception("the datagram e-stop's halt through the hardware failed")
            detail = "the halt raised (see the daemon's log); the daemon latches the e-stop"
        finally:
            self._halted_at = time.monotonic()
            self.loop.call_soon_threadsafe(self._latch)
        return detail

    def _latch(self) -> None:
        try:
            self.daemon.estop()
        except Exception:  # noqa: BLE001 - a replay refuses; the pulses are halted already
            log.exception("the datagram e-stop halted the pulses, but latching its alarm failed")


def _c_listener(sock: socket.socket, token: str):
    """The C receiver on ``sock``, or None (the reason logged) where the library cannot load."""
    try:
        from texplor_fw.drivers.stepper import cfeeder

        return cfeeder.EstopListener(sock, token)
    except (ImportError, OSError, RuntimeError) as exc:
        log.info("the datagram e-stop is received in Python (%s): it waits for the interpreter "
                 "lock", exc)
        return None


def _wake(sock: socket.socket) -> None:
    try:
        sock.sendto(_WAKE, sock.getsockname()[:2])
    except OSError:
        pass


def _arrival(ancdata: list) -> float | None:
    """The kernel's arrival time of a datagram on ``time.monotonic()``, or None."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9 - (time.time() - time.monotonic())  # to monotonic, within us
    return None
