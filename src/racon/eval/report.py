"""``racon report``: docs/results.md and its plots, from committed result files only.

Layout of the results folder (``results/``):

    methods.yaml                      the methods: name, label, role, config, checkpoint
    eval/<method>/speed_steps.json    ``racon eval`` on the speed-steps course (Table 1, 2, Fig. 6)
    eval/<method>/database_switch.json  locomotion -> cartwheel -> locomotion (Fig. 1)
    eval/<method>/plugin_zombie.json  locomotion -> zombie, a database never trained on (Fig. 5)

    curves/<run>/itNNNNN.json         ``racon eval`` of a run's snapshots (speed-steps course)

Training curves come from the ``metrics.csv`` beside each method's checkpoint. A method
without a result file is listed as not measured: the report never fills a gap.

Methods trained for different lengths are also compared at one budget: the most training
samples that every method has a speed-steps evaluation for, from its final checkpoint or
one of its snapshots (``curves/<name>``); a method whose final checkpoint came from another
run names the folder of the run to use instead (``curves`` in methods.yaml).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from statistics import median

import yaml

COURSES = ("speed_steps", "database_switch", "plugin_zombie")
ROLES = ("method", "ablation", "baseline")


@dataclass(frozen=True)
class Method:
    name: str
    label: str
    role: str
    config: str
    checkpoint: str
    note: str = ""
    curves: str = ""  # snapshot evaluations, relative to the results folder
    # Fig. 7's training curve (metrics.csv of a run, from the repository root) when it is not
    # the checkpoint's own: a later run of the same config, to set beside the ablation's.
    training_curve: str = ""
    paper: dict | None = None  # the paper's figures for this method (Tables 1-2): trate, len %

    @property
    def curves_dir(self) -> str:
        return self.curves or f"curves/{self.name}"


def load_methods(results: Path) -> list[Method]:
    data = yaml.safe_load((results / "methods.yaml").read_text()) or {}
    methods = [Method(**m) for m in data.get("methods", [])]
    for m in methods:
        if m.role not in ROLES:
            raise ValueError(f"method {m.name}: role must be one of {', '.join(ROLES)}")
    return methods


def load_results(results: Path, methods: list[Method]) -> dict[str, dict[str, dict]]:
    """{method: {course: result}} for the files that exist."""
    out: dict[str, dict[str, dict]] = {}
    for m in methods:
        for course in COURSES:
            path = results / "eval" / m.name / f"{course}.json"
            if path.is_file():
                out.setdefault(m.name, {})[course] = json.loads(path.read_text())
    return out


def load_curve(path: Path) -> list[dict[str, float]] | None:
    if not path.is_file():
        return None
    with path.open() as f:
        return [
            {k: float(v) for k, v in row.items() if v not in ("", "nan", None)}
            for row in csv.DictReader(f)
        ]


def load_budget_candidates(results: Path, methods: list[Method], final: dict) -> dict:
    """{method: [speed-steps results that say how far they were trained]}: the snapshots of
    ``curves/<name>`` and the final checkpoint, from one run; or, for a method that names its
    ``curves`` folder (another run of its config), that run's evaluations only."""
    out: dict[str, list[dict]] = {}
    for m in methods:
        found = sorted((results / m.curves_dir).glob("*.json"))
        cands = [json.loads(p.read_text()) for p in found]
        if not m.curves and "speed_steps" in final.get(m.name, {}):
            cands.append(final[m.name]["speed_steps"])
        cands = [c for c in cands if "samples" in c.get("trained", {})]
        if cands:
            out[m.name] = cands
    return out


# --- equal budget (pure) -------------------------------------------------------------------


def common_budget(candidates: dict[str, list[dict]]) -> int | None:
    """The most samples every method reached: the smallest of the methods' largest."""
    if len(candidates) < 2:
        return None
    return min(max(c["trained"]["samples"] for c in cs) for cs in candidates.values())


