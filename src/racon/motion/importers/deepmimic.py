"""DeepMimic motion JSON (the clips shipped in the pybullet wheel).

Each row of ``Frames``: [duration, root position xyz, root quaternion wxyz, then per joint
a quaternion wxyz or, for knees and elbows, one angle]. DeepMimic is Y up with +Z to the
character's right; we are Z up with +Y to the left, so vectors map (x, y, z) -> (x, -z, y)
and rotations are conjugated by that axis change.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from racon.motion import quat
from racon.motion.errors import MotionFormatError
from racon.motion.pose import PoseSequence
from racon.sim.humanoid import layout

# (body, width) in DeepMimic's column order after the root.
JOINT_COLUMNS = (
    ("torso", 4),
    ("head", 4),
    ("right_thigh", 4),
    ("right_shin", 1),
    ("right_foot", 4),
    ("right_upper_arm", 4),
    ("right_lower_arm", 1),
    ("left_thigh", 4),
    ("left_shin", 1),
    ("left_foot", 4),
    ("left_upper_arm", 4),
    ("left_lower_arm", 1),
)
ROW_WIDTH = 1 + 3 + 4 + sum(w for _, w in JOINT_COLUMNS)
# Columns of the axis change: DeepMimic's x, y, z expressed in our frame.
AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
AXES_ROT = Rotation.from_matrix(AXES)


def _convert(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate DeepMimic rotations by the axis change: A R A^T."""
    r = AXES_ROT * quat.rot(q_wxyz) * AXES_ROT.inv()
    return quat.wxyz(r, q_wxyz.shape[:-1])


def load_deepmimic(path: str | Path, name: str | None = None) -> PoseSequence:
    try:
        doc = json.loads(Path(path).read_text())
        frames = np.asarray(doc["Frames"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MotionFormatError(path, f"not a DeepMimic motion file ({exc})") from exc
    if frames.ndim != 2 or frames.shape[1] != ROW_WIDTH:
        raise MotionFormatError(
            path, f"frames have shape {frames.shape}, expected (T, {ROW_WIDTH})"
        )
    if not np.all(np.isfinite(frames)):
        raise MotionFormatError(path, "NaN or infinite values in Frames")
    lay = layout()
    count = frames.shape[0]
    local = np.zeros((count, lay.num_bodies, 4))
    local[..., 0] = 1.0
    local[:, 0] = _convert(frames[:, 4:8])
    col = 8
    for body, width in JOINT_COLUMNS:
        b = lay.body_index(body)
        if width == 4:
            local[:, b] = _convert(frames[:, col : col + 4])
        else:
            # A hinge about DeepMimic's +z, which is our -y.
            half = 0.5 * frames[:, col]
            local[:, b] = np.stack([np.cos(half), 0 * half, -np.sin(half), 0 * half], axis=1)
        col += width
    durations = frames[:, 0]
    times = np.concatenate([[0.0], np.cumsum(durations[:-1])])
    return PoseSequence(
        name=name or Path(path).stem,
        source=str(path),
        source_format="deepmimic",
        times=times,
        root_pos=frames[:, 1:4] @ AXES.T,
        local_quats=local,
        notes={"loop": str(doc.get("Loop", "none"))},
    )
