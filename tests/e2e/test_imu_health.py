"""IMU health end to end: imu_lost pauses a closed-loop sequence and the counters survive a
re-init; ``serve --robot`` with a missing /dev/i2c-N starts, says how to fix it, and moves.
(The daemon-level cases of a missing, forbidden or empty bus are tests/test_imu_unavailable.py.)"""

from __future__ import annotations

import asyncio
import json
import time

import websockets

from tests.e2e.conftest import SHIM_PULSES, TOKEN, Robot


async def _events_until(url: str, kind: str, timeout: float) -> list[dict]:
    got = []
    async with websockets.connect(url) as ws:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=deadline - time.monotonic())
            except asyncio.TimeoutError:
                break
            got.append(json.loads(raw))
            if got[-1]["type"] == kind:
                return got
    raise AssertionError(f"no {kind} event in {timeout} s: {[e['type'] for e in got]}")


async def test_a_silent_imu_pauses_a_closed_loop_sequence_and_its_counters_survive(robot):
    robot.home()
    url = robot.ws_url(f"/ws/events?token={TOKEN}")
    listener = asyncio.create_task(_events_until(url, "imu_lost", 20.0))
    await asyncio.sleep(0.3)
    r = robot.http.post("/sequences/roll/run", json={"cycles": 3, "closed_loop": True})
    assert r.status_code == 202, r.text
    robot.wait(lambda s: any(a["moving"] for a in s["arcs"]), timeout=5, what="the masses moving")
    before = robot.status()["imus"][0]
    assert robot.http.post("/sim/imus/1/fault", json={"kind": "stall", "seconds": 2.0}).status_code == 200
    events = await listener
    lost = events[-1]
    assert lost["imu"] == 1 and lost["code"] == "imu_lost" and "imu_lost_s" in lost["advice"], lost
    assert any(e["type"] == "imu_health" and e["imu"] == 1 and not e["healthy"] for e in events)
    st = robot.wait(lambda s: s["sequence"]["state"] == "paused", timeout=5, what="the pause")
    assert st["sequence"]["pause_reason"].startswith("imu_lost: IMU 1")
    assert st["mode"] == "sequence" and st["alarm"] is None          # an event, not a fault
    # the chip streams again after its stall; the re-init counts what the gap lost
    st = robot.wait(lambda s: s["imus"][0]["healthy"], timeout=15, what="IMU 1 back")
    row = st["imus"][0]
    assert row["lost_samples"] >= before["lost_samples"] + 300       # ~2 s at 200 Hz
    assert row["samples"] > before["samples"] and row["errors"] > before["errors"]
    assert row["granted_rate_hz"] == 200.0 and row["last_sample_age_ms"] is not None
    assert robot.http.post("/sequences/resume").status_code == 200
    robot.wait(lambda s: s["sequence"]["state"] == "running", timeout=5, what="resumed")
    assert robot.http.post("/stop").status_code == 200
    robot.wait_mode("idle")


# The robot's own IMU readers ([sim] imus = "bus": SMBusI2C and the Adafruit driver) on a
# bus that does not exist here, as on a Pi whose I2C was never enabled.
MISSING_BUS = """
[sim]
imus = "bus"
[[imus]]
arc = 1
address = 0x4A
bus = 19
max_backoff_s = 0.5
[[imus]]
arc = 2
address = 0x4B
bus = 19
max_backoff_s = 0.5
"""


def test_serve_robot_with_a_missing_i2c_bus_stays_up_names_the_fix_and_moves(tmp_path):
    """`serve --robot` on the simulated gpiochip whose /dev/i2c-19 does not exist: the process
    starts (no smbus2 traceback, no restart loop), both IMUs carry the imu_unavailable alarm
    with its fixes and keep retrying, and homing and an open-loop move still work."""
    robot = Robot(tmp_path, SHIM_PULSES + MISSING_BUS, where="--robot")
    try:
        st = robot.status()
        assert st["mode"] == "needs_homing"
        for row in st["imus"]:
            assert not row["healthy"] and row["samples"] == 0
            assert row["alarm"]["code"] == "imu_unavailable"
            assert "/dev/i2c-19 does not exist" in row["alarm"]["message"]
            for fix in ("raspi-config", "dtparam=i2c_arm=on", "i2c group", "address jumper"):
                assert fix in row["alarm"]["advice"]
        errors = st["imus"][0]["errors"]
        robot.wait(lambda s: s["imus"][0]["errors"] >= errors + 2, timeout=10, what="retries")
        robot.home()
        r = robot.http.post("/move", json={"theta1_deg": 60.0, "theta2_deg": 30.0})
        assert r.status_code == 202, r.text
        st = robot.wait(lambda s: s["mode"] == "idle" and not any(a["moving"] for a in s["arcs"]),
                        timeout=20, what="the move's end")
        assert [round(a["theta_deg"], 2) for a in st["arcs"]] == [60.0, 30.0]
        assert st["alarm"] is None and robot.proc.poll() is None
        assert robot.http.post("/sim/imus/1/fault", json={"kind": "reset"}).status_code == 404
        assert "Traceback" not in robot.output()
    finally:
        robot.close()
