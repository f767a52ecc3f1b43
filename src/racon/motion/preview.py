"""Plots that let a person check a retargeted motion: poses, root path and foot heights."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from racon.motion.motion import Motion
from racon.sim.humanoid import FEET, forward_kinematics, layout, load_model

# Bones drawn as lines between body origins (the hands and the head's top are body origins too).
_SEGMENT_CHILDREN = (
    "torso", "head", "right_upper_arm", "right_lower_arm", "right_hand", "left_upper_arm",
    "left_lower_arm", "left_hand", "right_thigh", "right_shin", "right_foot", "left_thigh",
    "left_shin", "left_foot",
)  # fmt: skip


def foot_heights(motion: Motion) -> np.ndarray:
    """(T, 2) height of the lowest point of each foot box over the floor, metres."""
    kin = forward_kinematics(motion.qpos.astype(np.float64), load_model())
    return kin.lowest_point[:, layout().body_indices(FEET)]


def plot_motions(motions: list[Motion], path: str | Path, poses_per_row: int = 6) -> Path:
    """One row per motion: poses side by side, the root path from above, foot heights."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lay = layout()
    rows = len(motions)
    fig = plt.figure(figsize=(16, 3.2 * rows))
    grid = fig.add_gridspec(rows, 3, width_ratios=[3.2, 1, 1.6])
    for r, m in enumerate(motions):
        ax = fig.add_subplot(grid[r, 0])
        picks = np.linspace(0, m.num_frames - 1, poses_per_row).astype(int)
        for k, t in enumerate(picks):
            pos = m.body_pos[t].astype(float)
            # Side view (x forward, z up), each pose shifted so they stand side by side.
            shift = 1.0 * k - pos[0, 0]
            for child in _SEGMENT_CHILDREN:
                c = lay.body_index(child)
                p = lay.parents[c]
                colour = "tab:red" if child.startswith("right") else "tab:blue"
                if not child.startswith(("right", "left")):
                    colour = "black"
                ax.plot(
                    [pos[p, 0] + shift, pos[c, 0] + shift], [pos[p, 2], pos[c, 2]], color=colour
                )
            ax.text(shift + pos[0, 0], -0.12, f"{t / m.fps:.1f}s", ha="center", fontsize=7)
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_aspect("equal")
        ax.set_ylim(-0.2, 1.9)
        ax.set_title(f"{m.name}  ({m.provenance.get('format', '?')})", fontsize=9, loc="left")
        ax.set_xticks([])
        top = fig.add_subplot(grid[r, 1])
        top.plot(m.qpos[:, 0], m.qpos[:, 1], color="black")
        top.plot(m.qpos[0, 0], m.qpos[0, 1], "go")
        top.set_aspect("equal", adjustable="datalim")
        top.set_title(f"root path, {m.horizontal_speed():.2f} m/s", fontsize=9)
        feet = foot_heights(m)
        fh = fig.add_subplot(grid[r, 2])
        t = np.arange(m.num_frames) / m.fps
        fh.plot(t, feet[:, 0] * 100, color="tab:red", label="right foot")
        fh.plot(t, feet[:, 1] * 100, color="tab:blue", label="left foot")
        fh.axhline(0.0, color="grey", lw=0.8)
        fh.set_ylabel("cm above floor", fontsize=8)
        fh.set_title(
            f"median lowest-foot error {np.median(np.abs(feet.min(axis=1))) * 100:.1f} cm",
            fontsize=9,
        )
        if r == 0:
            fh.legend(fontsize=7)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
