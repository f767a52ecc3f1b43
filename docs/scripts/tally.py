"""Sum evaluations over seeds: one Markdown row per folder of ``racon eval`` results.

    python docs/scripts/tally.py results/seeds/racon_sbq_it02604 results/seeds/racon_sbq_*_switch

A rule for choosing a snapshot (docs/training.md) counts falls over several seeds of a
course; this prints those counts, so a choice can be checked from the kept JSON files. For a
course that switches databases, it also counts the falls after the first switch: in the
switched-to segment (cartwheel, zombie) and after switching back, out of the characters
alive at the switch. With ``--speeds``, a second table per folder: by band of asked speed,
the speed the characters and their references held once settled (3 s after a goal change,
results since session 29), the MVE by time since the last goal change, and (results since
session 30) the median time the turns took, the characters' and their references'; for
the reversals course, the falls after a reversal per band of speed.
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


def _weighted(pairs: list[tuple[float | None, int]]) -> float | None:
    """The mean of values weighted by their counts, None values (no steps) left out."""
    total = sum(n for v, n in pairs if v is not None)
    return sum(v * n for v, n in pairs if v is not None) / total if total else None


def _signed(x: float | None) -> str:
    return "–" if x is None else f"{x:+.2f}"


def speed_rows(results: list[dict]) -> list[str]:
    """Markdown rows: per band of asked speed, the settled speed minus the asked one (the
    character's, its reference's), weighted by settled steps over the seeds; then the MVE
    per window after a goal change, weighted by each result's alive steps."""
    bands: dict[tuple, list[dict]] = {}
    for r in results:
        for b in r["mve_by_commanded_speed"]:
            bands.setdefault(tuple(b["speed_mps"]), []).append(b)
    rows = ["| asked (m/s) | settled steps | character − asked | reference − asked |"]
    rows.append("| --- | --- | --- | --- |")
    for (lo, hi), bs in sorted(bands.items()):
        n = sum(b["settled_steps"] for b in bs)
        own = _weighted([(b["settled_speed_minus_commanded_mps"], b["settled_steps"]) for b in bs])
        ref = _weighted(
            [(b["reference"]["settled_speed_minus_commanded_mps"], b["settled_steps"]) for b in bs]
        )
        rows.append(f"| {lo:g}–{hi:g} | {n} | {_signed(own)} | {_signed(ref)} |")
    rows += ["", "| after a goal change | share of steps | MVE (m/s) |", "| --- | --- | --- |"]
    alive = [sum(b["steps"] for b in r["mve_by_commanded_speed"]) for r in results]
    for i, w in enumerate(results[0]["mve_after_goal_change"]):
        windows = [r["mve_after_goal_change"][i] for r in results]
        share = sum(x["share"] * a for x, a in zip(windows, alive, strict=True)) / sum(alive)
        mve = _weighted(
            [(x["mve_mps"], round(x["share"] * a)) for x, a in zip(windows, alive, strict=True)]
        )
        span = (
            f"{w['from_s']:g}–{w['to_s']:g} s" if w["to_s"] is not None else f"{w['from_s']:g} s on"
        )
        rows.append(f"| {span} | {share:.2f} | {'–' if mve is None else f'{mve:.3f}'} |")
    return rows


def turn_rows(results: list[dict]) -> list[str]:
    """Markdown rows: over the seeds' timed turns, how many, the median seconds until the
    direction comes near the goal's (a turn never made counting as longer than any made)
    and how many were made, for the characters and their references, by the direction of
    the velocity and by the pelvis's heading."""
    spec = results[0]["turn_response_s"]
    rows = [
        f"| turns of more than {spec['min_turn_deg']:g}° at {spec['min_speed_mps']:g} m/s or "
        f"more, until within {spec['within_deg']:g}° | turns | median (s) | made |",
        "| --- | --- | --- | --- |",
    ]
    # The velocity's direction, and (since the heading was added) the pelvis's heading.
    spec_keys = ("min_turn_deg", "min_speed_mps", "within_deg")
    for who in [k for k in spec if k not in spec_keys]:
        times = [t for r in results for t in r["turn_response_s"].get(who, [])]
        made = sorted(t for t in times if t is not None)
        # The median with the turns not made last: a value only if over half were made.
        mid = (len(times) - 1) / 2
        median = (made[int(mid)] + made[int(mid + 0.5)]) / 2 if len(made) > int(mid + 0.5) else None
        shown = "–" if median is None else f"{median:.2f}"
        rows.append(f"| {who.replace('_', ' ')} | {len(times)} | {shown} | {len(made)} |")
    return rows


# The bands session 28 reported the reversals course in (its speeds lie in 1-3.5 m/s).
REVERSAL_BANDS = ((1.0, 2.0), (2.0, 2.75), (2.75, 3.5))


def reversal_rows(results: list[dict]) -> list[str]:
    """Markdown rows for the reversals course: per band of the episode's speed, the
    reversals reached alive and the falls after one, and the falls before the first. The
    course is rebuilt from each result's seed (the JSON keeps the falls, not the goals)."""
    from racon.eval.courses import reversals

    reached, fell, at_start = [0] * len(REVERSAL_BANDS), [0] * len(REVERSAL_BANDS), 0
    for r in results:
        course = reversals(r["episodes"], r["seconds"], seed=r["seed"])
        fall_at = {f["episode"]: f["at_s"] for f in r["falls"]}
        steps_per_s = course.speed.shape[0] / r["seconds"]
        for e in range(r["episodes"]):
            speed = course.speed[0, e]
            band = next(
                i
                for i, (_, hi) in enumerate(REVERSAL_BANDS)
                if speed < hi or i == len(REVERSAL_BANDS) - 1
            )
            times = [
                (t + 1) / steps_per_s
                for t in range(course.direction.shape[0] - 1)
                if course.direction[t + 1, e] != course.direction[t, e]
            ]
            fall = fall_at.get(e)
            reached[band] += sum(1 for t in times if fall is None or fall > t)
            if fall is not None:
                if times and fall > times[0]:
                    fell[band] += 1
                else:
                    at_start += 1
    rows = ["| speed (m/s) | reversals reached | falls after one |", "| --- | --- | --- |"]
    rows += [
        f"| {lo:g}–{hi:g} | {n} | {f} |"
        for (lo, hi), n, f in zip(REVERSAL_BANDS, reached, fell, strict=True)
    ]
    rows.append(f"| before the first reversal | | {at_start} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--seeds", help="only these seeds, as FIRST-LAST (e.g. 100-104)")
    ap.add_argument(
        "--speeds", action="store_true", help="also the settled speed per asked speed band"
    )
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
    tables: list[tuple[str, list[dict]]] = []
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
            if args.speeds:
                tables.append((folder.name, course_results))
    for name, course_results in tables:
        print(f"\n{name} ({course_results[0]['course']}):\n")
        if course_results[0]["course"] == "reversals":
            print("\n".join(reversal_rows(course_results)) + "\n")
        if not all("mve_after_goal_change" in r for r in course_results):
            print(f"{name}: some results predate session 29, no settled speeds", file=sys.stderr)
            continue
        print("\n".join(speed_rows(course_results)))
        if all("turn_response_s" in r for r in course_results):
            print()
            print("\n".join(turn_rows(course_results)))


if __name__ == "__main__":
    main()
