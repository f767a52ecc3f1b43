"""Evaluation metrics on hand-made cases, courses, and loading checkpoints."""

from __future__ import annotations

import numpy as np
import pytest

from racon.eval import metrics
from racon.eval.courses import speed_steps
from racon.motion import quat
from racon.rl.checkpoint import PolicyLoadError, load_policy


def test_velocity_error_counts_only_alive_steps():
    commanded = np.zeros((2, 2, 2))
    commanded[..., 0] = 1.0
    actual = np.zeros((2, 2, 2))
    actual[0, 0] = [1.0, 0.0]  # perfect
    actual[1, 0] = [0.0, 0.0]  # 1 m/s off
    actual[:, 1] = [100.0, 0.0]  # fell: must not count
    alive = np.array([[True, False], [True, False]])
    assert metrics.velocity_error(commanded, actual, alive) == pytest.approx(0.5)


def test_termination_rate_and_length():
    assert metrics.termination_rate(np.array([True, False, False, False])) == 0.25
    assert metrics.mean_length(np.array([300, 150]), 300) == pytest.approx(0.75)


def test_error_after_steps_measures_time_since_change():
    speed = np.array([[1.0], [1.0], [2.0], [2.0], [2.0]])
    actual = np.zeros((5, 1, 2))
    actual[:, 0, 0] = [1.0, 1.0, 1.0, 1.5, 2.0]
    alive = np.ones((5, 1), dtype=bool)
    err = metrics.error_after_steps(speed, actual, alive, fps=1.0, window_s=3.0)
    np.testing.assert_allclose(err, [1.0, 0.5, 0.0])


def test_velocity_error_by_speed_separates_a_slow_top_speed_from_the_rest():
    # Two episodes along x: one asked for 1 m/s and running it, one asked for 3 m/s and
    # running 2 m/s, which ends (not alive) at its last step.
    commanded = np.zeros((3, 2, 2))
    commanded[:, 0, 0], commanded[:, 1, 0] = 1.0, 3.0
    actual = np.zeros((3, 2, 2))
    actual[:, 0, 0], actual[:, 1, 0] = 1.0, [2.0, 2.0, 9.0]
    alive = np.array([[True, True], [True, True], [True, False]])
    bands = metrics.velocity_error_by_speed(commanded, actual, alive, band_mps=0.5)
    assert [b["speed_mps"] for b in bands] == [[1.0, 1.5], [3.0, 3.5]]
    assert [b["steps"] for b in bands] == [3, 2]
    assert [b["mve_mps"] for b in bands] == pytest.approx([0.0, 1.0])
    assert [b["speed_minus_commanded_mps"] for b in bands] == pytest.approx([0.0, -1.0])


def test_settled_speed_is_measured_only_on_the_steps_long_after_a_change():
    # One episode asked for 3 m/s: 1 m/s while it accelerates, 2.5 m/s once settled.
    commanded = np.zeros((4, 1, 2))
    commanded[:, 0, 0] = 3.0
    actual = np.zeros((4, 1, 2))
    actual[:, 0, 0] = [1.0, 1.0, 2.5, 2.5]
    alive = np.ones((4, 1), dtype=bool)
    settled = np.array([[False], [False], [True], [True]])
    (band,) = metrics.velocity_error_by_speed(commanded, actual, alive, settled=settled)
    assert band["speed_minus_commanded_mps"] == pytest.approx(-1.25)
    assert band["settled_steps"] == 2
    assert band["settled_speed_minus_commanded_mps"] == pytest.approx(-0.5)
    nothing = metrics.velocity_error_by_speed(commanded, actual, alive, settled=~alive)
    assert nothing[0]["settled_speed_minus_commanded_mps"] is None
    assert "settled_steps" not in metrics.velocity_error_by_speed(commanded, actual, alive)[0]


