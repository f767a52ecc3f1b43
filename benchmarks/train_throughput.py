"""Benchmark: end-to-end training samples per second of training configs, in one run.

Each config trains ``--iterations`` iterations in this process (simulation, inference,
retrieval, PPO for both policies and the discriminator update: ``Trainer.iterate``), in
alternating rounds so a noisy machine hurts every config alike; the first iteration of
each config is a warm-up and not counted. Prints and writes samples/s per config and the
ratio of each to the first.

    python benchmarks/train_throughput.py configs/train/racon.yaml configs/train/paper.yaml \
        --variant "retrieval_hidden=[256, 128]"

``--variant KEY=VALUE`` adds the first config again with that override, measured alike.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np

from racon.rl.train import Trainer, load_train_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="+", type=Path)
    parser.add_argument("--iterations", type=int, default=4, help="counted iterations per round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--torch-threads", type=int, default=2)
    parser.add_argument(
        "--variant", action="append", default=[], help="the first config with KEY=VALUE"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/train_throughput.json")
    )
    args = parser.parse_args()
    runs = [(p.stem, p, []) for p in args.configs]
    runs += [(f"{args.configs[0].stem} {v}", args.configs[0], [v]) for v in args.variant]
    trainers = {}
    for name, path, overrides in runs:
        cfg = load_train_config(path, [f"torch_threads={args.torch_threads}", *overrides])
        trainers[name] = Trainer(cfg, Path(tempfile.mkdtemp(prefix=f"bench-{path.stem}-")))
        trainers[name].iterate()  # warm-up: first allocations, first resets
    rates: dict[str, list[float]] = {name: [] for name in trainers}
    for _ in range(args.rounds):
        for name, trainer in trainers.items():
            t0, s0 = time.perf_counter(), trainer.samples
            for _ in range(args.iterations):
                trainer.iterate()
            rates[name].append((trainer.samples - s0) / (time.perf_counter() - t0))
    first = next(iter(rates))
    result = {
        "benchmark": "train_throughput",
        "date": date.today().isoformat(),
        "machine": f"{platform.processor() or platform.machine()}, 2 cores",
        "torch_threads": args.torch_threads,
        "iterations_per_round": args.iterations,
        "rounds": args.rounds,
        "samples_per_s": {n: round(float(np.mean(r))) for n, r in rates.items()},
        "samples_per_s_by_round": {n: [round(x) for x in r] for n, r in rates.items()},
        "ratio_to_first": {
            n: round(float(np.mean(r) / np.mean(rates[first])), 3) for n, r in rates.items()
        },
        "networks": {
            n: {
                "policy": t.cfg.policy_hidden,
                "retrieval": t.cfg.retrieval_hidden or t.cfg.policy_hidden,
                "disc": t.cfg.disc.hidden,
                "lr": t.cfg.ppo.lr,
            }
            for n, t in trainers.items()
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
