"""Retargeting by joint-rotation transfer from any skeleton onto the humanoid.

A skeleton mapping (a small TOML file in ``racon/motion/mappings/``) names, for each
humanoid body, the source joint that drives it and a bone that fixes its rest direction.
Both skeletons' rest poses give each mapped bone a frame (the bone's direction, plus the
character's forward direction; for feet, the sole's up direction and the toes). A humanoid
body then takes the source joint's world rotation, corrected by the fixed rotation between
the two rest frames:

    G_humanoid(t) = A · G_source(t) · F_source · F_humanoidᵀ

where A turns the source's world axes into ours. This transfers rotations between skeletons
with different rest poses (a T-pose source onto our arms-down humanoid) without any per-clip
tuning. Root translation is kept in metres, unscaled, so speeds are the source's.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from racon.motion import quat
from racon.motion.errors import MotionFormatError
from racon.sim.humanoid import layout

MAPPINGS_DIR = resources.files("racon.motion") / "mappings"

# Rest pose of our humanoid (all hinges at zero): bone directions of each body, Z up, +X forward.
HUMANOID_UP = np.array([0.0, 0.0, 1.0])
HUMANOID_FORWARD = np.array([1.0, 0.0, 0.0])
HUMANOID_BONES = {
    "pelvis": HUMANOID_UP,
    "torso": HUMANOID_UP,
    "head": HUMANOID_UP,
    "right_upper_arm": -HUMANOID_UP,
    "right_lower_arm": -HUMANOID_UP,
    "left_upper_arm": -HUMANOID_UP,
    "left_lower_arm": -HUMANOID_UP,
    "right_thigh": -HUMANOID_UP,
    "right_shin": -HUMANOID_UP,
    "right_foot": HUMANOID_FORWARD,
    "left_thigh": -HUMANOID_UP,
    "left_shin": -HUMANOID_UP,
    "left_foot": HUMANOID_FORWARD,
}

_AXES = {"x": 0, "y": 1, "z": 2}


def parse_axis(text: str) -> np.ndarray:
    """'+y' or '-z' as a unit vector."""
    text = text.strip().lower()
    if len(text) != 2 or text[0] not in "+-" or text[1] not in _AXES:
        raise ValueError(f"axis must look like '+y' or '-z', got {text!r}")
    v = np.zeros(3)
    v[_AXES[text[1]]] = 1.0 if text[0] == "+" else -1.0
    return v


# A direction in a source joint's rest frame: another joint's name (the bone toward it),
# an axis like '+y', or an explicit vector.
Direction = str | tuple[float, float, float]


@dataclass(frozen=True)
class BoneSpec:
    joint: str  # the source joint whose rotation drives the body
    toward: Direction  # the bone's rest direction
    # The rest direction that matches the character's forward (for feet: the sole's up).
    # Defaults to the skeleton's rest forward/up, right when a joint's rest frame is the
    # world's; skeletons whose joint frames are rotated (Bandai, CMU feet) give it.
    secondary: Direction | None = None


@dataclass(frozen=True)
class SkeletonMapping:
    name: str
    description: str
    units_m: float  # metres per source unit
    rest_up: np.ndarray  # source axes of the rest pose
    rest_forward: np.ndarray
    world_up: np.ndarray  # the up axis of the source's world (BVH: the rest axes; AMASS: Z)
    root: str  # source joint whose position is the pelvis position
    joints: tuple[str, ...]  # every joint the skeleton has; any other joint is an error
    bodies: dict[str, BoneSpec]
    rest_positions: dict[str, np.ndarray] | None = None  # when the format carries no offsets
    parents: tuple[int, ...] | None = None  # joint hierarchy, when the format carries none

    def check_joints(self, source: str | Path, names: list[str]) -> None:
        unknown = [n for n in names if n not in self.joints]
        if unknown:
            raise MotionFormatError(
                source, f"joint(s) {', '.join(unknown)} not in skeleton mapping '{self.name}'"
            )
        needed = {s.joint for s in self.bodies.values()} | {self.root}
        needed |= {s.toward for s in self.bodies.values() if _is_joint_name(s.toward)}
        missing = sorted(needed - set(names))
        if missing:
            raise MotionFormatError(
                source, f"skeleton '{self.name}' needs joint(s) missing here: {', '.join(missing)}"
            )

    def world_to_ours(self) -> np.ndarray:
        """The rotation A from source world axes to ours (Z up, facing +X at rest)."""
        if np.allclose(self.world_up, self.rest_up):
            return _frame(HUMANOID_UP, HUMANOID_FORWARD) @ _frame(self.rest_up, self.rest_forward).T
        # A Z-up source world (AMASS) differs from ours by a heading only, which is the data's.
        return _frame(HUMANOID_UP, HUMANOID_FORWARD) @ _frame(self.world_up, HUMANOID_FORWARD).T


def load_mapping(name_or_path: str | Path) -> SkeletonMapping:
    """A mapping by name (a file shipped in racon/motion/mappings) or by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = Path(str(MAPPINGS_DIR / f"{name_or_path}.toml"))
    try:
        doc = tomllib.loads(path.read_text())
        bodies = {
            b: BoneSpec(
                joint=s["joint"],
                toward=_direction_spec(s["toward"]),
                secondary=_direction_spec(s.get("secondary")),
            )
            for b, s in doc["bodies"].items()
        }
        rest = doc.get("rest_positions")
        mapping = SkeletonMapping(
            name=doc["name"],
            description=doc.get("description", ""),
            units_m=float(doc["units_m"]),
            rest_up=parse_axis(doc["rest_up"]),
            rest_forward=parse_axis(doc["rest_forward"]),
            world_up=parse_axis(doc.get("world_up", doc["rest_up"])),
            root=doc["root"],
            joints=tuple(doc["joints"]),
            bodies=bodies,
            rest_positions={k: np.asarray(v, float) for k, v in rest.items()} if rest else None,
            parents=tuple(doc["parents"]) if "parents" in doc else None,
        )
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        raise MotionFormatError(path, f"invalid skeleton mapping ({exc})") from exc
    unknown = sorted(set(bodies) - set(HUMANOID_BONES))
    if unknown:
        raise MotionFormatError(path, f"mapping names unknown humanoid bodies: {unknown}")
    return mapping


