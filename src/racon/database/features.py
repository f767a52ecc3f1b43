"""The named feature layout of clip keys (the paper's section 2.1; Holden's motion matching).

Every feature is expressed in the clip's own frame: origin at the first frame's root,
projected on the floor, rotated so the first frame's heading is +X. The same functions
compute a database key from a clip and (in the retrieval environment) the raw query from
the character state and the goal, so a key and a query always mean the same thing. The
layout is stored with each database; a query built with another layout is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racon.motion import quat
from racon.sim.humanoid import END_EFFECTORS, layout


@dataclass(frozen=True)
class Feature:
    name: str
    width: int
    description: str


@dataclass(frozen=True)
class FeatureLayout:
    name: str
    features: tuple[Feature, ...]

    @property
    def width(self) -> int:
        return sum(f.width for f in self.features)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for f in self.features:
            out[f.name] = slice(start, start + f.width)
            start += f.width
        return out

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "width": self.width,
            "features": [
                {"name": f.name, "width": f.width, "description": f.description}
                for f in self.features
            ],
        }

    def check(self, array: np.ndarray) -> np.ndarray:
        """``array`` (..., width), or a ValueError naming the layout and both widths."""
        if array.shape[-1] != self.width:
            raise ValueError(
                f"feature layout '{self.name}' has width {self.width}, got {array.shape[-1]}"
            )
        return array


LOCOMOTION_V1 = FeatureLayout(
    name="locomotion-v1",
    features=(
        Feature("root_vel_first", 2, "horizontal root velocity at the first frame, m/s"),
        Feature("clip_avg_vel", 2, "mean horizontal root velocity over the clip, m/s"),
        Feature("heading_change", 1, "heading at the last frame minus the first, rad"),
        Feature("root_height", 1, "root height at the first frame, m"),
        Feature("root_up", 3, "the pelvis' up axis at the first frame"),
        Feature(
            "end_effectors", 3 * len(END_EFFECTORS), "head, hands, feet relative to the root, m"
        ),
    ),
)
assert LOCOMOTION_V1.width == 24, (
    "the locomotion-v1 layout is 24 wide; changing it needs a new name"
)

LAYOUTS = {LOCOMOTION_V1.name: LOCOMOTION_V1}

# Hand-set query weights of the fixed retriever (motion matching, as in DReCon): the
# goal-driven clip features count most. Measured on the locomotion database with the
# character put on its reference each step (kinematic), the retrieved speed for commanded
# 0 / 1 / 2 / 3.5 m/s was 1.02 / 1.06 / 1.39 / 1.69 m/s with unit weights and 0.08 / 0.87 /
# 1.81 / 4.01 m/s with these. The learnable retriever starts from them too.
FIXED_RETRIEVAL_WEIGHTS = {"clip_avg_vel": 3.0, "heading_change": 2.0, "end_effectors": 0.3}


def weight_vector(named: dict[str, float], layout: FeatureLayout = LOCOMOTION_V1) -> np.ndarray:
    """(width,) per-feature weights from {feature name: weight}; unnamed features get 1."""
    unknown = set(named) - set(layout.names)
    if unknown:
        raise ValueError(f"layout '{layout.name}' has no features {sorted(unknown)}")
    w = np.ones(layout.width, dtype=np.float32)
    for name, sl in layout.slices().items():
        w[sl] = named.get(name, 1.0)
    return w


def heading_frame(root_pos: np.ndarray, root_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin on the floor under the root (..., 3) and the inverse heading rotation (..., 4)."""
    origin = root_pos * np.array([1.0, 1.0, 0.0])
    return origin, quat.from_yaw(-quat.yaw(root_quat))


def state_features(
    root_pos: np.ndarray, root_quat: np.ndarray, root_vel: np.ndarray, body_pos: np.ndarray
) -> dict[str, np.ndarray]:
    """Features of a character state (batched over leading axes) in its own heading frame."""
    origin, inv = heading_frame(root_pos, root_quat)
    vel = quat.rotate(inv, root_vel)
    ee = body_pos[..., layout().body_indices(END_EFFECTORS), :]
    ee_local = quat.rotate(inv[..., None, :], ee - root_pos[..., None, :])
    up = quat.rotate(inv, quat.rotate(root_quat, np.broadcast_to([0.0, 0.0, 1.0], root_pos.shape)))
    return {
        "root_vel_first": vel[..., :2],
        "root_height": root_pos[..., 2:3] - origin[..., 2:3],
        "root_up": up,
        "end_effectors": ee_local.reshape(*ee_local.shape[:-2], -1),
    }


def clip_keys(
    qpos: np.ndarray,
    qvel: np.ndarray,
    body_pos: np.ndarray,
    starts: np.ndarray,
    clip_frames: int,
    fps: float,
) -> np.ndarray:
    """Keys (N, 24) of the clips starting at frame indices ``starts`` of one frame array."""
    first = starts
    last = starts + clip_frames - 1
    root_pos, root_quat = qpos[first, :3], qpos[first, 3:7]
    feats = state_features(root_pos, root_quat, qvel[first, :3], body_pos[first])
    _, inv = heading_frame(root_pos, root_quat)
    disp = quat.rotate(inv, qpos[last, :3] - root_pos)
    feats["clip_avg_vel"] = disp[:, :2] / ((clip_frames - 1) / fps)
    dyaw = quat.yaw(qpos[last, 3:7]) - quat.yaw(root_quat)
    feats["heading_change"] = (np.angle(np.exp(1j * dyaw)))[:, None]
    keys = np.concatenate([feats[f.name] for f in LOCOMOTION_V1.features], axis=1)
    return LOCOMOTION_V1.check(keys.astype(np.float32))
