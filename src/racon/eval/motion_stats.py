"""Distribution metrics of motion (the paper's FID and MModality columns), pure functions.

Motion is compared in windows: ``WINDOW_FRAMES`` consecutive discriminator states
(``racon.env.observations.discriminator_state``: root height, tilt, heading-frame root
velocities, joint angles, end effectors), so every number is independent of where the
character is and which way it faces. A window is embedded either by the project's trained
motion encoder (``racon.eval.encoder``) or by the plain kinematic summary below, which a
reader can check by hand.
"""

from __future__ import annotations

import numpy as np

from racon.sim.humanoid import ROOT_QPOS

WINDOW_FRAMES = 30  # 1 s at the control rate
# Columns of a discriminator state (see observations.discriminator_state).
_HEIGHT = 0
_VEL = slice(4, 7)  # root linear velocity in the heading frame
_AVEL = slice(7, 10)
_ANGLES = slice(10, 10 + 35 - ROOT_QPOS)


def windows(states: np.ndarray, alive: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut (T, E, D) per-episode state sequences into (M, WINDOW_FRAMES, D) windows.

    Only windows whose every frame is ``alive`` (T, E) count. Returns the windows and, for
    each, (episode, first frame) so callers can tell which control signal was held.
    """
    steps, episodes = alive.shape
    out, where = [], []
    for e in range(episodes):
        for t in range(0, steps - WINDOW_FRAMES + 1, stride):
            if alive[t : t + WINDOW_FRAMES, e].all():
                out.append(states[t : t + WINDOW_FRAMES, e])
                where.append((e, t))
    dim = states.shape[-1]
    if not out:
        return np.zeros((0, WINDOW_FRAMES, dim)), np.zeros((0, 2), dtype=np.int64)
    return np.stack(out), np.array(where, dtype=np.int64)


def motion_windows(states: np.ndarray, starts: np.ndarray, lengths: np.ndarray, stride: int):
    """(M, WINDOW_FRAMES, D) windows of the motions of a database (frames (F, D), motions by
    start and length), never crossing from one motion into the next."""
    out = [
        states[s + t : s + t + WINDOW_FRAMES]
        for s, n in zip(starts, lengths, strict=True)
        for t in range(0, n - WINDOW_FRAMES + 1, stride)
    ]
    if not out:
        return np.zeros((0, WINDOW_FRAMES, states.shape[-1]))
    return np.stack(out)


def kinematic_features(win: np.ndarray) -> np.ndarray:
    """(M, 64) a plain summary of each window: mean height, mean and spread of the root
    velocity and angular velocity, and mean and spread of every joint angle."""
    return np.concatenate(
        [
            win[:, :, _HEIGHT].mean(axis=1, keepdims=True),
            win[:, :, _VEL].mean(axis=1),
            win[:, :, _VEL].std(axis=1),
            win[:, :, _AVEL].mean(axis=1)[:, 2:3],  # yaw rate: turning
            win[:, :, _ANGLES].mean(axis=1),
            win[:, :, _ANGLES].std(axis=1),
        ],
        axis=1,
    )


def _sqrtm_psd(a: np.ndarray) -> np.ndarray:
    vals, vecs = np.linalg.eigh((a + a.T) / 2)
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def frechet_distance(x: np.ndarray, y: np.ndarray) -> float:
    """FID between two sets of embeddings (M, D) and (K, D):
    |mu_x - mu_y|^2 + tr(S_x + S_y - 2 (S_x^1/2 S_y S_x^1/2)^1/2)."""
    if len(x) < 2 or len(y) < 2:
        return float("nan")
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    s_x = np.atleast_2d(np.cov(x, rowvar=False))
    s_y = np.atleast_2d(np.cov(y, rowvar=False))
    root_x = _sqrtm_psd(s_x)
    cross = _sqrtm_psd(root_x @ s_y @ root_x)
    value = np.sum((mu_x - mu_y) ** 2) + np.trace(s_x) + np.trace(s_y) - 2.0 * np.trace(cross)
    return float(max(value, 0.0))


def multimodality(
    embeddings: np.ndarray, groups: np.ndarray, pairs: int, rng: np.random.Generator
) -> float:
    """MModality: the mean distance between two motions made under the same control signal.

    As in the motion-generation literature (Guo et al. 2020): within each group (one
    control signal), draw ``pairs`` random pairs of distinct members and average their
    Euclidean distances; then average over the groups that have at least two members.
    """
    means = []
    for g in np.unique(groups):
        members = embeddings[groups == g]
        if len(members) < 2:
            continue
        a = rng.integers(0, len(members), size=pairs)
        b = (a + rng.integers(1, len(members), size=pairs)) % len(members)  # never a == b
        means.append(np.linalg.norm(members[a] - members[b], axis=1).mean())
    return float(np.mean(means)) if means else float("nan")


def speed_groups(speed: np.ndarray, bin_mps: float = 0.5) -> np.ndarray:
    """Control-signal groups by speed: the index of each speed's ``bin_mps`` bin."""
    return np.floor(np.asarray(speed) / bin_mps).astype(np.int64)
