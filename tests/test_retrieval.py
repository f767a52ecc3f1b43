"""The retrieval library: indexes, queries, weights, stitching and the local retriever."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from racon.database import registry
from racon.database.features import LOCOMOTION_V1
from racon.motion import quat
from racon.retrieval import (
    BadQuery,
    ExactIndex,
    HnswIndex,
    HnswSettings,
    LayoutMismatch,
    LocalRetriever,
    Retriever,
    UnknownDatabase,
    build_index,
    clip_values,
    normalize,
    raw_query,
    step,
    stitch,
    stitch_qvel,
    weighted,
)
from racon.retrieval.query import led_goal_velocity
from racon.retrieval.stitch import clip_alignment


@pytest.fixture(scope="module")
def locomotion():
    return registry.load("locomotion")


@pytest.fixture(scope="module")
def retriever(locomotion):
    r = LocalRetriever()
    r.register("locomotion", locomotion)
    return r


def _noisy_queries(db, n=2000, scale=0.1, seed=0):
    """Raw queries near real keys: keys plus noise of ``scale`` key standard deviations."""
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, db.num_clips, n)
    return (db.keys[rows] + scale * db.key_std * rng.standard_normal((n, 24))).astype(np.float32)


# --- indexes --------------------------------------------------------------------------


def test_hnsw_recall_at_1_against_exact_on_the_committed_database(locomotion):
    keys = locomotion.normalized_keys()
    hnsw, exact = build_index(keys), build_index(keys, "exact")
    q = normalize(locomotion, _noisy_queries(locomotion))
    ids_h, d_h = hnsw.search(q)
    ids_e, d_e = exact.search(q)
    # A tie (duplicate keys) counts as a hit when the distances agree.
    hit = (ids_h[:, 0] == ids_e[:, 0]) | np.isclose(d_h[:, 0], d_e[:, 0], rtol=1e-4, atol=1e-6)
    assert hit.mean() >= 0.99
    assert ids_h.dtype == np.int64 and d_h.dtype == np.float32 and ids_h.shape == (2000, 1)


def test_both_indexes_return_squared_l2_distances_nearest_first(locomotion):
    keys = locomotion.normalized_keys()
    q = normalize(locomotion, _noisy_queries(locomotion, n=20))
    for index in (HnswIndex(keys), ExactIndex(keys)):
        ids, dist = index.search(q, k=5)
        direct = ((keys[ids] - q[:, None, :]) ** 2).sum(-1)
        np.testing.assert_allclose(dist, direct, rtol=1e-4, atol=1e-5)
        assert np.all(np.diff(dist, axis=1) >= -1e-6)


def test_hnsw_answers_k_larger_than_ef():
    keys = np.random.default_rng(1).standard_normal((500, 8)).astype(np.float32)
    index = HnswIndex(keys, HnswSettings(ef=4))
    ids, _ = index.search(keys[:3], k=50)
    exact, _ = ExactIndex(keys).search(keys[:3], k=50)
    assert ids.shape == (3, 50) and (ids[:, 0] == np.arange(3)).all()
    assert np.mean([len(set(a) & set(b)) / 50 for a, b in zip(ids, exact, strict=True)]) > 0.9


def test_build_index_refuses_unknown_kinds_and_settings():
    keys = np.zeros((3, 2), np.float32)
    with pytest.raises(ValueError, match="unknown index kind"):
        build_index(keys, "annoy")
    with pytest.raises(ValueError, match="unknown HNSW settings"):
        build_index(keys, "hnsw", m=4)
    with pytest.raises(ValueError, match="NaN"):
        build_index(np.full((3, 2), np.nan, np.float32))


# --- queries ----------------------------------------------------------------------------


def test_raw_query_from_a_clip_first_frame_and_its_goal_equals_the_clip_key(locomotion):
    db = locomotion
    clips = np.arange(0, db.num_clips, 97)
    first = db.clip_start[clips]
    keys = db.keys[clips]
    sl = LOCOMOTION_V1.slices()
    q = raw_query(
        root_pos=db.qpos[first, :3],
        root_quat=db.qpos[first, 3:7],
        root_vel=db.qvel[first, :3],
        body_pos=db.body_pos[first],
        goal_velocity=keys[:, sl["clip_avg_vel"]],
        goal_heading_change=keys[:, sl["heading_change"]][:, 0],
    )
    assert q.shape == (clips.size, 24) and q.dtype == np.float32
    np.testing.assert_allclose(q, keys, atol=2e-4)


def test_raw_query_checks_shapes():
    with pytest.raises(ValueError, match="goal_velocity"):
        raw_query(
            np.zeros((2, 3)),
            np.tile([1.0, 0, 0, 0], (2, 1)),
            np.zeros((2, 3)),
            np.zeros((2, 15, 3)),
            np.zeros((2, 3)),
            np.zeros(2),
        )


def test_a_led_goal_asks_for_the_goal_speed_plus_the_gain_times_the_shortfall():
    goal = np.array([[3.0, 0.0], [0.0, -2.0], [0.6, 0.8], [0.0, 0.0], [1.0, 0.0]])
    speed = np.array([2.0, 2.5, 0.0, 1.0, 3.0])
    np.testing.assert_array_equal(led_goal_velocity(goal, speed, 0.0, 4.0), goal)
    led = led_goal_velocity(goal, speed, 1.5, 4.0)
    # 3 + 1.5 * 1 = 4.5, capped at 4; 2 - 1.5 * 0.5 = 1.25 for a character too fast; 1 + 1.5;
    # a still goal stays still; 1 - 1.5 * 2 < 0 stops at 0.
    np.testing.assert_allclose(
        led, [[4.0, 0.0], [0.0, -1.25], [1.5, 2.0], [0.0, 0.0], [0.0, 0.0]], atol=1e-12
    )
    # The direction is the goal's wherever the led speed is not 0.
    moving = np.linalg.norm(led, axis=1) > 0
    cos = np.sum(led * goal, axis=1)[moving]
    np.testing.assert_allclose(
        cos, np.linalg.norm(led, axis=1)[moving] * np.linalg.norm(goal, axis=1)[moving]
    )


def test_weighted_query_is_the_hadamard_product_of_normalised_query(locomotion):
    raw = _noisy_queries(locomotion, n=4)
    w = np.random.default_rng(2).uniform(0, 2, (4, 24)).astype(np.float32)
    np.testing.assert_allclose(weighted(locomotion, raw, w), w * normalize(locomotion, raw))
    np.testing.assert_array_equal(weighted(locomotion, raw, None), normalize(locomotion, raw))
    np.testing.assert_allclose(
        normalize(locomotion, locomotion.keys[:5]), locomotion.normalized_keys()[:5], atol=1e-6
    )


def test_weighted_queries_search_unweighted_keys_as_brute_force_says(retriever, locomotion):
    """Q = w ⊙ q is searched against the keys as they are: the keys belong to the environment,
    the policy only shapes the query (the paper's Fig. 4)."""
    raw = _noisy_queries(locomotion, n=200, scale=0.5)
    w = np.random.default_rng(4).uniform(0.0, 2.0, (200, 24)).astype(np.float32)
    res = retriever.retrieve("locomotion", raw, weights=w, k=1)
    q = weighted(locomotion, raw, w)
    exact_ids, exact_d = ExactIndex(locomotion.normalized_keys()).search(q)
    hit = (res.ids[:, 0] == exact_ids[:, 0]) | np.isclose(res.distances[:, 0], exact_d[:, 0])
    assert hit.mean() >= 0.99
    np.testing.assert_allclose(res.distances[hit, 0], exact_d[hit, 0], rtol=1e-4, atol=1e-5)
    unweighted = retriever.retrieve("locomotion", raw)
    assert np.mean(unweighted.ids[:, 0] != res.ids[:, 0]) > 0.2
    one_w = retriever.retrieve("locomotion", raw, weights=w[0])  # (D,) weights broadcast
    tiled = retriever.retrieve("locomotion", raw, weights=np.tile(w[0], (200, 1)))
    np.testing.assert_array_equal(one_w.ids, tiled.ids)


def test_a_key_retrieves_its_own_clip(retriever, locomotion):
    clips = np.arange(0, locomotion.num_clips, 50)
    res = retriever.retrieve("locomotion", locomotion.keys[clips], k=3)
    assert res.ids.shape == (clips.size, 3) and res.database == "locomotion" and res.version == 1
    found = (res.ids[:, 0] == clips) | (res.distances[:, 0] < 1e-6)
    assert found.mean() >= 0.99
    one = retriever.retrieve("locomotion", locomotion.keys[7])
    assert one.ids.shape == (1, 1)


# --- errors ---------------------------------------------------------------------------


def test_unknown_database_is_refused(retriever):
    with pytest.raises(UnknownDatabase, match=r"no database named 'zombie2'.*served: locomotion"):
        retriever.retrieve("zombie2", np.zeros((1, 24), np.float32))
    assert isinstance(UnknownDatabase("x"), LookupError | ValueError)


def test_wrong_width_names_both_widths_and_layouts(retriever):
    with pytest.raises(LayoutMismatch, match=r"width 23.*'locomotion-v1' width 24"):
        retriever.retrieve("locomotion", np.zeros((2, 23), np.float32))
    with pytest.raises(LayoutMismatch, match=r"'fancy-v2'.*'locomotion-v1' \(24 wide\)"):
        retriever.retrieve("locomotion", np.zeros((2, 24), np.float32), layout="fancy-v2")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_queries_and_weights_are_refused(retriever, bad):
    q = np.zeros((3, 24), np.float32)
    q[1, 5] = bad
    with pytest.raises(BadQuery, match="NaN or infinite"):
        retriever.retrieve("locomotion", q)
    w = np.ones(24, np.float32)
    w[0] = bad
    with pytest.raises(BadQuery, match="weights hold NaN"):
        retriever.retrieve("locomotion", np.zeros((3, 24), np.float32), weights=w)


def test_bad_k_and_weight_shapes_are_refused(retriever, locomotion):
    q = np.zeros((3, 24), np.float32)
    with pytest.raises(BadQuery, match=f"k must be between 1 and {locomotion.num_clips}"):
        retriever.retrieve("locomotion", q, k=0)
    with pytest.raises(BadQuery, match="k must be"):
        retriever.retrieve("locomotion", q, k=locomotion.num_clips + 1)
    with pytest.raises(BadQuery, match="weights must be"):
        retriever.retrieve("locomotion", q, weights=np.ones((2, 24)))
    with pytest.raises(BadQuery, match="non-empty"):
        retriever.retrieve("locomotion", np.zeros((0, 24)))


# --- registration -----------------------------------------------------------------------


def test_reregistration_bumps_version_and_swaps_atomically(locomotion):
    zombie = registry.load("zombie")
    r = LocalRetriever()
    events = []
    r.add_listener(events.append)
    r.register("style", locomotion)
    q = locomotion.keys[:4]
    stop = threading.Event()
    seen: list[tuple[int, int]] = []

    def query_loop():
        while not stop.is_set():
            res = r.retrieve("style", q)
            seen.append((res.version, int(res.ids.max())))

    t = threading.Thread(target=query_loop)
    t.start()
    try:
        assert r.register("style", zombie).version == 2
        assert r.register("style", locomotion).version == 3
    finally:
        stop.set()
        t.join()
    # Every answer is consistent with the database of its version (zombie has fewer clips).
    for version, top in seen:
        assert top < (zombie.num_clips if version == 2 else locomotion.num_clips)
    assert [(e.kind, e.version) for e in events] == [("registered", 1), ("registered", 2),
                                                     ("registered", 3)]  # fmt: skip
    info = r.databases()[0]
    assert info["name"] == "style" and info["version"] == 3
    assert info["clips"] == locomotion.num_clips
    assert info["layout"] == "locomotion-v1" and info["summary"]["clips"] == locomotion.num_clips
    assert r.unregister("style") == 3 and r.databases() == []
    with pytest.raises(UnknownDatabase):
        r.unregister("style")


def test_an_older_version_never_replaces_a_newer_one(locomotion):
    r = LocalRetriever(index_kind="exact")
    r.register("a", locomotion, version=5)
    r.register("a", registry.load("zombie"), version=4)
    assert r.entry("a").version == 5 and r.entry("a").db.num_clips == locomotion.num_clips


def test_local_retriever_is_a_retriever():
    assert isinstance(LocalRetriever(), Retriever)


# --- stitching --------------------------------------------------------------------------


def _clips(db, ids):
    v = clip_values(db, np.asarray(ids))
    return v.qpos.astype(np.float64), v.qvel.astype(np.float64)


def _random_roots(n, seed=3):
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(0.8, 1.0, n)])
    tilt = quat.multiply(
        quat.from_yaw(rng.uniform(-np.pi, np.pi, n)), np.tile([0.99, 0.1, 0, 0], (n, 1))
    )
    return pos, tilt / np.linalg.norm(tilt, axis=-1, keepdims=True)


