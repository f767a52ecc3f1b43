"""Render the retargeting check in docs/retargeting.md: one clip per importer, with poses,
root path and foot heights. Needs ../shared/data/mocap and pybullet.

    python docs/scripts/retargeting_figure.py
"""

from __future__ import annotations

import tempfile
import zipfile
from pathlib import Path

import pybullet_data

from racon.database.sources import shared_mocap_dir
from racon.motion.importers.amass import load_amass
from racon.motion.importers.bvh_import import load_bvh_motion
from racon.motion.importers.cmu_amp import load_cmu_amp
from racon.motion.importers.deepmimic import load_deepmimic
from racon.motion.pipeline import pose_to_motions
from racon.motion.preview import plot_motions

OUT = Path(__file__).resolve().parents[1] / "img" / "retargeting.png"


def main() -> None:
    mocap = shared_mocap_dir()
    if mocap is None:
        raise SystemExit("../shared/data/mocap is not present")
    tmp = Path(tempfile.mkdtemp())
    with zipfile.ZipFile(mocap / "bandai" / "bandai-locomotion.zip") as z:
        bandai = tmp / "dataset-2_walk-turn-left_normal_001.bvh"
        bandai.write_bytes(z.read("dataset-2/dataset-2_walk-turn-left_normal_001.bvh"))
    motions_dir = Path(pybullet_data.getDataPath()) / "data" / "motions"
    poses = [
        load_deepmimic(motions_dir / "humanoid3d_walk.txt"),
        load_cmu_amp(mocap / "cmu_amp" / "run" / "cmu_09_01.npz"),
        load_bvh_motion(mocap / "cmu_bvh" / "104_43.bvh"),
        load_bvh_motion(bandai),
        load_amass(mocap / "amass" / "amass_sample_female_2s.npz"),
    ]
    plot_motions([pose_to_motions(p)[0] for p in poses], OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
