"""Where motion data comes from: source roots, file formats and licences."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from racon.motion.importers.amass import load_amass
from racon.motion.importers.bvh_import import load_bvh_motion
from racon.motion.importers.cmu_amp import load_cmu_amp
from racon.motion.importers.deepmimic import load_deepmimic
from racon.motion.pose import PoseSequence

CMU_ACKNOWLEDGEMENT = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)

LICENCES = {
    "cmu": {
        "name": "CMU Graphics Lab Motion Capture Database",
        "terms": "free to use; acknowledgement requested",
        "acknowledgement": CMU_ACKNOWLEDGEMENT,
        "commercial_use": True,
    },
    "deepmimic": {
        "name": "DeepMimic motion clips (shipped in the pybullet wheel)",
        "terms": "MIT (DeepMimic project); pybullet is zlib",
        "acknowledgement": "Motion clips from DeepMimic (Peng et al. 2018), via pybullet_data.",
        "commercial_use": True,
    },
    "bandai": {
        "name": "Bandai Namco Research Motion dataset",
        "terms": "CC BY-NC 4.0 (non-commercial); not for committed databases",
        "acknowledgement": "Bandai Namco Research Motion dataset, Bandai Namco Research Inc.",
        "commercial_use": False,
    },
    "amass": {
        "name": "AMASS",
        "terms": "non-commercial scientific research licence",
        "acknowledgement": "AMASS (Mahmood et al. 2019).",
        "commercial_use": False,
    },
    "user": {
        "name": "user upload",
        "terms": "as declared by the uploader",
        "acknowledgement": "",
        "commercial_use": None,
    },
}

Importer = Callable[..., PoseSequence]
IMPORTERS: dict[str, Importer] = {
    "deepmimic": load_deepmimic,
    "cmu_amp": load_cmu_amp,
    "bvh": load_bvh_motion,
    "amass": load_amass,
}
SUFFIX_FORMATS = {".txt": "deepmimic", ".json": "deepmimic", ".bvh": "bvh"}


def shared_mocap_dir() -> Path | None:
    """``../shared/data/mocap`` beside the checkout (or $RACON_SHARED_MOCAP), if present."""
    env = os.environ.get("RACON_SHARED_MOCAP")
    candidates = [Path(env)] if env else []
    here = Path.cwd().resolve()
    candidates += [p / "shared" / "data" / "mocap" for p in (here, *here.parents)]
    for c in candidates:
        if c.is_dir():
            return c
    return None


def pybullet_data_dir() -> Path | None:
    try:
        import pybullet_data
    except ImportError:
        return None
    return Path(pybullet_data.getDataPath())


def resolve_root(root: str) -> Path:
    """'shared:cmu_amp', 'pybullet:data/motions' or a plain path."""
    scheme, _, rest = root.partition(":")
    if scheme == "shared" and rest:
        base = shared_mocap_dir()
        if base is None:
            raise FileNotFoundError("the shared mocap folder (../shared/data/mocap) is not present")
        return base / rest
    if scheme == "pybullet" and rest:
        base = pybullet_data_dir()
        if base is None:
            raise FileNotFoundError("pybullet is not installed (pip install 'racon[data]')")
        return base / rest
    return Path(root)


def guess_format(path: Path) -> str:
    """Format from the file name; npz files are told apart by their arrays."""
    if path.suffix.lower() in SUFFIX_FORMATS:
        return SUFFIX_FORMATS[path.suffix.lower()]
    if path.suffix.lower() == ".npz":
        import zipfile

        try:
            with zipfile.ZipFile(path) as z:
                names = {n.removesuffix(".npy") for n in z.namelist()}
        except (OSError, zipfile.BadZipFile):
            return "amass"  # let the importer report the unreadable file
        return "cmu_amp" if "root_translation" in names else "amass"
    raise ValueError(f"{path}: cannot tell the motion format from the file name")
