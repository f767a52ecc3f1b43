"""Left/right mirroring (reflection through the character's sagittal plane, y -> -y).

Reflecting a rotation R through the plane gives M R M with M = diag(1, -1, 1): a hinge
about x or z changes sign, a hinge about y keeps it, and left and right joints swap.
Mirrored motions are data augmentation derived by the project and say so in their name
and provenance.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from racon.motion.motion import Motion, motion_from_qpos
from racon.sim.humanoid import ROOT_QPOS, layout, mirror_name

MIRROR_SUFFIX = "_mirrored"


@cache
def _dof_map() -> tuple[np.ndarray, np.ndarray]:
    lay = layout()
    axes = {}
    for group in lay.groups:
        for name, axis in zip(group.names, group.axes, strict=True):
            axes[name] = axis
    perm = np.array([lay.joint_names.index(mirror_name(n)) for n in lay.joint_names])
    sign = np.array([-1.0 if abs(axes[n][1]) < 0.5 else 1.0 for n in lay.joint_names])
    return perm, sign


def mirror_qpos(qpos: np.ndarray) -> np.ndarray:
    perm, sign = _dof_map()
    out = qpos.copy()
    out[:, 1] = -qpos[:, 1]
    # Quaternion of M R M: (w, x, y, z) -> (w, -x, y, -z).
    out[:, 4] = -qpos[:, 4]
    out[:, 6] = -qpos[:, 6]
    out[:, ROOT_QPOS:] = qpos[:, ROOT_QPOS:][:, perm] * sign
    return out


def mirror_motion(motion: Motion) -> Motion:
    provenance = dict(motion.provenance)
    provenance["derived"] = [*provenance.get("derived", []), "mirrored left-right"]
    return motion_from_qpos(
        motion.name + MIRROR_SUFFIX,
        mirror_qpos(motion.qpos.astype(np.float64)),
        motion.fps,
        provenance,
    )
