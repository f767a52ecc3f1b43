"""Run trained policies on a course and measure them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from racon.database import registry
from racon.env.goals import GoalConfig
from racon.env.observations import discriminator_state
from racon.env.racon_env import EnvConfig, RaconEnv
from racon.eval import encoder as motion_encoder
from racon.eval import metrics, motion_stats
from racon.eval.courses import Course, segments
from racon.motion.quat import tilt_from_upright_deg, yaw
from racon.retrieval.retriever import LocalRetriever
from racon.rl.checkpoint import Policy
from racon.sim.humanoid import ROOT_QPOS

CURVE_STEP = 3  # the speed error after a step is reported every 0.1 s
# Seconds after a goal change from which a character counts as settled at the asked speed:
# the speed error after a step of the shipped model falls to its floor by then.
SETTLE_S = 3.0
# The turns timed (metrics.turn_response_s): those of session 29's measure of the lag.
TURN = {"min_turn_deg": 45.0, "min_speed_mps": 1.0, "within_deg": 30.0}
GENERATED_STRIDE = 5  # frames between the starts of generated windows
REAL_STRIDE = 5
MMODALITY_PAIRS = 100
# How an episode starts. frame: reference state initialisation as in training, a random
# frame of a random clip turned to a random heading (every result before session 17);
# clip: a random clip's first frame facing the first goal (the controller service's start
# in session 17); matched: facing the first goal, on a clip whose first frame moves as the
# goal asks (the controller service's start since session 18: what a player gets).
STARTS = ("frame", "clip", "matched")


@dataclasses.dataclass
class Recording:
    """What one course run leaves behind, per step and episode."""

    commanded: np.ndarray  # (T, E, 2) m/s
    actual: np.ndarray  # (T, E, 2)
    reference: np.ndarray  # (T, E, 2) the retrieved reference's velocity
    states: np.ndarray  # (T, E, 53) discriminator states
    tilt_deg: np.ndarray  # (T, E) angle of the pelvis from upright
    qpos: np.ndarray  # (T, E, 35) the simulated character, for film strips
    ref_qpos: np.ndarray  # (T, E, 35) the retrieved reference it follows
    alive: np.ndarray  # (T, E) the episode had not ended before this step
    fell_at: np.ndarray  # (E,) step of the fall, -1 if none
    lengths: np.ndarray  # (E,) steps survived
    # (E,) the frame of the evaluated databases (concatenated) each episode started on,
    # and (T, E) the reference frame each step followed; None through the services, whose
    # frames do not say it.
    start_frame: np.ndarray | None = None
    ref_frame: np.ndarray | None = None


def run_course(
    policy: Policy,
    course: Course,
    databases: tuple[str, ...],
    seed: int = 0,
    progress=None,
    flag: str = "sample",
    start: str = "frame",
    loaded: dict | None = None,
):
    """One episode per course column, all in parallel; the first episode of each slot counts.
    ``progress(done, total)`` is called every second of simulated time; ``flag`` is the
    retrieve-flag rule (``Policy.retrieval_actions``); ``start`` is one of ``STARTS``;
    ``loaded`` maps database names to databases to use instead of the registry's."""
    if start not in STARTS:
        raise ValueError(f"unknown start '{start}' (known: {', '.join(STARTS)})")
    steps, episodes = course.speed.shape
    env_cfg = dataclasses.replace(
        EnvConfig(**policy.env_settings),
        num_envs=episodes,
        databases=databases,
        # Every episode starts on the course's first database.
        database_probs=tuple(float(i == course.database[0, 0]) for i in range(len(databases))),
        episode_s=steps / 30.0 + 1.0,
        goals=GoalConfig(),
    )
    loaded = loaded or {}
    dbs = {n: loaded[n] if n in loaded else registry.load(n) for n in databases}
    retriever = LocalRetriever()
    for name, db in dbs.items():
        retriever.register(name, db)
    env = RaconEnv(env_cfg, dbs, retriever, seed=seed)
    if start != "frame":
        _start_as_a_session(env, course, np.random.default_rng([seed, 2]), start == "matched")
    flags_rng = np.random.default_rng([seed, 1])  # the retrieve flags' own stream
    rec = Recording(
        commanded=np.zeros((steps, episodes, 2)),
        actual=np.zeros((steps, episodes, 2)),
        reference=np.zeros((steps, episodes, 2)),
        states=np.zeros((steps, episodes, 53), dtype=np.float32),
        tilt_deg=np.zeros((steps, episodes)),
        qpos=np.zeros((steps, episodes, 35), dtype=np.float32),
        ref_qpos=np.zeros((steps, episodes, 35), dtype=np.float32),
        alive=np.zeros((steps, episodes), dtype=bool),
        fell_at=np.full(episodes, -1),
        lengths=np.full(episodes, steps),
        start_frame=env.ref_frame.copy(),
        ref_frame=np.zeros((steps, episodes), dtype=np.int64),
    )
    alive = np.ones(episodes, dtype=bool)
    idx = np.arange(episodes)
    for t in range(steps):
        env.db_index[:] = course.database[t]
        env.goals.set(idx, course.direction[t], course.speed[t])
        sim = env.sim
        rec.commanded[t] = env.goals.velocity
        rec.actual[t] = sim.qvel[:, :2]
        rec.states[t] = discriminator_state(sim.qpos, sim.qvel, sim.body_pos)
        rec.tilt_deg[t] = tilt_from_upright_deg(sim.qpos[:, 3:ROOT_QPOS])
        rec.qpos[t] = sim.qpos
        rec.alive[t] = alive
        retrieving = env.retrieving_database_names()
        env.retrieve(
            *policy.retrieval_actions(env.retrieval_observation(), flags_rng, flag, retrieving)
        )
        action = policy.control_actions(env.control_observation(), env.acting_database_names())
        ref_qpos, ref_qvel, _ = env.reference_state(1)
        rec.ref_frame[t] = env.ref_frame + 1  # the frame of rec.reference and ref_qpos
        rec.reference[t] = ref_qvel[:, :2]
        rec.ref_qpos[t] = ref_qpos
        res = env.step(action)
        ended = alive & res.done
        rec.fell_at[ended & res.fell] = t
        rec.lengths[ended] = t + 1
        alive &= ~res.done
        if progress is not None and (t + 1) % 30 == 0:
            progress(t + 1, steps)
    env.close()
    return rec, dbs


