"""The batched RACon environment and its pure reward and observation functions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from racon.database import registry
from racon.database.features import FIXED_RETRIEVAL_WEIGHTS, weight_vector
from racon.env import rewards
from racon.env.racon_env import EnvConfig, RaconEnv
from racon.retrieval.retriever import LocalRetriever


def test_goal_distance_hand_cases():
    g = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [2.0, 0.0]])
    v = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.0], [-2.0, 0.0]])
    d = rewards.goal_distance(v, g)
    np.testing.assert_allclose(d, [0.0, 1.0, 0.5, 2.0], atol=1e-9)
    assert rewards.goal(v, g)[0] == pytest.approx(1.0)


def test_prior_reward_is_eq5():
    np.testing.assert_allclose(
        rewards.prior(np.array([0.0, 0.5, 1.0]), alpha=2.0),
        [0.0, -2.0 * np.log(0.5), -2.0 * np.log(1e-4)],
    )


def test_the_root_velocity_term_compares_speeds_in_each_ones_heading_frame():
    from racon.sim.humanoid import layout

    n, nb = 3, layout().num_bodies
    qpos, ref_qpos = np.zeros((n, 35)), np.zeros((n, 35))
    qpos[:, 2] = ref_qpos[:, 2] = 0.9
    ref_qpos[:, 3] = 1.0  # the reference faces +x
    # Character 0 faces +y and runs along +y; 1 and 2 face +x. The reference runs 3 m/s.
    qpos[0, 3], qpos[0, 6] = np.cos(np.pi / 4), np.sin(np.pi / 4)
    qpos[1:, 3] = 1.0
    qvel, ref_qvel = np.zeros((n, 34)), np.zeros((n, 34))
    ref_qvel[:, 0] = 3.0
    qvel[0, 1], qvel[1, 0], qvel[2, 0] = 3.0, 2.0, -3.0
    body = np.zeros((n, nb, 3))
    scales = dict.fromkeys(EnvConfig().ref_scales, 1.0) | {"vel": 0.5}
    terms = rewards.reference_terms(qpos, qvel, body, ref_qpos, ref_qvel, body, scales)
    # As fast ahead as its reference whatever the heading; 1 m/s slower; running backwards.
    np.testing.assert_allclose(terms["ref_vel"], np.exp(-0.5 * np.array([0.0, 1.0, 36.0])))


def test_the_heading_term_compares_yaws_in_the_world_across_the_wrap():
    from racon.sim.humanoid import layout

    def facing(yaw_rad):
        return np.stack([np.cos(yaw_rad / 2), 0 * yaw_rad, 0 * yaw_rad, np.sin(yaw_rad / 2)], 1)

    n, nb = 3, layout().num_bodies
    qpos, ref_qpos = np.zeros((n, 35)), np.zeros((n, 35))
    qpos[:, 2] = ref_qpos[:, 2] = 0.9
    # Same heading; 30 degrees behind; 170 against -170 degrees (20 apart across the wrap).
    qpos[:, 3:7] = facing(np.radians([40.0, 10.0, 170.0]))
    ref_qpos[:, 3:7] = facing(np.radians([40.0, 40.0, -170.0]))
    qvel = np.zeros((n, 34))
    body = np.zeros((n, nb, 3))
    scales = dict(EnvConfig().ref_scales, heading=2.0)
    terms = rewards.reference_terms(qpos, qvel, body, ref_qpos, qvel, body, scales)
    expected = np.exp(-2.0 * np.radians([0.0, 30.0, 20.0]) ** 2)
    np.testing.assert_allclose(terms["ref_heading"], expected, atol=1e-9)
    # Eq. 2's terms are blind to the heading: all three characters score the same.
    for name in ("ref_height", "ref_rot", "ref_avel", "ref_loc"):
        np.testing.assert_allclose(terms[name], terms[name][0])


def test_ref_scales_a_config_leaves_out_keep_their_defaults_and_unknown_ones_are_refused():
    # A checkpoint written before a scale existed names only the older ones.
    cfg = EnvConfig(ref_scales={"height": 50.0, "rot": 10.0})
    assert cfg.ref_scales == {**EnvConfig().ref_scales, "height": 50.0}
    with pytest.raises(ValueError, match="unknown ref_scales"):
        EnvConfig(ref_scales={"hieght": 50.0})
    for bad in (3.0, {"height": "x"}, {"height": -1.0}):
        with pytest.raises(ValueError, match="ref_scales must map term names"):
            EnvConfig(ref_scales=bad)


def test_heading_frame_and_tilt_match_the_quaternion_definitions():
    # The written-out forms in the hot loop against their definitions: rotate by the
    # inverse heading, and world up rotated by the conjugate of the pelvis rotation.
    from racon.env import observations as obs
    from racon.motion import quat

    rng = np.random.default_rng(0)
    q = rng.normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(64, 5, 3))
    inverse = quat.from_yaw(-quat.yaw(q))[:, None]
    np.testing.assert_allclose(obs.in_heading_frame(q, v), quat.rotate(inverse, v), atol=1e-12)
    up = quat.rotate(quat.conjugate(q), np.broadcast_to([0.0, 0.0, 1.0], (64, 3)))
    np.testing.assert_allclose(obs.local_up(q), up, atol=1e-12)
    # A character turned by 90° sees a world +Y velocity straight ahead.
    turned = quat.from_yaw(np.array([np.pi / 2]))
    np.testing.assert_allclose(
        obs.in_heading_frame(turned, np.array([[0.0, 1.0, 0.3]])), [[1.0, 0.0, 0.3]], atol=1e-12
    )


def test_the_reference_observation_is_the_stitched_reference_seen_from_the_character():
    """The observation composes the stitch's turn with the character's heading: the same
    numbers as stitching the clip frame in world coordinates and looking at it from the
    character's heading frame."""
    from racon.env import observations as obs
    from racon.motion import quat
    from racon.retrieval.stitch import alignment, apply_qpos, apply_qvel

    rng = np.random.default_rng(3)
    n, bodies = 16, 15

    def poses():
        qpos = rng.normal(size=(n, 35))
        qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
        return qpos

    qpos, clip_qpos, clip_first = poses(), poses(), poses()
    clip_qvel, clip_body = rng.normal(size=(n, 34)), rng.normal(size=(n, bodies, 3))
    align = alignment(clip_first[:, :3], clip_first[:, 3:7], qpos[:, :3], qpos[:, 3:7])
    world_qpos = apply_qpos(align, clip_qpos[:, None])[:, 0]
    world_qvel = apply_qvel(align, clip_qvel[:, None])[:, 0]
    world_body = align.points(clip_body, frames_axis=1)
    root_quat = qpos[:, 3:7]
    expected = np.concatenate(
        [
            world_qpos[:, 7:],
            world_qpos[:, 2:3],
            obs.local_up(world_qpos[:, 3:7]),
            obs.in_heading_frame(root_quat, world_body - qpos[:, None, :3]).reshape(n, -1),
            obs.in_heading_frame(root_quat, world_qvel[:, :3]),
        ],
        axis=1,
    )
    observed = obs.reference(
        qpos, clip_qpos, clip_qvel, clip_body, quat.yaw(align.rotation), align.source, align.target
    )
    assert observed.shape == (n, obs.REFERENCE_DIM)
    np.testing.assert_allclose(observed, expected, atol=1e-12)


