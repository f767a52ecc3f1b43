"""The humanoid's geometry for renderers, exported from the compiled MJCF (one source).

:func:`export_model` reads MuJoCo's compiled model (``racon.sim.humanoid.load_model``):
the body tree with each body's offset from its parent, the joints in qpos order and the
collision geoms (sphere, capsule, box, ...) in their body's frame. A renderer rebuilds the
character from it and poses it from a frame's ``qpos`` (root position, root quaternion,
then the 28 joint angles) with :func:`body_poses`, which follows MuJoCo's own forward
kinematics (``mj_kinematics``); the web viewer does the same in TypeScript.

Units: metres and radians; quaternions are w, x, y, z; world +Z is up.
"""

from __future__ import annotations

from functools import cache

import mujoco
import numpy as np

FORMAT = "racon-humanoid-geometry"
VERSION = 1
GEOM_TYPES = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}
JOINT_TYPES = {
    int(mujoco.mjtJoint.mjJNT_FREE): "free",
    int(mujoco.mjtJoint.mjJNT_BALL): "ball",
    int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
    int(mujoco.mjtJoint.mjJNT_HINGE): "hinge",
}


def _floats(values) -> list[float]:
    return [round(float(v), 6) for v in values]


def export_model(model: mujoco.MjModel | None = None) -> dict:
    """Bodies (world excluded, MuJoCo order), their joints and geoms, as plain JSON values.

    ``size`` keeps MuJoCo's meaning per type: sphere (r), capsule and cylinder (r, half
    length along the geom's z), box (half extents), ellipsoid (semi-axes).
    """
    if model is None:
        from racon.sim.humanoid import load_model

        model = load_model()
    bodies = []
    for b in range(1, model.nbody):
        joints = []
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            joints.append(
                {
                    "name": model.joint(j).name,
                    "type": JOINT_TYPES[int(model.jnt_type[j])],
                    "qpos_index": int(model.jnt_qposadr[j]),
                    "axis": _floats(model.jnt_axis[j]),
                    "pos": _floats(model.jnt_pos[j]),
                }
            )
        geoms = []
        for g in np.flatnonzero(model.geom_bodyid == b):
            kind = GEOM_TYPES.get(int(model.geom_type[g]))
            if kind is None:  # meshes and height fields are not part of this humanoid
                raise ValueError(
                    f"geom {model.geom(g).name}: type {model.geom_type[g]} unsupported"
                )
            geoms.append(
                {
                    "name": model.geom(g).name,
                    "type": kind,
                    "size": _floats(model.geom_size[g]),
                    "pos": _floats(model.geom_pos[g]),
                    "quat": _floats(model.geom_quat[g]),
                    "rgba": _floats(model.geom_rgba[g]),
                }
            )
        bodies.append(
            {
                "name": model.body(b).name,
                "parent": int(model.body_parentid[b]) - 1,  # -1: the world
                "pos": _floats(model.body_pos[b]),
                "quat": _floats(model.body_quat[b]),
                "joints": joints,
                "geoms": geoms,
            }
        )
    hinge_names = [
        model.joint(j).name
        for j in range(model.njnt)
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE
    ]
    return {
        "format": FORMAT,
        "version": VERSION,
        "model": model.names[: model.names.index(b"\0")].decode(),
        "nq": int(model.nq),
        "bodies": bodies,
        "body_names": [b["name"] for b in bodies],
        "joint_names": hinge_names,
        "timestep_s": float(model.opt.timestep),
    }


@cache
def model_json() -> dict:
    """The exported humanoid (cached: the MJCF does not change while a process runs)."""
    return export_model()


# --- forward kinematics on the exported description (what the viewer implements) -----------


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    w, u = q[0], q[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def body_poses(spec: dict, qpos) -> tuple[np.ndarray, np.ndarray]:
    """World positions (B, 3) and orientations (B, 4, wxyz) of the bodies for one ``qpos``.

    The rule of ``mj_kinematics``: a body starts at its parent's frame moved by its offset
    (``pos``, ``quat``); a free joint replaces that with the qpos pose; each hinge then turns
    the body about its axis through the joint's anchor, in the order the joints are listed.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    n = len(spec["bodies"])
    xpos, xquat = np.zeros((n, 3)), np.zeros((n, 4))
    for i, body in enumerate(spec["bodies"]):
        if body["parent"] < 0:
            ppos, pquat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        else:
            ppos, pquat = xpos[body["parent"]], xquat[body["parent"]]
        pos = ppos + _rotate(pquat, np.array(body["pos"]))
        quat = _qmul(pquat, np.array(body["quat"]))
        for joint in body["joints"]:
            k = joint["qpos_index"]
            if joint["type"] == "free":
                pos = qpos[k : k + 3].copy()
                quat = qpos[k + 3 : k + 7] / np.linalg.norm(qpos[k + 3 : k + 7])
            elif joint["type"] == "hinge":
                anchor = pos + _rotate(quat, np.array(joint["pos"]))
                half = 0.5 * qpos[k]
                turn = np.concatenate([[np.cos(half)], np.sin(half) * np.array(joint["axis"])])
                quat = _qmul(quat, turn)
                pos = anchor - _rotate(quat, np.array(joint["pos"]))
            else:
                raise ValueError(f"joint {joint['name']}: {joint['type']} joints are not rendered")
        xpos[i], xquat[i] = pos, quat / np.linalg.norm(quat)
    return xpos, xquat
