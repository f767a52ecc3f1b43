"""Where training episodes start: which database frames reference state initialisation uses.

Uniform over clips, most starts are walking (the locomotion database's median frame moves at
1.2 m/s; 9 % of its frames move faster than 2.5 m/s). racon_pb5e's falls on the evaluation
course came mostly in the first 3 s after a start on a fast frame (session 17 of
docs/training.md), so a start may instead be drawn evenly over speed bands.
"""

from __future__ import annotations

import numpy as np

SPEED_BAND_MPS = 0.5
TOP_BAND_MPS = 3.5  # frames faster than this share the top band


def start_candidates(clip_start: np.ndarray, clip_frames: int) -> np.ndarray:
    """Every (clip, offset) start a uniform draw can pick, as frame indexes: a clip's frames
    but the last three (a start needs two frames of reference ahead)."""
    return (clip_start[:, None] + np.arange(clip_frames - 3)).reshape(-1)


def speed_balanced_probs(speed_mps: np.ndarray) -> np.ndarray:
    """Probabilities over candidates that give every speed band (0.5 m/s wide, the top one
    open) the same share, and the candidates within a band the same share."""
    band = np.minimum(speed_mps // SPEED_BAND_MPS, TOP_BAND_MPS // SPEED_BAND_MPS).astype(int)
    counts = np.bincount(band)
    present = np.count_nonzero(counts)
    return 1.0 / (counts[band] * present)
