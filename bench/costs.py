"""Costs that do not move with the VM: instructions per unit of the daemon's hot paths.

    .venv/bin/python bench/costs.py [--n 100]

Runs the paths below in one process under valgrind's callgrind (deterministic: the same
instructions every run on the same Python and libraries, whatever the machine's load) and
prints one JSON object: instructions per unit for each path, and what that projects to on
the robot's Cortex-A53 at 1 GHz (the instructions at ``A53_IPC`` a cycle, the assumption
texplor_fw/sim/cpu_quota.py states and derives A53_WORKLOAD_S from).

- ``imu_sample``: one sample through the BNO085 driver (Bno085Imu polled on a virtual clock
  from a ReplayBno085 chip, as bench/imu.py's ``work`` phase), less the replay chip's own
  reads (counted apart with the same reads);
- ``step``: one step through the planner and the wave builder (a 400-step coordinated move
  on both arcs planned, its step times turned into lgpio pulse records), per step;
- ``stream_frame_per_client``: one ``/ws/imu`` frame (a 20 ms batch: 8 samples of 2 IMUs at
  200 Hz) encoded as JSON, through a client's FrameQueue, and framed for that client's
  WebSocket as the daemon sends it by default (``api.ws_compression`` false: no extension);
- ``stream_frame_per_client_deflate``: the same, framed with permessage-deflate (each client
  its own compressor), as with ``api.ws_compression = true`` for a client that offers it;
- ``recorded_message``: one IMU message into an MCAP file: expanded, JSON-encoded and added
  to a zstd chunk (the recorder's libraries and settings, into memory).

Each path runs ``n`` and ``2n`` times between callgrind dumps (``--dump-before=getppid``;
``os.getppid`` marks the boundaries); the figure is the difference over ``n``, so set-up and
the interpreter's start are left out.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

A53_IPC = 0.5  # instructions a cycle, an assumption (see texplor_fw/sim/cpu_quota.py)
A53_HZ = 1.0e9


# -- the paths (each: set up, then a function that runs n units) ---------------------------
def imu_paths():
    from texplor_fw.config import Config
    from texplor_fw.drivers.imu.bno085 import Bno085Imu
    from texplor_fw.sim.fake_bus import FakeI2CBus
    from texplor_fw.sim.replay_bus import ReplayBno085, record

    class Clock:
        t = 1000.0

        def __call__(self) -> float:
            return self.t

    cfg = Config()
    cfg.imus[0].poll_periods = 4
    recording = record(2.0)  # 400 samples of each kind: enough for the 3.25 n the paths take at n = 100
    clock = Clock()
    chip = ReplayBno085(cfg.imus[0].address, recording, clock=clock)
    imu = Bno085Imu(cfg.imus[0], FakeI2CBus([chip]), clock=clock)
    assert imu._connect(), imu.health()
    state = {"scheduled": clock.t}
    reads_for: dict[int, int] = {}

    def samples(n: int) -> None:
        target = imu._tracker.samples + n
        r0 = chip.reads
        while imu._tracker.samples < target:
            clock.t = max(clock.t, state["scheduled"])
            state["scheduled"] = imu._poll(state["scheduled"])
        imu._pending.clear()
        reads_for[n] = chip.reads - r0

    replay = ReplayBno085(0x4A, recording, fifo_cargos=10**9)
    replay.epoch = -1e9

    def replay_reads(n: int) -> None:
        """As many reads as ``samples(n)`` made, by the chip alone (header + cargo pairs)."""
        for _ in range(reads_for[n] // 2):
            head = replay.i2c_read(4)
            replay.i2c_read((head[0] | head[1] << 8) & 0x7FFF)

    return samples, replay_reads


def step_path():
    from texplor_fw.drivers.stepper import lgpio_wave
    from texplor_fw.drivers.stepper.planner import AxisLimits, CoordinatedMove
    import numpy as np

    limits = {1: AxisLimits(1000, 4000), 2: AxisLimits(1000, 4000)}

    def steps(n: int) -> None:
        for _ in range(n // 400):
            move = CoordinatedMove.plan({1: 400, 2: -400}, limits)
            rising = {a: np.rint(t * 1e6).astype(np.int64) for a, t in move.step_times().items()}
            lgpio_wave.wave_plan(rising, {1: 1 << 17, 2: 1 << 18}, high_us=4, chunk_s=0.01)

    return steps


def stream_path(compressed: bool):
    from websockets.extensions.permessage_deflate import PerMessageDeflate
    from websockets.frames import Frame, Opcode

    from texplor_fw.api.streams import PIECES, encode_json
    from texplor_fw.daemon.fanout import FrameQueue
    from texplor_fw.drivers.imu.base import ImuSample

    batch = [ImuSample(1 + i % 2, 100.0 + i * 0.005, (0.9, 0.1, 0.2, 0.3), (0.1, 0.2, 9.8), (0.01, 0.02, 0.03))
             for i in range(8)]
    queue = FrameQueue(1000, 5.0)
    extensions = [PerMessageDeflate(False, False, 15, 15)] if compressed else []

    def frames(n: int) -> None:
        for _ in range(n):
            frame = encode_json([PIECES["json"](s) for s in batch], True)  # as a channel does
            queue.put(frame)
            data = queue.pop().for_client(queue.dropped)
            Frame(Opcode.TEXT, data.encode()).serialize(mask=False, extensions=extensions)

    return frames


def record_path():
    from mcap.writer import CompressionType, Writer

    from texplor_fw.drivers.imu.base import ImuSample
    from texplor_fw.recording import mcap_channels as mc
    from texplor_fw.recording.mcap_file import expand

    out = io.BytesIO()
    writer = Writer(out, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
    writer.start()
    schema = writer.register_schema("imu", "jsonschema", mc.encode(mc.KINDS["imu"][1]))
    channel = writer.register_channel("/imu/1", "json", schema)
    sample = ImuSample(1, 100.0, (0.9, 0.1, 0.2, 0.3), (0.1, 0.2, 9.8), (0.01, 0.02, 0.03))

    def messages(n: int) -> None:
        for i in range(n):
            for _topic, ns, payload in expand(("imus", [sample._replace(t=100.0 + i * 0.005)]), 0, {}):
                writer.add_message(channel, ns, mc.encoded(payload), ns)

    return messages


def inner(n: int) -> None:
    """Under callgrind: each path n and 2n times, a dump (getppid) around each."""
    samples, replay_reads = imu_paths()
    paths = [("imu_sample", samples), ("imu_replay_reads", replay_reads), ("step", step_path()),
             ("stream_frame_per_client", stream_path(False)),
             ("stream_frame_per_client_deflate", stream_path(True)), ("recorded_message", record_path())]
    for _name, run in paths:
        run(max(n // 4, 400) if _name == "step" else n // 4)  # warm: caches, the specialising interpreter
    for name, run in paths:
        k = 400 * max(1, n // 100) if name == "step" else n
        os.getppid()
        run(k)
        os.getppid()
        run(2 * k)
    os.getppid()
    os.getppid()  # (the last dump before the interpreter's exit, which the final file holds)


def _dump_totals(out: Path) -> list[int]:
    totals = []
    for path in sorted(out.parent.glob(out.name + ".*"), key=lambda p: int(p.suffix[1:])):
        found = re.search(r"^(?:summary|totals):\s*(\d+)", path.read_text(errors="replace"), re.M)
        totals.append(int(found.group(1)) if found else 0)
    return totals


def measure(n: int) -> dict[str, int]:
    """Instructions per unit of each path (one valgrind run)."""
    with tempfile.TemporaryDirectory(prefix="costs") as tmp:
        out = Path(tmp) / "cg.out"
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        cmd = ["valgrind", "--tool=callgrind", "--dump-before=getppid", f"--callgrind-out-file={out}",
               sys.executable, str(Path(__file__).resolve()), "--inner", "--n", str(n)]
        done = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if done.returncode != 0:
            raise RuntimeError(f"valgrind failed: {done.stderr[-1500:]}")
        totals = _dump_totals(out)
    names = ["imu_sample", "imu_replay_reads", "step", "stream_frame_per_client",
             "stream_frame_per_client_deflate", "recorded_message"]
    # the largest dump is the set-up (the recording of the replay chip's cargos); after it,
    # per path: [k runs], [2k runs] (an import may call getppid too, before the set-up)
    first = totals.index(max(totals)) + 1
    per = {}
    for i, name in enumerate(names):
        once, twice = totals[first + 2 * i], totals[first + 1 + 2 * i]
        k = 400 * max(1, n // 100) if name == "step" else n
        per[name] = (twice - once) / k
    per["imu_sample"] -= per.pop("imu_replay_reads")
    return {k: int(round(v)) for k, v in per.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.inner:
        inner(args.n)
        return 0
    counts = measure(args.n)
    a53_us = {k: round(v / (A53_IPC * A53_HZ) * 1e6, 1) for k, v in counts.items()}
    print(json.dumps({"instructions": counts, "a53_us_projected": a53_us, "a53_ipc_assumed": A53_IPC,
                      "n": args.n, "python": sys.version.split()[0]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
