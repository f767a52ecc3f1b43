"""The simulated humanoid: its MuJoCo model and the layout of its joints, read from the MJCF.

Everything that other modules need to know about the character (body order, which hinges
make up each joint, limits, end effectors) is derived here from the model itself, so the
MJCF is the single place where the humanoid is defined.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources

import mujoco
import numpy as np

MJCF_PATH = resources.files("racon.sim") / "assets" / "humanoid.xml"

# qpos = root position (3), root quaternion wxyz (4), then one angle per hinge.
ROOT_QPOS = 7
ROOT_QVEL = 6
END_EFFECTORS = ("head", "right_hand", "left_hand", "right_foot", "left_foot")
FEET = ("right_foot", "left_foot")
# Pairs swapped by left/right mirroring; the names are the same after swapping the prefix.
MIRROR_PREFIXES = ("right_", "left_")


@dataclass(frozen=True)
class JointGroup:
    """The hinges that rotate one body relative to its parent (3 for spherical, 1 for hinge)."""

    body: str
    body_index: int  # index among the humanoid's bodies (0 = pelvis); world is excluded
    names: tuple[str, ...]
    dofs: tuple[int, ...]  # indices into the 28 joint angles
    axes: np.ndarray  # (n, 3) hinge axes in the body frame, in the order of the hinges


@dataclass(frozen=True)
class HumanoidLayout:
    body_names: tuple[str, ...]  # 15 bodies, MuJoCo order, pelvis first
    parents: np.ndarray  # (15,) parent index into body_names, -1 for the pelvis
    joint_names: tuple[str, ...]  # 28 hinges, qpos order after the root
    groups: tuple[JointGroup, ...]  # one per body that has hinges
    lower: np.ndarray  # (28,) joint limits, radians
    upper: np.ndarray
    total_mass: float

    @property
    def num_bodies(self) -> int:
        return len(self.body_names)

    @property
    def num_dofs(self) -> int:
        return len(self.joint_names)

    def body_index(self, name: str) -> int:
        return self.body_names.index(name)

    def body_indices(self, names: tuple[str, ...]) -> np.ndarray:
        return np.array([self.body_names.index(n) for n in names])

    def mirror_permutation(self) -> np.ndarray:
        """Body permutation that swaps left and right."""
        return np.array([self.body_names.index(mirror_name(n)) for n in self.body_names])


def mirror_name(name: str) -> str:
    right, left = MIRROR_PREFIXES
    if name.startswith(right):
        return left + name[len(right) :]
    if name.startswith(left):
        return right + name[len(left) :]
    return name


@cache
def load_model() -> mujoco.MjModel:
    """The humanoid model; cached because compiling the MJCF takes milliseconds."""
    return mujoco.MjModel.from_xml_path(str(MJCF_PATH))


@cache
def layout() -> HumanoidLayout:
    return layout_of(load_model())


def layout_of(model: mujoco.MjModel) -> HumanoidLayout:
    # Body 0 is MuJoCo's world; the humanoid's bodies follow in depth-first order.
    body_names = tuple(model.body(i).name for i in range(1, model.nbody))
    parents = np.array([model.body_parentid[i] - 1 for i in range(1, model.nbody)])
    hinge_ids = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    joint_names = tuple(model.joint(j).name for j in hinge_ids)
    groups = []
    for b, name in enumerate(body_names[1:], start=1):
        ids = [j for j in hinge_ids if model.jnt_bodyid[j] == b + 1]
        if not ids:  # hands are welded to the forearms
            continue
        dofs = tuple(hinge_ids.index(j) for j in ids)
        groups.append(
            JointGroup(
                body=name,
                body_index=b,
                names=tuple(model.joint(j).name for j in ids),
                dofs=dofs,
                axes=np.array([model.jnt_axis[j] for j in ids]),
            )
        )
    ranges = np.array([model.jnt_range[j] for j in hinge_ids])
    return HumanoidLayout(
        body_names=body_names,
        parents=parents,
        joint_names=joint_names,
        groups=tuple(groups),
        lower=ranges[:, 0].copy(),
        upper=ranges[:, 1].copy(),
        total_mass=float(model.body_mass.sum()),
    )


@dataclass(frozen=True)
class Kinematics:
    """Forward kinematics of a qpos sequence."""

    body_pos: np.ndarray  # (T, 15, 3) world positions of the body frames
    body_quat: np.ndarray  # (T, 15, 4) world orientations, wxyz
    lowest_point: np.ndarray  # (T, 15) height of each body's lowest geometry point


def forward_kinematics(qpos: np.ndarray, model: mujoco.MjModel | None = None) -> Kinematics:
    """Body poses and lowest geometry points for every frame of ``qpos`` (T, 35)."""
    model = model or load_model()
    data = mujoco.MjData(model)
    frames = qpos.shape[0]
    body_pos = np.empty((frames, model.nbody, 3))
    body_quat = np.empty((frames, model.nbody, 4))
    geom_z = np.empty((frames, model.ngeom))
    geom_up = np.empty((frames, model.ngeom, 3))
    # Only mj_kinematics and array copies run per frame: a database is derived by the
    # controller while it serves (a database added at run time), and every Python
    # operation here holds the interpreter lock that the simulation step needs too.
    for t in range(frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        body_pos[t] = data.xpos
        body_quat[t] = data.xquat
        geom_z[t] = data.geom_xpos[:, 2]
        geom_up[t] = data.geom_xmat[:, 6:9]
    geom_low = geom_lowest_points(model.geom_type, model.geom_size, geom_z, geom_up)
    nb = model.nbody - 1
    lowest = np.full((frames, nb), np.inf)
    for g in range(model.ngeom):
        b = model.geom_bodyid[g] - 1
        if b >= 0:
            lowest[:, b] = np.minimum(lowest[:, b], geom_low[:, g])
    return Kinematics(body_pos=body_pos[:, 1:], body_quat=body_quat[:, 1:], lowest_point=lowest)


def geom_lowest_points(
    geom_type: np.ndarray, geom_size: np.ndarray, z: np.ndarray, up: np.ndarray
) -> np.ndarray:
    """(..., G) lowest world height of each geom; +inf for the floor plane (and any type
    not in the humanoid).

    ``z`` (..., G) is each geom's centre height, ``up`` (..., G, 3) the world z axis in the
    geom's frame (the last row of its rotation matrix), ``geom_size`` (G, 3) MuJoCo's sizes.
    A sphere reaches radius below its centre; a capsule (axis along local z, half length
    ``size[1]``) its half length times the axis' vertical part, plus the radius; a box
    (half extents ``size``) the sum over its axes of half extent times that axis' vertical
    part, which is its lowest corner.
    """
    size = np.asarray(geom_size)
    low = np.full(z.shape, np.inf)
    sphere = geom_type == mujoco.mjtGeom.mjGEOM_SPHERE
    capsule = geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
    box = geom_type == mujoco.mjtGeom.mjGEOM_BOX
    low[..., sphere] = z[..., sphere] - size[sphere, 0]
    low[..., capsule] = (
        z[..., capsule] - np.abs(up[..., capsule, 2]) * size[capsule, 1] - size[capsule, 0]
    )
    low[..., box] = z[..., box] - (np.abs(up[..., box, :]) * size[box]).sum(axis=-1)
    return low
