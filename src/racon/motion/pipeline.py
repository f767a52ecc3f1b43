"""From an importer's pose sequence to clean 30 fps motions of the humanoid.

The same steps for every source, so every database is built alike:
1. split at capture glitches (a frame where the pose jumps faster than a body can move),
   and cut out poses the humanoid's joints cannot take at all;
2. resample to the target rate;
3. decompose local rotations into hinge angles, clamped to the joint limits;
4. forward kinematics, then a floor fit per clip so the character stands on the floor
   (source skeletons have other leg lengths than the humanoid);
5. feet that touch the floor are turned flat by their ankles;
6. velocities by central differences.
"""

from __future__ import annotations

import itertools

import numpy as np

from racon.motion import quat
from racon.motion.joint_angles import local_quats_to_angles
from racon.motion.motion import DEFAULT_FPS, Motion, motion_from_qpos
from racon.motion.pose import PoseSequence
from racon.sim.humanoid import FEET, ROOT_QPOS, forward_kinematics, layout

# A human body part does not turn faster than about 30 rad/s, nor does the pelvis move at
# over 15 m/s; faster changes between two source frames are capture glitches.
MAX_BODY_TURN_RAD_S = 40.0
MAX_ROOT_SPEED_M_S = 15.0
MIN_DURATION_S = 0.5
# A source pose that puts a joint this far beyond the humanoid's limit is a failed skeleton
# solve, not a pose: after the cartwheel of CMU 90_03 the left foot stays turned 135° past
# its ankle's range for seconds. Clamping would make such a limb another pose, so these
# frames are cut out like glitches. Every other clip of the default databases stays within
# 5° of the limits.
MAX_LIMIT_EXCESS_DEG = 45.0
# Floor fit: frames whose lowest body point is within CONTACT_BAND_M of the lowest point
# within CONTACT_WINDOW_S around them count as touching the floor; a line through their
# heights over time gives the floor (a flight phase of a jump or cartwheel is never the
# lowest in its window, and a slope absorbs the slow height drift of some captures).
CONTACT_WINDOW_S = 1.0
CONTACT_BAND_M = 0.02
# Feet whose lowest point is within FLAT_FULL_M of the floor are turned flat (their sole's
# up axis made vertical by the ankle); the correction fades out linearly up to FLAT_NONE_M.
# Retargeted feet keep a few degrees of roll from the source skeleton, and a foot standing
# on one edge cannot balance a physics character.
FLAT_FULL_M = 0.01
FLAT_NONE_M = 0.05


def glitch_free_segments(pose: PoseSequence) -> list[tuple[int, int]]:
    """[start, stop) frame ranges between glitches, without the frames no humanoid pose fits."""
    dt = np.diff(pose.times)
    turn = quat.angle_between(pose.local_quats[1:], pose.local_quats[:-1]).max(axis=1) / dt
    speed = np.linalg.norm(np.diff(pose.root_pos, axis=0), axis=1) / dt
    bad = np.flatnonzero((turn > MAX_BODY_TURN_RAD_S) | (speed > MAX_ROOT_SPEED_M_S))
    cuts = [0, *(bad + 1).tolist(), pose.num_frames]
    excess = local_quats_to_angles(pose.local_quats, layout()).frame_excess_rad
    fits = excess <= np.radians(MAX_LIMIT_EXCESS_DEG)
    segments = []
    for a, b in itertools.pairwise(cuts):
        # Runs of fitting frames within [a, b): edges where ``fits`` turns on or off.
        edges = np.flatnonzero(np.diff(np.concatenate([[False], fits[a:b], [False]]).astype(int)))
        segments += [(a + int(lo), a + int(hi)) for lo, hi in edges.reshape(-1, 2)]
    return segments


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
    half = max(1, round(0.5 * CONTACT_WINDOW_S * fps))
    padded = np.pad(lowest, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    contact = lowest <= windows.min(axis=1) + CONTACT_BAND_M
    t = np.arange(lowest.size) / fps
    if contact.sum() < 2 or np.ptp(t[contact]) < 1e-6:
        return np.full(lowest.size, float(np.min(lowest)))
    slope, intercept = np.polyfit(t[contact], lowest[contact], 1)
    return intercept + slope * t


def flatten_feet(qpos: np.ndarray, body_quat: np.ndarray, lowest: np.ndarray) -> float:
    """Re-solve the ankles in place so feet near the floor lie flat; returns the share of
    foot-frames changed."""
    lay = layout()
    changed = 0
    up = np.array([0.0, 0.0, 1.0])
    for group in lay.groups:
        if group.body not in FEET:
            continue
        foot = group.body_index
        weight = np.clip((FLAT_NONE_M - lowest[:, foot]) / (FLAT_NONE_M - FLAT_FULL_M), 0.0, 1.0)
        world = body_quat[:, foot]
        sole_up = quat.rotate(world, np.broadcast_to(up, (*world.shape[:-1], 3)))
        axis = np.cross(sole_up, up)
        angle = np.arctan2(np.linalg.norm(axis, axis=1), sole_up @ up) * weight
        norm = np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
        half = 0.5 * angle[:, None]
        fix = np.concatenate([np.cos(half), np.sin(half) * axis / norm], axis=1)
        flat = quat.multiply(fix, world)
        local = quat.multiply(quat.conjugate(body_quat[:, lay.parents[foot]]), flat)
        full = np.zeros((qpos.shape[0], lay.num_bodies, 4))
        full[..., 0] = 1.0
        full[:, foot] = local
        angles = local_quats_to_angles(full, lay).values
        dofs = list(group.dofs)
        qpos[:, ROOT_QPOS + np.array(dofs)] = angles[:, dofs]
        changed += int((weight > 0).sum())
    return changed / (2 * qpos.shape[0])


def _to_motion(pose: PoseSequence, fps: float, frames: tuple[int, int], total: int) -> Motion:
    lay = layout()
    angles = local_quats_to_angles(pose.local_quats, lay)
    root_quat = pose.local_quats[:, 0] / np.linalg.norm(pose.local_quats[:, 0], axis=1)[:, None]
    qpos = np.concatenate([pose.root_pos, root_quat, angles.values], axis=1)
    kin = forward_kinematics(qpos)
    offset = floor_height(kin.lowest_point.min(axis=1), fps)
    qpos[:, 2] -= offset
    flattened = flatten_feet(qpos, kin.body_quat, kin.lowest_point - offset[:, None])
    # Flat feet reach lower or higher than tilted ones: fit the floor once more.
    kin = forward_kinematics(qpos)
    refit = floor_height(kin.lowest_point.min(axis=1), fps)
    qpos[:, 2] -= refit
    offset += refit
    kin = forward_kinematics(qpos)
    provenance = {
        "source": pose.source,
        "format": pose.source_format,
        "source_frames": [int(frames[0]), int(frames[1])],
        "source_total_frames": int(total),
        "fps": fps,
        "ground_offset_m": round(float(offset.mean()), 4),
        "ground_drift_m": round(float(offset[-1] - offset[0]), 4),
        "clamped_fraction": round(angles.clamped_fraction, 5),
        "feet_flattened_fraction": round(flattened, 4),
        "worst_limit_excess_deg": round(float(np.degrees(angles.worst_excess_rad)), 2),
        "derived": [],
        **pose.notes,
    }
    return motion_from_qpos(pose.name, qpos, fps, provenance, kin=kin)
