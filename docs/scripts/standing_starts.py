"""Where slow references come from at a slow asked speed, and the MVE without them.

    python docs/scripts/standing_starts.py models/racon/last.safetensors --seeds 0-9 \\
        --out results/diagnostics/standing_starts_racon_c3.json

Runs the speed-steps course on the locomotion database per seed twice: as the database is,
and with the keys of the clips that start in the first ``--lead-s`` seconds of the named
motions left out (their frames stay, so a reference already playing goes on). The first
run says, over the settled steps (``SETTLED_S`` after a change) asked for a speed in
``--band``, which motions the references came from, overall and where they moved more than
0.25 m/s slower than asked, and how far into their motion they were. A diagnostic for a
database's contents: nothing here changes a database. The result named above was measured
on the locomotion set before session 37 rebuilt it without those starts; on the set as
committed now the named motions start no clip there, so both runs are the same.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
from pathlib import Path

import numpy as np

from racon.database import registry
from racon.eval import metrics
from racon.eval.courses import speed_steps
from racon.eval.run import run_course
from racon.rl.checkpoint import load_policy

FPS = 30.0
SETTLED_S = 3.0
SLOW_MPS = 0.25
# The locomotion set's two walks that start from standing, and their mirrored copies.
STANDING_STARTS = ("cmu_55_04", "cmu_55_04_mirrored", "cmu_10_04", "cmu_10_04_mirrored")


def without_leads(db, motions: tuple[str, ...], lead_frames: int):
    """``db`` with the keys of the clips starting in each named motion's first frames left out."""
    names = [m["name"] for m in db.manifest["motions"]]
    drop = np.zeros(db.num_clips, dtype=bool)
    for name in motions:
        i = names.index(name)
        drop |= (db.clip_motion == i) & (db.clip_start - db.motion_start[i] < lead_frames)
    keep = ~drop
    return dataclasses.replace(
        db, clip_start=db.clip_start[keep], clip_motion=db.clip_motion[keep], keys=db.keys[keep]
    ), int(drop.sum())


def settled(speed: np.ndarray) -> np.ndarray:
    """(T, E) steps at least SETTLED_S after the last change of the asked speed."""
    since = np.zeros_like(speed)
    for t in range(1, speed.shape[0]):
        since[t] = np.where(speed[t] == speed[t - 1], since[t - 1] + 1, 0)
    return since >= SETTLED_S * FPS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--seeds", default="0-9", help="FIRST-LAST")
    ap.add_argument("--band", type=float, nargs=2, default=(0.5, 1.0), metavar=("LO", "HI"))
    ap.add_argument("--motions", nargs="+", default=list(STANDING_STARTS))
    ap.add_argument("--lead-s", type=float, default=1.0)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    first, last = (int(x) for x in args.seeds.split("-"))
    policy = load_policy(args.checkpoint)
    db = registry.load("locomotion")
    names = [m["name"] for m in db.manifest["motions"]]
    trimmed, dropped = without_leads(db, tuple(args.motions), round(args.lead_s * FPS))
    counts = {"all": collections.Counter(), "slow": collections.Counter()}
    slow_position, seeds = [], []
    for seed in range(first, last + 1):
        course = speed_steps(args.episodes, seed=seed)
        row = {"seed": seed}
        for label, database in (("as_is", db), ("without_leads", trimmed)):
            rec, _ = run_course(
                policy, course, ("locomotion",), seed, loaded={"locomotion": database}
            )
            row[label] = {
                "falls": int((rec.fell_at >= 0).sum()),
                "mve_mps": metrics.velocity_error(rec.commanded, rec.actual, rec.alive),
                "mve_reference_mps": metrics.velocity_error(
                    rec.commanded, rec.reference, rec.alive
                ),
            }
            if label == "as_is":
                lo, hi = args.band
                band = settled(course.speed) & rec.alive & (course.speed >= lo)
                band &= course.speed < hi
                slow = band & (np.linalg.norm(rec.reference, axis=-1) < course.speed - SLOW_MPS)
                motion = np.searchsorted(db.motion_start, rec.ref_frame, side="right") - 1
                counts["all"].update(names[i] for i in motion[band])
                counts["slow"].update(names[i] for i in motion[slow])
                slow_position += list((rec.ref_frame - db.motion_start[motion])[slow])
        seeds.append(row)
        print(json.dumps(row))
    labels = ("as_is", "without_leads")
    summary = {
        "checkpoint": args.checkpoint,
        "band_mps": list(args.band),
        "left_out": {"motions": args.motions, "lead_s": args.lead_s, "keys": dropped},
        "band_steps": sum(counts["all"].values()),
        "band_steps_slow": sum(counts["slow"].values()),
        "motions_band": counts["all"].most_common(10),
        "motions_slow": counts["slow"].most_common(10),
        "slow_frame_in_motion_p10_p50_p90": np.quantile(slow_position, [0.1, 0.5, 0.9]).tolist()
        if slow_position
        else None,
        "mean": {
            label: {k: float(np.mean([r[label][k] for r in seeds])) for k in seeds[0][label]}
            for label in labels
        },
        "falls": {label: sum(r[label]["falls"] for r in seeds) for label in labels},
        "seeds": seeds,
    }
    print(json.dumps({k: summary[k] for k in ("mean", "falls", "motions_slow")}))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
