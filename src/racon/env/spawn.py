"""Where training episodes start: which database frames reference state initialisation uses.

Uniform over clips, most starts are walking (the locomotion database's median frame moves at
1.2 m/s; 9 % of its frames move faster than 2.5 m/s). racon_pb5e's falls on the evaluation
course came mostly in the first 3 s after a start on a fast frame (session 17 of
docs/training.md), so a start may instead be drawn evenly over speed bands.

A game's character starts differently: it appears facing the stick, on a clip whose first
frame already moves as the stick asks (as motion matching picks a start animation), so that
a player who asks to walk never appears sprinting.
"""

from __future__ import annotations

import numpy as np

SPEED_BAND_MPS = 0.5
TOP_BAND_MPS = 3.5  # frames faster than this share the top band
# A matched start is drawn among this many best-matching clips, so that starts vary.
MATCHED_CLIPS = 8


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


def matching_clips(
    start_velocity: np.ndarray,
    goal_local: np.ndarray,
    rng: np.random.Generator,
    count: int = MATCHED_CLIPS,
) -> np.ndarray:
    """(M,) clips, one per goal: each drawn among the ``count`` clips whose first frame's
    horizontal velocity (C, 2), in that frame's heading frame, lies nearest the goal's
    (M, 2), in the heading the character will start with."""
    count = min(count, start_velocity.shape[0])
    gap = np.linalg.norm(start_velocity[None] - goal_local[:, None], axis=2)
    nearest = np.argpartition(gap, count - 1, axis=1)[:, :count]
    return nearest[np.arange(goal_local.shape[0]), rng.integers(count, size=goal_local.shape[0])]
