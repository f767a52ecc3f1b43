"""Falls in an evaluation's first seconds: is it the start frame, or the first goal?

    python docs/scripts/spawn_falls.py models/racon/last.safetensors --seeds 20 \\
        --out results/diagnostics/spawn_falls_racon_pb5e.json

Every seed of the speed-steps course runs twice from the same start frames: as the course
asks, and with the course's first goal (until its first change) replaced by the velocity
the character starts with, so that the stick asks for what the start frame is already
doing. If the early falls stay, the start frame is what the policy cannot handle; if they
go, the first goal is. For the as-asked run it also compares the start frames of the
episodes that fell early with those of the episodes that never fell (speed, root angular
speed, fastest joint, root height), as medians with 10th and 90th percentiles.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from racon.database import registry
from racon.eval.courses import Course, speed_steps
from racon.eval.run import run_course
from racon.rl.checkpoint import load_policy

EARLY_S = 3.0  # a fall this soon after the start counts as a start fall
FPS = 30.0


def matched_start(course: Course, start_velocity: np.ndarray) -> Course:
    """The course with each episode's first goal set to its start velocity (E, 2)."""
    direction, speed = course.direction.copy(), course.speed.copy()
    for e in range(speed.shape[1]):
        changes = np.flatnonzero(
            (course.speed[:, e] != course.speed[0, e])
            | (course.direction[:, e] != course.direction[0, e])
        )
        end = changes[0] if changes.size else speed.shape[0]
        direction[:end, e] = np.arctan2(start_velocity[e, 1], start_velocity[e, 0])
        speed[:end, e] = np.linalg.norm(start_velocity[e])
    return Course(course.name + "_matched_start", direction, speed, course.database)


def start_figures(qpos: np.ndarray, qvel: np.ndarray) -> dict[str, np.ndarray]:
    """Per start frame: what might make it hard to carry on from."""
    return {
        "speed_mps": np.linalg.norm(qvel[:, :2], axis=1),
        "root_angular_speed_rad_s": np.linalg.norm(qvel[:, 3:6], axis=1),
        "fastest_joint_rad_s": np.abs(qvel[:, 6:]).max(axis=1),
        "root_height_m": qpos[:, 2],
    }


def spread(x: np.ndarray) -> dict[str, float] | None:
    if x.size == 0:
        return None
    p10, p50, p90 = (round(float(v), 3) for v in np.percentile(x, [10, 50, 90]))
    return {"median": p50, "p10": p10, "p90": p90}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    policy = load_policy(args.checkpoint)
    db = registry.load("locomotion")
    early_steps = round(EARLY_S * FPS)
    runs = {"as_asked": {"falls": 0, "early": 0}, "matched_start": {"falls": 0, "early": 0}}
    frames = {"fell_early": [], "never_fell": []}
    for seed in range(args.seeds):
        course = speed_steps(args.episodes, seed=seed)
        rec, _ = run_course(policy, course, ("locomotion",), seed=seed)
        matched, _ = run_course(policy, matched_start(course, rec.actual[0]), ("locomotion",), seed)
        np.testing.assert_array_equal(matched.start_frame, rec.start_frame)  # same starts
        for name, r in (("as_asked", rec), ("matched_start", matched)):
            fell = r.fell_at >= 0
            runs[name]["falls"] += int(fell.sum())
            runs[name]["early"] += int((fell & (r.fell_at < early_steps)).sum())
        early = (rec.fell_at >= 0) & (rec.fell_at < early_steps)
        frames["fell_early"] += rec.start_frame[early].tolist()
        frames["never_fell"] += rec.start_frame[rec.fell_at < 0].tolist()
        print(f"seed {seed}: {runs}", flush=True)
    starts = {}
    for group, fs in frames.items():
        f = np.asarray(fs, dtype=np.int64)
        figures = start_figures(db.qpos[f].astype(float), db.qvel[f].astype(float))
        starts[group] = {"episodes": int(f.size)} | {k: spread(v) for k, v in figures.items()}
    result = {
        "checkpoint": str(args.checkpoint),
        "seeds": args.seeds,
        "episodes_per_seed": args.episodes,
        "early_s": EARLY_S,
        "runs": runs,
        "start_frames": starts,
        "database_frames": {
            k: spread(v)
            for k, v in start_figures(db.qpos.astype(float), db.qvel.astype(float)).items()
        },
    }
    text = json.dumps(result, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