def test_velocity_error_is_split_by_the_time_since_the_last_goal_change():
    # Two episodes at 1 fps: episode 0 turns at step 2, episode 1 never changes its goal.
    speed = np.ones((5, 2))
    direction = np.zeros((5, 2))
    direction[2:, 0] = np.pi / 2
    changed = metrics.goal_changed(speed, direction)
    assert changed[:, 0].tolist() == [True, False, True, False, False]
    since = metrics.steps_since_change(changed)
    assert since.T.tolist() == [[0, 1, 0, 1, 2], [0, 1, 2, 3, 4]]
    commanded = np.stack([np.cos(direction), np.sin(direction)], axis=-1)
    actual = np.zeros((5, 2, 2))
    actual[..., 0] = 1.0  # both run along x all along: episode 0 is off after its turn
    alive = np.ones((5, 2), dtype=bool)
    alive[4, 1] = False
    windows = metrics.velocity_error_after_change(
        commanded, actual, alive, since, fps=1.0, edges_s=(1.0, 2.0)
    )
    assert [(w["from_s"], w["to_s"]) for w in windows] == [(0.0, 1.0), (1.0, 2.0), (2.0, None)]
    assert [w["share"] for w in windows] == pytest.approx([3 / 9, 3 / 9, 3 / 9])
    off = np.sqrt(2.0)  # asked along y, running along x
    assert [w["mve_mps"] for w in windows] == pytest.approx([off / 3, off / 3, off / 3])
    empty = metrics.velocity_error_after_change(
        commanded, actual, alive, since, fps=1.0, edges_s=(10.0,)
    )
    assert empty[1] == {"from_s": 10.0, "to_s": None, "share": 0.0, "mve_mps": None}


def test_turns_are_timed_until_the_direction_comes_within_the_tolerance_of_the_goal():
    # 1 fps, 8 steps, four episodes at 2 m/s; each turns its goal by 90 degrees at step 2.
    steps, fps = 8, 1.0
    direction = np.zeros((steps, 4))
    direction[2:] = np.pi / 2
    speed = np.full((steps, 4), 2.0)
    speed[:, 2] = [0.0, 0.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]  # 2: starts from standing
    direction[5:, 3] = 0.0  # 3: turns back at step 5 before it has turned
    commanded = speed[..., None] * np.stack([np.cos(direction), np.sin(direction)], axis=-1)
    # The character's velocity turns 35 degrees a step from step 2 (20 degrees off the goal
    # at step 3, on it at step 4); episode 3 never turns.
    heading = np.zeros((steps, 4))
    heading[2:] = np.radians(np.minimum(35.0 * np.arange(1, steps - 1), 90.0))[:, None]
    heading[:, 3] = 0.0
    actual = 2.0 * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    alive = np.ones((steps, 4), dtype=bool)
    alive[3:, 1] = False  # 1 fell before it turned
    changed = metrics.goal_changed(speed, direction)
    moving = metrics.velocity_direction(actual)
    times = metrics.turn_response_s(commanded, moving, alive, changed, fps)
    # Episode 0: within 30 degrees at step 3 (70 of 90 turned), 1 s after the change; 1
    # fell first; 2 started from standing (no turn); 3 turned 90 then back by 90 (the
    # second turn is met at once: it runs along x all along).
    assert times == [1.0, None, None, 0.0]
    # A tolerance of 10 degrees is met only at step 4 (90 turned); a wider minimum turn
    # leaves them all out.
    assert metrics.turn_response_s(commanded, moving, alive, changed, fps, within_deg=10.0)[
        0
    ] == pytest.approx(2.0)
    assert metrics.turn_response_s(commanded, moving, alive, changed, fps, min_turn_deg=95) == []
    # A velocity below 0.1 m/s has no direction, so it never counts as turned.
    stopped = metrics.velocity_direction(0.04 * actual)  # 0.08 m/s
    assert np.isnan(stopped).all()
    assert metrics.turn_response_s(commanded, stopped, alive, changed, fps) == [None] * 4


