"""Conversion between the serving library's values and the racon.v1 controller messages.

Nothing is checked here beyond the message's shape: the values go to
``racon.serving.goals.resolve``, which refuses NaN, infinities and out-of-range speeds.
"""

from __future__ import annotations

from racon.api.v1 import controller_pb2 as pb
from racon.serving.goals import GoalInput
from racon.serving.modes import KINEMATIC, PHYSICS
from racon.serving.session import ErrorEvent, Frame

# The name health checks and reflection know the service by; clients need it as much as
# the server does, so it lives with the wire conversions, not with the server.
SERVICE_NAME = pb.DESCRIPTOR.services_by_name["ControllerService"].full_name
MODES = {KINEMATIC: pb.CONTROL_MODE_KINEMATIC, PHYSICS: pb.CONTROL_MODE_PHYSICS}
MODE_NAMES = {v: k for k, v in MODES.items()}
ERROR_KINDS = {
    "invalid_goal": pb.DRIVE_ERROR_KIND_INVALID_GOAL,
    "unknown_database": pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE,
}


def goal_from_proto(msg: pb.DriveGoal) -> GoalInput:
    command = msg.WhichOneof("command")
    stick = (msg.stick.x, msg.stick.y) if command == "stick" else None
    direction = msg.velocity.direction_rad if command == "velocity" else None
    speed = msg.velocity.speed_mps if command == "velocity" else None
    impulse = None
    if msg.HasField("perturbation"):
        p = msg.perturbation
        impulse = (p.delta_vx_mps, p.delta_vy_mps, p.delta_vz_mps)
    return GoalInput(
        stick=stick,
        direction_rad=direction,
        speed_mps=speed,
        database=msg.database,
        impulse_mps=impulse,
        goal_id=msg.goal_id,
    )


def goal_request(
    *,
    database: str = "",
    direction_rad: float | None = None,
    speed_mps: float | None = None,
    stick: tuple[float, float] | None = None,
    impulse_mps: tuple[float, float, float] | None = None,
    goal_id: int = 0,
) -> pb.DriveRequest:
    """A DriveRequest from keyword values (clients, tests, the scripted courses)."""
    goal = pb.DriveGoal(database=database, goal_id=goal_id)
    if stick is not None:
        goal.stick.x, goal.stick.y = stick
    elif direction_rad is not None or speed_mps is not None:
        goal.velocity.direction_rad = direction_rad or 0.0
        goal.velocity.speed_mps = speed_mps or 0.0
    if impulse_mps is not None:
        p = goal.perturbation
        p.delta_vx_mps, p.delta_vy_mps, p.delta_vz_mps = impulse_mps
    return pb.DriveRequest(goal=goal)


def fill_frame(m: pb.CharacterFrame, f: Frame) -> pb.CharacterFrame:
    """Write ``f`` into the empty message ``m``. The fields are set in place: building the
    frame inside its DriveResponse avoids copying it (100 frames per step go through here,
    on the event loop that also sends them)."""
    ref = f.reference
    qpos, qvel, ref_qpos = f.qpos.tolist(), f.qvel.tolist(), ref.qpos.tolist()
    m.session_id = f.session_id
    m.tick = f.tick
    m.sim_time_s = f.sim_time_s
    m.scheduled_unix_s = f.scheduled_unix_s
    m.mode = MODES[f.mode]
    m.policy_version = f.policy_version
    m.policy_generation = f.policy_generation
    m.root_position_m.extend(qpos[:3])
    m.root_orientation_wxyz.extend(qpos[3:7])
    m.root_velocity_mps.extend(qvel[:3])
    m.root_angular_velocity_radps.extend(qvel[3:6])
    m.heading_rad = f.heading_rad
    m.speed_mps = f.speed_mps
    m.joint_angles_rad.extend(qpos[7:])
    m.body_positions_m.extend(f.body_pos.ravel().tolist())
    r = m.reference
    r.database = ref.database
    r.clip_id = ref.clip_id
    r.frame_in_clip = ref.frame_in_clip
    r.root_position_m.extend(ref_qpos[:3])
    r.root_orientation_wxyz.extend(ref_qpos[3:7])
    r.joint_angles_rad.extend(ref_qpos[7:])
    m.retrieved = f.retrieved
    m.retrieval_weights.extend(f.weights.tolist())
    g = m.goal
    g.goal_id = f.goal.goal_id
    g.direction_rad = f.goal.direction_rad
    g.speed_mps = f.goal.speed_mps
    g.database = f.goal.database
    m.respawned = f.respawned
    m.frames_dropped = f.frames_dropped
    return m


def event_to_proto(event: Frame | ErrorEvent) -> pb.DriveResponse:
    if isinstance(event, Frame):
        response = pb.DriveResponse()
        fill_frame(response.frame, event)
        return response
    return pb.DriveResponse(
        error=pb.DriveError(
            kind=ERROR_KINDS.get(event.kind, pb.DRIVE_ERROR_KIND_UNSPECIFIED),
            message=event.message,
            goal_id=event.goal_id,
        )
    )


def status_to_proto(status: dict, retriever: str) -> pb.GetControllerStatusResponse:
    return pb.GetControllerStatusResponse(
        mode=MODES[status["mode"]],
        policy_version=status["policy_version"],
        policy_generation=status["policy_generation"],
        checkpoint_path=status["checkpoint_path"],
        last_policy_error=status["last_policy_error"],
        sessions=status["sessions"],
        capacity=status["capacity"],
        databases=status["databases"],
        joint_names=status["joint_names"],
        body_names=status["body_names"],
        control_hz=status["control_hz"],
        tick=status["tick"],
        retriever=retriever,
        max_speed_mps=status["max_speed_mps"],
        max_impulse_mps=status["max_impulse_mps"],
    )
