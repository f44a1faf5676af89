"""The hot paths' instruction counts (bench/costs.py, valgrind's callgrind) stay under a
ceiling 20 % above the counts measured when the ceilings were set. Counts are deterministic
for one Python and one set of libraries (two runs give the same numbers), so a rise is code
that got heavier, not a busy machine. A Python or library upgrade can move them: re-measure
with ``.venv/bin/python bench/costs.py`` and set the README's table and these together."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "costs.py"
# measured on CPython 3.11.7 (x86-64), numpy 2.x, websockets 17, mcap 1.6, n = 100
MEASURED = {"imu_sample": 89_211, "step": 3_876, "stream_frame_per_client": 361_577,
            "stream_frame_per_client_deflate": 431_764, "recorded_message": 91_674}


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_each_hot_path_stays_under_its_instruction_ceiling():
    out = subprocess.run([sys.executable, str(BENCH), "--n", "100"], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    counts = json.loads(out.stdout.strip().splitlines()[-1])["instructions"]
    over = {k: (counts[k], round(v * 1.2)) for k, v in MEASURED.items() if counts[k] > v * 1.2}
    assert not over, f"instructions per unit above the ceiling (count, ceiling): {over}"