def test_the_goal_change_before_a_fall_is_the_last_speed_step_or_turn():
    speed = np.array([[1.0, 1.0, 1.0], [1.0, 2.0, 1.0], [1.0, 2.0, 1.0], [1.0, 2.0, 1.0]])
    direction = np.zeros((4, 3))
    direction[3:, 0] = -3.0  # episode 0 turns at step 3, episode 1 speeds up at step 1
    at = np.array([3, 3, -1])  # episode 2 never fell
    first, second = metrics.goal_changes_before(speed, direction, at)
    assert first == {
        "episode": 0,
        "steps_since": 0,
        "speed_before_mps": 1.0,
        "speed_after_mps": 1.0,
        "turn_deg": pytest.approx(-np.degrees(3.0)),
    }
    assert (second["episode"], second["steps_since"]) == (1, 2)
    assert (second["speed_before_mps"], second["speed_after_mps"], second["turn_deg"]) == (
        1.0,
        2.0,
        0.0,
    )
    # A turn across ±180° is the short way round (from 170° to -170° is 20° left).
    direction[3:, 0] = np.radians(-170.0)
    direction[:3, 0] = np.radians(170.0)
    assert metrics.goal_changes_before(speed, direction, at)[0]["turn_deg"] == pytest.approx(20.0)
    # Before any change, the count runs from the course's start, which has no "before".
    start = metrics.goal_changes_before(speed, direction, np.array([2, -1, 2]))
    assert [(f["episode"], f["steps_since"]) for f in start] == [(0, 2), (2, 2)]
    assert start[1]["speed_before_mps"] is None and start[1]["turn_deg"] is None


def test_tilt_is_measured_from_upright_and_peaks_only_while_alive():
    # Standing, rolled a quarter turn about the forward axis, upside down.
    half = np.sqrt(0.5)
    quats = np.array([[1.0, 0, 0, 0], [half, half, 0, 0], [0.0, 1, 0, 0]])
    np.testing.assert_allclose(quat.tilt_from_upright_deg(quats), [0.0, 90.0, 180.0], atol=1e-6)
    tilt = np.array([[5.0, 10.0, 20.0], [30.0, 170.0, 40.0], [90.0, 175.0, 60.0]])
    alive = np.array([[True, True, True], [True, False, True], [True, False, False]])
    # Episode 1's 170 and 175 came after its fall; episode 2 is not counted.
    counted = np.array([True, True, False])
    assert metrics.median_peak_tilt(tilt, alive, counted) == pytest.approx((90.0 + 10.0) / 2)
    assert metrics.median_peak_tilt(tilt, alive, np.zeros(3, dtype=bool)) is None


def test_speed_steps_course_is_seeded_and_in_range():
    a = speed_steps(5, seconds=20, seed=1)
    b = speed_steps(5, seconds=20, seed=1)
    np.testing.assert_array_equal(a.speed, b.speed)
    assert a.speed.min() >= 0.5 and a.speed.max() <= 3.5
    changes = (np.diff(a.speed, axis=0) != 0).sum(axis=0)
    assert np.all(changes >= 2)  # 20 s with a change every 4-7 s


def test_speed_hold_course_spreads_one_speed_per_episode_held_straight():
    from racon.eval.courses import speed_hold

    a = speed_hold(8, seconds=10, seed=4)
    np.testing.assert_array_equal(a.direction, speed_hold(8, seconds=10, seed=4).direction)
    assert not np.array_equal(a.direction, speed_hold(8, seconds=10, seed=5).direction)
    assert a.speed.shape == (300, 8)
    np.testing.assert_allclose(a.speed[0], np.linspace(0.5, 4.0, 8))
    assert np.all(a.speed == a.speed[0]) and np.all(a.direction == a.direction[0])


def test_reversals_course_turns_back_at_one_speed_every_four_to_seven_seconds():
    from racon.eval.courses import reversals

    a, b = reversals(6, seconds=20, seed=2), reversals(6, seconds=20, seed=2)
    np.testing.assert_array_equal(a.direction, b.direction)
    assert not np.array_equal(a.direction, reversals(6, seconds=20, seed=3).direction)
    # One speed per episode, within the range, held all course long.
    assert np.all(a.speed == a.speed[0]) and a.speed.min() >= 1.0 and a.speed.max() <= 3.5
    for e in range(6):
        changes = np.flatnonzero(np.diff(a.direction[:, e]) != 0) + 1
        assert 2 <= len(changes) <= 4  # 20 s with a reversal every 4-7 s
        holds = np.diff([0, *changes])
        assert holds.min() >= 4 * 30 and holds.max() <= 7 * 30
        # Each change is a U-turn: the commanded velocity flips.
        for t in changes:
            before, after = a.direction[t - 1, e], a.direction[t, e]
            assert np.cos(after - before) == pytest.approx(-1.0)


