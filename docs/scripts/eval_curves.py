"""Plot evaluation figures along a training run: TRate, Len, MVE and FID of snapshots
(``racon train`` keeps one every ``snapshot_every_s``), against training samples.

    for s in runs/NAME/snapshots/*.safetensors; do
      racon eval "$s" --out results/curves/NAME/$(basename "$s" .safetensors).json
    done
    python docs/scripts/eval_curves.py results/curves/NAME --out docs/img/eval_curves_NAME.png

Each JSON is one ``racon eval`` result; its ``trained`` block says where in training the
checkpoint was. A table of the same figures is printed (Markdown).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def rows(folder: Path) -> list[dict]:
    out = []
    for path in sorted(folder.glob("*.json")):
        r = json.loads(path.read_text())
        if "samples" not in r.get("trained", {}):
            raise SystemExit(f"{path}: no 'trained' block (evaluated before racon eval wrote it)")
        seg = r["segments"][0]
        # A database-switch course: how the characters fared in the second segment.
        second = r["segments"][1] if len(r["segments"]) > 1 else None
        out.append(
            {
                "second": second,
                "samples_m": r["trained"]["samples"] / 1e6,
                "hours": r["trained"]["wall_s"] / 3600,
                "trate": r["trate"],
                "len": r["len"],
                "mve": r["mve_mps"],
                "mve_ref": r["mve_reference_mps"],
                "fid": seg["fid"]["encoder"][seg["database"]],
            }
        )
    return sorted(out, key=lambda x: x["samples_m"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    data = rows(args.folder)
    if not data:
        raise SystemExit(f"no evaluation JSON in {args.folder}")
    switch = data[0]["second"] is not None
    extra = " {0} falls | {0} peak tilt |".format(data[0]["second"]["database"]) if switch else ""
    print("| samples (M) | hours | TRate | Len | MVE (m/s) | MVE reference | FID |" + extra)
    print("| --- " * (9 if switch else 7) + "|")
    for d in data:
        row = (
            f"| {d['samples_m']:.1f} | {d['hours']:.2f} | {d['trate']:.0%} | {d['len']:.0%} "
            f"| {d['mve']:.2f} | {d['mve_ref']:.2f} | {d['fid']:.1f} |"
        )
        if switch:
            seg = d["second"]
            tilt = seg["tilt_max_deg_median"]
            row += f" {seg['falls']} of {seg['alive_at_start']} |"
            row += f" {tilt:.0f}° |" if tilt is not None else " — |"
        print(row)
    x = [d["samples_m"] for d in data]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(x, [d["trate"] for d in data], "o-", label="termination rate")
    axes[0].plot(x, [d["len"] for d in data], "o-", label="episode length (share)")
    axes[0].axhline(0.02, color="grey", ls=":", lw=1)
    axes[0].axhline(0.98, color="grey", ls=":", lw=1)
    axes[1].plot(x, [d["mve"] for d in data], "o-", label="character")
    axes[1].plot(x, [d["mve_ref"] for d in data], "o-", label="retrieved reference")
    axes[1].axhline(0.6, color="grey", ls=":", lw=1)
    axes[2].plot(x, [d["fid"] for d in data], "o-")
    titles = ("TRate and Len (targets dotted)", "MVE (m/s)", "FID (encoder)")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title)
        ax.set_xlabel("training samples (M)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    axes[1].legend()
    fig.tight_layout()
    out = args.out or args.folder / "eval_curves.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
