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


def frame_to_proto(f: Frame) -> pb.CharacterFrame:
    ref = f.reference
    return pb.CharacterFrame(
        session_id=f.session_id,
        tick=f.tick,
        sim_time_s=f.sim_time_s,
        scheduled_unix_s=f.scheduled_unix_s,
        mode=MODES[f.mode],
        policy_version=f.policy_version,
        policy_generation=f.policy_generation,
        root_position_m=f.qpos[:3].tolist(),
        root_orientation_wxyz=f.qpos[3:7].tolist(),
        root_velocity_mps=f.qvel[:3].tolist(),
        root_angular_velocity_radps=f.qvel[3:6].tolist(),
        heading_rad=f.heading_rad,
        speed_mps=f.speed_mps,
        joint_angles_rad=f.qpos[7:].tolist(),
        body_positions_m=f.body_pos.reshape(-1).tolist(),
        reference=pb.ReferencePose(
            database=ref.database,
            clip_id=ref.clip_id,
            frame_in_clip=ref.frame_in_clip,
            root_position_m=ref.qpos[:3].tolist(),
            root_orientation_wxyz=ref.qpos[3:7].tolist(),
            joint_angles_rad=ref.qpos[7:].tolist(),
        ),
        retrieved=f.retrieved,
        retrieval_weights=f.weights.tolist(),
        goal=pb.GoalEcho(
            goal_id=f.goal.goal_id,
            direction_rad=f.goal.direction_rad,
            speed_mps=f.goal.speed_mps,
            database=f.goal.database,
        ),
        respawned=f.respawned,
        frames_dropped=f.frames_dropped,
    )


def event_to_proto(event: Frame | ErrorEvent) -> pb.DriveResponse:
    if isinstance(event, Frame):
        return pb.DriveResponse(frame=frame_to_proto(event))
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
