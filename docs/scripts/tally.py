"""Sum evaluations over seeds: one Markdown row per folder of ``racon eval`` results.

    python docs/scripts/tally.py results/seeds/racon_sbq_it02604 results/seeds/racon_sbq_*_switch

A rule for choosing a snapshot (docs/training.md) counts falls over several seeds of a
course; this prints those counts, so a choice can be checked from the kept JSON files. For a
course that switches databases, it also counts the falls after the first switch: in the
switched-to segment (cartwheel, zombie) and after switching back, out of the characters
alive at the switch.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def summarise(results: list[dict]) -> dict:
    """Totals and means over the seeds of one checkpoint on one course."""
    episodes = sum(r["episodes"] for r in results)
    falls = sum(len(r["falls"]) for r in results)  # one entry per episode that fell
    out = {
        "course": "/".join([results[0]["course"], *results[0]["databases"]]),
        "seeds": sorted({r["seed"] for r in results}),
        "episodes": episodes,
        "falls": falls,
        "trate": falls / episodes,
        "len": sum(r["len"] * r["episodes"] for r in results) / episodes,
        "mve_mps": sum(r["mve_mps"] for r in results) / len(results),
    }
    if all(len(r["segments"]) >= 3 for r in results):
        out["alive_at_switch"] = sum(r["segments"][1]["alive_at_start"] for r in results)
        out["falls_switched"] = sum(r["segments"][1]["falls"] for r in results)
        out["falls_after_back"] = sum(r["segments"][2]["falls"] for r in results)
    return out


def row(name: str, s: dict) -> str:
    seeds = s["seeds"]
    span = f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    switch = (
        f"{s['falls_switched']} + {s['falls_after_back']} of {s['alive_at_switch']}"
        if "alive_at_switch" in s
        else ""
    )
    return (
        f"| {name} | {s['course']} | {span} | {s['falls']} of {s['episodes']} "
        f"| {100 * s['trate']:.1f} % | {100 * s['len']:.1f} % | {s['mve_mps']:.3f} | {switch} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--seeds", help="only these seeds, as FIRST-LAST (e.g. 100-104)")
    args = ap.parse_args()
    wanted = None
    if args.seeds:
        first, _, last = args.seeds.partition("-")
        wanted = range(int(first), int(last or first) + 1)
    print(
        "| results | course | seeds | falls | TRate | Len | mean MVE (m/s) "
        "| falls after the switch + after switching back, of those alive at it |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for folder in args.folders:
        results = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
        results = [r for r in results if wanted is None or r["seed"] in wanted]
        if not results:
            print(f"{folder}: no results (of those seeds)", file=sys.stderr)
            continue
        by_course: dict[tuple, list[dict]] = {}
        for r in results:
            by_course.setdefault((r["course"], *r["databases"]), []).append(r)
        for course_results in by_course.values():
            print(row(folder.name, summarise(course_results)))


if __name__ == "__main__":
    main()
