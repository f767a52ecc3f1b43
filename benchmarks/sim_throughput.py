"""Benchmark: batched simulation with policy inference against raw MuJoCo stepping.

Character control steps per second (4 physics substeps each, 256 characters, 2 MuJoCo
threads, the training config's [512, 256] MLPs, two torch threads as in training) of
1. raw ``mujoco.rollout`` stepping of the same states with the same PD targets,
2. simulation with policy inference (control observation, controller MLP, PD targets,
   ``BatchSim.step``), the ratio 2 / 1 has a target of 0.7,
3. the controller's whole physics-mode step (retrieval policy, batched retrieval and
   stitching, falls and respawns, frames), in alternating rounds in the same run.

    python benchmarks/sim_throughput.py [--out benchmarks/results/sim_throughput.json]
    racon bench sim                       # the same
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from racon.serving.bench import bench_sim, write


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/sim_throughput.json"))
    args = parser.parse_args()
    result = bench_sim(slots=args.slots, rounds=args.rounds, steps=args.steps)
    write(result, args.out)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