def _start_as_a_session(
    env: RaconEnv, course: Course, rng: np.random.Generator, matched: bool
) -> None:
    """Every episode starts as a session of the controller service does: facing the first
    goal, on the first frame of a clip of its database that moves as the goal asks
    (``matched``), or of a random clip."""
    d = int(course.database[0, 0])
    if matched:
        goal_local = np.stack([course.speed[0], np.zeros(env.n)], axis=1)
        frames = env.table.matched_starts(d, goal_local, rng)
    else:
        frames = env.table.clip_start(d, rng.integers(env.table.dbs[d].num_clips, size=env.n))
    env.place(np.arange(env.n), frames, np.zeros((env.n, 3)), course.direction[0])


def _steady(course: Course, where: np.ndarray) -> np.ndarray:
    """(M,) windows whose speed and database were held from 1 s before their start to
    their end: the character had time to settle on one control signal."""
    lead = motion_stats.WINDOW_FRAMES
    keep = np.zeros(len(where), dtype=bool)
    for k, (e, t) in enumerate(where):
        lo, hi = t - lead, t + motion_stats.WINDOW_FRAMES
        if lo < 0:
            continue
        keep[k] = (
            np.all(course.speed[lo:hi, e] == course.speed[t, e])
            and np.all(course.database[lo:hi, e] == course.database[t, e])
            and np.all(course.direction[lo:hi, e] == course.direction[t, e])
        )
    return keep


def _embedders(encoder_path: Path | None):
    """Named window embeddings: the plain kinematic summary, and the trained encoder if one
    is given and loads."""
    out = {"kinematic": motion_stats.kinematic_features}
    if encoder_path is not None:
        trained = motion_encoder.load_encoder(encoder_path)
        out["encoder"] = lambda w: motion_encoder.embed(trained.encoder, w)
    return out


def _halves_fid(db, embed) -> float:
    """FID between the windows of a database's even and odd motions."""
    states = motion_encoder.database_states(db)
    halves = [
        embed(
            motion_stats.motion_windows(
                states, db.motion_start[parity::2], db.motion_length[parity::2], REAL_STRIDE
            )
        )
        for parity in (0, 1)
    ]
    return motion_stats.frechet_distance(*halves)


