"""Observation features, pure functions over batched arrays (N characters).

Everything is expressed relative to a character's own heading frame (yaw removed), so a
policy sees the same numbers wherever and whichever way the character walks.
"""

from __future__ import annotations

import numpy as np

from racon.motion import quat
from racon.sim.humanoid import END_EFFECTORS, ROOT_QPOS, layout


def local_up(root_quat: np.ndarray) -> np.ndarray:
    """(N, 3) world up seen from the pelvis: its tilt, independent of heading."""
    # The third row of the rotation matrix of wxyz ``root_quat``, written out: the same as
    # rotating +Z by the conjugate quaternion, at a fraction of the cost in the hot loop.
    w, x, y, z = (root_quat[..., i] for i in range(4))
    return np.stack(
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)], axis=-1
    )


def tilt_gap_deg(root_quat: np.ndarray, other_root_quat: np.ndarray) -> np.ndarray:
    """(N,) degrees between two pelvises' tilts, whatever their headings: the angle between
    world up as each of them sees it."""
    cos = np.sum(local_up(root_quat) * local_up(other_root_quat), axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def in_heading_frame(root_quat: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """World vectors (N, ..., 3) rotated into the heading frame of each character."""
    heading = quat.yaw(root_quat).reshape(-1, *([1] * (vectors.ndim - 2)))
    return quat.rotate_z(-heading, vectors)


def character(qpos: np.ndarray, qvel: np.ndarray, body_pos: np.ndarray) -> np.ndarray:
    """(N, 108): height, tilt, root velocities, joint angles and rates, body positions."""
    root_pos, root_quat = qpos[:, :3], qpos[:, 3:ROOT_QPOS]
    rel = in_heading_frame(root_quat, body_pos[:, 1:] - root_pos[:, None])
    return np.concatenate(
        [
            root_pos[:, 2:3],
            local_up(root_quat),
            in_heading_frame(root_quat, qvel[:, :3]),
            qvel[:, 3:6],
            qpos[:, ROOT_QPOS:],
            qvel[:, 6:],
            rel.reshape(rel.shape[0], -1),
        ],
        axis=1,
    )


def reference(
    qpos: np.ndarray,
    clip_qpos: np.ndarray,
    clip_qvel: np.ndarray,
    clip_body_pos: np.ndarray,
    delta_yaw: np.ndarray,
    source: np.ndarray,
    target: np.ndarray,
) -> np.ndarray:
    """(N, 80): the reference pose, and where its bodies are relative to the character.

    The reference is a clip frame (``clip_*``, as stored) under its stitch: turned by
    ``delta_yaw`` about +Z around ``source`` and put at ``target`` (``stitch.Alignment``;
    both on the floor). The stitch's turn and the turn into the character's heading frame
    compose into one, so the frame is never stitched in world coordinates: that took
    two rotations of every body more, in the step's hot loop. The root's height, tilt and
    joint angles are the clip's own, as a turn about +Z leaves them.
    """
    root_pos = qpos[:, :3]
    heading = quat.yaw(qpos[:, 3:ROOT_QPOS])
    turn = delta_yaw - heading
    offset = quat.rotate_z(-heading, target - root_pos)  # the stitch's target, seen from the root
    rel = quat.rotate_z(turn[:, None], clip_body_pos - source[:, None]) + offset[:, None]
    return np.concatenate(
        [
            clip_qpos[:, ROOT_QPOS:],
            clip_qpos[:, 2:3],
            local_up(clip_qpos[:, 3:ROOT_QPOS]),
            rel.reshape(rel.shape[0], -1),
            quat.rotate_z(turn, clip_qvel[:, :3]),
        ],
        axis=1,
    )


def goal(root_quat: np.ndarray, goal_velocity: np.ndarray) -> np.ndarray:
    """(N, 2) the commanded horizontal velocity in the character's heading frame."""
    v = np.concatenate([goal_velocity, np.zeros((goal_velocity.shape[0], 1))], axis=1)
    return in_heading_frame(root_quat, v)[:, :2]


def discriminator_state(qpos: np.ndarray, qvel: np.ndarray, body_pos: np.ndarray) -> np.ndarray:
    """(N, 53): one state of a motion as the discriminator sees it (AMP-style features)."""
    root_pos, root_quat = qpos[:, :3], qpos[:, 3:ROOT_QPOS]
    ee = body_pos[:, layout().body_indices(END_EFFECTORS)] - root_pos[:, None]
    ee = in_heading_frame(root_quat, ee)
    return np.concatenate(
        [
            root_pos[:, 2:3],
            local_up(root_quat),
            in_heading_frame(root_quat, qvel[:, :3]),
            qvel[:, 3:6],
            qpos[:, ROOT_QPOS:],
            ee.reshape(ee.shape[0], -1),
        ],
        axis=1,
    )


CHARACTER_DIM = 108
REFERENCE_DIM = 80
GOAL_DIM = 2
DISC_STATE_DIM = 53
RETRIEVAL_OBS_DIM = CHARACTER_DIM + GOAL_DIM + 24 + 1  # + raw query, + share of clip left
CONTROL_OBS_DIM = CHARACTER_DIM + GOAL_DIM + REFERENCE_DIM
MAX_PREVIEW_FRAMES = 30  # one second at 30 Hz: a preview beyond it is mostly another clip's


def control_obs_dim(preview_frames: tuple[int, ...] = ()) -> int:
    """The control observation's width with a reference preview (EnvConfig's
    ``reference_preview_frames``): one more reference block per previewed frame."""
    return CONTROL_OBS_DIM + REFERENCE_DIM * len(preview_frames)