@pytest.fixture(scope="module")
def env():
    dbs = {n: registry.load(n) for n in ("locomotion", "cartwheel")}
    retriever = LocalRetriever()
    for name, db in dbs.items():
        retriever.register(name, db)
    e = RaconEnv(EnvConfig(num_envs=8, threads=1), dbs, retriever, seed=3)
    yield e
    e.close()


def test_reset_starts_on_the_reference(env):
    """Reference state initialisation: the character starts exactly on its reference."""
    ref_qpos, _, ref_body = env.reference_state(0)
    np.testing.assert_allclose(env.sim.qpos, ref_qpos, atol=1e-5)
    np.testing.assert_allclose(env.sim.body_pos, ref_body, atol=1e-4)


def test_speed_balanced_probabilities_give_every_band_the_same_share():
    from racon.env.spawn import speed_balanced_probs, start_candidates

    speed = np.array([0.1, 0.2, 0.3, 2.6, 5.0, 4.0])  # bands 0, 0, 0, 5, top, top
    p = speed_balanced_probs(speed)
    np.testing.assert_allclose(p, [1 / 9, 1 / 9, 1 / 9, 1 / 3, 1 / 6, 1 / 6])
    # A clip of 6 frames offers its first 3 as starts.
    np.testing.assert_array_equal(start_candidates(np.array([0, 10]), 6), [0, 1, 2, 10, 11, 12])


def test_speed_balanced_starts_spread_over_speed_bands():
    """Uniform starts are mostly walking; balanced ones put as many starts above 3 m/s as
    between 1 and 1.5 m/s, and each still starts on its reference."""
    db = registry.load("locomotion")
    retriever = LocalRetriever()
    retriever.register("locomotion", db)
    bands = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, np.inf]
    shares = {}
    for balanced in (False, True):
        cfg = EnvConfig(
            num_envs=800,
            threads=1,
            databases=("locomotion",),
            database_probs=(1.0,),
            spawn_speed_balanced=balanced,
        )
        e = RaconEnv(cfg, {"locomotion": db}, retriever, seed=5)
        try:
            speed = np.linalg.norm(e.table.qvel[e.ref_frame, :2], axis=1)
            shares[balanced] = np.histogram(speed, bins=bands)[0] / e.n
            ref_qpos = e.reference_state(0)[0]
            np.testing.assert_allclose(e.sim.qpos, ref_qpos, atol=1e-5)
        finally:
            e.close()
    assert shares[False][2] > 0.3 and shares[False][6:].sum() < 0.15
    assert np.all(np.abs(shares[True] - 1 / 8) < 0.05), shares[True]


