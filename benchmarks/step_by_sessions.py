"""Benchmark: the controller's physics step by the number of sessions, at a fixed number of
slots, against a controller with exactly as many slots as sessions.

A controller serves up to ``--slots`` characters (128 by default, as ``racon serve`` does);
slots without a session are parked. This measures ``Controller.tick`` with the shipped
policy and 1, 8, 32, 64, 100 and 128 sessions on locomotion and cartwheel, in alternating
rounds, and the same number of sessions on a controller sized to them (what a step costs
at least):

    python benchmarks/step_by_sessions.py [--slots 128] [--rounds 5] [--out FILE]

It writes ``benchmarks/results/step_by_sessions.json`` unless ``--out`` names a file.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from racon.database import registry
from racon.retrieval.retriever import local_retriever
from racon.rl.checkpoint import load_policy
from racon.serving.bench import machine, open_random_sessions
from racon.serving.controller import Controller, ControllerConfig

OUT = Path(__file__).parent / "results" / "step_by_sessions.json"
CHECKPOINT = Path(__file__).parent.parent / "models" / "racon" / "last.safetensors"
SESSIONS = (1, 8, 32, 64, 100, 128)
DATABASES = ("locomotion", "cartwheel")


def controller(dbs, slots: int, sessions: int) -> Controller:
    ctl = Controller(dbs, local_retriever(dbs), ControllerConfig(slots=slots, threads=2))
    ctl.policy = load_policy(CHECKPOINT)
    open_random_sessions(ctl, DATABASES, (0.5, 2.0), count=sessions)
    for _ in range(5):
        ctl.tick()  # warm up: first retrievals, torch kernels
    return ctl


def step_ms(ctl: Controller, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        ctl.tick()
    return (time.perf_counter() - t0) / steps * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--slots", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    torch.set_num_threads(1)
    dbs = {n: registry.load(n) for n in DATABASES}
    counts = [n for n in SESSIONS if n <= args.slots]
    shared = {n: controller(dbs, args.slots, n) for n in counts}
    sized = {n: controller(dbs, n, n) for n in counts}
    times = {n: {"shared": [], "sized": []} for n in counts}
    for _ in range(args.rounds):
        for n in counts:
            times[n]["shared"].append(step_ms(shared[n], args.steps))
            times[n]["sized"].append(step_ms(sized[n], args.steps))
    rows = []
    for n in counts:
        a, b = (float(np.median(times[n][k])) for k in ("shared", "sized"))
        rows.append(
            {
                "sessions": n,
                f"step_ms_{args.slots}_slots": round(a, 2),
                "step_ms_slots_as_sessions": round(b, 2),
                "per_round": {k: [round(v, 2) for v in times[n][k]] for k in ("shared", "sized")},
            }
        )
        print(f"{n:4d} sessions: {a:6.2f} ms per step on {args.slots} slots, {b:6.2f} ms on {n}")
    result = {
        "benchmark": "step_by_sessions",
        "slots": args.slots,
        "checkpoint": str(CHECKPOINT.relative_to(CHECKPOINT.parent.parent.parent)),
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "rows": rows,
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    for ctl in (*shared.values(), *sized.values()):
        ctl.close_all()


if __name__ == "__main__":
    main()
