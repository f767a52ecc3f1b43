"""AMASS npz (SMPL-H): axis-angle ``poses`` (T, 156), ``trans`` (T, 3) metres, Z up,
``mocap_framerate``. Retargeted by joint-rotation transfer (``racon.motion.retarget``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from racon.motion.errors import MotionFormatError
from racon.motion.importers.npz import load_npz
from racon.motion.pose import PoseSequence
from racon.motion.retarget import load_mapping, root_positions, transfer_rotations

BODY_JOINTS = 22  # SMPL-H body joints; the 30 hand joints follow in ``poses``


def load_amass(path: str | Path, name: str | None = None) -> PoseSequence:
    arrays = load_npz(path, ("poses", "trans", "mocap_framerate"))
    poses = np.asarray(arrays["poses"], dtype=float)
    trans = np.asarray(arrays["trans"], dtype=float)
    fps = float(arrays["mocap_framerate"])
    if poses.ndim != 2 or poses.shape[1] < 3 * BODY_JOINTS:
        raise MotionFormatError(path, f"poses has shape {poses.shape}, expected (T, 156)")
    if trans.shape != (poses.shape[0], 3):
        raise MotionFormatError(
            path, f"trans has shape {trans.shape}, expected ({poses.shape[0]}, 3)"
        )
    if not np.isfinite(fps) or fps <= 0:
        raise MotionFormatError(path, f"invalid mocap_framerate {fps}")
    for label, arr in (("poses", poses), ("trans", trans)):
        if not np.all(np.isfinite(arr)):
            first = int(np.argmax(~np.isfinite(arr).all(axis=1)))
            raise MotionFormatError(path, f"NaN or infinite {label} value at frame {first}")
    mapping = load_mapping("smplh")
    frames = poses.shape[0]
    local = Rotation.from_rotvec(poses[:, : 3 * BODY_JOINTS].reshape(-1, 3)).as_matrix()
    local = local.reshape(frames, BODY_JOINTS, 3, 3)
    world = np.empty_like(local)
    for j, parent in enumerate(mapping.parents or ()):
        world[:, j] = local[:, j] if parent < 0 else world[:, parent] @ local[:, j]
    rest = mapping.rest_positions or {}
    # SMPL rotates the body about the pelvis joint, so the pelvis sits at trans + its rest offset.
    pelvis = trans + rest["pelvis"]
    return PoseSequence(
        name=name or Path(path).stem,
        source=str(path),
        source_format="amass",
        times=np.arange(frames) / fps,
        root_pos=root_positions(mapping, pelvis),
        local_quats=transfer_rotations(mapping, list(mapping.joints), world, rest),
        notes={
            "source_fps": fps,
            "skeleton": mapping.name,
            "gender": str(np.asarray(arrays.get("gender", "unknown")).astype(str)),
        },
    )