def distribution_metrics(
    rec: Recording,
    course: Course,
    dbs: dict,
    encoder_path: Path | None,
    seed: int = 0,
) -> dict:
    """FID per course segment against every evaluated database, MModality of the steady
    windows next to the real data's, in each embedding."""
    names = list(dbs)
    rng = np.random.default_rng(seed)
    gen, where = motion_stats.windows(rec.states, rec.alive, GENERATED_STRIDE)
    real = {n: motion_encoder.real_windows(db, REAL_STRIDE) for n, db in dbs.items()}
    out: dict = {"segments": []}
    embedders = _embedders(encoder_path)
    gen_emb = {k: f(gen) for k, f in embedders.items()}
    real_emb = {k: {n: f(w) for n, w in real.items()} for k, f in embedders.items()}
    for d, lo, hi in segments(course.database):
        start = where[:, 1] if len(where) else np.zeros(0, dtype=np.int64)
        inside = (start >= lo) & (start + motion_stats.WINDOW_FRAMES <= hi)
        seg = {
            "database": names[d],
            "start_s": lo / 30.0,
            "end_s": hi / 30.0,
            "windows": int(inside.sum()),
            "fid": {
                k: {
                    n: motion_stats.frechet_distance(gen_emb[k][inside], r)
                    for n, r in reals.items()
                }
                for k, reals in real_emb.items()
            },
        }
        out["segments"].append(seg)
    steady = _steady(course, where) if len(where) else np.zeros(0, dtype=bool)
    e, t = where[steady, 0], where[steady, 1]
    groups = course.database[t, e] * 1000 + motion_stats.speed_groups(course.speed[t, e])
    # The floor a perfect method would reach: real against real, motions split in two.
    out["real_fid_halves"] = {
        k: {n: _halves_fid(db, f) for n, db in dbs.items()} for k, f in embedders.items()
    }
    out["multimodality"] = {}
    for k in embedders:
        generated = motion_stats.multimodality(gen_emb[k][steady], groups, MMODALITY_PAIRS, rng)
        per_db = {}
        for n, w in real.items():
            speed = np.linalg.norm(w[:, :, 4:6].mean(axis=1), axis=1)
            per_db[n] = motion_stats.multimodality(
                real_emb[k][n], motion_stats.speed_groups(speed), MMODALITY_PAIRS, rng
            )
        out["multimodality"][k] = {"generated": generated, "real": per_db}
    return out


def evaluate(
    policy: Policy,
    course: Course,
    databases: tuple[str, ...],
    seed: int = 0,
    encoder_path: Path | None = None,
    progress=None,
    flag: str = "sample",
    start: str = "frame",
) -> dict:
    rec, dbs = run_course(policy, course, databases, seed, progress, flag, start)
    return score(rec, course, dbs, seed, encoder_path)


def _at_start(fall: dict, values: np.ndarray, digits: int) -> float | None:
    """``values`` (E,) of the fall's episode, for a fall that followed the start alone."""
    value = float(values[fall["episode"]])
    return None if fall["speed_before_mps"] is not None or np.isnan(value) else round(value, digits)


def _rounded(x: float | None, digits: int) -> float | None:
    return None if x is None else round(x, digits)


