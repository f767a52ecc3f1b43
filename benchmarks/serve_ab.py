"""Benchmark: the serving benchmark for several versions of the controller, in alternating runs.

The client, the bare 30 Hz loop and the measurement are this checkout's; only the server
process changes between the variants:

- ``baseline`` (with ``--baseline-src``): the ``src`` folder of another checkout (for
  example ``git worktree add /tmp/old COMMIT``), put first on the server's PYTHONPATH;
- ``this_checkout``: this checkout's server with the characters stepped in the serving
  process (``SIM_PROCESS`` off, the default until 2026-12-22) and ``GC_FREEZE`` off (the
  variant below turns it on);
- ``this_checkout_sim_process`` (with ``--sim-process``): the same with the characters
  stepped in a process of their own (``RACON_CONTROLLER_SIM_PROCESS``);
- ``this_checkout_sim_process_threadsN`` (with ``--sim-process-threads N``): that, with N
  MuJoCo threads (``RACON_CONTROLLER_THREADS``) where the default is 2. On two cores, one
  thread leaves the other core to the serving process's event loop;
- ``this_checkout_gc_freeze`` (with ``--gc-freeze``): this checkout's server with what its
  start-up left alive frozen out of the garbage collector's reach
  (``RACON_CONTROLLER_GC_FREEZE``).

A noisy machine then hurts every variant alike, and the rounds show how much it moved.
Every other round runs the variants in reverse order (A B, B A, A B, ...), so that none of
them always runs first: a machine that slows down or warms up during a round would otherwise
favour one of them every time.

    python benchmarks/serve_ab.py --baseline-src /tmp/old/src --sim-process --rounds 2 \
        --checkpoint models/racon/last.safetensors --out benchmarks/results/serve_ab.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
from pathlib import Path

from racon.serving.bench import bench_serve, write

HERE = Path(__file__).resolve().parents[1] / "src"


def commit_of(src: Path) -> str:
    out = subprocess.run(
        ["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip() or "unknown"


def summary(run: dict) -> dict:
    return {
        "received_within_one_period": run["client"]["share_received_within_one_period_of_schedule"],
        "client_lateness_ms_p50_p99": [
            run["client"]["lateness_ms"]["p50"],
            run["client"]["lateness_ms"]["p99"],
        ],
        "sent_within_one_period": run["server"]["share_sent_within_one_period_of_schedule"],
        "mean_step_ms": run["server"]["mean_step_ms"],
        "ticks_skipped": run["server"]["ticks_skipped"],
        "bare_loop_within_one_period": run["bare_30hz_loop"]["share_within_one_period"],
        "gc_pauses": run["server"]["gc_pauses"],
        "cpu_during_run": run["cpu_during_run"],
        "raw_mujoco_before_after": run["raw_mujoco_control_steps_per_s_before_after"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", type=Path, default=None)
    ap.add_argument("--sim-process", action="store_true", help="add the sim-process variant")
    ap.add_argument(
        "--sim-process-threads", type=int, default=None, help="add it with this many threads"
    )
    ap.add_argument("--gc-freeze", action="store_true", help="add the gc-freeze variant")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--streams", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--checkpoint", default=None, help="physics mode with it")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/serve_ab.json"))
    args = ap.parse_args()
    # name: (server's src, sim_process, MuJoCo threads or None for the default, gc_freeze)
    variants: dict[str, tuple[Path, bool, int | None, bool]] = {}
    if args.baseline_src is not None:
        if not (args.baseline_src / "racon").is_dir():
            raise SystemExit(f"{args.baseline_src} holds no racon package")
        variants["baseline"] = (args.baseline_src.resolve(), False, None, False)
    variants["this_checkout"] = (HERE, False, None, False)
    if args.sim_process:
        variants["this_checkout_sim_process"] = (HERE, True, None, False)
    if args.sim_process_threads is not None:
        name = f"this_checkout_sim_process_threads{args.sim_process_threads}"
        variants[name] = (HERE, True, args.sim_process_threads, False)
    if args.gc_freeze:
        variants["this_checkout_gc_freeze"] = (HERE, False, None, True)
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    before = {k: os.environ.get(k) for k in ("PYTHONPATH", "RACON_CONTROLLER_THREADS")}
    try:
        for r in range(args.rounds):
            order = list(variants.items())
            if r % 2:
                order.reverse()
            for name, (src, sim_process, threads, gc_freeze) in order:
                # bench_serve starts the server with this process's environment.
                os.environ["PYTHONPATH"] = str(src)
                if threads is None:
                    os.environ.pop("RACON_CONTROLLER_THREADS", None)
                else:
                    os.environ["RACON_CONTROLLER_THREADS"] = str(threads)
                run = bench_serve(
                    args.streams,
                    args.seconds,
                    checkpoint=args.checkpoint,
                    sim_process=sim_process,
                    gc_freeze=gc_freeze,
                )
                runs[name].append(summary(run))
                print(r, name, json.dumps(runs[name][-1]), flush=True)
    finally:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    write(
        {
            "benchmark": "serve_ab",
            "streams": args.streams,
            "seconds_measured": args.seconds,
            "mode": "physics" if args.checkpoint else "kinematic",
            "order": "alternating; the variants' order reversed every other round",
            "commits": {name: commit_of(src) for name, (src, *_) in variants.items()},
            "runs": runs,
            "machine": run["machine"],
            "date": run["date"],
        },
        args.out,
    )


if __name__ == "__main__":
    main()
