"""Conversion between per-body local rotations and the humanoid's 28 hinge angles.

Spherical joints are three hinges (x, z, y); the angles are the intrinsic Euler angles in
that order. The middle hinge's limits lie inside ±90° for every joint, so the canonical
Euler solution (middle angle in [-90°, 90°]) is the only one that can satisfy the limits and
no per-frame branch choice is needed. Knees and elbows keep only the twist of the local
rotation about their hinge axis (swing about other axes cannot be represented).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from racon.motion import quat
from racon.sim.humanoid import HumanoidLayout

AXIS_LETTERS = {(1, 0, 0): "X", (0, 1, 0): "Y", (0, 0, 1): "Z"}


@dataclass(frozen=True)
class Angles:
    values: np.ndarray  # (T, 28) radians, within the joint limits
    clamped_fraction: float  # share of (frame, dof) values that were outside the limits
    frame_excess_rad: np.ndarray  # (T,) each frame's largest raw angle beyond a limit, radians

    @property
    def worst_excess_rad(self) -> float:
        return float(self.frame_excess_rad.max(initial=0.0))


def _sequence(axes: np.ndarray) -> str:
    return "".join(AXIS_LETTERS[tuple(round(c) for c in a)] for a in axes)


def _wrap_near_range(angles: np.ndarray, lower: float, upper: float) -> np.ndarray:
    """The representative of each angle (mod 2π) nearest the middle of its range.

    Per frame, with no state: every range is narrower than a full turn, so this is the
    only representative that can lie within the limits, and it cannot drift over time.
    """
    centre = 0.5 * (lower + upper)
    return centre + (angles - centre + np.pi) % (2 * np.pi) - np.pi


def local_quats_to_angles(local: np.ndarray, layout: HumanoidLayout) -> Angles:
    """Hinge angles from local rotations ``local`` (T, 15, 4) wxyz; body 0 (the root) is ignored."""
    frames = local.shape[0]
    raw = np.empty((frames, layout.num_dofs))
    for group in layout.groups:
        q = local[:, group.body_index]
        if len(group.dofs) == 3:
            euler = quat.rot(q).as_euler(_sequence(group.axes))
        else:
            axis = group.axes[0]
            euler = (2.0 * np.arctan2(q[:, 1:] @ axis, q[:, 0]))[:, None]
        for k, dof in enumerate(group.dofs):
            raw[:, dof] = _wrap_near_range(euler[:, k], layout.lower[dof], layout.upper[dof])
    clipped = np.clip(raw, layout.lower, layout.upper)
    excess = np.abs(raw - clipped)
    return Angles(
        values=clipped,
        clamped_fraction=float(np.mean(excess > 1e-9)),
        frame_excess_rad=excess.max(axis=1, initial=0.0),
    )


def angles_to_local_quats(angles: np.ndarray, layout: HumanoidLayout) -> np.ndarray:
    """Local rotations (T, 15, 4) wxyz of the non-root bodies; body 0 is identity."""
    frames = angles.shape[0]
    local = np.zeros((frames, layout.num_bodies, 4))
    local[:, :, 0] = 1.0
    for group in layout.groups:
        r = Rotation.identity(frames)
        for k, dof in enumerate(group.dofs):
            r = r * Rotation.from_rotvec(angles[:, dof, None] * group.axes[k])
        local[:, group.body_index] = quat.wxyz(r, (frames,))
    return local