def test_matching_clips_draw_among_the_nearest_start_velocities():
    from racon.env.spawn import matching_clips

    # Clips 0-3 start still, 4-7 walk forward at 1.5 m/s, 8 sidesteps, 9 runs at 4 m/s.
    start = np.array([[0, 0]] * 4 + [[1.5, 0]] * 4 + [[0, 1.5], [4, 0]], dtype=float)
    rng = np.random.default_rng(0)
    walk = matching_clips(start, np.tile([1.4, 0.0], (200, 1)), rng, count=4)
    assert set(walk.tolist()) == {4, 5, 6, 7}  # every one of the four nearest, nothing else
    np.testing.assert_array_equal(matching_clips(start, np.array([[5.0, 0.0]]), rng, 1), [9])
    # More clips asked for than there are: any of them.
    assert matching_clips(start, np.array([[0.0, 0.0]]), rng, count=50).shape == (1,)


@pytest.mark.parametrize("speed", [0.5, 1.5, 3.0])
def test_matched_starts_move_as_the_goal_asks(speed):
    """A matched start is a clip's first frame that moves forward at about the goal's speed,
    where a random clip's moves at anything from standing to sprinting."""
    from racon.env.observations import in_heading_frame
    from racon.env.racon_env import FrameTable

    table = FrameTable([registry.load("locomotion")])
    goal = np.tile([speed, 0.0], (64, 1))
    frames = table.matched_starts(0, goal, np.random.default_rng(1))
    assert set(frames.tolist()) <= set(table.clip_start(0, np.arange(table.dbs[0].num_clips)))
    local = in_heading_frame(table.qpos[frames, 3:7], table.qvel[frames, :3])[:, :2]
    assert np.abs(local - goal).max() < 0.3, local
    assert len(set(frames.tolist())) > 1  # not always the same clip


def test_pd_targets_sit_on_the_weighted_reference(env):
    """Residual targets sit on the reference's next pose times ``pd_reference_weight``: on
    the pose itself by default, on the zero pose at 0, halfway at 0.5; the observation still
    carries the reference at every weight."""
    from racon.sim.humanoid import ROOT_QPOS, layout

    actions = np.full((env.n, env.sim.nu), 0.1)
    ref_next = env.table.qpos[env.ref_frame + 1, ROOT_QPOS:]
    lay = layout()
    observed = env.control_observation()
    saved = env.cfg
    try:
        for weight in (1.0, 0.5, 0.0):
            env.cfg = dataclasses.replace(saved, pd_reference_weight=weight)
            np.testing.assert_allclose(
                env.pd_targets(actions), np.clip(weight * ref_next + 0.05, lay.lower, lay.upper)
            )
            np.testing.assert_array_equal(env.control_observation(), observed)
    finally:
        env.cfg = saved
    assert np.abs(ref_next).max() > 0.1  # the weights above gave different targets


def test_a_database_can_have_its_own_pd_reference_weight(env):
    """With pd_reference_weight_by_database naming cartwheel, the targets of characters
    following a cartwheel reference sit on its pose and the others' halfway, whatever
    database their goal names."""
    from racon.sim.humanoid import ROOT_QPOS, layout

    lay = layout()
    saved, saved_db, saved_frame = env.cfg, env.db_index.copy(), env.ref_frame.copy()
    try:
        env.cfg = dataclasses.replace(
            saved, pd_reference_weight=0.5, pd_reference_weight_by_database={"cartwheel": 1.0}
        )
        for databases in ([0, 1] * 4, [1, 0] * 4):
            # References 20 frames into each database; the goals name the other one.
            env.ref_frame[:] = env.table.offsets[databases] + 20
            env.db_index[:] = 1 - np.array(databases)
            ref_next = env.table.qpos[env.ref_frame + 1, ROOT_QPOS:]
            weight = np.where(np.array(databases) == 1, 1.0, 0.5)[:, None]
            np.testing.assert_allclose(
                env.pd_targets(np.zeros((env.n, env.sim.nu))),
                np.clip(weight * ref_next, lay.lower, lay.upper),
            )
            some = np.array([0, 3, 5])  # serving asks for the characters with a session
            np.testing.assert_allclose(
                env.pd_targets(np.zeros((3, env.sim.nu)), some),
                np.clip(weight[some] * ref_next[some], lay.lower, lay.upper),
            )
    finally:
        env.cfg, env.db_index[:], env.ref_frame[:] = saved, saved_db, saved_frame
    assert np.abs(ref_next).max() > 0.1  # the two weights gave different targets


