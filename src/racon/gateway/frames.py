"""JSON at the browser's edge: controller frames out, goals in (the WebSocket protocol).

A frame becomes one JSON object with the fields of ``racon.v1.CharacterFrame`` under the
same names (``mode`` as ``"kinematic"``/``"physics"``, ``body_positions_m`` flat, 15 x 3),
lengths rounded to 10 µm and angles to 10 µrad. A goal message from the browser becomes a
``DriveRequest``; only its shape is checked here (numbers, lengths, types), its values go to
the controller, which refuses NaN, out-of-range speeds and unknown databases itself.

Messages, browser -> gateway (text frames, JSON objects with a ``type``)::

    {"type": "goal", "stick": {"x": 0.3, "y": -0.2}, "database": "zombie",
     "push": {"x": 1.5, "y": 0, "z": 0}, "goal_id": 7}     # every field optional
    {"type": "goal", "velocity": {"direction_rad": 1.57, "speed_mps": 1.2}}
    {"type": "ping", "t": 1234.5}                          # answered by a pong with the same t

gateway -> browser::

    {"type": "hello", "mode": "live"|"replay", "controller": {status}, ...}
    {"type": "frame", ...CharacterFrame fields..., "gateway_unix_s": t}
    {"type": "error", "kind": "unknown_database"|"invalid_goal"|"invalid_message", ...}
    {"type": "pong", "t": 1234.5, "gateway_unix_s": t}
    {"type": "end", "code": "OK"|gRPC status name, "details": "..."}
"""

from __future__ import annotations

import json
import math
import time

from racon.api.controller_convert import goal_request
from racon.api.v1 import controller_pb2 as pb

MODE_NAMES = {
    pb.CONTROL_MODE_UNSPECIFIED: "unspecified",
    pb.CONTROL_MODE_KINEMATIC: "kinematic",
    pb.CONTROL_MODE_PHYSICS: "physics",
}
ERROR_NAMES = {
    pb.DRIVE_ERROR_KIND_UNSPECIFIED: "unspecified",
    pb.DRIVE_ERROR_KIND_INVALID_GOAL: "invalid_goal",
    pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE: "unknown_database",
}
MAX_DATABASE_NAME = 128
MAX_GOAL_ID = 2**53 - 1  # the largest integer a JavaScript number holds exactly


class MessageError(ValueError):
    """A browser message that is not a well-formed goal or ping."""


def _r(values, digits: int = 5) -> list[float]:
    return [round(v, digits) for v in values]


def frame_to_json(f: pb.CharacterFrame) -> dict:
    ref, goal = f.reference, f.goal
    return {
        "type": "frame",
        "session_id": f.session_id,
        "tick": f.tick,
        "sim_time_s": round(f.sim_time_s, 6),
        "scheduled_unix_s": f.scheduled_unix_s,
        "mode": MODE_NAMES.get(f.mode, "unspecified"),
        "policy_version": f.policy_version,
        "policy_generation": f.policy_generation,
        "root_position_m": _r(f.root_position_m),
        "root_orientation_wxyz": _r(f.root_orientation_wxyz, 6),
        "root_velocity_mps": _r(f.root_velocity_mps, 4),
        "heading_rad": round(f.heading_rad, 5),
        "speed_mps": round(f.speed_mps, 4),
        "joint_angles_rad": _r(f.joint_angles_rad),
        "body_positions_m": _r(f.body_positions_m),
        "reference": {
            "database": ref.database,
            "clip_id": ref.clip_id,
            "frame_in_clip": ref.frame_in_clip,
            "root_position_m": _r(ref.root_position_m),
            "root_orientation_wxyz": _r(ref.root_orientation_wxyz, 6),
            "joint_angles_rad": _r(ref.joint_angles_rad),
        },
        "retrieved": f.retrieved,
        "retrieval_weights": _r(f.retrieval_weights, 4),
        "goal": {
            "goal_id": goal.goal_id,
            "direction_rad": round(goal.direction_rad, 5),
            "speed_mps": round(goal.speed_mps, 4),
            "database": goal.database,
        },
        "respawned": f.respawned,
        "frames_dropped": f.frames_dropped,
        "gateway_unix_s": round(time.time(), 4),
    }


def error_to_json(e: pb.DriveError) -> dict:
    return {
        "type": "error",
        "kind": ERROR_NAMES.get(e.kind, "unspecified"),
        "message": e.message,
        "goal_id": e.goal_id,
    }


def response_to_json(resp: pb.DriveResponse) -> dict:
    if resp.WhichOneof("event") == "frame":
        return frame_to_json(resp.frame)
    return error_to_json(resp.error)


def status_to_json(s: pb.GetControllerStatusResponse) -> dict:
    return {
        "mode": MODE_NAMES.get(s.mode, "unspecified"),
        "policy_version": s.policy_version,
        "policy_generation": s.policy_generation,
        "sessions": s.sessions,
        "capacity": s.capacity,
        "databases": list(s.databases),
        "joint_names": list(s.joint_names),
        "body_names": list(s.body_names),
        "control_hz": s.control_hz,
        "tick": s.tick,
        "retriever": s.retriever,
        "max_speed_mps": s.max_speed_mps,
        "max_impulse_mps": s.max_impulse_mps,
    }


def _number(obj: dict, key: str, where: str) -> float:
    value = obj.get(key, 0.0)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MessageError(f"{where}.{key} must be a number")
    return float(value)  # range checks are the controller's


def _object(msg: dict, key: str) -> dict | None:
    value = msg.get(key)
    if value is None:
        return None
    if not isinstance(value, dict):
        raise MessageError(f"{key} must be an object")
    return value


def goal_from_json(msg: dict) -> pb.DriveRequest:
    """A ``DriveRequest`` from a browser goal message (MessageError if malformed)."""
    if not isinstance(msg, dict):
        raise MessageError("a message must be a JSON object")
    stick, velocity = _object(msg, "stick"), _object(msg, "velocity")
    if stick is not None and velocity is not None:
        raise MessageError("give stick or velocity, not both")
    database = msg.get("database", "")
    if not isinstance(database, str) or len(database) > MAX_DATABASE_NAME:
        raise MessageError(f"database must be a string of at most {MAX_DATABASE_NAME} characters")
    goal_id = msg.get("goal_id", 0)
    if isinstance(goal_id, bool) or not isinstance(goal_id, int) or not 0 <= goal_id <= MAX_GOAL_ID:
        raise MessageError("goal_id must be a non-negative integer")
    kw: dict = {"database": database, "goal_id": goal_id}
    if stick is not None:
        kw["stick"] = (_number(stick, "x", "stick"), _number(stick, "y", "stick"))
    elif velocity is not None:
        kw["direction_rad"] = _number(velocity, "direction_rad", "velocity")
        kw["speed_mps"] = _number(velocity, "speed_mps", "velocity")
    push = _object(msg, "push")
    if push is not None:
        kw["impulse_mps"] = tuple(_number(push, k, "push") for k in ("x", "y", "z"))
    return goal_request(**kw)


def _no_constants(name: str):
    raise MessageError(f"{name} is not a number JSON allows")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise MessageError(f"{text} does not fit a double")
    return value


def parse_message(text: str | bytes) -> dict:
    """A browser message as a dict; NaN and Infinity (which Python's json accepts) refused."""
    try:
        msg = json.loads(text, parse_constant=_no_constants, parse_float=_finite_float)
    except ValueError as exc:  # MessageError is a ValueError too
        raise MessageError(f"not a JSON message: {exc}") from None
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
        raise MessageError('a message is a JSON object with a "type"')
    return msg
