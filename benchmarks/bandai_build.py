"""Benchmark: build every Bandai Namco locomotion database (walk, turns, run) and report
clip counts and wall time. The issue's target: at least 50,000 clips in under 10 minutes
on the 2-core development machine. Needs ../shared/data/mocap (non-commercial data, so
the databases go to the user cache, never into the repository).

    python benchmarks/bandai_build.py [--out benchmarks/results/bandai_build.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from racon.database.build import build_database, load_config
from racon.database.registry import cache_dir
from racon.database.sources import shared_mocap_dir

CONFIGS = ("bandai_walk", "bandai_turns", "bandai_run")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bandai_build.json"))
    args = parser.parse_args()
    if shared_mocap_dir() is None:
        raise SystemExit("../shared/data/mocap is not present; nothing to benchmark")
    config_dir = Path(__file__).resolve().parents[1] / "configs" / "databases"
    rows, total_clips, t0 = [], 0, time.perf_counter()
    for name in CONFIGS:
        start = time.perf_counter()
        db = build_database(load_config(config_dir / f"{name}.yaml"))
        db.save(cache_dir() / "databases" / name)
        seconds = time.perf_counter() - start
        total_clips += db.num_clips
        rows.append(
            {
                "database": name,
                "clips": db.num_clips,
                "motions": db.manifest["num_motions"],
                "duration_s": db.manifest["duration_s"],
                "build_s": round(seconds, 1),
            }
        )
        print(f"{name:14s} {db.num_clips:7d} clips  {seconds:6.1f} s", flush=True)
    wall = time.perf_counter() - t0
    print(f"{'total':14s} {total_clips:7d} clips  {wall:6.1f} s  (target: >= 50000 clips, < 600 s)")
    result = {
        "benchmark": "bandai_build",
        "machine": platform.processor() or platform.machine(),
        "cpus": __import__("os").cpu_count(),
        "databases": rows,
        "total_clips": total_clips,
        "wall_s": round(wall, 1),
        "date": time.strftime("%Y-%m-%d"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