def test_some_characters_alone_are_observed_driven_and_stepped_as_in_the_whole_batch(env):
    """Serving computes observations, PD targets and physics for the characters with a
    session only: each is those characters' rows of the whole batch's, bit for bit, and
    the characters left out are not stepped."""
    sim, some = env.sim, np.array([1, 4, 6])
    rest = np.setdiff1d(np.arange(env.n), some)
    np.testing.assert_array_equal(env.query(some), env.query()[some])
    np.testing.assert_array_equal(
        env.retrieval_observation(some), env.retrieval_observation()[some]
    )
    np.testing.assert_array_equal(env.control_observation(some), env.control_observation()[some])
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (env.n, sim.nu))
    targets = env.pd_targets(actions)
    np.testing.assert_array_equal(env.pd_targets(actions[some], some), targets[some])
    before, body_before = sim.state.copy(), sim.body_pos.copy()
    try:
        sim.step(targets)
        whole, whole_body = sim.state.copy(), sim.body_pos.copy()
        sim.state[:] = before
        sim.update_kinematics()
        sim.step(targets[some], some)
        np.testing.assert_array_equal(sim.state[some], whole[some])
        np.testing.assert_array_equal(sim.body_pos[some], whole_body[some])
        np.testing.assert_array_equal(sim.state[rest], before[rest])
        np.testing.assert_array_equal(sim.body_pos[rest], body_before[rest])
        assert not np.array_equal(whole[some], before[some])  # the step moved them
        sim.step(targets[:0], np.array([], dtype=int))  # nobody to step: nothing changes
        np.testing.assert_array_equal(sim.state[rest], before[rest])
    finally:
        sim.state[:] = before
        sim.update_kinematics()


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"pd_reference_weight": 1.5}, "pd_reference_weight: .* within \\[0, 1\\], not 1.5"),
        ({"pd_reference_weight_by_database": {"cartwheel": -0.1}}, "cartwheel: .* not -0.1"),
        ({"pd_reference_weight_by_database": {"cartwheel": "1"}}, "must be a number"),
        ({"pd_reference_weight_by_database": [1.0]}, "must map database names"),
        ({"max_ref_tilt_gap_deg_by_database": {"cartwheel": 0}}, "between 0 and 180"),
        ({"max_ref_tilt_gap_deg_by_database": {"cartwheel": "60"}}, "between 0 and 180"),
        ({"max_ref_tilt_gap_deg_by_database": [60]}, "must map database names"),
    ],
)
def test_a_bad_pd_reference_weight_is_refused(settings, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**settings)


def test_the_tilt_gap_ignores_heading():
    from racon.env.observations import tilt_gap_deg
    from racon.motion import quat

    def rot(yaw, roll):  # wxyz: heading about z, then a roll about the pelvis's x axis
        q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        q_roll = np.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])
        return quat.multiply(q_yaw, q_roll)

    a = np.stack([rot(0.0, 0.0), rot(1.0, 0.0), rot(2.0, np.pi / 4), rot(0.0, np.pi)])
    b = np.stack([rot(0.0, np.pi / 2), rot(-2.0, 0.0), rot(-1.0, np.pi / 4), rot(0.0, 0.0)])
    np.testing.assert_allclose(tilt_gap_deg(a, b), [90.0, 0.0, 0.0, 180.0], atol=1e-6)


def test_leaving_the_reference_ends_episodes_of_the_databases_named(env):
    """With max_ref_tilt_gap_deg_by_database naming cartwheel, the episodes of characters
    following its references end when their pelvis tilts further from the reference's than
    allowed: terminal like a fall, counted apart from falls; characters following
    locomotion's references are not held to it."""
    saved, saved_db = env.cfg, env.db_index.copy()
    try:
        env.cfg = dataclasses.replace(saved, max_ref_tilt_gap_deg_by_database={"cartwheel": 30.0})
        env.db_index[:] = [0, 1] * 4
        env.ref_frame[:] = env.table.offsets[[0, 1] * 4] + 20
        upright = np.tile([0.0, 0.0, 0.9, 1.0, 0.0, 0.0, 0.0], (8, 1))
        rolled = upright.copy()
        rolled[:, 3:7] = [np.cos(np.pi / 8), np.sin(np.pi / 8), 0.0, 0.0]  # 45 degrees
        np.testing.assert_array_equal(env._left_reference(upright, rolled), [False, True] * 4)
        assert not env._left_reference(upright, upright).any()
        # A limit no step can keep: every cartwheel character leaves its reference at once.
        env.cfg = dataclasses.replace(saved, max_ref_tilt_gap_deg_by_database={"cartwheel": 1e-6})
        env.reset(np.arange(8))
        env.db_index[:] = [0, 1] * 4
        env.retrieve(None, None)
        res = env.step(np.zeros((8, 28)))
        np.testing.assert_array_equal(res.left_reference, [False, True] * 4)
        assert not (res.fell[1::2] | res.timeout[1::2]).any()
        np.testing.assert_array_equal(res.terminal, res.fell | res.left_reference)
        assert res.done[1::2].all()
        env.cfg = saved
        env.reset(np.arange(8))
        env.retrieve(None, None)
        assert not env.step(np.zeros((8, 28))).left_reference.any()  # off by default
    finally:
        env.cfg, env.db_index[:] = saved, saved_db
        env.reset(np.arange(8))