def test_broken_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(PolicyLoadError, match="not a readable safetensors file"):
        load_policy(bad)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--retrieve-flag", "max"], "unknown --retrieve-flag 'max'"),
        (
            [
                "--retrieve-flag",
                "mode",
                "--course",
                "database_switch",
                "--database",
                "locomotion",
                "--database",
                "zombie",
                "--plug-in",
                "zombie",
            ],
            "draws the flag",
        ),
    ],
)
def test_a_retrieve_flag_rule_the_run_cannot_use_is_refused(extra, message):
    from typer.testing import CliRunner

    from racon.cli import app

    result = CliRunner().invoke(app, ["eval", "models/racon/last.safetensors", *extra])
    assert result.exit_code != 0 and message in result.output, result.output


def test_an_unknown_start_is_refused():
    from typer.testing import CliRunner

    from racon.cli import app

    result = CliRunner().invoke(app, ["eval", "models/racon/last.safetensors", "--start", "x"])
    assert result.exit_code != 0 and "unknown --start 'x'" in result.output, result.output


def test_a_clip_start_begins_on_a_clip_first_frame_facing_the_first_goal():
    """--start clip starts each episode on a random clip, facing the first goal."""
    from racon.database import registry
    from racon.eval.run import run_course
    from racon.motion import quat
    from racon.sim.humanoid import ROOT_QPOS

    policy = load_policy("models/racon/last.safetensors")
    course = speed_steps(6, seconds=0.2, seed=3)
    rec, _ = run_course(policy, course, ("locomotion",), seed=3, start="clip")
    heading = quat.yaw(rec.qpos[0, :, 3:ROOT_QPOS].astype(np.float64))
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading - course.direction[0]))), 0, atol=1e-4)
    db = registry.load("locomotion")
    firsts = db.qpos[db.clip_start]
    for joints in rec.qpos[0, :, ROOT_QPOS:]:
        assert np.abs(firsts[:, ROOT_QPOS:] - joints).max(axis=1).min() < 1e-5
    # The default start is anywhere in a clip and faces anywhere.
    rec, _ = run_course(policy, course, ("locomotion",), seed=3)
    heading = quat.yaw(rec.qpos[0, :, 3:ROOT_QPOS].astype(np.float64))
    assert np.abs(np.angle(np.exp(1j * (heading - course.direction[0])))).max() > 0.1
    with pytest.raises(ValueError, match="unknown start"):
        run_course(policy, course, ("locomotion",), start="middle")


def test_each_committed_models_config_json_is_the_config_its_checkpoint_stores():
    """The model READMEs point at config.json to resume or retrain with: it must be the
    checkpoint's own resolved config (a retune or graft rewrites both)."""
    import json
    from pathlib import Path

    from safetensors import safe_open

    checkpoints = sorted(Path("models").glob("*/last.safetensors"))
    assert Path("models/racon/last.safetensors") in checkpoints
    for path in checkpoints:
        with safe_open(str(path), framework="pt") as f:
            stored = json.loads(f.metadata()["config"])
        assert json.loads((path.parent / "config.json").read_text()) == stored, path


def test_a_matched_start_moves_as_the_first_goal_asks():
    """--start matched starts each episode as the controller service starts a session: on
    a clip's first frame that moves at about the first goal's speed, facing it."""
    from racon.eval.run import run_course

    policy = load_policy("models/racon/last.safetensors")
    course = speed_steps(12, seconds=0.2, seed=4)
    for start, most in (("matched", 0.3), ("clip", None)):
        rec, _ = run_course(policy, course, ("locomotion",), seed=4, start=start)
        gap = np.abs(np.linalg.norm(rec.actual[0], axis=1) - course.speed[0])
        if most is None:
            assert gap.max() > 0.5  # a random clip's speed is anything
        else:
            assert gap.max() < most, gap


# --- distribution metrics ------------------------------------------------------------------


def test_frechet_distance_of_gaussians_by_hand():
    from racon.eval.motion_stats import frechet_distance

    rng = np.random.default_rng(0)
    x = rng.normal(size=(20000, 2))
    assert frechet_distance(x, x) == pytest.approx(0.0, abs=1e-9)
    # Shifted mean: |mu|^2 = 9; scaled spread N(0, 4 I): tr(I + 4I - 2*2I) = 2.
    assert frechet_distance(x, x + np.array([3.0, 0.0])) == pytest.approx(9.0, rel=0.02)
    assert frechet_distance(x, 2.0 * rng.normal(size=(20000, 2))) == pytest.approx(2.0, abs=0.1)
    assert np.isnan(frechet_distance(x[:1], x))