def test_stitched_first_frame_sits_on_the_character_root(locomotion):
    qpos, _ = _clips(locomotion, [0, 300, 2000, 4000])
    root_pos, root_quat = _random_roots(4)
    out = stitch(qpos, root_pos, root_quat)
    assert out.shape == qpos.shape
    np.testing.assert_allclose(out[:, 0, :2], root_pos[:, :2], atol=1e-9)
    # (stored quaternions are float32, unit to about 1e-7)
    np.testing.assert_allclose(quat.yaw(out[:, 0, 3:7]), quat.yaw(root_quat), atol=1e-6)
    # Heights, joint angles and the pelvis' tilt are the clip's own.
    np.testing.assert_allclose(out[..., 2], qpos[..., 2], atol=1e-12)
    np.testing.assert_array_equal(out[..., 7:], qpos[..., 7:])
    up = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(
        quat.rotate(out[..., 3:7], up)[..., 2], quat.rotate(qpos[..., 3:7], up)[..., 2], atol=1e-9
    )


def test_stitching_a_clip_onto_its_own_root_leaves_it_unchanged(locomotion):
    qpos, _ = _clips(locomotion, [10, 1234])
    out = stitch(qpos, qpos[:, 0, :3], qpos[:, 0, 3:7])
    np.testing.assert_allclose(out, qpos, atol=1e-9)
    # ... and re-stitching a stitched clip to its own (new) first root changes nothing either.
    root_pos, root_quat = _random_roots(2, seed=5)
    once = stitch(qpos, root_pos, root_quat)
    np.testing.assert_allclose(stitch(once, once[:, 0, :3], once[:, 0, 3:7]), once, atol=1e-9)