def test_one_step_shapes_terms_and_reasons(env):
    obs_r = env.retrieval_observation()
    assert obs_r.shape == (8, 135) and np.all(np.isfinite(obs_r))
    env.retrieve(np.zeros((8, 24)), np.ones(8))
    assert env.retrieved.all()
    # Stitching: each new reference starts at the character's root, with its heading.
    ref_qpos, _, _ = env.reference_state(0)
    np.testing.assert_allclose(ref_qpos[:, :2], env.sim.qpos[:, :2], atol=1e-6)
    obs_c = env.control_observation()
    assert obs_c.shape == (8, 190)
    result = env.step(np.zeros((8, 28)))
    for name in ("goal", "goal_retrieved", "ref_height", "ref_rot", "ref_avel", "ref_loc"):
        assert result.terms[name].shape == (8,)
        assert np.all((result.terms[name] >= 0) & (result.terms[name] <= 1))
    assert result.disc_fake.shape == (8, 3, 53)
    assert not np.any(result.fell & result.timeout)


def test_the_reference_preview_adds_blocks_held_at_the_motions_last_frame(env):
    """Each previewed frame appends the reference observation of that frame ahead, clamped
    at the motion's end; the first 190 columns stay the paper's observation."""
    from racon.env import observations as obs
    from racon.rl.checkpoint import ENV_FIELDS

    assert "reference_preview_frames" in ENV_FIELDS  # a loaded policy brings its preview
    env.reset(np.arange(8))
    env.retrieve(None, None)
    plain = env.control_observation()
    saved = env.cfg
    try:
        env.cfg = dataclasses.replace(saved, reference_preview_frames=[5, 30])
        wide = env.control_observation()
        assert wide.shape == (8, obs.control_obs_dim((5, 30))) == (8, 350)
        np.testing.assert_array_equal(wide[:, :190], plain)
        # Character 0's clip ends 4 frames ahead: both previews show its last frame.
        end = env.ref_frame[0] + 4
        saved_end = env.table.motion_end.copy()
        env.table.motion_end[end - 4 : end] = end
        try:
            wide = env.control_observation()
        finally:
            env.table.motion_end[:] = saved_end
        qpos, a = env.sim.qpos[:1], env._alignment(np.array([0]))
        t, last = env.table, np.array([end - 1])
        at_end = obs.reference(
            qpos, t.qpos[last], t.qvel[last], t.body_pos[last], a.delta_yaw, a.source, a.target
        )
        np.testing.assert_allclose(wide[0, 190:270], at_end[0], atol=1e-5)
        np.testing.assert_allclose(wide[0, 270:], at_end[0], atol=1e-5)
        assert not np.allclose(wide[0, 110:190], at_end[0], atol=1e-3)  # +1 is not the end
        blind = {"reference_in_control": False, "reference_preview_frames": [5]}
        env.cfg = dataclasses.replace(saved, **blind)
        assert not env.control_observation()[:, 110:].any()  # blind, at the same width
        assert env.control_observation().shape == (8, 270)
    finally:
        env.cfg = saved
        env.reset(np.arange(8))


@pytest.mark.parametrize("bad", [[1], [10, 5], [5, 5], "5", [True], [31], [2.5]])
def test_a_bad_reference_preview_is_refused(bad):
    with pytest.raises(ValueError, match="reference_preview_frames"):
        EnvConfig(reference_preview_frames=bad)


def test_the_torque_limit_scale_scales_each_sims_own_limits():
    """Each sim scales a copy of the humanoid (load_model's is shared), and the stronger
    springs move a character further under the same saturating targets."""
    from racon.rl.checkpoint import ENV_FIELDS
    from racon.sim.batch import BatchSim, SimConfig
    from racon.sim.humanoid import load_model

    assert "torque_limit_scale" in ENV_FIELDS  # a loaded policy brings its limits
    own = load_model().actuator_forcerange.copy()
    plain = BatchSim(SimConfig(num_envs=1, threads=1))
    strong = BatchSim(SimConfig(num_envs=1, threads=1, torque_limit_scale=2.0))
    try:
        np.testing.assert_allclose(strong.model.actuator_forcerange, own * 2.0)
        np.testing.assert_array_equal(plain.model.actuator_forcerange, own)
        np.testing.assert_array_equal(load_model().actuator_forcerange, own)
        targets = np.full((1, plain.nu), 1.5)  # far from the pose: every spring at its limit
        for sim in (plain, strong):
            sim.reset(np.arange(1), load_model().qpos0[None], np.zeros((1, sim.nv)))
            sim.step(targets)
        assert np.abs(strong.qpos[0, 7:] - plain.qpos[0, 7:]).max() > 1e-3
        strong.set_torque_limit_scale(1.0)
        np.testing.assert_array_equal(strong.model.actuator_forcerange, own)
    finally:
        plain.close()
        strong.close()


