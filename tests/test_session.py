"""The controller's pure parts: goal checks, the session mailbox, and the batched step."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from racon.database import features, registry
from racon.retrieval.retriever import LocalRetriever
from racon.retrieval.store import renamed
from racon.serving.bench import random_policy
from racon.serving.controller import Controller, ControllerConfig, DatabaseRefused, NoFreeSlot
from racon.serving.goals import Goal, GoalError, GoalInput, GoalLimits, UnknownDatabaseGoal, resolve
from racon.serving.session import ErrorEvent, Frame, ReferenceView, Session

LIMITS = GoalLimits(
    databases=("walk", "zombie"),
    max_speed_mps=4.0,
    max_impulse_mps=2.0,
    top_speed_mps={"walk": 3.0},
)


# --- goals ---------------------------------------------------------------------------------


def test_velocity_goal_resolves_and_keeps_what_is_left_out():
    goal, push = resolve(
        GoalInput(direction_rad=3 * math.pi, speed_mps=1.5, database="walk", goal_id=7),
        None,
        LIMITS,
    )
    assert goal == Goal(pytest.approx(math.pi), 1.5, "walk", 7) and push is None
    later, _ = resolve(GoalInput(database="zombie", goal_id=8), goal, LIMITS)
    assert (later.direction_rad, later.speed_mps, later.database) == (
        goal.direction_rad,
        1.5,
        "zombie",
    )


def test_stick_scales_the_database_top_speed_and_has_a_deadzone():
    goal, _ = resolve(GoalInput(stick=(0.0, 0.5), database="walk"), None, LIMITS)
    assert goal.speed_mps == pytest.approx(1.5) and goal.direction_rad == pytest.approx(math.pi / 2)
    rest, _ = resolve(GoalInput(stick=(0.01, 0.0)), goal, LIMITS)
    assert rest.speed_mps == 0.0 and rest.direction_rad == pytest.approx(math.pi / 2)
    diag, _ = resolve(GoalInput(stick=(1.0, 1.0)), goal, LIMITS)
    assert diag.speed_mps == pytest.approx(3.0)  # clamped to full deflection


@pytest.mark.parametrize(
    "inp",
    [
        GoalInput(direction_rad=float("nan"), speed_mps=1.0, database="walk"),
        GoalInput(direction_rad=0.0, speed_mps=float("inf"), database="walk"),
        GoalInput(direction_rad=0.0, speed_mps=4.5, database="walk"),
        GoalInput(direction_rad=0.0, speed_mps=-0.1, database="walk"),
        GoalInput(direction_rad=0.0, database="walk"),
        GoalInput(stick=(float("nan"), 0.0), database="walk"),
        GoalInput(stick=(1.5, 0.0), database="walk"),
        GoalInput(stick=(0.1, 0.0), direction_rad=0.0, speed_mps=1.0, database="walk"),
        GoalInput(
            speed_mps=1.0, direction_rad=0.0, impulse_mps=(0.0, float("nan"), 0.0), database="walk"
        ),
        GoalInput(direction_rad=0.0, speed_mps=1.0),  # a first goal without a database
    ],
)
def test_bad_goals_are_refused(inp):
    with pytest.raises(GoalError):
        resolve(inp, None, LIMITS)


def test_unknown_database_is_its_own_kind_and_pushes_are_capped():
    with pytest.raises(UnknownDatabaseGoal, match="served: walk, zombie"):
        resolve(GoalInput(database="ballet"), None, LIMITS)
    _, push = resolve(GoalInput(database="walk", impulse_mps=(30.0, 40.0, 0.0)), None, LIMITS)
    np.testing.assert_allclose(push, [1.2, 1.6, 0.0])


# --- the session -----------------------------------------------------------------------------


def _dummy_frame(tick: int) -> Frame:
    ref = ReferenceView("walk", 0, 0, np.zeros(35))
    return Frame(
        "s",
        tick,
        0.0,
        0.0,
        0.0,
        "kinematic",
        "kinematic",
        0,
        np.zeros(35),
        np.zeros(34),
        np.zeros((15, 3)),
        0.0,
        0.0,
        ref,
        False,
        np.ones(24),
        Goal(0.0, 0.0, "walk"),
        False,
    )


def test_mailbox_keeps_the_latest_frame_and_errors_come_first():
    s = Session("s", 0, Goal(0.0, 0.0, "walk"), LIMITS)
    for k in range(3):
        s.publish(_dummy_frame(k))
    with pytest.raises(GoalError) as err:
        s.update(GoalInput(speed_mps=9.0, direction_rad=0.0, goal_id=4))
    s.refuse(err.value)
    out = s.take()
    assert isinstance(out[0], ErrorEvent) and out[0].goal_id == 4
    assert out[1].tick == 2 and out[1].frames_dropped == 2
    assert s.take() == [] and s.goal == Goal(0.0, 0.0, "walk")  # the bad goal changed nothing


def test_pushes_add_up_until_taken():
    s = Session("s", 0, Goal(0.0, 0.0, "walk"), LIMITS)
    s.update(GoalInput(impulse_mps=(1.0, 0.0, 0.0)))
    s.update(GoalInput(impulse_mps=(0.0, 1.0, 0.0)))
    np.testing.assert_allclose(s.take_impulse(), [1.0, 1.0, 0.0])
    assert s.take_impulse() is None


# --- the batched step ------------------------------------------------------------------------


class CountingRetriever:
    """The local retriever, recording the size of every call (to check the batching)."""

    def __init__(self, inner: LocalRetriever) -> None:
        self.inner = inner
        self.calls: list[tuple[str, int]] = []

    def retrieve(self, database, queries, weights=None, k=1, **kw):
        self.calls.append((database, len(queries)))
        return self.inner.retrieve(database, queries, weights, k, **kw)

    def databases(self):
        return self.inner.databases()


@pytest.fixture(scope="module")
def controller():
    dbs = {n: registry.load(n) for n in ("cartwheel", "zombie")}
    local = LocalRetriever()
    for name, db in dbs.items():
        local.register(name, db)
    ctl = Controller(dbs, CountingRetriever(local), ControllerConfig(slots=4, threads=1))
    yield ctl
    ctl.close_all()


def _frame(result, session):
    return next(f for s, f in result.frames if s is session)


def test_goal_change_shows_in_the_next_frame_and_one_batch_per_database(controller):
    a = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie", goal_id=1))
    b = controller.open(GoalInput(direction_rad=1.0, speed_mps=0.5, database="zombie", goal_id=1))
    c = controller.open(
        GoalInput(direction_rad=2.0, speed_mps=0.5, database="cartwheel", goal_id=1)
    )
    try:
        controller.retriever.calls.clear()
        first = controller.tick()
        # Every new character retrieves at its first step: one call per database, all rows.
        assert sorted(controller.retriever.calls) == [("cartwheel", 1), ("zombie", 2)]
        assert first.retrievals == 3 and len(first.frames) == 3
        a.update(GoalInput(direction_rad=-1.0, speed_mps=1.2, goal_id=2))
        f = _frame(controller.tick(), a)
        assert (f.goal.goal_id, f.goal.direction_rad, f.goal.speed_mps) == (2, -1.0, 1.2)
        assert _frame(controller.tick(), b).goal.goal_id == 1  # other sessions unaffected
    finally:
        for s in (a, b, c):
            controller.close(s)
        controller.tick()
    assert controller.sessions == 0


def test_database_switch_waits_for_the_next_retrieval_and_kinematic_plays_the_reference(controller):
    s = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie"))
    try:
        f = _frame(controller.tick(), s)
        assert f.mode == "kinematic" and f.retrieved and f.reference.database == "zombie"
        np.testing.assert_allclose(f.qpos, f.reference.qpos, atol=1e-9)  # no physics: the reference
        s.update(GoalInput(database="cartwheel"))
        seen = []
        for _ in range(40):
            f = _frame(controller.tick(), s)
            seen.append((f.goal.database, f.reference.database, f.retrieved))
            np.testing.assert_allclose(f.qpos, f.reference.qpos, atol=1e-9)
            if f.retrieved:
                break
        assert all(goal == "cartwheel" for goal, _, _ in seen)
        assert all(ref == "zombie" for _, ref, _ in seen[:-1]) and seen[-1] == (
            "cartwheel",
            "cartwheel",
            True,
        )
    finally:
        controller.close(s)
        controller.tick()


def test_a_session_starts_moving_as_its_first_goal_asks():
    """A player asking to walk appears walking, one asking to run appears running: the
    first frame's speed (one physics step after the spawn) is near the goal's."""
    db = registry.load("locomotion")
    local = LocalRetriever()
    local.register("locomotion", db)
    ctl = Controller({"locomotion": db}, local, ControllerConfig(slots=6, threads=1))
    ctl.policy = random_policy(ctl, (16,))
    asked = [0.5, 0.5, 1.5, 1.5, 3.0, 3.0]
    sessions = [
        ctl.open(GoalInput(direction_rad=float(k), speed_mps=v, database="locomotion"))
        for k, v in enumerate(asked)
    ]
    try:
        first = ctl.tick()
        speeds = [_frame(first, s).speed_mps for s in sessions]
        assert np.abs(np.subtract(speeds, asked)).max() < 0.5, speeds
    finally:
        ctl.close_all()


def test_slots_run_out_and_come_back(controller):
    sessions = [controller.open(GoalInput(database="zombie")) for _ in range(4)]
    with pytest.raises(NoFreeSlot):
        controller.open(GoalInput(database="zombie"))
    controller.close(sessions.pop())
    sessions.append(controller.open(GoalInput(database="zombie")))
    for s in sessions:
        controller.close(s)
    controller.tick()
    assert controller.sessions == 0


def test_physics_mode_pushes_falls_and_no_nan(controller):
    controller.policy = random_policy(controller, hidden=(32, 32))
    s = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie"))
    try:
        f0 = _frame(controller.tick(), s)
        assert f0.mode == "physics" and f0.policy_version == "bench-untrained"
        s.update(GoalInput(impulse_mps=(0.0, 2.0, 0.0)))
        f1 = _frame(controller.tick(), s)
        assert f1.qvel[1] - f0.qvel[1] > 0.5  # the push shows in the pelvis velocity
        respawned = False
        for _ in range(150):  # an untrained policy falls; the character comes back
            f = _frame(controller.tick(), s)
            assert np.all(np.isfinite(controller.env.sim.state))
            respawned |= f.respawned
        assert respawned
    finally:
        controller.policy = None
        controller.close(s)
        controller.tick()


def test_a_policy_brings_its_torque_limits_to_the_served_physics_and_takes_them_away(
    controller,
):
    """torque_limit_scale lives in the physics model, not in what the env reads: the served
    characters get the loaded policy's limits, and a policy without the setting the model's."""
    from racon.sim.humanoid import load_model

    own = load_model().actuator_forcerange.copy()
    policy = random_policy(controller, hidden=(32, 32))
    strong = dataclasses.replace(policy, env_settings={"torque_limit_scale": 1.5})
    s = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie"))
    try:
        controller.policy = strong
        controller.tick()
        np.testing.assert_allclose(controller.env.sim.model.actuator_forcerange, own * 1.5)
        controller.policy = policy
        controller.tick()
        np.testing.assert_allclose(controller.env.sim.model.actuator_forcerange, own)
        np.testing.assert_array_equal(load_model().actuator_forcerange, own)  # shared model
    finally:
        controller.policy = None
        controller.close(s)
        controller.tick()


class _Recording:
    """A stand-in that passes every call on and records the batch size of each call to the
    methods named, by method."""

    def __init__(self, inner, **sizes) -> None:
        self.inner, self.size_of = inner, sizes
        self.sizes = {name: [] for name in sizes}

    def __getattr__(self, name):
        attr = getattr(self.inner, name)
        if name not in self.size_of:
            return attr

        def call(*args, **kw):
            self.sizes[name].append(self.size_of[name](*args, **kw))
            return attr(*args, **kw)

        return call


def test_a_policy_with_a_retrieval_policy_per_database_queries_by_each_goals_database(
    controller,
):
    """A checkpoint trained with retrieval_experts: each character's query is weighted by
    the retrieval policy of the database its goal names, which it searches."""
    from racon.env.observations import RETRIEVAL_OBS_DIM
    from racon.rl.networks import RetrievalPolicy

    policy = random_policy(controller, hidden=(32, 32))
    expert = RetrievalPolicy(RETRIEVAL_OBS_DIM, features.LOCOMOTION_V1.width, [32], -1.0).eval()
    policy = dataclasses.replace(policy, retrieval_experts={"zombie": expert})
    recording = _Recording(policy, retrieval_actions=lambda obs, rng, databases: list(databases))
    controller.policy = recording
    a = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie"))
    b = controller.open(GoalInput(direction_rad=1.0, speed_mps=1.0, database="cartwheel"))
    try:
        for _ in range(3):
            controller.tick()
        by_slot = [db for _, db in sorted([(a.slot, "zombie"), (b.slot, "cartwheel")])]
        assert recording.sizes["retrieval_actions"] == [by_slot] * 3
    finally:
        for s in (a, b):
            controller.close(s)
        controller.tick()


def test_a_policy_with_a_controller_per_database_acts_by_each_references_database(controller):
    """A checkpoint trained with controller_experts: each character's PD action comes from
    the controller of the database its reference was retrieved from."""
    from racon.rl.networks import GaussianPolicy

    policy = random_policy(controller, hidden=(32, 32))
    expert = GaussianPolicy(controller.control_dim, controller.env.sim.nu, [32], -1.5).eval()
    policy = dataclasses.replace(policy, experts={"zombie": expert})
    recording = _Recording(policy, control_actions=lambda obs, databases: list(databases))
    controller.policy = recording
    a = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie"))
    b = controller.open(GoalInput(direction_rad=1.0, speed_mps=1.0, database="cartwheel"))
    try:
        result = controller.tick()
        by_slot = sorted((s.slot, f.reference.database) for s, f in result.frames)
        assert recording.sizes["control_actions"] == [[db for _, db in by_slot]]
        assert {db for _, db in by_slot} == {"zombie", "cartwheel"}
        # The actions are the expert's for the zombie character and the first's for the other.
        obs = controller.env.control_observation(np.array([a.slot, b.slot]))
        acted = policy.control_actions(obs, np.array(["zombie", "cartwheel"]))
        alone = policy.control_actions(obs[1:], np.array(["cartwheel"]))
        np.testing.assert_allclose(acted[1:], alone)
        assert not np.allclose(
            acted[:1], dataclasses.replace(policy, experts={}).control_actions(obs[:1])
        )
    finally:
        for s in (a, b):
            controller.close(s)
        controller.tick()


def test_physics_mode_steps_and_queries_for_the_characters_with_a_session_only(
    controller, monkeypatch
):
    """Parked slots cost nothing: both policies, the physics and the retrievals run for the
    characters with a session only, and parked slots keep their parked state. With no
    session at all, a step runs nothing."""
    policy = random_policy(controller, hidden=(32, 32))
    controller.policy = policy
    empty = controller.tick()
    assert empty.frames == [] and empty.mode == "physics" and empty.active == 0
    s = controller.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="zombie"))
    sim = controller.env.sim
    try:
        controller.tick()
        parked = np.flatnonzero(~controller.active)
        start = sim.state[s.slot].copy()
        controller.retriever.calls.clear()
        physics = _Recording(sim._runner, rollout=lambda model, datas, start, *_, **__: len(start))
        monkeypatch.setattr(sim, "_runner", physics)
        policies = _Recording(
            policy,
            control_actions=lambda obs, databases: len(obs),
            retrieval_actions=lambda obs, rng, databases: len(obs),
        )
        controller.policy = policies
        for _ in range(10):
            controller.tick()
        assert parked.size == 3
        assert physics.sizes["rollout"] == [1] * 10
        assert policies.sizes == {"control_actions": [1] * 10, "retrieval_actions": [1] * 10}
        np.testing.assert_array_equal(sim.state[parked], controller._parked_state[parked])
        assert not np.array_equal(sim.state[s.slot], start)
        assert controller.retriever.calls  # the session's character retrieved, alone
        assert all(count == 1 for _, count in controller.retriever.calls)
    finally:
        controller.policy = None
        controller.close(s)
        controller.tick()


def _with_layout(db, name: str, layout: str):
    manifest = {**db.manifest, "name": name}
    manifest["feature_layout"] = {**manifest["feature_layout"], "name": layout}
    return dataclasses.replace(db, manifest=manifest, _derived={})


def test_a_database_added_while_running_keeps_every_frame_index_and_serves_next_step(
    monkeypatch,
):
    cartwheel = registry.load("cartwheel")
    local = LocalRetriever()
    local.register("cartwheel", cartwheel)
    ctl = Controller({"cartwheel": cartwheel}, local, ControllerConfig(slots=2, threads=1))
    try:
        s = ctl.open(GoalInput(direction_rad=0.0, speed_mps=1.0, database="cartwheel"))
        for _ in range(3):
            before = _frame(ctl.tick(), s)
        old = ctl.env.table
        late = renamed(registry.load("zombie"), "zombie-late")
        local.register("zombie-late", late)
        ctl.add_database(late)
        # Not before the step that swaps it in: that step is the first to read such a goal.
        with pytest.raises(UnknownDatabaseGoal):
            s.update(GoalInput(database="zombie-late"))
        after = _frame(ctl.tick(), s)
        table = ctl.env.table
        assert table is not old and table.names == ["cartwheel", "zombie-late"]
        # The old frames keep their indices: the character goes on along the same clip.
        assert table.offsets[0] == old.offsets[0] and table.offsets[1] == old.qpos.shape[0]
        np.testing.assert_array_equal(table.qpos[: old.qpos.shape[0]], old.qpos)
        assert not after.retrieved and after.reference.clip_id == before.reference.clip_id
        assert after.reference.frame_in_clip == before.reference.frame_in_clip + 1
        assert ctl.database_names == ("cartwheel", "zombie-late")
        # An existing session and a new one may now name it; the reference follows at the
        # next retrieval, with the added database's own clips.
        s.update(GoalInput(database="zombie-late"))
        for _ in range(40):
            f = _frame(ctl.tick(), s)
            if f.retrieved:
                break
        assert f.reference.database == "zombie-late" and f.goal.database == "zombie-late"
        np.testing.assert_allclose(f.qpos, f.reference.qpos, atol=1e-9)
        new = ctl.open(GoalInput(database="zombie-late"))
        assert _frame(ctl.tick(), new).reference.database == "zombie-late"
        # Refused, with the reason, and nothing else changes.
        with pytest.raises(DatabaseRefused, match="unknown feature layout"):
            ctl.add_database(_with_layout(cartwheel, "odd", "no-such-layout"))
        monkeypatch.setitem(features.LAYOUTS, "test-v2", dataclasses.replace(
            features.LOCOMOTION_V1, name="test-v2"
        ))  # fmt: skip
        with pytest.raises(DatabaseRefused, match="feature layout 'test-v2'"):
            ctl.add_database(_with_layout(cartwheel, "odd", "test-v2"))
        with pytest.raises(DatabaseRefused, match="served already"):
            ctl.add_database(late)
        ctl.tick()
        assert ctl.database_names == ("cartwheel", "zombie-late") and ctl.env.table is table
        with pytest.raises(UnknownDatabaseGoal):
            s.update(GoalInput(database="odd"))
    finally:
        ctl.close_all()


def test_the_store_follower_adds_new_names_once_and_leaves_served_ones(
    tmp_path, caplog, monkeypatch
):
    from racon.retrieval.store import FileStore
    from racon.serving.databases import DatabaseFollower

    cartwheel, zombie = registry.load("cartwheel"), registry.load("zombie")
    local = LocalRetriever()
    local.register("cartwheel", cartwheel)
    ctl = Controller({"cartwheel": cartwheel}, local, ControllerConfig(slots=1, threads=1))
    store = FileStore(tmp_path)
    try:
        store.put("cartwheel", cartwheel)  # the retriever's preload: the name served already
        follower = DatabaseFollower(store, local)
        assert follower.sync_once(ctl) == []
        store.put("zombie-late", zombie)
        with monkeypatch.context() as m:  # stored by a build that knows a layout this one does not
            m.setitem(features.LAYOUTS, "test-v3", features.LOCOMOTION_V1)
            store.put("odd", _with_layout(cartwheel, "odd", "test-v3"))
        assert follower.sync_once(ctl) == ["zombie-late"]
        assert "zombie-late" in local  # the in-process retriever indexes it first
        ctl.tick()
        assert ctl.database_names == ("cartwheel", "zombie-late")
        assert (
            follower.refused["odd"][0] == 1
            and "unknown feature layout" in follower.refused["odd"][1]
        )
        # Nothing is offered twice; a new version of a served name is logged, not applied.
        store.put("cartwheel", zombie, replace=True)
        assert follower.sync_once(ctl) == [] and follower.sync_once(ctl) == []
        assert ctl.database_names == ("cartwheel", "zombie-late")
        assert "cartwheel v2 is stored; v1 is served until a restart" in caplog.text
    finally:
        store.close()
        ctl.close_all()


def test_the_step_lead_follows_recent_steps_and_keeps_half_a_period():
    from racon.serving.hub import step_lead

    period = 1 / 30
    assert step_lead([], period) == 0.0  # nothing measured yet: start on schedule
    steps = [0.010] * 9 + [0.030]  # one slow step in ten does not set the lead
    assert step_lead(steps, period) == pytest.approx(0.010)
    assert step_lead([0.012] * 5 + [0.015] * 5, period) == pytest.approx(0.015)
    assert step_lead([0.050] * 10, period) == pytest.approx(period / 2)
