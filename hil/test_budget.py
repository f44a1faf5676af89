"""On the robot: the installed service's CPU budget, the figure the Pi-speed twin stands in for.

``bench/pi_budget.py`` runs the daemon under a CPU quota of 1/F of a core on a development
machine, F calibrated from a pure-Python workload against a Cortex-A53 time that is derived,
not measured. Here the same figures come from the Zero 2 W itself: the service's own CPU
(``/proc/<MainPID>/stat``) and wake-ups (voluntary context switches) over 60 s with both IMUs
streaming to two full-rate clients, one at 50 Hz and an events client, and a recording on;
the workload's time on this core (``A53_WORKLOAD_S`` in texplor_fw/sim/cpu_quota.py should be
set to it); and each client's IMU rate. No motor moves.

Run as root with the service up (``sudo texplor-fw hil``).
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
import uuid

import httpx
import pytest
from websockets.sync.client import connect as ws_connect

SERVICE = "texplor-fw"
API = "/api/v1"
SECONDS = 60.0
GOAL_PERCENT_OF_ONE_CORE = 35.0
GOAL_RATE_HZ = 199.5


def _main_pid() -> int:
    out = subprocess.run(["systemctl", "show", "-p", "MainPID", "--value", SERVICE],
                         capture_output=True, text=True, check=False).stdout.strip()
    if not out or out == "0":
        pytest.fail(f"{SERVICE} is not running: start it (sudo systemctl start {SERVICE})")
    return int(out)


def _cpu_and_wakes(pid: int) -> tuple[float, int]:
    """(CPU seconds, voluntary context switches) of every thread of ``pid`` so far."""
    cpu, wakes = 0.0, 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            fields = open(f"/proc/{pid}/task/{tid}/stat").read().rsplit(")", 1)[1].split()
            status = open(f"/proc/{pid}/task/{tid}/status").read()
        except OSError:
            continue
        cpu += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        wakes += int(status.split("voluntary_ctxt_switches:")[1].split()[0])
    return cpu, wakes


class _Client(threading.Thread):
    def __init__(self, url: str, headers: dict[str, str], stop: threading.Event):
        super().__init__(daemon=True)
        self.url, self.headers, self.stop = url, headers, stop
        self.samples: dict[int, int] = {}

    def run(self) -> None:
        with ws_connect(self.url, additional_headers=self.headers, open_timeout=10) as ws:
            while not self.stop.is_set():
                try:
                    frame = json.loads(ws.recv(timeout=1.0))
                except TimeoutError:
                    continue
                for s in frame if isinstance(frame, list) else [frame]:
                    if "imu" in s:
                        self.samples[s["imu"]] = self.samples.get(s["imu"], 0) + 1


def test_the_service_streams_and_records_within_its_budget(robot_config, hil_report):
    from texplor_fw.sim.cpu_quota import A53_WORKLOAD_S, WORKLOAD_ROUNDS, workload

    headers = {"X-Texplor-Session": uuid.uuid4().hex}
    if robot_config.api.token is not None:
        headers["Authorization"] = f"Bearer {robot_config.api.token.get_secret_value()}"
    base = f"http://127.0.0.1:{robot_config.api.port}{API}"
    ws = f"ws://127.0.0.1:{robot_config.api.port}{API}"
    pid = _main_pid()
    stop = threading.Event()
    clients = [_Client(ws + path, headers, stop) for path in
               ("/ws/imu", "/ws/imu", "/ws/imu?rate=50", "/ws/events")]
    with httpx.Client(base_url=base, headers=headers, timeout=10.0) as api:
        assert api.post("/recordings/start", json={"name": "hil budget"}).is_success
        try:
            for c in clients:
                c.start()
            time.sleep(3.0)  # connected and streaming
            counts0 = [dict(c.samples) for c in clients]
            (cpu0, wakes0), t0 = _cpu_and_wakes(pid), time.monotonic()
            time.sleep(SECONDS)
            (cpu1, wakes1), wall = _cpu_and_wakes(pid), time.monotonic() - t0
            rates = [{k: round((v - c0.get(k, 0)) / wall, 1) for k, v in c.samples.items()}
                     for c, c0 in zip(clients, counts0)]
        finally:
            stop.set()
            api.post("/recordings/stop")
    workload_s = min(workload(WORKLOAD_ROUNDS) for _ in range(3))  # this core, this Python
    percent = (cpu1 - cpu0) / wall * 100.0
    hil_report(cpu_percent_of_one_core=round(percent, 1), wakes_per_s=round((wakes1 - wakes0) / wall),
               imu_rate_hz_full_rate_client=rates[0], imu_rate_hz_50hz_client=rates[2],
               workload_s=round(workload_s, 3), a53_workload_s_assumed=A53_WORKLOAD_S)
    assert all(rates[0].get(arc, 0.0) >= GOAL_RATE_HZ for arc in (1, 2)), rates
    assert percent <= GOAL_PERCENT_OF_ONE_CORE, (
        f"the service used {percent:.1f} % of one core streaming and recording "
        f"(goal {GOAL_PERCENT_OF_ONE_CORE}); see the hil report for its wake-ups")