@pytest.mark.parametrize("bad", [0.0, 0.2, 5, "2", True, None])
def test_a_bad_torque_limit_scale_is_refused(bad):
    with pytest.raises(ValueError, match="torque_limit_scale"):
        EnvConfig(torque_limit_scale=bad)


def test_a_query_speed_gain_leads_the_goal_velocity_of_its_databases_queries_alone(env):
    """The goal part of a named database's query asks for the led speed; the character's
    part, the retrieval observation's goal and the other databases' queries are unchanged."""
    from racon.database.features import LOCOMOTION_V1
    from racon.rl.checkpoint import ENV_FIELDS

    assert "query_speed_gain_by_database" in ENV_FIELDS  # a served policy brings its gains
    saved, saved_db = env.cfg, env.db_index.copy()
    try:
        env.reset(np.arange(8))
        env.db_index[:] = [0, 1] * 4  # locomotion, cartwheel, ...
        env.goals.set(np.arange(8), np.zeros(8), np.full(8, 3.0))
        plain_q, plain_r = env.query(), env.retrieval_observation()
        env.cfg = dataclasses.replace(saved, query_speed_gain_by_database={"locomotion": 1.0})
        led_q, led_r = env.query(), env.retrieval_observation()
    finally:
        env.cfg = saved
        env.db_index[:] = saved_db
    goal = LOCOMOTION_V1.slices()["clip_avg_vel"]
    loco = np.arange(8) % 2 == 0
    speed = np.linalg.norm(env.sim.qvel[loco, :2], axis=1)
    led_speed = np.linalg.norm(led_q[loco][:, goal], axis=1)
    ratio = led_speed / np.linalg.norm(plain_q[loco][:, goal], axis=1)
    np.testing.assert_allclose(ratio, np.minimum(3.0 + (3.0 - speed), 4.0) / 3.0, rtol=1e-5)
    assert np.all(ratio > 1.0)  # every character starts slower than 3 m/s
    np.testing.assert_array_equal(led_q[~loco], plain_q[~loco])
    rest = np.ones(led_q.shape[1], dtype=bool)
    rest[goal] = False
    np.testing.assert_array_equal(led_q[:, rest], plain_q[:, rest])
    width = led_r.shape[1] - led_q.shape[1] - 1  # character and goal come before the query
    np.testing.assert_array_equal(led_r[:, :width], plain_r[:, :width])


@pytest.mark.parametrize(
    "bad", [{"locomotion": -0.5}, {"locomotion": 6}, {"a": "1"}, {"a": True}, 1.0]
)
def test_a_bad_query_speed_gain_is_refused(bad):
    with pytest.raises(ValueError, match="query_speed_gain_by_database"):
        EnvConfig(query_speed_gain_by_database=bad)


def test_falls_are_detected_and_reset(env):
    """Pushing the PD targets to their limits makes characters fall; they restart standing."""
    fell = np.zeros(8, dtype=bool)
    for _ in range(90):
        env.retrieve(None, None)
        env.control_observation()
        res = env.step(np.full((8, 28), 3.0))
        fell |= res.fell
        # A character that fell this step restarts on its reference, standing.
        down = np.flatnonzero(res.fell)
        np.testing.assert_allclose(env.sim.qpos[down], env.reference_state(0, down)[0], atol=1e-5)
        assert np.all(env.steps[down] == 0) and np.all(env.sim.qpos[down, 2] > 0.4)
    assert fell.any()


def test_non_finite_actions_are_refused(env):
    env.retrieve(None, None)
    env.control_observation()
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full((8, 28), np.nan))


def test_gymnasium_wrapper_passes_the_checker():
    from gymnasium.utils.env_checker import check_env

    from racon.env.gym_env import RaconGymEnv

    env = RaconGymEnv(episode_s=2.0)
    check_env(env, skip_render_check=True)
    env.reset(seed=1)
    total, steps, done = 0.0, 0, False
    while not done and steps < 100:
        _obs, reward, terminated, truncated, _ = env.step(env.action_space.sample() * 0.0)
        total += reward
        steps += 1
        done = terminated or truncated
    assert done and 0 < total / steps <= 1.0
    env.close()


def test_goals_start_from_the_reference_unless_a_fresh_start_is_drawn():
    from racon.env.goals import GoalConfig, GoalSampler

    ref = np.tile([1.0, 0.0], (200, 1))  # the reference walks +x at 1 m/s
    idx = np.arange(200)
    db = np.zeros(200, dtype=np.int64)
    same = GoalSampler(GoalConfig(), ["locomotion"], np.random.default_rng(0), n=200)
    same.reset(idx, db, ref)
    np.testing.assert_allclose(same.velocity, ref, atol=1e-12)
    fresh = GoalSampler(
        GoalConfig(fresh_start_prob=0.5), ["locomotion"], np.random.default_rng(0), n=200
    )
    fresh.reset(idx, db, ref)
    changed = np.linalg.norm(fresh.velocity - ref, axis=1) > 1e-9
    assert 60 < changed.sum() < 140  # about half, drawn independently per episode


