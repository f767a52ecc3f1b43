"""BVH of any skeleton, retargeted through a joint-mapping table (``mappings/*.toml``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from racon.motion.bvh import BvhData, load_bvh
from racon.motion.errors import MotionFormatError
from racon.motion.pose import PoseSequence
from racon.motion.retarget import (
    SkeletonMapping,
    available_mappings,
    load_mapping,
    root_positions,
    transfer_rotations,
)


def rest_positions(bvh: BvhData) -> dict[str, np.ndarray]:
    """Joint positions with every rotation at zero: the offsets summed down the hierarchy."""
    pos: list[np.ndarray] = []
    for joint in bvh.joints:
        base = pos[joint.parent] if joint.parent >= 0 else np.zeros(3)
        pos.append(base + joint.offset)
    return {j.name: p for j, p in zip(bvh.joints, pos, strict=True)}


def detect_mapping(bvh: BvhData) -> SkeletonMapping:
    """The shipped mapping whose joint list is exactly this file's joints."""
    names = {j.name for j in bvh.joints}
    best, best_missing = None, None
    for candidate in available_mappings():
        mapping = load_mapping(candidate)
        if set(mapping.joints) == names:
            return mapping
        missing = names - set(mapping.joints)
        if best_missing is None or len(missing) < len(best_missing):
            best, best_missing = mapping, missing
    hint = f"closest is '{best.name}', which lacks {sorted(best_missing)[:5]}" if best else ""
    raise MotionFormatError(bvh.source, f"no skeleton mapping fits this file's joints; {hint}")


def load_bvh_motion(
    path: str | Path, skeleton: str | Path | None = None, name: str | None = None
) -> PoseSequence:
    bvh = load_bvh(path)
    mapping = load_mapping(skeleton) if skeleton else detect_mapping(bvh)
    names = [j.name for j in bvh.joints]
    mapping.check_joints(path, names)
    positions, rotations = bvh.forward_kinematics()
    root = positions[:, names.index(mapping.root)]
    return PoseSequence(
        name=name or Path(path).stem,
        source=str(path),
        source_format="bvh",
        times=np.arange(bvh.values.shape[0]) * bvh.frame_time,
        root_pos=root_positions(mapping, root),
        local_quats=transfer_rotations(mapping, names, rotations, rest_positions(bvh)),
        notes={"source_fps": round(bvh.fps, 4), "skeleton": mapping.name},
    )
