"""Task-oriented queries (the paper's section 2.1, Fig. 4).

The raw query ``q`` is computed from the character state and the goal by the same feature
extractor that made the database keys (``racon.database.features``): the character-state
features from :func:`~racon.database.features.state_features`, the clip-level ones from the
goal (the clip the character should play next). The retrieval policy's weights scale the
normalised query, ``Q = w ⊙ q``; the keys are never weighted (they belong to the
environment).
"""

from __future__ import annotations

import numpy as np

from racon.database.clipdb import ClipDatabase
from racon.database.features import LOCOMOTION_V1, state_features


def raw_query(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    root_vel: np.ndarray,
    body_pos: np.ndarray,
    goal_velocity: np.ndarray,
    goal_heading_change: np.ndarray,
) -> np.ndarray:
    """Raw queries (N, 24) in the ``locomotion-v1`` layout, float32.

    root_pos (N, 3) m and root_quat (N, 4) wxyz of the pelvis in the world; root_vel (N, 3)
    its linear velocity in the world, m/s (MuJoCo's qvel[:3]); body_pos (N, 15, 3) world
    positions of the humanoid's bodies (MuJoCo order), m; goal_velocity (N, 2) the desired
    mean horizontal velocity over the next clip in the character's heading frame (+X ahead,
    +Y to the left), m/s; goal_heading_change (N,) the desired turn over one clip, rad
    (positive = left).
    """
    root_pos = np.asarray(root_pos, dtype=np.float64)
    n = root_pos.shape[0] if root_pos.ndim == 2 else None
    if n is None:
        raise ValueError(f"root_pos must be (N, 3), got shape {root_pos.shape}")
    shapes = {
        "root_quat": (np.asarray(root_quat), (n, 4)),
        "root_vel": (np.asarray(root_vel), (n, 3)),
        "goal_velocity": (np.asarray(goal_velocity), (n, 2)),
        "goal_heading_change": (np.asarray(goal_heading_change), (n,)),
    }
    for name, (arr, shape) in shapes.items():
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    body_pos = np.asarray(body_pos, dtype=np.float64)
    if body_pos.ndim != 3 or body_pos.shape[0] != n or body_pos.shape[2] != 3:
        raise ValueError(f"body_pos must be (N, bodies, 3) with N={n}, got {body_pos.shape}")
    feats = state_features(
        root_pos,
        np.asarray(root_quat, dtype=np.float64),
        np.asarray(root_vel, dtype=np.float64),
        body_pos,
    )
    feats["clip_avg_vel"] = np.asarray(goal_velocity, dtype=np.float64)
    feats["heading_change"] = np.asarray(goal_heading_change, dtype=np.float64)[:, None]
    q = np.concatenate([feats[f.name] for f in LOCOMOTION_V1.features], axis=1)
    return LOCOMOTION_V1.check(q.astype(np.float32))


def led_goal_velocity(
    goal_velocity: np.ndarray, speed: np.ndarray, gain: float | np.ndarray, max_speed: float
) -> np.ndarray:
    """The goal velocity a query asks for when it leads the character's speed (N, 2).

    The goal's direction with the speed ``|g| + gain * (|g| - speed)``, within
    ``[0, max_speed]``: a character slower than its goal asks for a clip faster than the
    goal, one faster for a slower clip. A stitched clip starts at the character's speed and
    the controller follows it about 0.3 s late, so a query for the goal itself leaves the
    character short of it for the first second after a change (docs/training.md, session
    38). goal_velocity (N, 2) m/s, speed (N,) the character's horizontal speed, gain one or
    (N,); a gain of 0 gives the goal back unchanged.
    """
    goal_velocity = np.asarray(goal_velocity, dtype=np.float64)
    goal_speed = np.linalg.norm(goal_velocity, axis=-1)
    led = np.clip(goal_speed + gain * (goal_speed - speed), 0.0, max_speed)
    # A still goal has no direction to lead along: it stays still.
    scale = np.divide(led, goal_speed, out=np.zeros_like(led), where=goal_speed > 0)
    return goal_velocity * scale[..., None]


def normalize(db: ClipDatabase, raw: np.ndarray) -> np.ndarray:
    """``(raw - key_mean) / key_std`` with the database's key statistics, float32."""
    raw = np.asarray(raw, dtype=np.float32)
    return ((raw - db.key_mean) / db.key_std).astype(np.float32, copy=False)


def weighted(db: ClipDatabase, raw: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """``Q = w ⊙ normalize(q)``; weights (N, D) or (D,), None means all ones."""
    q = normalize(db, raw)
    if weights is None:
        return q
    return (np.asarray(weights, dtype=np.float32) * q).astype(np.float32, copy=False)
