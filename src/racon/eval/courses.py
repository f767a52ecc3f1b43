"""Scripted goal courses with seeds, shared by every method."""

from __future__ import annotations

import itertools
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


def reversals(episodes: int, seconds: float = 20.0, seed: int = 0, fps: float = 30.0) -> Course:
    """A player flipping the stick: each episode runs straight at one speed in 1-3.5 m/s and
    reverses (turns by 180°) every 4-7 s. speed_steps never asks this (its turns stay within
    ±90°), and the start falls there are mostly such U-turns asked of a running character."""
    speeds, hold_s = (1.0, 3.5), (4.0, 7.0)
    rng = np.random.default_rng(seed)
    steps = round(seconds * fps)
    direction = np.zeros((steps, episodes))
    speed = np.zeros((steps, episodes))
    for e in range(episodes):
        t, d, s = 0, rng.uniform(-np.pi, np.pi), rng.uniform(*speeds)
        speed[:, e] = s
        while t < steps:
            hold = round(rng.uniform(*hold_s) * fps)
            direction[t : t + hold, e] = d
            d += np.pi
            t += hold
    return Course("reversals", direction, speed, np.zeros((steps, episodes), dtype=np.int64))


def speed_hold(
    episodes: int,
    seconds: float = 20.0,
    seed: int = 0,
    fps: float = 30.0,
    speeds: tuple[float, float] = (0.5, 4.0),
) -> Course:
    """Straight ahead at one speed per episode, the speeds spread evenly over ``speeds``
    across the episodes (a random heading each): the speed a character holds once it has
    reached it, and the fastest it can run. Not in the paper; speed_steps changes the goal
    every 4-7 s, so its error mixes the holding with the accelerating and turning."""
    steps = round(seconds * fps)
    direction = _straight(steps, episodes, seed)
    speed = np.broadcast_to(np.linspace(*speeds, episodes), (steps, episodes)).copy()
    return Course("speed_hold", direction, speed, np.zeros((steps, episodes), dtype=np.int64))


def _straight(steps: int, episodes: int, seed: int) -> np.ndarray:
    """(steps, episodes) directions: one random heading per episode, held all course long."""
    rng = np.random.default_rng(seed)
    return np.broadcast_to(rng.uniform(-np.pi, np.pi, episodes), (steps, episodes)).copy()


def database_switch(
    episodes: int,
    seconds: float = 20.0,
    fps: float = 30.0,
    seed: int = 0,
    order: tuple[int, ...] = (0, 1, 0),
    speed_mps: float = 1.0,
) -> Course:
    """The paper's Fig. 1 / Fig. 5 experiment: straight ahead at one speed while the
    database changes, in equal segments of ``order`` (indexes into the evaluated databases:
    (0, 1, 0) is locomotion, then cartwheel, then locomotion again)."""
    steps = round(seconds * fps)
    direction = _straight(steps, episodes, seed)
    speed = np.full((steps, episodes), speed_mps)
    bounds = np.linspace(0, steps, len(order) + 1).round().astype(int)
    database = np.zeros((steps, episodes), dtype=np.int64)
    for d, lo, hi in zip(order, bounds[:-1], bounds[1:], strict=True):
        database[lo:hi] = d
    return Course("database_switch", direction, speed, database)


def segments(database: np.ndarray) -> list[tuple[int, int, int]]:
    """(database index, first step, end step) of each run of one database in a course
    whose switches happen at the same steps in every episode."""
    column = database[:, 0]
    cuts = [0, *(np.flatnonzero(np.diff(column)) + 1), len(column)]
    return [(int(column[lo]), int(lo), int(hi)) for lo, hi in itertools.pairwise(cuts)]