def available_mappings() -> list[str]:
    return sorted(
        p.name.removesuffix(".toml") for p in MAPPINGS_DIR.iterdir() if p.name.endswith(".toml")
    )


def _is_joint_name(spec: Direction | None) -> bool:
    return isinstance(spec, str) and spec[:1] not in "+-"


def _direction_spec(value) -> Direction | None:
    if value is None or isinstance(value, str):
        return value
    vec = tuple(float(v) for v in value)
    if len(vec) != 3:
        raise ValueError(f"a direction needs 3 components, got {value!r}")
    return vec


def _direction(spec: Direction, joint: str, rest_pos: dict[str, np.ndarray]) -> np.ndarray:
    if _is_joint_name(spec):
        return rest_pos[spec] - rest_pos[joint]
    if isinstance(spec, str):
        return parse_axis(spec)
    return np.asarray(spec, dtype=float)


def _frame(primary: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Orthonormal frame (columns): ``primary`` exactly, ``second`` made orthogonal to it."""
    e1 = primary / np.linalg.norm(primary)
    e2 = second - (second @ e1) * e1
    e2 /= np.linalg.norm(e2)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def rest_corrections(
    mapping: SkeletonMapping, rest_pos: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """F_source · F_humanoidᵀ for each mapped body, from the source's rest joint positions."""
    out = {}
    for body, spec in mapping.bodies.items():
        bone = _direction(spec.toward, spec.joint, rest_pos)
        if np.linalg.norm(bone) < 1e-9:
            raise ValueError(f"mapping '{mapping.name}': zero-length rest bone for {body}")
        ours = HUMANOID_BONES[body]
        if abs(ours @ HUMANOID_FORWARD) > 0.7:
            # Feet: the sole's up direction is what must match (a foot flat on the floor
            # stays flat); the toe direction only fixes the heading about it.
            up = (
                mapping.rest_up
                if spec.secondary is None
                else _direction(spec.secondary, spec.joint, rest_pos)
            )
            f_src, f_hum = _frame(up, bone), _frame(HUMANOID_UP, ours)
        else:
            second = (
                mapping.rest_forward
                if spec.secondary is None
                else _direction(spec.secondary, spec.joint, rest_pos)
            )
            f_src, f_hum = _frame(bone, second), _frame(ours, HUMANOID_FORWARD)
        out[body] = f_src @ f_hum.T
    return out


def transfer_rotations(
    mapping: SkeletonMapping,
    joint_names: list[str],
    global_rot: np.ndarray,
    rest_pos: dict[str, np.ndarray],
) -> np.ndarray:
    """Humanoid local rotations (T, 15, 4) wxyz from source world rotations (T, J, 3, 3).

    Body 0 (pelvis) holds its world rotation; unmapped bodies (the hands) stay at rest.
    """
    lay = layout()
    frames = global_rot.shape[0]
    a = mapping.world_to_ours()
    corrections = rest_corrections(mapping, rest_pos)
    world = np.tile(np.eye(3), (frames, lay.num_bodies, 1, 1))
    for body, spec in mapping.bodies.items():
        b = lay.body_index(body)
        g = global_rot[:, joint_names.index(spec.joint)]
        world[:, b] = a @ g @ corrections[body]
    # Unmapped bodies follow their parent rigidly.
    mapped = {lay.body_index(b) for b in mapping.bodies}
    for b in range(1, lay.num_bodies):
        if b not in mapped:
            world[:, b] = world[:, lay.parents[b]]
    local = np.empty_like(world)
    local[:, 0] = world[:, 0]
    parents = lay.parents[1:]
    local[:, 1:] = np.swapaxes(world[:, parents], -1, -2) @ world[:, 1:]
    r = Rotation.from_matrix(local.reshape(-1, 3, 3))
    return quat.wxyz(r, (frames, lay.num_bodies))


def root_positions(mapping: SkeletonMapping, root_world: np.ndarray) -> np.ndarray:
    """Pelvis positions in our axes and metres from the source root joint's positions."""
    return root_world @ mapping.world_to_ours().T * mapping.units_m