def test_multimodality_is_the_mean_distance_within_a_signal():
    from racon.eval.motion_stats import multimodality, speed_groups

    # Group 0: two points 2 apart; group 1: two points 4 apart; a lone point counts nowhere.
    emb = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 0.0], [0.0, 4.0], [9.0, 9.0]])
    groups = np.array([0, 0, 1, 1, 2])
    assert multimodality(emb, groups, 50, np.random.default_rng(0)) == pytest.approx(3.0)
    np.testing.assert_array_equal(speed_groups([0.2, 0.5, 1.74, 3.5]), [0, 1, 3, 7])


def test_windows_never_cover_a_dead_frame_or_cross_motions():
    from racon.eval.motion_stats import WINDOW_FRAMES, motion_windows, windows

    states = np.arange(100.0)[:, None, None] * np.ones((1, 2, 3))
    alive = np.ones((100, 2), dtype=bool)
    alive[50:, 1] = False  # episode 1 fell at step 50
    win, where = windows(states, alive, stride=10)
    assert win.shape[1:] == (WINDOW_FRAMES, 3)
    assert all(t + WINDOW_FRAMES <= 50 for e, t in where if e == 1)
    assert {tuple(w) for w in where if w[0] == 0} == {(0, t) for t in range(0, 71, 10)}
    frames = np.arange(80.0)[:, None]
    mw = motion_windows(frames, np.array([0, 40]), np.array([40, 40]), stride=5)
    # Two motions of 40 frames: windows start at 0, 5, 10 in each; none straddles frame 40.
    assert len(mw) == 6 and all((w[-1, 0] < 40) == (w[0, 0] < 40) for w in mw)


def test_kinematic_features_read_the_documented_columns():
    from racon.eval.motion_stats import WINDOW_FRAMES, kinematic_features

    win = np.zeros((1, WINDOW_FRAMES, 53))
    win[..., 0] = 0.9  # height
    win[..., 4] = np.linspace(1.0, 3.0, WINDOW_FRAMES)  # forward speed ramps 1 -> 3 m/s
    feats = kinematic_features(win)
    assert feats.shape == (1, 64)
    assert feats[0, 0] == pytest.approx(0.9) and feats[0, 1] == pytest.approx(2.0)


def test_database_switch_course_and_its_segments():
    from racon.eval.courses import database_switch, segments

    c = database_switch(3, seconds=9.0, order=(0, 1, 0))
    assert segments(c.database) == [(0, 0, 90), (1, 90, 180), (0, 180, 270)]
    assert np.all(c.direction == c.direction[0]) and np.all(c.speed == 1.0)


def test_encoder_trains_on_real_windows_and_round_trips(tmp_path):
    from racon.database import registry
    from racon.eval import encoder as enc

    dbs = {n: registry.load(n) for n in ("cartwheel", "zombie")}
    trained = enc.train_encoder(dbs, epochs=3, seed=0)
    # Held-out takes of both styles are told apart even after three epochs.
    assert min(trained.info["val_accuracy_by_database"].values()) > 0.8
    path = tmp_path / "enc.safetensors"
    enc.save_encoder(trained, path)
    again = enc.load_encoder(path)
    win = enc.real_windows(dbs["zombie"], stride=50)
    np.testing.assert_allclose(enc.embed(again.encoder, win), enc.embed(trained.encoder, win))
    (tmp_path / "junk.safetensors").write_bytes(b"junk")
    with pytest.raises(enc.EncoderError, match="not a readable"):
        enc.load_encoder(tmp_path / "junk.safetensors")


def test_the_committed_encoder_loads_and_separates_styles():
    from racon.database import registry
    from racon.eval import encoder as enc
    from racon.eval.motion_stats import frechet_distance

    trained = enc.load_encoder(enc.DEFAULT_PATH)
    assert trained.databases == ["locomotion", "cartwheel", "zombie"]
    emb = {
        n: enc.embed(trained.encoder, enc.real_windows(registry.load(n), stride=5))
        for n in ("locomotion", "zombie")
    }
    loco = emb["locomotion"]
    within = frechet_distance(loco[::2], loco[1::2])
    assert frechet_distance(loco, emb["zombie"]) > 10 * within


