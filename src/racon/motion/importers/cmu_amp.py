"""CMU clips already retargeted to the AMP/DeepMimic 15-body humanoid (plain npz).

Arrays: ``rotation`` (T, 15, 4) local quaternions xyzw, ``root_translation`` (T, 3) metres,
``fps``, ``node_names``; Z up, the same axes and bodies as our MJCF. Elbows and knees are
stored as full quaternions; the pipeline keeps their twist about the hinge axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from racon.motion.errors import MotionFormatError
from racon.motion.importers.npz import load_npz
from racon.motion.pose import PoseSequence
from racon.sim.humanoid import layout


def load_cmu_amp(path: str | Path, name: str | None = None) -> PoseSequence:
    arrays = load_npz(path, ("rotation", "root_translation", "fps", "node_names"))
    rotation = np.asarray(arrays["rotation"], dtype=float)
    root = np.asarray(arrays["root_translation"], dtype=float)
    fps = float(arrays["fps"])
    names = [str(n) for n in arrays["node_names"]]
    bodies = layout().body_names
    unknown = sorted(set(names) - set(bodies))
    if unknown or len(names) != len(bodies):
        raise MotionFormatError(path, f"node names do not match the humanoid: {unknown or names}")
    if rotation.ndim != 3 or rotation.shape[1:] != (len(bodies), 4):
        raise MotionFormatError(path, f"rotation has shape {rotation.shape}, expected (T, 15, 4)")
    if not np.isfinite(fps) or fps <= 0:
        raise MotionFormatError(path, f"invalid fps {fps}")
    order = [names.index(b) for b in bodies]
    local = rotation[:, order][..., [3, 0, 1, 2]]  # xyzw -> wxyz
    return PoseSequence(
        name=name or Path(path).stem,
        source=str(path),
        source_format="cmu_amp",
        times=np.arange(rotation.shape[0]) / fps,
        root_pos=root,
        local_quats=local,
        notes={"source_fps": fps},
    )
