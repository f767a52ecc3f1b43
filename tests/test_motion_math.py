"""Pure maths of the motion representation: joint angles, mirroring, quaternions, features."""

from __future__ import annotations

import numpy as np
import pytest

from racon.database.features import LOCOMOTION_V1, clip_keys
from racon.motion import quat
from racon.motion.joint_angles import angles_to_local_quats, local_quats_to_angles
from racon.motion.mirror import mirror_qpos
from racon.motion.motion import motion_from_qpos
from racon.motion.pipeline import MAX_LIMIT_EXCESS_DEG, glitch_free_segments
from racon.motion.pose import PoseSequence
from racon.sim.humanoid import forward_kinematics, layout

RNG = np.random.default_rng(3)


def _random_angles(n: int) -> np.ndarray:
    lay = layout()
    margin = 0.05
    return RNG.uniform(lay.lower + margin, lay.upper - margin, size=(n, lay.num_dofs))


def test_angles_round_trip_through_local_rotations():
    angles = _random_angles(200)
    back = local_quats_to_angles(angles_to_local_quats(angles, layout()), layout())
    np.testing.assert_allclose(back.values, angles, atol=1e-6)
    assert back.clamped_fraction == 0.0


def test_angles_outside_limits_are_clamped_and_counted():
    lay = layout()
    angles = _random_angles(10)
    knee = lay.joint_names.index("right_knee")
    angles[:, knee] = -0.3  # knees do not bend backwards
    result = local_quats_to_angles(angles_to_local_quats(angles, lay), lay)
    assert np.all(result.values[:, knee] == lay.lower[knee])
    assert result.clamped_fraction == pytest.approx(1 / lay.num_dofs)
    assert np.degrees(result.worst_excess_rad) == pytest.approx(np.degrees(0.3), abs=1e-4)


def _qpos(n: int) -> np.ndarray:
    yaw = RNG.uniform(-np.pi, np.pi, n)
    root_q = quat.from_yaw(yaw)
    root_p = np.column_stack([RNG.normal(size=(n, 2)), np.full(n, 0.9)])
    return np.concatenate([root_p, root_q, _random_angles(n)], axis=1)


def test_mirroring_reflects_every_body_through_the_sagittal_plane():
    qpos = _qpos(20)
    kin = forward_kinematics(qpos)
    kin_m = forward_kinematics(mirror_qpos(qpos))
    perm = layout().mirror_permutation()
    reflected = kin.body_pos * np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(kin_m.body_pos[:, perm], reflected, atol=1e-9)


def test_mirroring_twice_is_the_identity():
    qpos = _qpos(5)
    np.testing.assert_allclose(mirror_qpos(mirror_qpos(qpos)), qpos)


def test_slerp_hits_endpoints_and_midpoint():
    a = quat.from_yaw(np.array([0.0]))
    b = quat.from_yaw(np.array([1.0]))
    for t, expected in ((0.0, 0.0), (0.5, 0.5), (1.0, 1.0)):
        q = quat.slerp(a, b, np.array([[t]]))
        assert quat.yaw(q)[0] == pytest.approx(expected)


def test_feature_layout_asserts_its_width():
    assert LOCOMOTION_V1.width == 24
    with pytest.raises(ValueError, match=r"locomotion-v1.*width 24"):
        LOCOMOTION_V1.check(np.zeros((3, 23)))


def test_keys_of_a_synthetic_left_turn():
    """A character sliding forward at 1 m/s while turning left: keys in its own frame."""
    frames, fps = 15, 30.0
    t = np.arange(frames) / fps
    yaw = 0.7 + 0.5 * t  # starts facing 0.7 rad, turns left
    qpos = np.zeros((frames, 35))
    heading = np.column_stack([np.cos(yaw), np.sin(yaw)])
    qpos[:, :2] = np.cumsum(heading / fps, axis=0)
    qpos[:, 2] = 0.9
    qpos[:, 3:7] = quat.from_yaw(yaw)
    motion = motion_from_qpos("turn", qpos, fps, {})
    key = clip_keys(
        qpos, motion.qvel.astype(float), motion.body_pos.astype(float), np.array([0]), frames, fps
    )[0]
    sl = LOCOMOTION_V1.slices()
    assert key[sl["root_vel_first"]][0] == pytest.approx(1.0, abs=0.05)
    assert abs(key[sl["root_vel_first"]][1]) < 0.05
    assert key[sl["heading_change"]][0] == pytest.approx(0.5 * t[-1], abs=1e-4)
    assert key[sl["clip_avg_vel"]][1] > 0  # the path bends to the left
    np.testing.assert_allclose(key[sl["root_up"]], [0, 0, 1], atol=1e-6)


def test_rotate_z_is_the_rotation_by_the_yaw_quaternion():
    from racon.motion import quat

    rng = np.random.default_rng(1)
    angle = rng.uniform(-np.pi, np.pi, size=(6, 1))
    v = rng.normal(size=(6, 4, 3))
    np.testing.assert_allclose(
        quat.rotate_z(angle, v), quat.rotate(quat.from_yaw(angle), v), atol=1e-12
    )
    np.testing.assert_allclose(
        quat.rotate_z(np.pi / 2, np.array([1.0, 0.0, 2.0])), [0, 1, 2], atol=1e-12
    )


def test_poses_far_beyond_a_joint_limit_are_cut_like_glitches():
    """A foot turned slowly from 0° to 150° about the ankle's x hinge (limit 45°): the frames
    more than 45° past the limit (beyond 90°) are cut, those before are kept, and a turn
    this slow is no glitch."""
    lay = layout()
    frames = 61
    angle = np.radians(np.linspace(0.0, 150.0, frames))  # 2.5° per frame at 30 fps
    local = np.zeros((frames, lay.num_bodies, 4))
    local[..., 0] = 1.0
    foot = lay.body_index("left_foot")
    local[:, foot] = np.stack([np.cos(angle / 2), np.sin(angle / 2), 0 * angle, 0 * angle], -1)
    pose = PoseSequence(
        name="turning_foot",
        source="synthetic",
        source_format="test",
        times=np.arange(frames) / 30.0,
        root_pos=np.tile([0.0, 0.0, 0.9], (frames, 1)),
        local_quats=local,
    )
    limit = np.degrees(lay.upper[lay.joint_names.index("left_ankle_x")])
    fits = np.degrees(angle) <= limit + MAX_LIMIT_EXCESS_DEG
    assert glitch_free_segments(pose) == [(0, int(fits.sum()))]
    assert 0 < fits.sum() < frames  # both kinds of frame are present
