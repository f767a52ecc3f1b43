"""Stitching and stepping of retrieved clips (the paper's section 2.1, Fig. 3). Pure functions.

A retrieved clip is moved rigidly, a horizontal translation and a rotation about +Z, so that
its first frame's root sits at the character's horizontal position with the character's
heading (``racon.motion.quat.yaw``). Heights, the pelvis' tilt relative to its heading and
every joint angle are unchanged. When no new retrieval is asked for, the reference *steps*
along the clip it already has.

Arrays are batched over leading axes: a clip is (..., F, 35) qpos (root position, root
quaternion wxyz, 28 hinge angles) or (..., F, 34) qvel in MuJoCo's free-joint convention
(linear velocity in the world frame, angular velocity in the body's local frame, then the
hinge rates); the character's root is (..., 3) and (..., 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racon.motion import quat

_FLAT = np.array([1.0, 1.0, 0.0])


@dataclass(frozen=True)
class Alignment:
    """The rigid move of a stitch: ``x -> R (x - source) + target`` with R a yaw rotation."""

    rotation: np.ndarray  # (..., 4) wxyz, a rotation about +Z by delta_yaw
    delta_yaw: np.ndarray  # (...,) rad
    source: np.ndarray  # (..., 3) the clip's first root on the floor (z = 0)
    target: np.ndarray  # (..., 3) the character's root on the floor (z = 0)

    def points(self, p: np.ndarray, frames_axis: int = 1) -> np.ndarray:
        """Move world points (..., *, 3); ``frames_axis`` extra axes sit between the batch
        and the coordinate (1 for (..., F, 3), 2 for body positions (..., F, B, 3))."""
        idx = (..., *([None] * frames_axis), slice(None))
        s, t = self.source[idx], self.target[idx]
        return self.directions(p - s, frames_axis) + t

    def directions(self, v: np.ndarray, frames_axis: int = 1) -> np.ndarray:
        """Rotate world vectors (velocities, axes) without translating them."""
        return quat.rotate_z(self.delta_yaw[(..., *([None] * frames_axis))], v)

    def orientations(self, q: np.ndarray, frames_axis: int = 1) -> np.ndarray:
        """Rotate world orientations (..., *, 4) wxyz: ``R ⊗ q``."""
        r = self.rotation[(..., *([None] * frames_axis), slice(None))]
        return quat.multiply(np.broadcast_to(r, q.shape), q)


def alignment(
    clip_root_pos: np.ndarray,
    clip_root_quat: np.ndarray,
    root_pos: np.ndarray,
    root_quat: np.ndarray,
) -> Alignment:
    """The move that takes a clip's first root (..., 3)/(..., 4) onto the character's root."""
    clip_root_pos = np.asarray(clip_root_pos, dtype=np.float64)
    root_pos = np.asarray(root_pos, dtype=np.float64)
    delta = quat.yaw(np.asarray(root_quat, dtype=np.float64)) - quat.yaw(
        np.asarray(clip_root_quat, dtype=np.float64)
    )
    delta = np.angle(np.exp(1j * delta))  # wrapped to (-pi, pi]
    return Alignment(
        rotation=quat.from_yaw(delta),
        delta_yaw=delta,
        source=clip_root_pos * _FLAT,
        target=root_pos * _FLAT,
    )


def _check(clip: np.ndarray, width: int, root_pos: np.ndarray, root_quat: np.ndarray) -> None:
    if clip.ndim < 2 or clip.shape[-1] != width:
        raise ValueError(f"clip must be (..., F, {width}), got shape {clip.shape}")
    if root_pos.shape != (*clip.shape[:-2], 3) or root_quat.shape != (*clip.shape[:-2], 4):
        raise ValueError(
            f"root_pos/root_quat must be {(*clip.shape[:-2], 3)}/{(*clip.shape[:-2], 4)} for "
            f"clips {clip.shape}, got {root_pos.shape}/{root_quat.shape}"
        )


def clip_alignment(clip_qpos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray):
    """:func:`alignment` of clips (..., F, 35) from their first frame."""
    clip_qpos = np.asarray(clip_qpos)
    root_pos, root_quat = np.asarray(root_pos), np.asarray(root_quat)
    _check(clip_qpos, 35, root_pos, root_quat)
    return alignment(clip_qpos[..., 0, :3], clip_qpos[..., 0, 3:7], root_pos, root_quat)


def apply_qpos(align: Alignment, qpos: np.ndarray) -> np.ndarray:
    """Move clips' qpos (..., F, 35) by ``align``; joint angles are copied."""
    out = np.array(qpos, dtype=np.float64, copy=True)
    out[..., :3] = align.points(out[..., :3])
    out[..., 3:7] = align.orientations(out[..., 3:7])
    return out.astype(np.result_type(qpos, np.float32), copy=False)


def apply_qvel(align: Alignment, qvel: np.ndarray) -> np.ndarray:
    """Move clips' qvel (..., F, 34): only the world-frame linear velocity rotates; the
    angular velocity is in the body's own frame and the hinge rates are joint-local."""
    out = np.array(qvel, dtype=np.float64, copy=True)
    out[..., :3] = align.directions(out[..., :3])
    return out.astype(np.result_type(qvel, np.float32), copy=False)


def stitch(clip_qpos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """Clips (N, F, 35) moved so each first frame's root horizontal position and heading are
    the character's (root_pos (N, 3), root_quat (N, 4) wxyz); same dtype as the input."""
    return apply_qpos(clip_alignment(clip_qpos, root_pos, root_quat), clip_qpos)


def stitch_qvel(
    clip_qvel: np.ndarray, clip_qpos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray
) -> np.ndarray:
    """The velocities (N, F, 34) of clips stitched by :func:`stitch` with the same arguments."""
    return apply_qvel(clip_alignment(clip_qpos, root_pos, root_quat), clip_qvel)


def step(frame: np.ndarray, num_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Step the reference along its clip: the next frame index (clamped to the last frame)
    and whether the clip is used up (the last frame was already played), per character."""
    frame = np.asarray(frame)
    nxt = frame + 1
    exhausted = nxt >= num_frames
    return np.minimum(nxt, num_frames - 1), exhausted
