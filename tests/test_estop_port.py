"""The datagram e-stop's port, on a stand-in daemon: the C receiver (the library built here)
and the Python one (where it cannot be), each answering, counting and halting alike."""

from __future__ import annotations

import asyncio
import socket

import pytest

from texplor_fw.api.estop_port import EstopPort
from texplor_fw.drivers.stepper import cfeeder


class StandInDaemon:
    def __init__(self):
        self.halts, self.latched = 0, 0
        self.hw = self

    def halt_or_cut(self):
        self.halts += 1
        return None

    def estop(self):
        self.latched += 1


def _send(port: int, data: bytes) -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5)
        s.sendto(data, ("127.0.0.1", port))
        return s.recvfrom(512)[0].decode()


async def _until(predicate, timeout: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not predicate():
        assert loop.time() < end, "not within the timeout"
        await asyncio.sleep(0.01)


@pytest.fixture(params=["C", "Python"])
def receiver(request, monkeypatch):
    if request.param == "Python":
        def unavailable(sock, token):
            raise cfeeder.FeederUnavailable("no C compiler (this test)")
        monkeypatch.setattr(cfeeder, "EstopListener", unavailable)
    return request.param


async def test_each_receiver_answers_counts_and_halts(receiver):
    daemon = StandInDaemon()
    port = EstopPort(daemon, "s3cret", "127.0.0.1", 0, asyncio.get_running_loop())
    assert port.start()
    udp = port._sock.getsockname()[1]
    try:
        assert port.status()["receiver"] == receiver
        # (blocking sends from the loop's thread: the port answers from threads of its own)
        assert _send(udp, b"ESTOP wrong") == "DENIED wrong token"
        assert _send(udp, b"STOP s3cret").startswith("ERROR send 'ESTOP <token>'")
        assert _send(udp, b"ESTOP") == "DENIED wrong token"          # no token is a wrong one
        assert daemon.halts == 0 and not cfeeder.estop_latched()
        assert _send(udp, b"  ESTOP s3cret\r\n").startswith("OK halted; coils held")
        await _until(lambda: daemon.latched == 1 and port.status()["last"] is not None)
        st = port.status()
        assert daemon.halts == 1 and (st["estops"], st["denied"], st["malformed"]) == (1, 2, 1)
        last = st["last"]
        assert last["arrived_t"] <= last["woke_t"] <= last["halted_t"], last
        assert cfeeder.estop_latched() == (receiver == "C")   # nothing starts until the reset
    finally:
        port.close()
    assert not cfeeder.estop_latched()       # the listener's latch goes with it
    assert port.status()["estops"] == 1      # the counts stay readable after the close


async def test_a_port_in_use_turns_the_datagram_off_with_the_reason():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = EstopPort(StandInDaemon(), "tok", "127.0.0.1", taken.getsockname()[1],
                         asyncio.get_running_loop())
        assert not port.start()
        assert port.status()["port"] is None and "UDP port" in port.status()["error"]



async def test_a_follower_that_stops_reading_loses_records_counted_never_a_halt():
    """The C thread's records go down a pipe of a fixed size (64 KiB on Linux, 2048 records);
    with the Python follower held, every datagram is still halted and answered in C, and
    what the full pipe could not take is counted in ``records_dropped``."""
    import threading

    daemon, held = StandInDaemon(), threading.Event()

    def blocked():
        held.wait(20)
        daemon.halts += 1

    daemon.halt_or_cut = blocked
    port = EstopPort(daemon, "s3cret", "127.0.0.1", 0, asyncio.get_running_loop())
    assert port.start()
    if port.status()["receiver"] != "C":
        port.close()
        pytest.fail("the C receiver did not start: this test is about its pipe")
    udp = port._sock.getsockname()[1]
    try:
        n = 2600
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(5)
            for _ in range(n):
                s.sendto(b"ESTOP s3cret", ("127.0.0.1", udp))
                assert s.recvfrom(512)[0].startswith(b"OK halted")
        st = port.status()
        assert st["estops"] == n
        assert 0 < st["records_dropped"] < n - 1000, st   # the pipe held its share, the rest counted
    finally:
        held.set()
        port.close()
