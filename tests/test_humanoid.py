"""The simulated humanoid: structure, standing with PD control, stability, kinematics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from racon.database import registry
from racon.database.summary import clip_speeds
from racon.sim.balance import support_margin
from racon.sim.humanoid import FEET, forward_kinematics, geom_lowest_points, layout, load_model

CONTROL_HZ = 30
BODIES = (
    "pelvis", "torso", "head", "right_upper_arm", "right_lower_arm", "right_hand",
    "left_upper_arm", "left_lower_arm", "left_hand", "right_thigh", "right_shin", "right_foot",
    "left_thigh", "left_shin", "left_foot",
)  # fmt: skip


def test_structure_matches_deepmimic_humanoid():
    model = load_model()
    lay = layout()
    assert lay.body_names == BODIES
    assert model.nu == lay.num_dofs == 28
    assert model.nq == 35 and model.nv == 34
    assert lay.total_mass == pytest.approx(45.0)
    spherical = [g.body for g in lay.groups if len(g.dofs) == 3]
    hinges = [g.body for g in lay.groups if len(g.dofs) == 1]
    assert len(spherical) == 8 and sorted(hinges) == [
        "left_lower_arm",
        "left_shin",
        "right_lower_arm",
        "right_shin",
    ]
    assert np.all(lay.lower < lay.upper)
    # Every actuator is a PD servo on its own hinge with a torque limit.
    assert np.all(model.actuator_forcelimited) and np.all(model.actuator_forcerange[:, 1] > 0)
    assert np.all(model.dof_damping[6:] > 0)


def _statically_standing_frame():
    """A mocap frame of someone standing still, both feet flat, the centre of mass well
    inside the feet. Not every standing frame qualifies: people balance actively, and a
    frame with the weight over one foot's edge cannot be held by fixed PD targets."""
    db = registry.load("locomotion")
    model = load_model()
    data = mujoco.MjData(model)
    best, best_margin = None, 0.0
    for clip in np.argsort(clip_speeds(db))[:200]:
        q = db.qpos[db.clip_start[clip]].astype(np.float64)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        margin = support_margin(model, data)
        if margin > best_margin:
            best, best_margin = q, margin
    assert best is not None and best_margin > 0.03, (
        "no statically stable standing frame in locomotion"
    )
    return best


def test_holds_a_standing_pose_from_mocap_for_two_seconds():
    model = load_model()
    data = mujoco.MjData(model)
    q = _statically_standing_frame()
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    steps = int(2.0 / model.opt.timestep)
    heights = []
    for _ in range(steps):
        data.ctrl[:] = q[7:]
        mujoco.mj_step(model, data)
        heights.append(data.qpos[2])
    assert min(heights) > q[2] - 0.1, "the pelvis sank: the character fell or collapsed"
    up = data.xmat[1].reshape(3, 3)[:, 2]
    assert up[2] > np.cos(np.radians(20)), "the pelvis tipped over"


def test_random_actions_for_ten_seconds_stay_finite():
    model = load_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    lay = layout()
    substeps = round(1.0 / (CONTROL_HZ * model.opt.timestep))
    for _ in range(10 * CONTROL_HZ):
        data.ctrl[:] = rng.uniform(lay.lower, lay.upper)
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    assert np.all(np.abs(data.qvel) < 1e3)


def test_forward_kinematics_of_mocap_puts_feet_on_the_floor():
    db = registry.load("locomotion")
    walk = next(
        i for i, m in enumerate(db.manifest["motions"]) if m["name"].startswith("cmu_02_01")
    )
    start, length = db.motion_start[walk], db.motion_length[walk]
    kin = forward_kinematics(db.qpos[start : start + length].astype(np.float64))
    feet = kin.lowest_point[:, layout().body_indices(FEET)]
    # While walking one foot is always down: the lower foot touches the floor.
    assert np.median(np.abs(feet.min(axis=1))) < 0.02
    assert np.all(feet.min(axis=1) > -0.05)


def test_geom_lowest_points_match_the_lowest_corner_or_cap_of_each_geom():
    # Random poses, tilted and upside down included; the oracle places every box corner
    # and both capsule cap centres in the world and takes the lowest.
    model = load_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    for _ in range(20):
        data.qpos[:] = 0.0
        data.qpos[2] = 1.0
        data.qpos[3:7] = rng.normal(size=4)
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
        data.qpos[7:] = rng.uniform(-1.0, 1.0, size=model.nq - 7)
        mujoco.mj_kinematics(model, data)
        low = geom_lowest_points(
            model.geom_type, model.geom_size, data.geom_xpos[:, 2], data.geom_xmat[:, 6:9]
        )
        for g in range(model.ngeom):
            centre, rot, size = (
                data.geom_xpos[g],
                data.geom_xmat[g].reshape(3, 3),
                model.geom_size[g],
            )
            kind = model.geom_type[g]
            if kind == mujoco.mjtGeom.mjGEOM_BOX:
                signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
                expected = (centre + (signs * size) @ rot.T)[:, 2].min()
            elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                caps = centre + np.outer([-1, 1], rot[:, 2] * size[1])
                expected = caps[:, 2].min() - size[0]
            elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                expected = centre[2] - size[0]
            else:
                expected = np.inf
            assert low[g] == pytest.approx(expected, abs=1e-12), (g, kind)
