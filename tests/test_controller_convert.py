"""The controller's wire conversion: every field of a frame reaches its message."""

from __future__ import annotations

import numpy as np
import pytest

from racon.api import controller_convert as convert
from racon.api.v1 import controller_pb2 as pb
from racon.serving.modes import PHYSICS
from racon.serving.session import ErrorEvent, Frame, Goal, ReferenceView


def a_frame() -> Frame:
    rng = np.random.default_rng(3)
    return Frame(
        session_id="s-1",
        tick=41,
        sim_time_s=1.25,
        scheduled_unix_s=1.7e9 + 0.5,
        scheduled_monotonic_s=12.0,
        mode=PHYSICS,
        policy_version="racon@1920:abcd",
        policy_generation=2,
        qpos=rng.normal(size=35),
        qvel=rng.normal(size=34),
        body_pos=rng.normal(size=(15, 3)),
        heading_rad=0.3,
        speed_mps=1.5,
        reference=ReferenceView("zombie", 7, 19, rng.normal(size=35)),
        retrieved=True,
        weights=rng.uniform(0.5, 2.0, size=24).astype(np.float32),
        goal=Goal(direction_rad=-1.0, speed_mps=2.0, database="zombie", goal_id=9),
        respawned=True,
        frames_dropped=4,
    )


def test_a_frame_reaches_its_message_whole():
    f = a_frame()
    response = convert.event_to_proto(f)
    assert response.WhichOneof("event") == "frame"
    m = response.frame
    assert (m.session_id, m.tick, m.sim_time_s, m.scheduled_unix_s) == (
        "s-1",
        41,
        1.25,
        f.scheduled_unix_s,
    )
    assert m.mode == pb.CONTROL_MODE_PHYSICS
    assert (m.policy_version, m.policy_generation) == ("racon@1920:abcd", 2)
    np.testing.assert_array_equal(m.root_position_m, f.qpos[:3])
    np.testing.assert_array_equal(m.root_orientation_wxyz, f.qpos[3:7])
    np.testing.assert_array_equal(m.joint_angles_rad, f.qpos[7:])
    np.testing.assert_array_equal(m.root_velocity_mps, f.qvel[:3])
    np.testing.assert_array_equal(m.root_angular_velocity_radps, f.qvel[3:6])
    np.testing.assert_array_equal(m.body_positions_m, f.body_pos.reshape(-1))
    assert (m.heading_rad, m.speed_mps) == (0.3, 1.5)
    r = m.reference
    assert (r.database, r.clip_id, r.frame_in_clip) == ("zombie", 7, 19)
    np.testing.assert_array_equal(r.root_position_m, f.reference.qpos[:3])
    np.testing.assert_array_equal(r.root_orientation_wxyz, f.reference.qpos[3:7])
    np.testing.assert_array_equal(r.joint_angles_rad, f.reference.qpos[7:])
    assert m.retrieved and m.respawned
    np.testing.assert_array_equal(np.float32(m.retrieval_weights), f.weights)
    assert (m.goal.goal_id, m.goal.direction_rad, m.goal.speed_mps, m.goal.database) == (
        9,
        -1.0,
        2.0,
        "zombie",
    )
    assert m.frames_dropped == 4


@pytest.mark.parametrize(
    ("kind", "wire"),
    [
        ("invalid_goal", pb.DRIVE_ERROR_KIND_INVALID_GOAL),
        ("unknown_database", pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE),
        ("something else", pb.DRIVE_ERROR_KIND_UNSPECIFIED),
    ],
)
def test_an_error_event_keeps_its_kind_message_and_goal(kind, wire):
    response = convert.event_to_proto(ErrorEvent(kind, "speed is NaN", 5))
    assert response.WhichOneof("event") == "error"
    assert (response.error.kind, response.error.message, response.error.goal_id) == (
        wire,
        "speed is NaN",
        5,
    )