def test_stitching_preserves_relative_motion(locomotion):
    qpos, qvel = _clips(locomotion, [100, 2500])
    root_pos, root_quat = _random_roots(2, seed=7)
    out = stitch(qpos, root_pos, root_quat)
    # Distances travelled, turning and relative heading are unchanged by a rigid move.
    step_in = np.linalg.norm(np.diff(qpos[..., :3], axis=1), axis=-1)
    step_out = np.linalg.norm(np.diff(out[..., :3], axis=1), axis=-1)
    np.testing.assert_allclose(step_out, step_in, atol=1e-9)
    turn = lambda q: np.angle(np.exp(1j * (quat.yaw(q[..., 3:7]) - quat.yaw(q[:, :1, 3:7]))))  # noqa: E731
    np.testing.assert_allclose(turn(out), turn(qpos), atol=1e-6)

    # The displacement in the clip's own heading frame is the same.
    def local(q):
        inv = quat.from_yaw(-quat.yaw(q[:, :1, 3:7]))
        return quat.rotate(inv, q[..., :3] - q[:, :1, :3])

    np.testing.assert_allclose(local(out), local(qpos), atol=1e-6)
    # Velocities: world-frame linear velocity rotates with the clip; the rest is unchanged.
    vel = stitch_qvel(qvel, qpos, root_pos, root_quat)
    align = clip_alignment(qpos, root_pos, root_quat)
    np.testing.assert_allclose(vel[..., :3], align.directions(qvel[..., :3]), atol=1e-12)
    np.testing.assert_array_equal(vel[..., 3:], qvel[..., 3:])
    np.testing.assert_allclose(
        np.linalg.norm(vel[..., :3], axis=-1), np.linalg.norm(qvel[..., :3], axis=-1), atol=1e-9
    )
    # Finite differences of the stitched positions match the stitched linear velocity.
    fd_in = np.diff(qpos[..., :3], axis=1)
    fd_out = np.diff(out[..., :3], axis=1)
    np.testing.assert_allclose(fd_out, align.directions(fd_in), atol=1e-9)


def test_stitch_keeps_float32_and_checks_shapes(locomotion):
    qpos = clip_values(locomotion, np.array([0])).qpos
    out = stitch(qpos, np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))
    assert out.dtype == np.float32
    with pytest.raises(ValueError, match="root_pos"):
        stitch(qpos, np.zeros((2, 3)), np.zeros((2, 4)))


def test_step_walks_along_the_clip_and_reports_its_end():
    frame, done = step(np.array([0, 13, 14]), 15)
    np.testing.assert_array_equal(frame, [1, 14, 14])
    np.testing.assert_array_equal(done, [False, False, True])