def at_budget(cands: list[dict], budget: int, slack: float = 0.02) -> dict | None:
    """The evaluation trained longest within the budget (a snapshot can land a little past
    it: iterations are whole, and snapshots fall on training time, not on samples)."""
    within = [c for c in cands if c["trained"]["samples"] <= budget * (1 + slack)]
    return max(within, key=lambda c: c["trained"]["samples"], default=None)


def budget_table(methods: list[Method], candidates: dict, budget: int) -> list[str]:
    rows = [
        "| Method | Samples (M) | Training (h) | MVE (m/s) ↓ | TRate ↓ | Len ↑ | FID ↓ |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m in methods:
        r = at_budget(candidates.get(m.name, []), budget)
        if r is None:
            rows.append(f"| {m.label} | not measured | | | | | |")
            continue
        t = r["trained"]
        rows.append(
            f"| {m.label} | {t['samples'] / 1e6:.2f} | {t['wall_s'] / 3600:.2f}"
            f" | {fmt(r['mve_mps'])} | {fmt(r['trate'], percent=True)}"
            f" | {fmt(r['len'], percent=True)} | {fmt(_fid(r, 'encoder'))} |"
        )
    return rows


def paper_verdict(methods: list[Method], candidates: dict, budget: int) -> list[str]:
    """One plain sentence: whose TRate is lowest in the paper, and whose here."""
    theirs = [m for m in methods if m.paper]
    ours = [(m, at_budget(candidates.get(m.name, []), budget)) for m in theirs]
    ours = [(m, r) for m, r in ours if r is not None]
    if not theirs or not ours:
        return []
    best_paper = min(theirs, key=lambda m: m.paper["trate"])
    best_ours = min(ours, key=lambda mr: mr[1]["trate"])[0]
    if best_paper is best_ours:
        return [f"{best_ours.label} has the lowest TRate in the paper and here."]
    return [
        f"The paper's lowest TRate is {best_paper.label}'s; here it is {best_ours.label}'s:"
        " on this, our figures disagree with the paper's."
    ]


def paper_table(methods: list[Method], candidates: dict, budget: int) -> list[str]:
    """The paper's TRate and Len (percent) beside ours at the one budget."""
    rows = [
        "| Method | TRate, paper | TRate, ours | Len, paper | Len, ours |",
        "| --- | --- | --- | --- | --- |",
    ]
    for m in methods:
        if not m.paper:
            continue
        r = at_budget(candidates.get(m.name, []), budget)
        ours = (fmt(r["trate"], percent=True), fmt(r["len"], percent=True)) if r else ("–", "–")
        paper = f"{m.paper['trate']:.2f} %", f"{m.paper['len']:.2f} %"
        rows.append(f"| {m.label} | {paper[0]} | {ours[0]} | {paper[1]} | {ours[1]} |")
    return rows


# --- formatting (pure) -------------------------------------------------------------------


def fmt(value, digits: int = 2, percent: bool = False) -> str:
    if value is None:
        return "–"
    return f"{100 * value:.0f} %" if percent else f"{value:.{digits}f}"


def _fid(result: dict, embedding: str) -> float | None:
    db = result["databases"][0]
    return result["segments"][0]["fid"][embedding][db]


def _mmod(result: dict, embedding: str) -> float | None:
    return result["multimodality"][embedding]["generated"]


def table1(methods: list[Method], results: dict) -> list[str]:
    rows = [
        "| Method | MVE (m/s) ↓ | TRate ↓ | Len ↑ | FID ↓ | FID, kinematic ↓ | MModality → real |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    real = next((r["speed_steps"] for r in results.values() if "speed_steps" in r), None)
    if real is not None:
        db = real["databases"][0]
        rows.append(
            f"| Real motion ({db}) | – | – | – | {fmt(real['real_fid_halves']['encoder'][db])}"
            f" | {fmt(real['real_fid_halves']['kinematic'][db])}"
            f" | {fmt(real['multimodality']['encoder']['real'][db])} |"
        )
    for m in methods:
        r = results.get(m.name, {}).get("speed_steps")
        if m.role == "ablation":
            continue
        if r is None:
            rows.append(f"| {m.label} | not measured | | | | | |")
            continue
        rows.append(
            f"| {m.label} | {fmt(r['mve_mps'])} | {fmt(r['trate'], percent=True)}"
            f" | {fmt(r['len'], percent=True)} | {fmt(_fid(r, 'encoder'))}"
            f" | {fmt(_fid(r, 'kinematic'))} | {fmt(_mmod(r, 'encoder'))} |"
        )
    return rows


def table2(methods: list[Method], results: dict) -> list[str]:
    rows = [
        "| Method | MVE (m/s) ↓ | MVE of s_retr (m/s) ↓ | TRate ↓ | Len ↑ | FID ↓ |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for m in methods:
        if m.role == "baseline":
            continue
        r = results.get(m.name, {}).get("speed_steps")
        if r is None:
            rows.append(f"| {m.label} | not measured | | | | |")
            continue
        rows.append(
            f"| {m.label} | {fmt(r['mve_mps'])} | {fmt(r['mve_reference_mps'])}"
            f" | {fmt(r['trate'], percent=True)} | {fmt(r['len'], percent=True)}"
            f" | {fmt(_fid(r, 'encoder'))} |"
        )
    return rows


def _speed_steps_field(methods: list[Method], results: dict, key: str) -> list[tuple]:
    """(method, value) for the methods whose speed-steps result has ``key`` (files written
    before a figure was measured lack it)."""
    return [
        (m, r[key]) for m in methods if key in (r := results.get(m.name, {}).get("speed_steps", {}))
    ]


def speed_band_table(methods: list[Method], results: dict) -> list[str]:
    """Per band of commanded speed: each method's MVE and how much faster (+) or slower (-)
    than asked it moved, and the same for the reference it followed. Files written before
    session 15 did not measure it; their methods are left out (empty: no section)."""
    measured = _speed_steps_field(methods, results, "mve_by_commanded_speed")
    if not measured:
        return []
    bands = sorted({tuple(b["speed_mps"]) for _, rows in measured for b in rows})
    rows = [
        "| Method | | " + " | ".join(f"{lo:g}–{hi:g} m/s" for lo, hi in bands) + " |",
        "| --- | --- | " + " | ".join("---" for _ in bands) + " |",
    ]
    for m, found in measured:
        by_band = {tuple(b["speed_mps"]): b for b in found}
        for who, pick in (("character", lambda b: b), ("its reference", lambda b: b["reference"])):
            cells = [
                f"{fmt(pick(b)['mve_mps'])} ({pick(b)['speed_minus_commanded_mps']:+.2f})"
                if (b := by_band.get(band))
                else "–"
                for band in bands
            ]
            label = m.label if who == "character" else ""
            rows.append("| " + " | ".join([label, who, *cells]).lstrip() + " |")
    return rows


FALL_KINDS = (
    "at the start",
    "after a turn of 60° or more",
    "after speeding up",
    "after slowing down",
    "after a small change",
)


def fall_kind(fall: dict) -> str:
    """Which of FALL_KINDS a fall (one entry of a result's ``falls``) came after: a turn of
    60° or more first, whatever the speeds did; then a speed step of 0.5 m/s or more."""
    if fall["speed_before_mps"] is None:
        return FALL_KINDS[0]
    if abs(fall["turn_deg"]) >= 60.0:
        return FALL_KINDS[1]
    step = fall["speed_after_mps"] - fall["speed_before_mps"]
    if step >= 0.5:
        return FALL_KINDS[2]
    if step <= -0.5:
        return FALL_KINDS[3]
    return FALL_KINDS[4]


def falls_table(methods: list[Method], results: dict) -> list[str]:
    """Per method, its speed-steps falls by the goal change they came after, with the
    median seconds since that change. Files written before session 16 have no ``falls``."""
    measured = _speed_steps_field(methods, results, "falls")
    if not measured:
        return []
    rows = [
        "| Method | falls | " + " | ".join(FALL_KINDS) + " | median s after the change |",
        "| --- | --- | " + " | ".join("---" for _ in FALL_KINDS) + " | --- |",
    ]
    for m, falls in measured:
        kinds = [fall_kind(f) for f in falls]
        after = fmt(median(f["s_after_goal_change"] for f in falls)) if falls else "–"
        counts = [str(kinds.count(k)) for k in FALL_KINDS]
        rows.append(f"| {m.label} | {len(falls)} | " + " | ".join(counts) + f" | {after} |")
    return rows


def _degrees(value) -> str:
    return "–" if value is None else f"{value:.0f}°"


def segment_table(result: dict) -> list[str]:
    names = result["databases"]
    head = " | ".join(f"FID vs {n}" for n in names)
    rows = [
        f"| Segment | Alive at start | Falls in segment | Median peak tilt"
        f" | The reference's | {head} |",
        "| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in names) + " |",
    ]
    for s in result["segments"]:
        fids = " | ".join(fmt(s["fid"]["encoder"][n], 1) for n in names)
        # Files written before session 14 did not measure the reference's tilt.
        ref_tilt = s.get("reference_tilt_max_deg_median")
        rows.append(
            f"| {s['database']} {s['start_s']:.0f}–{s['end_s']:.0f} s | {s['alive_at_start']}"
            f" | {s['falls']} | {_degrees(s['tilt_max_deg_median'])} | {_degrees(ref_tilt)}"
            f" | {fids} |"
        )
    return rows


def plugged_note(result: dict) -> list[str]:
    """How the databases of a run through the services were plugged in (nothing otherwise)."""
    plugged = result.get("through_services", {}).get("plugged_in", [])
    if not plugged:
        return []
    said = "; ".join(
        f"`{p['name']}` registered with `POST /databases` (HTTP {p['http_status']}) while the "
        f"services ran, served by the controller {p['served_after_s']:.1f} s later"
        for p in plugged
    )
    return [f"Through the services: {said}; the episodes were gRPC streams.", ""]


def eval_command(m: Method, course: str) -> str:
    extra = {
        "speed_steps": "",
        "database_switch": " --course database_switch",
        "plugin_zombie": " --course database_switch --database locomotion --database zombie"
        " --plug-in zombie",
    }[course]
    return f"racon eval {m.checkpoint}{extra} --out results/eval/{m.name}/{course}.json"


# --- plots -------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on servers and CI
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path) -> None:
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    _pyplot().close(fig)


def plot_speed_response(methods: list[Method], results: dict, out: Path) -> bool:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = False
    for m in methods:
        r = results.get(m.name, {}).get("speed_steps")
        if r is None:
            continue
        curve = r["speed_error_after_step_mps"]
        dt = r["speed_error_after_step_dt_s"]
        xs = [i * dt for i, v in enumerate(curve) if v is not None]
        ax.plot(xs, [v for v in curve if v is not None], label=m.label)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("time since the commanded speed changed (s)")
    ax.set_ylabel("speed error (m/s)")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, out)
    return True


def _panels_by_samples(keys: list[tuple[str, str]], draw, out: Path) -> None:
    """One panel per (key, title), against training samples; ``draw(ax, key)`` adds lines."""
    fig, axes = _pyplot().subplots(1, len(keys), figsize=(14, 4))
    for ax, (key, title) in zip(axes, keys, strict=True):
        draw(ax, key)
        ax.set_title(title)
        ax.set_xlabel("samples (millions)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    _save(fig, out)


def plot_eval_curves(methods: list[Method], candidates: dict, out: Path) -> bool:
    series = [
        (m.label, sorted(candidates[m.name], key=lambda c: c["trained"]["samples"]))
        for m in methods
        if candidates.get(m.name)
    ]
    if not series:
        return False

    def draw(ax, key: str) -> None:
        for label, cs in series:
            xs = [c["trained"]["samples"] / 1e6 for c in cs]
            ax.plot(xs, [c[key] for c in cs], marker="o", label=label)

    keys = [
        ("trate", "termination rate"),
        ("len", "episode length (share)"),
        ("mve_mps", "MVE (m/s)"),
    ]
    _panels_by_samples(keys, draw, out)
    return True


def plot_training_curves(curves: dict[str, tuple[str, list[dict]]], out: Path) -> bool:
    if not curves:
        return False

    def draw(ax, key: str) -> None:
        for label, rows in curves.values():
            pts = [(r["samples"] / 1e6, r[key]) for r in rows if key in r]
            if pts:
                # A moving mean over 20 iterations: single iterations are noisy.
                xs = [p[0] for p in pts]
                ys = [p[1] for p in pts]
                smooth = [
                    sum(ys[max(0, i - 19) : i + 1]) / len(ys[max(0, i - 19) : i + 1])
                    for i in range(len(ys))
                ]
                ax.plot(xs, smooth, label=label)

    keys = [
        ("episode/length_s", "episode length (s)"),
        ("reward/goal", "goal reward"),
        ("disc_accuracy", "discriminator accuracy"),
    ]
    _panels_by_samples(keys, draw, out)
    return True


def budget_section(methods: list[Method], results_dir: Path, results: dict, img: Path) -> list[str]:
    """Every method at the most training that all of them were evaluated at (or nothing)."""
    candidates = load_budget_candidates(results_dir, methods, results)
    budget = common_budget(candidates)
    if budget is None:
        return []
    lines = [
        "## Every method at one training budget",
        "",
        "The speed-steps course again, each method at the most training that all of them",
        f"have an evaluation for: {budget / 1e6:.2f} M samples (the final checkpoint, or the",
        "snapshot trained longest within the budget). Training hours differ with the",
        "machine's speed that day and with what ran beside the training. One evaluation",
        "of 50 episodes is good to about ±10 points of TRate (seeds of one checkpoint,",
        "docs/evaluation.md).",
        "",
        *budget_table(methods, candidates, budget),
        "",
    ]
    if any(m.paper for m in methods):
        lines += [
            "Against the paper (its Tables 1 and 2: Isaac Gym, far more samples):",
            "",
            *paper_table(methods, candidates, budget),
            "",
            *paper_verdict(methods, candidates, budget),
            "",
        ]
    if plot_eval_curves(methods, candidates, img / "results_eval_curves.png"):
        lines += ["Every evaluation along the runs (snapshots and final checkpoints):", ""]
        lines += ["![evaluations along training](img/results_eval_curves.png)", ""]
    return lines


# --- the document ------------------------------------------------------------------------


def build(results_dir: Path, out: Path, root: Path) -> Path:
    methods = load_methods(results_dir)
    results = load_results(results_dir, methods)
    img = out.parent / "img"
    lines = [
        "# Results",
        "",
        "Generated by `racon report` from the files in `results/` (do not edit by hand).",
        "The paper's numbers come from Isaac Gym on a GPU with billions of samples; ours",
        "from 2 CPU cores, so compare the methods with each other, not with the paper.",
        "",
        "## Methods",
        "",
        "| Method | Role | Config | Checkpoint | Trained |",
        "| --- | --- | --- | --- | --- |",
    ]
    for m in methods:
        curve = load_curve((root / m.checkpoint).parent / "metrics.csv")
        trained = "not trained yet"
        if curve:
            last = curve[-1]
            trained = f"{last['samples'] / 1e6:.1f} M samples, {last['wall_s'] / 3600:.2f} h"
        lines.append(f"| {m.label} | {m.role} | `{m.config}` | `{m.checkpoint}` | {trained} |")
    lines += [""] + [f"- **{m.label}**: {m.note}" for m in methods if m.note]
    lines += [
        "",
        "## Table 1 analogue: methods on the speed-steps course",
        "",
        "50 episodes of 20 s on `locomotion`; speed steps between 0.5 and 3.5 m/s and turns",
        "of up to ±90° every 4–7 s (the paper's Fig. 6 course, `racon.eval.courses`). FID",
        "compares 1 s windows with the database's real windows, in the project's motion",
        "encoder (`models/motion_encoder/`) and in a plain kinematic summary; MModality is",
        "the mean distance between windows made under the same commanded speed (closer to",
        "the real data's value is better).",
        "",
        *table1(methods, results),
        "",
        "## Table 2 analogue: ablations",
        "",
        *table2(methods, results),
        "",
    ]
    lines += budget_section(methods, results_dir, results, img)
    if bands := speed_band_table(methods, results):
        lines += [
            "## Velocity error by commanded speed (speed-steps course)",
            "",
            "MVE (m/s) over the steps whose commanded speed lies in each band, and in brackets"
            " the mean of the speed reached minus the speed asked for (m/s): negative is"
            " slower than asked.",
            "",
            *bands,
            "",
        ]
    if falls := falls_table(methods, results):
        lines += [
            "## Falls on the speed-steps course, by the goal change before them",
            "",
            "Each fall counted once: after a turn of the stick by 60° or more (whatever the"
            " speed did), else after a speed step of 0.5 m/s or more, else after a smaller"
            " change; the course's start counts as a change.",
            "",
            *falls,
            "",
        ]
    if plot_speed_response(methods, results, img / "results_speed_response.png"):
        lines += [
            "## Fig. 6 analogue: response to speed steps",
            "",
            "![speed error after a step](img/results_speed_response.png)",
            "",
        ]
    curves, sources = {}, []
    for m in methods:
        if m.name in ("racon", "plain_disc"):
            csv_path = m.training_curve or str(Path(m.checkpoint).parent / "metrics.csv")
            rows = load_curve(root / csv_path)
            if rows:
                curves[m.name] = (m.label, rows)
                sources.append(f"{m.label}: `{csv_path}`")
    if plot_training_curves(curves, img / "results_training_curves.png"):
        lines += [
            "## Fig. 7 analogue: training with and without the retrieval-augmented discriminator",
            "",
            "![training curves](img/results_training_curves.png)",
            "",
            "Moving means over 20 iterations, from " + "; ".join(sources) + ".",
            "",
        ]
        if "plain_disc" not in curves:
            lines += [
                "The plain-discriminator ablation has not been trained yet: one curve only.",
                "",
            ]
    for course, title in (
        ("database_switch", "Switching databases: locomotion → cartwheel → locomotion"),
        ("plugin_zombie", "Plug-in: the zombie database, never seen in training"),
    ):
        measured = [
            (m, results[m.name][course]) for m in methods if course in results.get(m.name, {})
        ]
        if not measured:
            continue
        lines += [f"## {title}", ""]
        for m, r in measured:
            lines += [f"**{m.label}** (`{eval_command(m, course)}`)", "", *segment_table(r), ""]
            lines += plugged_note(r)
    strips = sorted(img.glob("film_*.png"))
    if strips:
        lines += ["## Film strips", ""]
        lines += [f"![{p.stem}](img/{p.name})" for p in strips]
        lines += [""]
    lines += ["## Commands", "", "Every result file above was written by:", ""]
    for m in methods:
        for course in COURSES:
            if course in results.get(m.name, {}):
                lines.append(f"- `{eval_command(m, course)}`")
    lines += ["", "and this page by `racon report`.", ""]
    out.write_text("\n".join(lines))
    return out
