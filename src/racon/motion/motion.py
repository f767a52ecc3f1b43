"""The one motion representation every source is imported into.

A ``Motion`` is a clip of the simulated humanoid at a fixed rate (30 fps by default): the
MuJoCo qpos of every frame, with qvel, body poses from MuJoCo forward kinematics and body
velocities derived from it. Reference state initialisation can copy ``qpos``/``qvel``
straight into ``mjData``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import mujoco
import numpy as np

from racon.sim.humanoid import ROOT_QPOS, Kinematics, forward_kinematics, load_model

DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class Motion:
    name: str
    fps: float
    qpos: np.ndarray  # (T, 35) root position, root quaternion wxyz, 28 hinge angles
    qvel: np.ndarray  # (T, 34) MuJoCo convention: root linear (world), root angular (local)
    body_pos: np.ndarray  # (T, 15, 3) world positions from forward kinematics
    body_quat: np.ndarray  # (T, 15, 4) world orientations, wxyz
    body_vel: np.ndarray  # (T, 15, 3) world linear velocities
    provenance: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return self.qpos.shape[0]

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps

    @property
    def root_pos(self) -> np.ndarray:
        return self.qpos[:, :3]

    @property
    def root_quat(self) -> np.ndarray:
        return self.qpos[:, 3:ROOT_QPOS]

    @property
    def joint_angles(self) -> np.ndarray:
        return self.qpos[:, ROOT_QPOS:]

    @property
    def root_linvel(self) -> np.ndarray:
        return self.qvel[:, :3]

    def horizontal_speed(self) -> float:
        """Mean horizontal root speed over the clip (path length / duration), m/s."""
        step = np.linalg.norm(np.diff(self.qpos[:, :2], axis=0), axis=1)
        return float(step.sum() / max(self.duration_s - 1.0 / self.fps, 1e-9))


def motion_from_qpos(
    name: str, qpos: np.ndarray, fps: float, provenance: dict, kin: Kinematics | None = None
) -> Motion:
    """Complete a qpos sequence with velocities and forward kinematics (``kin`` if known)."""
    kin = kin or forward_kinematics(qpos)
    return Motion(
        name=name,
        fps=fps,
        qpos=qpos.astype(np.float32),
        qvel=qvel_from_qpos(qpos, fps).astype(np.float32),
        body_pos=kin.body_pos.astype(np.float32),
        body_quat=kin.body_quat.astype(np.float32),
        body_vel=np.gradient(kin.body_pos, 1.0 / fps, axis=0).astype(np.float32),
        provenance=provenance,
    )


def qvel_from_qpos(qpos: np.ndarray, fps: float) -> np.ndarray:
    """Central-difference velocities in MuJoCo's convention (one-sided at the ends)."""
    model = load_model()
    frames = qpos.shape[0]
    qvel = np.zeros((frames, model.nv))
    for t in range(frames):
        a = qpos[max(t - 1, 0)]
        b = qpos[min(t + 1, frames - 1)]
        span = (min(t + 1, frames - 1) - max(t - 1, 0)) / fps
        mujoco.mj_differentiatePos(model, qvel[t], span, a, b)
    return qvel


_ARRAYS = ("qpos", "qvel", "body_pos", "body_quat", "body_vel")


def motion_to_arrays(motion: Motion) -> dict[str, np.ndarray]:
    """Plain arrays for an npz (no pickles): metadata goes in as a JSON string."""
    meta = {"name": motion.name, "fps": motion.fps, "provenance": motion.provenance}
    out = {k: getattr(motion, k) for k in _ARRAYS}
    out["meta_json"] = np.array(json.dumps(meta))
    return out


def motion_from_arrays(arrays) -> Motion:
    meta = json.loads(str(arrays["meta_json"]))
    return Motion(
        name=meta["name"],
        fps=float(meta["fps"]),
        provenance=meta["provenance"],
        **{k: np.asarray(arrays[k]) for k in _ARRAYS},
    )


def windowed_speed(times: np.ndarray, xy: np.ndarray, window_s: float = 0.5) -> float:
    """Mean horizontal speed over consecutive windows of ``window_s`` (m/s).

    Path length over windows rather than frame to frame, so capture jitter and the
    frame rate do not change the figure; used to compare a retargeted clip to its source.
    """
    edges = np.arange(times[0], times[-1] + 1e-9, window_s)
    if edges.size < 2:
        return float(np.linalg.norm(xy[-1] - xy[0]) / max(times[-1] - times[0], 1e-9))
    pts = np.column_stack([np.interp(edges, times, xy[:, k]) for k in range(2)])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() / (edges[-1] - edges[0]))
