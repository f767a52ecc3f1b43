"""Clip databases: 0.5 s clips of humanoid motion with their keys, in a versioned format.

On disk a database is a folder holding ``manifest.json`` (what it is, how it was built, its
sources and licences, its feature layout and statistics) and ``arrays.npz`` (plain numeric
arrays, never pickles). Only qpos is stored per frame; velocities and body poses are
derived on load by the same code that built the database, which keeps committed
databases small.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from racon.database.features import LAYOUTS, FeatureLayout
from racon.motion.motion import qvel_from_qpos
from racon.sim.humanoid import forward_kinematics

FORMAT = "racon-clipdb"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
ARRAYS = "arrays.npz"
ARRAY_NAMES = (
    "qpos",
    "motion_start",
    "motion_length",
    "clip_start",
    "clip_motion",
    "keys",
    "key_mean",
    "key_std",
)


class DatabaseError(ValueError):
    """A database that cannot be read or written; the message says which and why."""


@dataclass
class ClipDatabase:
    manifest: dict
    qpos: np.ndarray  # (F, 35) every frame of every motion, concatenated
    motion_start: np.ndarray  # (M,) first frame of each motion in ``qpos``
    motion_length: np.ndarray  # (M,)
    clip_start: np.ndarray  # (N,) first frame of each clip in ``qpos``
    clip_motion: np.ndarray  # (N,) the motion each clip belongs to
    keys: np.ndarray  # (N, D) raw keys in the feature layout
    key_mean: np.ndarray  # (D,) normalisation statistics of the keys
    key_std: np.ndarray
    _derived: dict = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def fps(self) -> float:
        return float(self.manifest["fps"])

    @property
    def clip_frames(self) -> int:
        return int(self.manifest["clip_frames"])

    @property
    def num_clips(self) -> int:
        return int(self.clip_start.size)

    @cached_property
    def layout(self) -> FeatureLayout:
        name = self.manifest["feature_layout"]["name"]
        if name not in LAYOUTS:
            raise DatabaseError(f"database '{self.name}' uses unknown feature layout '{name}'")
        return LAYOUTS[name]

    def normalized_keys(self) -> np.ndarray:
        return (self.keys - self.key_mean) / self.key_std

    def _derive(self) -> dict:
        """qvel, body poses and velocities of every frame, computed once per motion."""
        if not self._derived:
            qpos = self.qpos.astype(np.float64)
            qvel = np.empty((qpos.shape[0], 34))
            for start, length in zip(self.motion_start, self.motion_length, strict=True):
                sl = slice(start, start + length)
                qvel[sl] = qvel_from_qpos(qpos[sl], self.fps)
            kin = forward_kinematics(qpos)
            self._derived.update(
                qvel=qvel.astype(np.float32),
                body_pos=kin.body_pos.astype(np.float32),
                body_quat=kin.body_quat.astype(np.float32),
            )
        return self._derived

    @property
    def qvel(self) -> np.ndarray:
        return self._derive()["qvel"]

    @property
    def body_pos(self) -> np.ndarray:
        return self._derive()["body_pos"]

    @property
    def body_quat(self) -> np.ndarray:
        return self._derive()["body_quat"]

    def clip_frame_indices(self, clip: int | np.ndarray) -> np.ndarray:
        """Frame indices (..., clip_frames) into the frame arrays for clip(s)."""
        return np.asarray(self.clip_start)[clip][..., None] + np.arange(self.clip_frames)

    # --- storage -----------------------------------------------------------------------

    def save(self, folder: str | Path) -> Path:
        """Write atomically: into a temporary sibling folder, then renamed into place."""
        folder = Path(folder)
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
        try:
            np.savez_compressed(tmp / ARRAYS, **{k: getattr(self, k) for k in ARRAY_NAMES})
            (tmp / MANIFEST).write_text(json.dumps(self.manifest, indent=1) + "\n")
            if folder.exists():
                old = folder.with_name(f".{folder.name}.old")
                shutil.rmtree(old, ignore_errors=True)
                os.replace(folder, old)
                os.replace(tmp, folder)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> ClipDatabase:
        folder = Path(folder)
        try:
            manifest = json.loads((folder / MANIFEST).read_text())
        except (OSError, ValueError) as exc:
            raise DatabaseError(f"{folder}: no readable {MANIFEST} ({exc})") from exc
        if manifest.get("format") != FORMAT:
            raise DatabaseError(f"{folder}: not a {FORMAT} database")
        if manifest.get("format_version") != FORMAT_VERSION:
            raise DatabaseError(
                f"{folder}: format version {manifest.get('format_version')} "
                f"(this build reads {FORMAT_VERSION})"
            )
        try:
            with np.load(folder / ARRAYS, allow_pickle=False) as arrays:
                data = {k: arrays[k] for k in ARRAY_NAMES}
        except (OSError, KeyError, ValueError) as exc:
            raise DatabaseError(f"{folder}: unreadable {ARRAYS} ({exc})") from exc
        db = cls(manifest=manifest, **data)
        db.validate()
        return db

    def validate(self) -> None:
        """Consistency of arrays and manifest; raises DatabaseError saying what is wrong."""
        frames = self.qpos.shape[0]
        problems = []
        if self.qpos.ndim != 2 or self.qpos.shape[1] != 35:
            problems.append(f"qpos has shape {self.qpos.shape}")
        if not np.all(np.isfinite(self.qpos)) or not np.all(np.isfinite(self.keys)):
            problems.append("non-finite values")
        if self.keys.shape != (self.num_clips, self.layout.width):
            problems.append(f"keys have shape {self.keys.shape}, layout width {self.layout.width}")
        if np.any(self.clip_start + self.clip_frames > frames) or np.any(self.clip_start < 0):
            problems.append("a clip runs past the frames")
        if int(self.manifest.get("num_clips", -1)) != self.num_clips:
            problems.append("manifest clip count differs from the arrays")
        if np.any(self.key_std <= 0):
            problems.append("non-positive key statistics")
        if problems:
            raise DatabaseError(f"database '{self.manifest.get('name')}': " + "; ".join(problems))
