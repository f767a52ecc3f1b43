"""From an importer's pose sequence to clean 30 fps motions of the humanoid.

The same steps for every source, so every database is built alike:
1. split at capture glitches (a frame where the pose jumps faster than a body can move);
2. resample to the target rate;
3. decompose local rotations into hinge angles, clamped to the joint limits;
4. forward kinematics, then one vertical offset per clip so the character stands on the
   floor (source skeletons have other leg lengths than the humanoid);
5. velocities by central differences.
"""

from __future__ import annotations

import numpy as np

from racon.motion import quat
from racon.motion.joint_angles import local_quats_to_angles
from racon.motion.motion import DEFAULT_FPS, Motion, motion_from_qpos
from racon.motion.pose import PoseSequence
from racon.sim.humanoid import Kinematics, forward_kinematics, layout

# A human body part does not turn faster than about 30 rad/s, nor does the pelvis move at
# over 15 m/s; faster changes between two source frames are capture glitches.
MAX_BODY_TURN_RAD_S = 40.0
MAX_ROOT_SPEED_M_S = 15.0
MIN_DURATION_S = 0.5
# Floor fit: frames whose lowest body point is within CONTACT_BAND_M of the lowest point
# within CONTACT_WINDOW_S around them count as touching the floor; a line through their
# heights over time gives the floor (a flight phase of a jump or cartwheel is never the
# lowest in its window, and a slope absorbs the slow height drift of some captures).
CONTACT_WINDOW_S = 1.0
CONTACT_BAND_M = 0.02


def glitch_free_segments(pose: PoseSequence) -> list[tuple[int, int]]:
    """[start, stop) frame ranges between glitches."""
    dt = np.diff(pose.times)
    turn = quat.angle_between(pose.local_quats[1:], pose.local_quats[:-1]).max(axis=1) / dt
    speed = np.linalg.norm(np.diff(pose.root_pos, axis=0), axis=1) / dt
    bad = np.flatnonzero((turn > MAX_BODY_TURN_RAD_S) | (speed > MAX_ROOT_SPEED_M_S))
    cuts = [0, *(bad + 1).tolist(), pose.num_frames]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]


def pose_to_motions(
    pose: PoseSequence, fps: float = DEFAULT_FPS, min_duration_s: float = MIN_DURATION_S
) -> list[Motion]:
    """Clean motions at ``fps``; several when glitches split the source, none if all is short."""
    segments = [
        (a, b)
        for a, b in glitch_free_segments(pose)
        if pose.times[b - 1] - pose.times[a] >= min_duration_s
    ]
    motions = []
    for k, (a, b) in enumerate(segments):
        suffix = "" if len(segments) == 1 else f"_part{k}"
        part = pose.slice(a, b, suffix).resampled(fps)
        motions.append(_to_motion(part, fps, frames=(a, b), total=pose.num_frames))
    return motions


def floor_height(lowest: np.ndarray, fps: float) -> np.ndarray:
    """Per-frame floor height (T,) fitted to the frames where the body touches the floor."""
    half = max(1, int(round(0.5 * CONTACT_WINDOW_S * fps)))
    padded = np.pad(lowest, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    contact = lowest <= windows.min(axis=1) + CONTACT_BAND_M
    t = np.arange(lowest.size) / fps
    if contact.sum() < 2 or np.ptp(t[contact]) < 1e-6:
        return np.full(lowest.size, float(np.min(lowest)))
    slope, intercept = np.polyfit(t[contact], lowest[contact], 1)
    return intercept + slope * t


def _to_motion(pose: PoseSequence, fps: float, frames: tuple[int, int], total: int) -> Motion:
    lay = layout()
    angles = local_quats_to_angles(pose.local_quats, lay)
    root_quat = pose.local_quats[:, 0] / np.linalg.norm(pose.local_quats[:, 0], axis=1)[:, None]
    qpos = np.concatenate([pose.root_pos, root_quat, angles.values], axis=1)
    kin = forward_kinematics(qpos)
    offset = floor_height(kin.lowest_point.min(axis=1), fps)
    qpos[:, 2] -= offset
    shifted = Kinematics(
        body_pos=kin.body_pos - offset[:, None, None] * np.array([0.0, 0.0, 1.0]),
        body_quat=kin.body_quat,
        lowest_point=kin.lowest_point - offset[:, None],
    )
    provenance = {
        "source": pose.source,
        "format": pose.source_format,
        "source_frames": [int(frames[0]), int(frames[1])],
        "source_total_frames": int(total),
        "fps": fps,
        "ground_offset_m": round(float(offset.mean()), 4),
        "ground_drift_m": round(float(offset[-1] - offset[0]), 4),
        "clamped_fraction": round(angles.clamped_fraction, 5),
        "worst_limit_excess_deg": round(float(np.degrees(angles.worst_excess_rad)), 2),
        "derived": [],
        **pose.notes,
    }
    return motion_from_qpos(pose.name, qpos, fps, provenance, kin=shifted)