def test_goal_changes_can_switch_the_database_mid_episode():
    from racon.env.goals import GoalConfig, GoalSampler

    sampler = GoalSampler(
        GoalConfig(database_switch_prob=1.0, interval_s=(0.1, 0.1)),
        ["locomotion", "cartwheel"],
        np.random.default_rng(0),
        n=4,
        db_probs=np.array([0.0, 1.0]),  # every redraw lands on cartwheel
    )
    sampler.reset(np.arange(4), np.zeros(4, dtype=np.int64), np.ones((4, 2)))
    assert sampler.advance(0.05).size == 0 and np.all(sampler.db_index == 0)
    changed = sampler.advance(0.06)
    np.testing.assert_array_equal(changed, np.arange(4))
    assert np.all(sampler.db_index == 1)
    # Goals set from outside (a game client, a course) never change by themselves.
    sampler.set(np.arange(4), np.zeros(4), np.ones(4))
    assert sampler.advance(100.0).size == 0 and np.all(sampler.db_index == 1)


def test_the_environment_applies_a_switched_database():
    db = {n: registry.load(n) for n in ("locomotion", "cartwheel")}
    retriever = LocalRetriever()
    for name, d in db.items():
        retriever.register(name, d)
    cfg = EnvConfig(num_envs=64, databases=("locomotion", "cartwheel"), database_probs=(0.5, 0.5))
    cfg.goals.database_switch_prob = 1.0
    cfg.goals.interval_s = (0.05, 0.05)
    env = RaconEnv(cfg, db, retriever, seed=0)
    before = env.db_index.copy()
    for _ in range(2):  # the first goal change falls in the second step
        env.retrieve(None, None)
        result = env.step(np.zeros((64, env.sim.nu)))
    assert not result.done.any()
    # Each redraw is a fair coin here: some characters switched, and to the goals' choice.
    np.testing.assert_array_equal(env.db_index, env.goals.db_index)
    assert 10 < (env.db_index != before).sum() < 54
    env.close()


def test_a_minimum_interval_holds_back_the_retrieval_flag():
    """Asked to retrieve at every step, the learnable retriever retrieves every 4th step
    with min_retrieval_interval 4 (after the forced retrieval of the episode start)."""
    dbs = {"locomotion": registry.load("locomotion")}
    retriever = LocalRetriever()
    retriever.register("locomotion", dbs["locomotion"])
    cfg = EnvConfig(num_envs=3, databases=("locomotion",), database_probs=(1.0,), threads=1)
    e = RaconEnv(dataclasses.replace(cfg, min_retrieval_interval=4), dbs, retriever, seed=1)
    try:
        pattern = []
        for _ in range(9):
            e.retrieve(np.zeros((3, 24)), np.ones(3))
            pattern.append(bool(e.retrieved[0]))
            e.step(np.zeros((3, 28)))
        # Clips here are longer than 9 steps, so no retrieval is forced by a clip's end.
        assert pattern == [True, False, False, False, True, False, False, False, True]
    finally:
        e.close()


def _cartwheel_on_the_fixed_retriever(
    num_envs: int, cartwheel_share: float, interval: int, **settings
) -> RaconEnv:
    """Locomotion and cartwheel, cartwheel on the fixed retriever every ``interval`` + 1
    steps, and no goal changes (so no database switches but the test's own)."""
    dbs = {n: registry.load(n) for n in ("locomotion", "cartwheel")}
    retriever = LocalRetriever()
    for name, d in dbs.items():
        retriever.register(name, d)
    cfg = EnvConfig(
        num_envs=num_envs,
        databases=("locomotion", "cartwheel"),
        database_probs=(1.0 - cartwheel_share, cartwheel_share),
        threads=1,
        retrieval_interval=interval,
        fixed_retrieval_databases=("cartwheel",),
        **settings,
    )
    cfg.goals.interval_s = (100.0, 100.0)
    return RaconEnv(cfg, dbs, retriever, seed=1)


def test_a_database_on_the_fixed_retriever_ignores_the_policys_retrieval_actions():
    """With fixed_retrieval_databases naming cartwheel, characters on it retrieve with the
    hand-set weights every retrieval_interval + 1 steps; the others follow the policy's
    flag and weights."""
    e = _cartwheel_on_the_fixed_retriever(num_envs=4, cartwheel_share=0.5, interval=2)
    try:
        e.db_index[:] = [0, 1, 0, 1]
        asked = np.full((4, 24), 0.7)  # the policy's log-weights, and a flag at every step
        pattern = []
        for _ in range(7):
            e.retrieve(asked, np.ones(4))
            pattern.append(e.retrieved.tolist())
            if e.retrieved[1]:
                np.testing.assert_allclose(
                    e.last_weights[1], weight_vector(FIXED_RETRIEVAL_WEIGHTS)
                )
            if e.retrieved[0]:
                np.testing.assert_allclose(e.last_weights[0], np.exp(0.7), rtol=1e-6)
            e.step(np.zeros((4, 28)))
        locomotion, cartwheel = [p[0] for p in pattern], [p[1] for p in pattern]
        assert locomotion == [True] * 7
        # Clip ends also force a retrieval; cartwheel clips are longer than 7 steps.
        assert cartwheel == [True, False, False, True, False, False, True]
    finally:
        e.close()