def test_film_places_the_reference_beside_the_character():
    from racon.eval.film import beside, moments

    q = np.zeros(35)
    q[3] = 1.0  # facing +x
    ref = np.zeros(35)
    ref[2], ref[3] = 0.8, 1.0
    moved = beside(q, ref, offset_m=1.2)
    np.testing.assert_allclose(moved[:3], [-1.2, 0.0, 0.8])
    db = np.array([0] * 10 + [1] * 10)
    alive = np.ones(20, dtype=bool)
    alive[15:] = False
    picks = moments(db, alive, per_segment=2)
    assert len(picks) == 4 and all(alive[t] for t in picks)
    assert sum(t < 10 for t in picks) == 2


def test_report_builds_tables_from_result_files_and_marks_gaps(tmp_path):
    import json

    import yaml

    from racon.eval.report import build

    results = tmp_path / "results"
    (results / "eval" / "racon").mkdir(parents=True)
    methods = [
        {"name": "racon", "label": "RACon", "role": "method", "config": "c.yaml",
         "checkpoint": "models/racon/last.safetensors"},
        {"name": "amp", "label": "AMP", "role": "baseline", "config": "a.yaml",
         "checkpoint": "models/amp/last.safetensors"},
    ]  # fmt: skip
    (results / "methods.yaml").write_text(yaml.safe_dump({"methods": methods}))
    seg = {"database": "locomotion", "start_s": 0.0, "end_s": 20.0, "windows": 10,
           "alive_at_start": 50, "falls": 1, "trate": 0.02, "tilt_max_deg_median": 12.0,
           "fid": {"encoder": {"locomotion": 3.21}, "kinematic": {"locomotion": 0.5}}}  # fmt: skip
    result = {
        "trate": 0.04, "len": 0.97, "mve_mps": 0.55, "mve_reference_mps": 0.4,
        "speed_error_after_step_dt_s": 0.1, "speed_error_after_step_mps": [1.0, 0.5, None],
        "databases": ["locomotion"], "segments": [seg],
        "multimodality": {"encoder": {"generated": 4.0, "real": {"locomotion": 5.0}},
                          "kinematic": {"generated": 1.0, "real": {"locomotion": 1.2}}},
        "real_fid_halves": {"encoder": {"locomotion": 0.7}, "kinematic": {"locomotion": 0.1}},
    }  # fmt: skip
    (results / "eval" / "racon" / "speed_steps.json").write_text(json.dumps(result))
    out = tmp_path / "docs" / "results.md"
    out.parent.mkdir()
    build(results, out, tmp_path)
    page = out.read_text()
    assert "| RACon | 0.55 | 4 % | 97 % | 3.21 | 0.50 | 4.00 |" in page
    assert "| AMP | not measured |" in page
    assert "| Real motion (locomotion) | – | – | – | 0.70 | 0.10 | 5.00 |" in page
    assert (tmp_path / "docs" / "img" / "results_speed_response.png").stat().st_size > 1000
    assert "one training budget" not in page  # one method measured: nothing to compare
    assert "by commanded speed" not in page  # a file from before the speed bands

    # AMP measured after 6 M samples; RACon's final checkpoint trained longer, but one of its
    # snapshots (in curves/racon, the same run) sits at the same budget.
    (results / "eval" / "amp").mkdir()
    band = {"speed_mps": [3.0, 3.5], "steps": 10, "mve_mps": 1.25,
            "speed_minus_commanded_mps": -1.1,
            "reference": {"mve_mps": 0.5, "speed_minus_commanded_mps": 0.2}}  # fmt: skip
    final = {**result, "trained": {"samples": 12_000_000, "wall_s": 3600.0}}
    final["mve_by_commanded_speed"] = [band]
    (results / "eval" / "racon" / "speed_steps.json").write_text(json.dumps(final))
    snap = {**result, "trate": 0.5, "trained": {"samples": 6_000_000, "wall_s": 1800.0}}
    (results / "curves" / "racon").mkdir(parents=True)
    (results / "curves" / "racon" / "it00700.json").write_text(json.dumps(snap))
    amp = {**result, "trate": 0.7, "trained": {"samples": 6_000_000, "wall_s": 2000.0}}
    (results / "eval" / "amp" / "speed_steps.json").write_text(json.dumps(amp))
    page = build(results, out, tmp_path).read_text()
    assert "6.00 M samples" in page
    assert "| RACon | 6.00 | 0.50 | 0.55 | 50 % | 97 % | 3.21 |" in page
    assert "| AMP | 6.00 | 0.56 | 0.55 | 70 % | 97 % | 3.21 |" in page
    assert "| Method | | 3–3.5 m/s |" in page
    assert "| RACon | character | 1.25 (-1.10) |" in page
    assert "| | its reference | 0.50 (+0.20) |" in page
    assert (tmp_path / "docs" / "img" / "results_eval_curves.png").stat().st_size > 1000


