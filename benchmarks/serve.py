"""Benchmark: the controller serving N concurrent Drive streams at 30 Hz.

Starts ``racon controller serve`` as its own process, drives N streams from this process
(25 per channel), and runs a bare 30 Hz asyncio timer loop as a third process at the same
time. Reports the share of frames within one frame period of their schedule (as sent by the
server, from its lateness histogram, and as received here), the bare loop's oversleep, the
goal-to-frame latency (a new goal until a frame echoes it) and the time until the
character's velocity turns to a new heading.

    python benchmarks/serve.py [--streams 100] [--seconds 20] [--checkpoint CKPT]
    racon bench serve                     # the same
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from racon.serving.bench import bench_serve, write


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--checkpoint", type=str, default=None, help="physics mode with it")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/serve.json"))
    args = parser.parse_args()
    result = bench_serve(streams=args.streams, seconds=args.seconds, checkpoint=args.checkpoint)
    write(result, args.out)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
