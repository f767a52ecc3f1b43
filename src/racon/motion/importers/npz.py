"""Safe reading of npz uploads: arrays only, never pickled objects."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from racon.motion.errors import MotionFormatError


def load_npz(path: str | Path, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    """All arrays of an npz file; refuses object (pickled) arrays and missing keys."""
    if not zipfile.is_zipfile(path):
        # np.load would treat any other file as a pickle.
        raise MotionFormatError(path, "not an npz archive")
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise MotionFormatError(path, f"not a readable npz file ({exc})") from exc
    arrays = {}
    with archive:
        for key in archive.files:
            try:
                arrays[key] = archive[key]
            except ValueError as exc:  # numpy refuses object arrays without allow_pickle
                raise MotionFormatError(
                    path, f"array '{key}' holds pickled objects, which are never loaded"
                ) from exc
            except (OSError, zipfile.BadZipFile, EOFError) as exc:
                raise MotionFormatError(path, f"array '{key}' is unreadable ({exc})") from exc
    missing = [k for k in required if k not in arrays]
    if missing:
        raise MotionFormatError(path, f"missing arrays: {', '.join(missing)}")
    return arrays