def _trained(samples: int, trate: float) -> dict:
    return {"trained": {"samples": samples, "wall_s": samples / 4000}, "trate": trate, "len": 0.9}


def test_falls_are_counted_by_the_goal_change_before_them():
    from racon.eval.report import FALL_KINDS, Method, fall_kind, falls_table

    def fall(before, after, turn, s=1.0):
        return {"speed_before_mps": before, "speed_after_mps": after, "turn_deg": turn,
                "s_after_goal_change": s}  # fmt: skip

    start, turn, up, down, small = FALL_KINDS
    assert fall_kind(fall(None, 2.0, None)) == start
    assert fall_kind(fall(1.0, 3.0, -75.0)) == turn  # a turn first, whatever the speed did
    assert fall_kind(fall(1.0, 1.6, 59.0)) == up
    assert fall_kind(fall(3.0, 2.4, 10.0)) == down
    assert fall_kind(fall(2.0, 2.3, 30.0)) == small
    m = Method("racon", "RACon", "method", "c.yaml", "m.safetensors")
    old = Method("amp", "AMP", "baseline", "a.yaml", "a.safetensors")
    falls = [fall(1.0, 3.0, 90.0, 0.5), fall(1.0, 3.0, 0.0, 1.5), fall(1.0, 3.0, 0.0, 2.5)]
    results = {"racon": {"speed_steps": {"falls": falls}}, "amp": {"speed_steps": {}}}
    header, _, row = falls_table([m, old], results)  # AMP's file predates the records
    assert header.startswith("| Method | falls | at the start |")
    assert row == "| RACon | 3 | 0 | 1 | 2 | 0 | 0 | 1.50 |"
    assert falls_table([old], results) == []


def test_common_budget_is_the_least_that_every_method_reached():
    from racon.eval.report import at_budget, common_budget

    cands = {
        "racon": [_trained(3_000_000, 1.0), _trained(6_000_000, 0.5), _trained(24_000_000, 0.3)],
        "amp": [_trained(3_100_000, 0.9), _trained(5_950_000, 0.7)],
    }
    assert common_budget(cands) == 5_950_000
    assert common_budget({"racon": cands["racon"]}) is None  # nothing to compare with
    # A snapshot a little past the budget still counts; one far past it does not.
    assert at_budget(cands["racon"], 5_950_000)["trate"] == 0.5
    assert at_budget(cands["racon"], 5_000_000)["trate"] == 1.0
    assert at_budget(cands["amp"], 2_000_000) is None


def test_a_method_naming_another_runs_curves_leaves_its_own_final_checkpoint_out(tmp_path):
    import json

    from racon.eval.report import Method, load_budget_candidates

    (tmp_path / "curves" / "racon_v3").mkdir(parents=True)
    (tmp_path / "curves" / "racon_v3" / "it00725.json").write_text(
        json.dumps(_trained(5_939_200, 0.54))
    )
    final = {"racon": {"speed_steps": _trained(15_700_000, 0.26)}}
    own = Method("racon", "RACon", "method", "c.yaml", "models/racon/last.safetensors")
    other = Method(**{**own.__dict__, "curves": "curves/racon_v3"})
    # Its own folder is empty: the final checkpoint is the one evaluation of its run.
    assert [c["trate"] for c in load_budget_candidates(tmp_path, [own], final)["racon"]] == [0.26]
    # Another run's snapshots are not mixed with a final checkpoint trained elsewhere.
    assert [c["trate"] for c in load_budget_candidates(tmp_path, [other], final)["racon"]] == [0.54]


