"""Benchmark: how much a database added at run time delays the controller's 30 Hz steps.

A controller with the shipped policy steps ``--slots`` characters on a 30 Hz clock in one
thread, as the serving loop does. Another thread takes in the zombie database the way the
store follower does with the in-process retriever (``DatabaseFollower._prepare`` and
``Controller.add_database``): read from disk, index registered with the retriever, frame
table rebuilt. Each round adds a fresh copy under a new name, read from disk again, so
its derived arrays (velocities, body positions) are computed again, as for a database
that was just registered. Reported: how long the intake took, and the steps' lateness
against their schedule while it ran and in the same length of time before it; and first,
how long deriving each committed database takes, read from disk (what every controller,
trainer and evaluation does at start):

    python benchmarks/database_intake.py [--slots 32] [--rounds 5]

It writes ``benchmarks/results/database_intake.json``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import numpy as np
import torch

from racon.database import registry
from racon.database.clipdb import ClipDatabase
from racon.retrieval.retriever import local_retriever
from racon.serving.bench import machine, open_random_sessions
from racon.serving.controller import Controller, ControllerConfig, check_database

OUT = Path(__file__).parent / "results" / "database_intake.json"
PERIOD_S = 1 / 30


class Clock(threading.Thread):
    """Ticks ``ctl`` every period; records each step's start lateness and its end."""

    def __init__(self, ctl: Controller) -> None:
        super().__init__(daemon=True)
        self.ctl = ctl
        self.stop = threading.Event()
        self.steps: list[tuple[float, float]] = []  # (scheduled start, end), monotonic

    def run(self) -> None:
        due = time.monotonic()
        while not self.stop.is_set():
            time.sleep(max(0.0, due - time.monotonic()))
            self.ctl.tick()
            self.steps.append((due, time.monotonic()))
            due += PERIOD_S
            # A late step does not make the next ones catch up in a burst (the hub's rule).
            due = max(due, time.monotonic() - PERIOD_S)

    def late_ms(self, t0: float, t1: float) -> list[float]:
        """End of each step scheduled in [t0, t1) minus its scheduled start, in ms."""
        return [1e3 * (end - due) for due, end in self.steps if t0 <= due < t1]


def take_in(ctl: Controller, retriever, folder: Path, name: str) -> dict[str, float]:
    """The follower's path for one database, timed by stage (seconds)."""
    t0 = time.perf_counter()
    db = ClipDatabase.load(folder)
    db.manifest["name"] = name
    check_database(db)
    t1 = time.perf_counter()
    retriever.register(name, db, version=1)
    t2 = time.perf_counter()
    ctl.add_database(db)
    t3 = time.perf_counter()
    return {"load_s": t1 - t0, "index_s": t2 - t1, "table_s": t3 - t2, "total_s": t3 - t0}


def derive_s(name: str) -> float:
    """Seconds to read ``name`` from disk and derive its velocities and body positions."""
    t0 = time.perf_counter()
    _ = ClipDatabase.load(registry.find(name)).body_pos  # derived on first access
    return time.perf_counter() - t0


def summary_of(late: list[float]) -> dict[str, float]:
    return {
        "steps": len(late),
        "max_ms": round(max(late), 1),
        "p90_ms": round(float(np.percentile(late, 90)), 1),
        "over_period": sum(v > 1e3 * PERIOD_S for v in late),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="models/racon/last.safetensors")
    ap.add_argument("--slots", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    torch.set_num_threads(1)  # the controller's default (TORCH_THREADS)
    derive = {n: round(derive_s(n), 3) for n in ("locomotion", "cartwheel", "zombie")}
    print(json.dumps({"derive_s": derive}))
    names = ("locomotion", "cartwheel")
    dbs = {n: registry.load(n) for n in names}
    retriever = local_retriever(dbs)
    ctl = Controller(dbs, retriever, ControllerConfig(slots=args.slots, threads=2))
    ctl.load_checkpoint(args.checkpoint)
    open_random_sessions(ctl, names, (0.5, 3.0))
    for _ in range(10):
        ctl.tick()  # warm-up: first retrievals, torch kernels

    clock = Clock(ctl)
    clock.start()
    folder = registry.find("zombie")
    rounds = []
    for r in range(args.rounds):
        time.sleep(2.0)
        t0 = time.monotonic()
        stages = take_in(ctl, retriever, folder, f"zombie_copy_{r}")
        t1 = time.monotonic()
        # Steps scheduled until a period after the intake ended can have waited on it.
        during = clock.late_ms(t0, t1 + PERIOD_S)
        before = clock.late_ms(t0 - (t1 - t0) - 1.0, t0)
        rounds.append(
            {
                **{k: round(v, 3) for k, v in stages.items()},
                "during": summary_of(during),
                "before": summary_of(before),
            }
        )
        print(json.dumps(rounds[-1]))
    time.sleep(1.0)
    clock.stop.set()
    clock.join()
    ctl.close_all()

    result = {
        "benchmark": "database_intake",
        "characters": args.slots,
        "checkpoint": args.checkpoint,
        "database": "zombie",
        "frames": int(registry.load("zombie").qpos.shape[0]),
        "derive_s": derive,
        "rounds": rounds,
        "intake_total_s_median": round(float(np.median([r["total_s"] for r in rounds])), 3),
        "step_late_max_ms_during_median": float(np.median([r["during"]["max_ms"] for r in rounds])),
        "step_late_max_ms_before_median": float(np.median([r["before"]["max_ms"] for r in rounds])),
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(json.dumps({k: v for k, v in result.items() if k.endswith("median")}))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