def score(
    rec: Recording, course: Course, dbs: dict, seed: int = 0, encoder_path: Path | None = None
) -> dict:
    """The figures of one recorded course run (in process, or streamed by the services)."""
    steps = course.speed.shape[0]
    fell = rec.fell_at >= 0
    result = {
        "episodes": course.speed.shape[1],
        "seconds": steps / 30.0,
        "trate": metrics.termination_rate(fell),
        "len": metrics.mean_length(rec.lengths, steps),
        "mve_mps": metrics.velocity_error(rec.commanded, rec.actual, rec.alive),
        "mve_reference_mps": metrics.velocity_error(rec.commanded, rec.reference, rec.alive),
        "speed_error_after_step_dt_s": CURVE_STEP / 30.0,
        "speed_error_after_step_mps": [
            None if np.isnan(x) else round(float(x), 3)
            for x in metrics.error_after_steps(course.speed, rec.actual, rec.alive, 30.0)[
                ::CURVE_STEP
            ]
        ],
    }
    changed = metrics.goal_changed(course.speed, course.direction)
    since = metrics.steps_since_change(changed)
    result["mve_after_goal_change"] = metrics.velocity_error_after_change(
        rec.commanded, rec.actual, rec.alive, since, 30.0
    )
    # How long the turns take, the character's and its reference's, by the direction of the
    # velocity and by the pelvis's heading: the character's velocity turning behind the
    # reference it follows shows here (session 29: about 0.4 s), and whether it faces the
    # new way late or faces it and runs on (session 30: the second, mostly).
    directions = {
        "character": metrics.velocity_direction(rec.actual),
        "reference": metrics.velocity_direction(rec.reference),
        "character_heading": yaw(rec.qpos[..., 3:ROOT_QPOS].astype(np.float64)),
        "reference_heading": yaw(rec.ref_qpos[..., 3:ROOT_QPOS].astype(np.float64)),
    }
    result["turn_response_s"] = {
        **TURN,
        **{
            who: [
                _rounded(x, 3)
                for x in metrics.turn_response_s(
                    rec.commanded, direction, rec.alive, changed, 30.0, **TURN
                )
            ]
            for who, direction in directions.items()
        },
    }
    # Where the error comes from: per band of commanded speed, the character and the
    # reference it follows (a character slower than its reference at the top speeds), also
    # once it has had SETTLE_S to reach the asked speed.
    settled = since >= SETTLE_S * 30.0
    ref_keys = ("mve_mps", "speed_minus_commanded_mps", "settled_speed_minus_commanded_mps")
    result["mve_by_commanded_speed"] = [
        {**own, "reference": {k: ref[k] for k in ref_keys}}
        for own, ref in zip(
            metrics.velocity_error_by_speed(rec.commanded, rec.actual, rec.alive, settled=settled),
            metrics.velocity_error_by_speed(
                rec.commanded, rec.reference, rec.alive, settled=settled
            ),
            strict=True,
        )
    ]
    # When the falls came: seconds after the last goal change (the start counts as one),
    # and which change it was.
    falls = metrics.goal_changes_before(course.speed, course.direction, rec.fell_at)
    result["falls_s_after_goal_change"] = [round(f["steps_since"] / 30.0, 2) for f in falls]
    # A fall before any goal change follows the start: how fast the start frame moved and
    # how far the first goal turned from it (most such falls are U-turns asked at a run).
    start_speed, start_turn = metrics.start_motion(rec.actual[0], rec.commanded[0])
    result["falls"] = [
        {
            "episode": f["episode"],
            "at_s": round(float(rec.fell_at[f["episode"]]) / 30.0, 2),
            "s_after_goal_change": round(f["steps_since"] / 30.0, 2),
            "speed_before_mps": _rounded(f["speed_before_mps"], 2),
            "speed_after_mps": round(f["speed_after_mps"], 2),
            "turn_deg": _rounded(f["turn_deg"], 1),
            "start_speed_mps": _at_start(f, start_speed, 2),
            "start_turn_deg": _at_start(f, start_turn, 1),
        }
        for f in falls
    ]
    dist = distribution_metrics(rec, course, dbs, encoder_path, seed)
    ref_tilt = tilt_from_upright_deg(rec.ref_qpos[..., 3:ROOT_QPOS])
    for seg, (_, lo, hi) in zip(dist["segments"], segments(course.database), strict=True):
        at_start = rec.alive[lo]
        falls = fell & (rec.fell_at >= lo) & (rec.fell_at < hi)
        # Each episode alive at the segment's start: its largest tilt while still alive, and
        # its reference's: whether a character that does not roll was given a clip that does.
        alive = rec.alive[lo:hi]
        seg.update(
            {
                "alive_at_start": int(at_start.sum()),
                "falls": int(falls.sum()),
                "trate": float(falls.sum() / max(at_start.sum(), 1)),
                "tilt_max_deg_median": metrics.median_peak_tilt(
                    rec.tilt_deg[lo:hi], alive, at_start
                ),
                "reference_tilt_max_deg_median": metrics.median_peak_tilt(
                    ref_tilt[lo:hi], alive, at_start
                ),
            }
        )
    result["segments"] = dist["segments"]
    result["multimodality"] = dist["multimodality"]
    result["real_fid_halves"] = dist["real_fid_halves"]
    result["encoder"] = str(encoder_path) if encoder_path is not None else None
    return without_nan(result)


def without_nan(value):
    """JSON has no NaN: a figure that could not be measured (no windows, no survivors)
    becomes null."""
    if isinstance(value, dict):
        return {k: without_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [without_nan(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
