"""Scripted goal courses with seeds, shared by every method."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Course:
    """Per episode and step: commanded direction (world yaw, rad) and speed (m/s)."""

    name: str
    direction: np.ndarray  # (T, E)
    speed: np.ndarray  # (T, E)
    database: np.ndarray  # (T, E) index into the evaluated databases


def speed_steps(
    episodes: int,
    seconds: float = 20.0,
    fps: float = 30.0,
    seed: int = 0,
    speeds: tuple[float, float] = (0.5, 3.5),
    hold_s: tuple[float, float] = (4.0, 7.0),
) -> Course:
    """The paper's Fig. 6 experiment: speed steps and direction changes every 4-7 s."""
    rng = np.random.default_rng(seed)
    steps = round(seconds * fps)
    direction = np.zeros((steps, episodes))
    speed = np.zeros((steps, episodes))
    for e in range(episodes):
        t, d = 0, rng.uniform(-np.pi, np.pi)
        while t < steps:
            hold = round(rng.uniform(*hold_s) * fps)
            s = rng.uniform(*speeds)
            d += rng.uniform(-np.pi / 2, np.pi / 2)
            direction[t : t + hold, e] = d
            speed[t : t + hold, e] = s
            t += hold
    return Course("speed_steps", direction, speed, np.zeros((steps, episodes), dtype=np.int64))
