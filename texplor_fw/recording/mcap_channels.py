"""What a recording holds: the MCAP channels, their JSON schemas, and the message encoders.

Every channel is JSON-encoded with a JSON-schema schema, so Foxglove decodes it without
generated code. ``/imu/<n>`` uses the field names of ROS ``sensor_msgs/Imu``; ``/log``,
``/odometry`` and ``/tf`` use Foxglove's own ``foxglove.Log``, ``foxglove.PoseInFrame`` and
``foxglove.FrameTransform`` (schema names Foxglove's panels recognise). Times are
nanoseconds on the wall clock: the daemon's monotonic clock plus one offset per file.
Imports ``model`` only.

    >>> stamp(1_700_000_000_250_000_000)
    {'sec': 1700000000, 'nsec': 250000000}
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from texplor_fw.model.geometry import arc_point
from texplor_fw.model.imu import carriage_frame, mount_rotation, quat_from_matrix

_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "properties": {k: {"type": ["number", "null"]} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": ["number", "null"]} for k in "xyzw"}}
_ANY = {"type": "object", "additionalProperties": True}

IMU_SCHEMA = {
    "title": "texplor.Imu", "description": "One BNO085 sample; the fields of ROS sensor_msgs/Imu.",
    "type": "object", "properties": {
        "timestamp": {**_TIME, "description": "when the chip measured the sample"},
        "frame_id": {"type": "string"},
        "orientation": {**_QUAT, "description": "sensor frame to world (the chip's fusion)"},
        "angular_velocity": {**_VEC3, "description": "rad/s, sensor frame"},
        "linear_acceleration": {**_VEC3, "description": "specific force, m/s^2, +g up at rest"}}}

ARCS_SCHEMA = {
    "title": "texplor.Arcs", "type": "object", "properties": {
        "timestamp": _TIME,
        "arcs": {"type": "array", "items": {"type": "object", "properties": {
            "arc": {"type": "integer"},
            "theta_deg": {"type": "number", "description": "actual, counting steps in flight"},
            "commanded_deg": {"type": ["number", "null"], "description": "target of the move"},
            "microsteps": {"type": "integer"},
            "position_uncertainty_deg": {"type": ["number", "null"]},
            "moving": {"type": "boolean"}, "enabled": {"type": "boolean"},
            "homed": {"type": "boolean"}}}}}}

STATE_SCHEMA = {
    "title": "texplor.State", "type": "object", "properties": {
        "timestamp": _TIME, "mode": {"type": "string"},
        "hybrid_state": {"type": ["integer", "null"]},
        "corner": {"type": ["array", "boolean", "null"]},
        "sequence": {"type": ["object", "null"]}}}

EVENT_SCHEMA = {"title": "texplor.Event", "description": "an event as sent on /api/v1/ws/events",
                "type": "object", "properties": {"type": {"type": "string"}, "t": {"type": "number"}},
                "additionalProperties": True}

STATUS_SCHEMA = {"title": "texplor.Status", "description": "GET /api/v1/status at that moment",
                 "type": "object", "properties": {"timestamp": _TIME}, "additionalProperties": True}

LOG_SCHEMA = {
    "title": "foxglove.Log", "type": "object", "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"}, "name": {"type": "string"},
        "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}}}

POSE_IN_FRAME_SCHEMA = {
    "title": "foxglove.PoseInFrame", "type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}}}

FRAME_TRANSFORM_SCHEMA = {
    "title": "foxglove.FrameTransform", "type": "object", "properties": {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}}

MODEL_SCHEMA = {
    "title": "texplor.Model", "type": "object", "properties": {
        "timestamp": _TIME, "hybrid_state": {"type": ["integer", "null"]},
        "imus": {"type": "array", "items": {"type": "object", "properties": {
            "imu": {"type": "integer"},
            "expected_gravity": {**_VEC3, "description": "unit +g direction the model predicts, sensor frame"},
            "measured_gravity": {**_VEC3, "description": "low-passed accelerometer, unit, sensor frame"},
            "angle_deg": {"type": ["number", "null"], "description": "between the two, always"},
            "judged_angle_deg": {"type": ["number", "null"],
                                 "description": "the tracker's verdict (null while moving or settling)"}}}}}}

# Schema name and schema, per channel kind.
KINDS: dict[str, tuple[str, dict]] = {
    "imu": ("texplor.Imu", IMU_SCHEMA),
    "arcs": ("texplor.Arcs", ARCS_SCHEMA),
    "state": ("texplor.State", STATE_SCHEMA),
    "events": ("texplor.Event", EVENT_SCHEMA),
    "log": ("foxglove.Log", LOG_SCHEMA),
    "odometry": ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
    "tf": ("foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA),
    "model": ("texplor.Model", MODEL_SCHEMA),
    "status": ("texplor.Status", STATUS_SCHEMA),
}


def topics_for(imus: list[int]) -> dict[str, str]:
    """Every topic a recording can hold -> its kind."""
    out = {f"/imu/{n}": "imu" for n in imus}
    out.update({f"/{k}": k for k in KINDS if k != "imu"})
    return out


def stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def encode(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_plain).encode()


def _plain(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def finite(obj: Any) -> Any:
    """A copy with every non-finite float made null (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj


# The IMU message as encode(imu_payload(...)) writes it, key for key: 400 are written a second,
# and one %-format costs a third of building the dict and encoding it (bench/costs.py).
_IMU_JSON = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"imu%d",'
             '"orientation":{"x":%r,"y":%r,"z":%r,"w":%r},'
             '"angular_velocity":{"x":%r,"y":%r,"z":%r},'
             '"linear_acceleration":{"x":%r,"y":%r,"z":%r}}')


