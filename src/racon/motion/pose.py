"""The common intermediate every importer produces: a timed sequence of humanoid poses.

Importers only have to express their source as the humanoid's root trajectory and per-body
local rotations; the pipeline (``racon.motion.pipeline``) does the rest the same way for
every source: cleaning, resampling, hinge decomposition, forward kinematics, velocities.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from racon.motion import quat
from racon.motion.errors import MotionFormatError


@dataclass(frozen=True)
class PoseSequence:
    name: str
    source: str  # the file it came from
    source_format: str  # "deepmimic", "cmu_amp", "bvh", "amass"
    times: np.ndarray  # (T,) seconds, strictly increasing, starting at 0
    root_pos: np.ndarray  # (T, 3) metres, Z up, humanoid pelvis position
    local_quats: np.ndarray  # (T, 15, 4) wxyz; body 0 holds the root's world rotation
    notes: dict = field(default_factory=dict)  # importer facts kept in the provenance

    def __post_init__(self) -> None:
        t = self.times
        if t.ndim != 1 or t.size < 2:
            raise MotionFormatError(self.source, "fewer than two frames")
        if self.root_pos.shape != (t.size, 3) or self.local_quats.shape[0] != t.size:
            raise MotionFormatError(self.source, "frame arrays have different lengths")
        for label, arr in (("times", t), ("root", self.root_pos), ("rotation", self.local_quats)):
            if not np.all(np.isfinite(arr)):
                first = int(np.argmax(~np.isfinite(arr).reshape(t.size, -1).all(axis=1)))
                raise MotionFormatError(
                    self.source, f"NaN or infinite {label} value at frame {first}"
                )
        if np.any(np.diff(t) <= 0):
            raise MotionFormatError(self.source, "frame times are not increasing")
        norms = np.linalg.norm(self.local_quats, axis=-1)
        if np.any(norms < 1e-6):
            raise MotionFormatError(self.source, "zero-length rotation quaternion")

    @property
    def num_frames(self) -> int:
        return self.times.size

    def slice(self, start: int, stop: int, suffix: str) -> PoseSequence:
        return PoseSequence(
            name=f"{self.name}{suffix}",
            source=self.source,
            source_format=self.source_format,
            times=self.times[start:stop] - self.times[start],
            root_pos=self.root_pos[start:stop],
            local_quats=self.local_quats[start:stop],
            notes=self.notes,
        )

    def resampled(self, fps: float) -> PoseSequence:
        """Resampled to a fixed rate: root position linearly, rotations by slerp."""
        new_t = np.arange(0.0, self.times[-1] + 1e-9, 1.0 / fps)
        idx = np.clip(np.searchsorted(self.times, new_t, side="right") - 1, 0, self.num_frames - 2)
        t0, t1 = self.times[idx], self.times[idx + 1]
        alpha = np.clip((new_t - t0) / (t1 - t0), 0.0, 1.0)
        root = self.root_pos[idx] + alpha[:, None] * (self.root_pos[idx + 1] - self.root_pos[idx])
        q0 = self.local_quats[idx]
        q1 = self.local_quats[idx + 1]
        rots = quat.slerp(q0, q1, np.broadcast_to(alpha[:, None, None], (*q0.shape[:-1], 1)))
        return PoseSequence(
            name=self.name,
            source=self.source,
            source_format=self.source_format,
            times=new_t,
            root_pos=root,
            local_quats=rots,
            notes=self.notes,
        )