def test_the_report_says_when_the_paper_ranks_methods_otherwise():
    from racon.eval.report import Method, paper_table, paper_verdict

    racon = Method("racon", "RACon", "method", "c", "k", paper={"trate": 0.44, "len": 99.69})
    amp = Method("amp", "AMP", "baseline", "c", "k", paper={"trate": 5.0, "len": 96.01})
    cands = {"racon": [{**_trained(100, 0.54), "len": 0.7}], "amp": [_trained(100, 0.08)]}
    assert "disagree" in paper_verdict([racon, amp], cands, 100)[0]
    assert (
        "lowest TRate in the paper and here"
        in paper_verdict([racon, amp], {"racon": [_trained(100, 0.05)], "amp": cands["amp"]}, 100)[
            0
        ]
    )
    rows = paper_table([racon, amp], cands, 100)
    assert rows[2] == "| RACon | 0.44 % | 54 % | 99.69 % | 70 % |"


def test_a_start_says_how_fast_it_moved_and_how_far_the_first_goal_turns_from_it():
    velocity = np.array([[3.0, 0.0], [0.0, 1.0], [0.05, 0.0], [1.0, 0.0]])
    goal = np.array([[-2.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    speed, turn = metrics.start_motion(velocity, goal)
    assert speed == pytest.approx([3.0, 1.0, 0.05, 1.0])
    # Running forward, asked to go back: a U-turn (±180°); from +y to the diagonal: 45° right.
    assert abs(turn[0]) == pytest.approx(180.0)
    assert turn[1] == pytest.approx(-45.0)
    # Standing at the start, or asked to stand: no direction to turn from or to.
    assert np.isnan(turn[2]) and np.isnan(turn[3])


def test_a_fall_after_the_start_alone_reports_the_start_it_followed():
    from racon.eval.run import run_course, score

    policy = load_policy("models/racon/last.safetensors")
    course = speed_steps(4, seconds=1.0, seed=5)
    rec, dbs = run_course(policy, course, ("locomotion",), seed=5)
    rec.fell_at[:] = [-1, 12, -1, 20]  # as if episodes 1 and 3 fell before any goal change
    result = score(rec, course, dbs, 5, None)
    speed, turn = metrics.start_motion(rec.actual[0], rec.commanded[0])
    assert [f["episode"] for f in result["falls"]] == [1, 3]
    for fall in result["falls"]:
        e = fall["episode"]
        assert fall["speed_before_mps"] is None  # no goal change before it
        assert fall["start_speed_mps"] == pytest.approx(speed[e], abs=0.005)
        assert fall["start_turn_deg"] == pytest.approx(turn[e], abs=0.05)


def _eval_shipped(tmp_path, course: str, episodes: int, seconds: float) -> dict:
    """``racon eval`` of the shipped model on a course, through the command line."""
    import json

    from typer.testing import CliRunner

    from racon.cli import app

    out = tmp_path / f"{course}.json"
    args = ["eval", "models/racon/last.safetensors", "--course", course]
    args += ["--episodes", str(episodes), "--seconds", str(seconds), "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert report["course"] == course and report["episodes"] == episodes
    return report


def test_racon_eval_runs_the_speed_hold_course_and_reports_the_settled_speed(tmp_path):
    report = _eval_shipped(tmp_path, "speed_hold", episodes=2, seconds=4)
    # 0.5 and 4 m/s, straight: the only change is the start, so after 3 s every alive step
    # is settled, and the windows split the alive steps whole.
    bands = report["mve_by_commanded_speed"]
    assert [b["speed_mps"][0] for b in bands] == [0.5, 4.0]
    walk = bands[0]  # a fall at 4 m/s may come before 3 s; a walk's steps settle
    assert walk["settled_steps"] > 0 and walk["settled_speed_minus_commanded_mps"] is not None
    assert walk["reference"]["settled_speed_minus_commanded_mps"] is not None
    windows = report["mve_after_goal_change"]
    assert sum(w["share"] for w in windows) == pytest.approx(1.0)
    assert windows[-1]["from_s"] == 3.0 and windows[-1]["to_s"] is None


def test_racon_eval_runs_the_reversals_course(tmp_path):
    report = _eval_shipped(tmp_path, "reversals", episodes=4, seconds=5)
    # Each fall is counted after the start or after a reversal, never after a smaller turn.
    assert all(f["turn_deg"] is None or abs(f["turn_deg"]) == 180.0 for f in report["falls"])
