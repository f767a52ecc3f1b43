"""Plot a run's training curves (metrics.csv) to PNG: reward terms, episode length,
discriminator, throughput.

    python docs/scripts/training_curves.py runs/NAME [--out docs/img/training_NAME.png]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

PANELS = {
    "episode length (s)": ["episode/length_s"],
    "reward terms": [
        "reward/goal",
        "reward/goal_retrieved",
        "reward/ref_height",
        "reward/ref_rot",
        "reward/ref_avel",
        "reward/ref_loc",
        "reward/ref_vel",  # logged since session 15 (empty before)
        "reward/ref_heading",  # logged since session 30 (empty before)
    ],
    "prior reward and discriminator": ["reward/prior", "disc_accuracy", "disc_real", "disc_fake"],
    "policy rewards": ["ctrl/reward", "retr/reward"],
    "retrieval rate (per step)": ["retrieval/rate"],
    "samples per second": ["perf/samples_per_s"],
}


def _number(text: str | None) -> float:
    return float(text) if text not in (None, "") else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rows = list(csv.DictReader((args.run / "metrics.csv").open()))
    samples = [float(r["samples"]) / 1e6 for r in rows]
    fig, axes = plt.subplots(2, 3, figsize=(15, 7))
    for ax, (title, keys) in zip(axes.flat, PANELS.items(), strict=True):
        for key in keys:
            values = [
                float(r[key]) if r.get(key) not in (None, "", "nan") else float("nan") for r in rows
            ]
            ax.plot(samples, values, label=key, lw=1)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("million samples", fontsize=8)
        if len(keys) > 1:
            ax.legend(fontsize=7)
    fig.suptitle(
        f"{args.run.name}: {len(rows)} iterations, {samples[-1]:.1f} M samples, "
        f"{float(rows[-1]['wall_s']) / 60:.0f} min",
        fontsize=11,
    )
    fig.tight_layout()
    out = args.out or Path("docs/img") / f"training_{args.run.name}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