def test_leaving_a_fixed_retriever_database_plays_its_reference_out_first():
    """A character switched from cartwheel (on the fixed retriever) to locomotion keeps its
    cartwheel reference until the fixed retriever would have retrieved, although the policy
    asks for a retrieval at every step; then it retrieves from locomotion with the policy's
    weights, and follows the policy's flag from there on."""
    e = _cartwheel_on_the_fixed_retriever(num_envs=2, cartwheel_share=1.0, interval=3)
    try:
        asked = np.full((2, 24), 0.7)
        e.retrieve(asked, np.ones(2))  # the episode start: both on cartwheel references
        e.step(np.zeros((2, 28)))
        assert (e.table.database_of(e.ref_frame) == 1).all()
        e.db_index[:] = 0  # both switch to locomotion
        pattern, followed = [], []
        for _ in range(6):
            e.retrieve(asked, np.ones(2))
            pattern.append(bool(e.retrieved[0]))
            followed.append(int(e.table.database_of(e.ref_frame[0])))
            e.step(np.zeros((2, 28)))
        # As on cartwheel, the next retrieval comes retrieval_interval + 1 steps after the
        # start's; from then on the policy's flag rules.
        assert pattern == [False, False, False, True, True, True]
        assert followed == [1, 1, 1, 0, 0, 0]
        assert (e.table.database_of(e.ref_frame) == 0).all()
        np.testing.assert_allclose(e.last_weights[0], np.exp(0.7), rtol=1e-6)
    finally:
        e.close()


def test_switching_to_a_fixed_retriever_database_retrieves_from_it_at_once():
    """A walking character switched to cartwheel retrieves a cartwheel reference at the next
    step, although its last retrieval was a step before and the policy asks for none; then
    the fixed retriever's interval rules."""
    e = _cartwheel_on_the_fixed_retriever(num_envs=2, cartwheel_share=0.0, interval=3)
    try:
        asked = np.full((2, 24), 0.7)
        for _ in range(2):
            e.retrieve(asked, np.ones(2))  # walking, retrieving at every step
            e.step(np.zeros((2, 28)))
        e.db_index[0] = 1  # the first switches to cartwheel
        pattern = []
        for _ in range(5):
            e.retrieve(asked, np.zeros(2))
            pattern.append(bool(e.retrieved[0]))
            e.step(np.zeros((2, 28)))
        assert pattern == [True, False, False, False, True]
        assert e.reference_database_names().tolist() == ["cartwheel", "locomotion"]
        np.testing.assert_allclose(e.last_weights[0], weight_vector(FIXED_RETRIEVAL_WEIGHTS))
    finally:
        e.close()


@pytest.mark.parametrize(("hold_s", "held_steps"), [(None, 0), (0.1, 3)])
def test_the_controller_of_a_database_left_keeps_acting_for_its_hold(hold_s, held_steps):
    """After the reference leaves cartwheel, cartwheel's controller acts for the hold's
    steps (0.1 s: 3 at 30 Hz), then the walking one; without a hold, at once. Cartwheel's
    retrieval policy weights the queries while its held controller acts."""
    settings = {"controller_hold_s_by_database": {"cartwheel": hold_s}} if hold_s else {}
    e = _cartwheel_on_the_fixed_retriever(num_envs=1, cartwheel_share=1.0, interval=2, **settings)
    try:
        asked = np.full((1, 24), 0.7)
        e.retrieve(asked, np.ones(1))
        assert e.acting_database_names().tolist() == ["cartwheel"]
        e.step(np.zeros((1, 28)))
        e.db_index[:] = 0  # switched to locomotion: the cartwheel reference plays out
        references, acting, retrieving = [], [], []
        for _ in range(8):
            retrieving.append(str(e.retrieving_database_names()[0]))
            e.retrieve(asked, np.ones(1))
            references.append(str(e.reference_database_names()[0]))
            acting.append(str(e.acting_database_names()[0]))
            e.step(np.zeros((1, 28)))
        left = references.index("locomotion")
        assert references[:left] == ["cartwheel"] * left and left > 0
        assert acting[: left + held_steps] == ["cartwheel"] * (left + held_steps)
        assert acting[left + held_steps :] == ["locomotion"] * (8 - left - held_steps)
        acted_before = ["cartwheel", *acting[:-1]]
        assert retrieving == (acted_before if hold_s else ["locomotion"] * 8)
    finally:
        e.close()


def test_a_bad_controller_hold_is_a_clear_error():
    with pytest.raises(ValueError, match="controller_hold_s_by_database must map"):
        EnvConfig(controller_hold_s_by_database={"cartwheel": -1.0})