def imu_message(sample, ns: int) -> bytes:
    """``encode(imu_payload(sample, ns))``, made faster (the same bytes)."""
    w, x, y, z = sample.quat
    g, a = sample.gyro, sample.accel
    values = (x, y, z, w, g[0], g[1], g[2], a[0], a[1], a[2])
    # numpy scalars go the slow way; then a finite sum means every value is finite (a NaN
    # or an infinity would carry through; an overflow only sends finite values the slow way)
    if not all(type(v) is float for v in values) or not math.isfinite(sum(values)) \
            or type(sample.imu) is not int:
        return encode(imu_payload(sample, ns))
    return (_IMU_JSON % (ns // 1_000_000_000, ns % 1_000_000_000, sample.imu, *values)).encode()


def encoded(payload: dict | bytes) -> bytes:
    """A message's bytes: ``expand`` yields some already encoded."""
    return payload if isinstance(payload, bytes) else encode(payload)


def imu_payload(sample, ns: int) -> dict:
    w, x, y, z = sample.quat
    g, a = sample.gyro, sample.accel
    return {"timestamp": stamp(ns), "frame_id": f"imu{sample.imu}",
            "orientation": {"x": _num(x), "y": _num(y), "z": _num(z), "w": _num(w)},
            "angular_velocity": {"x": _num(g[0]), "y": _num(g[1]), "z": _num(g[2])},
            "linear_acceleration": {"x": _num(a[0]), "y": _num(a[1]), "z": _num(a[2])}}


def log_payload(record, ns: int) -> dict:
    level = {10: 1, 20: 2, 30: 3, 40: 4, 50: 5}.get(record.levelno, 0)
    return {"timestamp": stamp(ns), "level": level, "message": record.getMessage(),
            "name": record.name, "file": record.pathname or "", "line": int(record.lineno or 0)}


def _vec(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(R) -> dict:
    w, x, y, z = (float(c) for c in quat_from_matrix(np.asarray(R, dtype=float)))
    return {"x": x, "y": y, "z": z, "w": w}


def odometry_payload(o_sb, R_sb, ns: int) -> dict:
    return {"timestamp": stamp(ns), "frame_id": "world",
            "pose": {"position": _vec(o_sb), "orientation": _quat(R_sb)}}


def tf_payloads(o_sb, R_sb, imus: list[tuple[int, float, list[float]]], radius_m: float,
                ns: int) -> list[dict]:
    """world -> body, and body -> imu<n> for each (arc, theta_deg, mount_rpy_deg)."""
    out = [{"timestamp": stamp(ns), "parent_frame_id": "world", "child_frame_id": "body",
            "translation": _vec(o_sb), "rotation": _quat(R_sb)}]
    for arc, theta, mount in imus:
        R_bs = carriage_frame(arc, theta) @ mount_rotation(mount)
        where = arc_point(arc, math.radians(theta), radius_m)
        out.append({"timestamp": stamp(ns), "parent_frame_id": "body",
                    "child_frame_id": f"imu{arc}", "translation": _vec(where),
                    "rotation": _quat(R_bs)})
    return out


def _unit(v) -> dict | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n == 0:
        return None
    return _vec(a / n)


def _angle_deg(a, b) -> float | None:
    if a is None or b is None:
        return None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if not (na > 0 and nb > 0):
        return None
    return math.degrees(math.acos(float(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0))))


def model_payload(model, R_sb, state, views: list[tuple[int, float, list[float], Any, Any]],
                  ns: int) -> dict:
    """The model's expected gravity per IMU, what the IMU measures, and the angle between."""
    imus = []
    for arc, theta, mount, measured, judged in views:
        expected = model.expected_gravity(R_sb, arc, theta, mount)
        angle = _angle_deg(expected, measured)
        imus.append({"imu": arc, "expected_gravity": _unit(expected),
                     "measured_gravity": _unit(measured),
                     "angle_deg": None if angle is None else round(angle, 3),
                     "judged_angle_deg": judged})
    return {"timestamp": stamp(ns), "hybrid_state": state, "imus": imus}
