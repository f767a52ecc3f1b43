"""Benchmark: the humanoid under PD control on this machine.

1. Standing: of the committed locomotion frames where someone stands still (root speed
   < 0.15 m/s, both feet flat within 2 degrees and within 4 mm of the floor), how many the
   humanoid holds for 2 s with fixed PD targets, and how that splits by the centre of
   mass' margin inside the feet.
2. Throughput: mj_step per second of one humanoid standing (one core).

    python benchmarks/sim_standing.py [--out benchmarks/results/sim_standing.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import mujoco
import numpy as np

from racon.database import registry
from racon.motion import quat
from racon.sim.balance import support_margin
from racon.sim.humanoid import FEET, forward_kinematics, layout, load_model


def standing_frames(db) -> np.ndarray:
    kin = forward_kinematics(db.qpos.astype(np.float64))
    feet = layout().body_indices(FEET)
    up = quat.rotate(kin.body_quat[:, feet], np.array([0.0, 0.0, 1.0]))
    tilt = np.degrees(np.arccos(np.clip(up[..., 2], -1, 1)))
    speed = np.linalg.norm(db.qvel[:, :2], axis=1)
    grounded = np.abs(kin.lowest_point[:, feet]).max(axis=1) < 0.004
    return np.flatnonzero(grounded & (tilt.max(axis=1) < 2.0) & (speed < 0.15))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/sim_standing.json"))
    args = parser.parse_args()
    db = registry.load("locomotion")
    model = load_model()
    data = mujoco.MjData(model)
    rows = []
    for frame in standing_frames(db):
        q = db.qpos[frame].astype(np.float64)
        mujoco.mj_resetData(model, data)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        margin = support_margin(model, data)
        for _ in range(int(2.0 / model.opt.timestep)):
            data.ctrl[:] = q[7:]
            mujoco.mj_step(model, data)
        rows.append((margin, bool(data.qpos[2] > q[2] - 0.1)))
    margins = np.array([r[0] for r in rows])
    stood = np.array([r[1] for r in rows])
    wide = margins > 0.03
    print(f"standing frames held 2 s: {stood.sum()} / {len(rows)}")
    print(f"  with the centre of mass > 3 cm inside the feet: {stood[wide].sum()} / {wide.sum()}")
    print(
        f"  with it closer to an edge or outside:           {stood[~wide].sum()} / {(~wide).sum()}"
    )
    mujoco.mj_resetData(model, data)
    data.qpos[:] = db.qpos[standing_frames(db)[0]]
    steps, start = 20000, time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    rate = steps / (time.perf_counter() - start)
    print(
        f"mj_step of one humanoid: {rate:,.0f} steps/s "
        f"({rate / 4:,.0f} control steps/s at 4 substeps)"
    )
    result = {
        "benchmark": "sim_standing",
        "frames": len(rows),
        "held": int(stood.sum()),
        "frames_margin_over_3cm": int(wide.sum()),
        "held_margin_over_3cm": int(stood[wide].sum()),
        "mj_step_per_s": round(rate),
        "timestep_s": model.opt.timestep,
        "date": time.strftime("%Y-%m-%d"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
