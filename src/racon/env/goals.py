"""Gamepad-like goals: a direction and a speed, resampled during episodes.

A goal holds for a random interval, then jumps to a new direction and speed; some jumps are
sudden reversals or speed steps (the paper's Fig. 6). Most episodes start with the goal the
reference is already doing; a share start with a fresh goal instead, because a game (and
the evaluation course) spawns a character whose stick points anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class GoalConfig:
    interval_s: tuple[float, float] = (2.0, 6.0)
    speed_mps: dict = field(
        default_factory=lambda: {"locomotion": (0.0, 4.0), "cartwheel": (0.0, 2.0)}
    )
    default_speed_mps: tuple[float, float] = (0.0, 2.0)  # databases not listed above
    turn_rad: float = np.pi  # new directions within ± this of the current one
    standing_prob: float = 0.1  # share of goals that ask to stand still
    fresh_start_prob: float = 0.0  # share of episodes that start with a freshly sampled goal
    # Share of goal changes that also redraw the database (the game's database button), so
    # switching mid-episode is trained, not only episodes on each database.
    database_switch_prob: float = 0.0


class GoalSampler:
    def __init__(
        self,
        config: GoalConfig,
        db_names: list[str],
        rng: np.random.Generator,
        n: int | None = None,
        db_probs: np.ndarray | None = None,
    ):
        self.cfg = config
        self.rng = rng
        self.db_names = db_names
        self.db_probs = (
            np.full(len(db_names), 1.0 / len(db_names)) if db_probs is None else db_probs
        )
        self.direction = np.zeros(0)
        self.speed = np.zeros(0)
        self.timer = np.zeros(0)
        self.db_index = np.zeros(0, dtype=np.int64)
        if n:
            self._grow(n)

    def _grow(self, n: int) -> None:
        if self.direction.size < n:
            pad = n - self.direction.size
            self.direction = np.concatenate([self.direction, np.zeros(pad)])
            self.speed = np.concatenate([self.speed, np.zeros(pad)])
            self.timer = np.concatenate([self.timer, np.zeros(pad)])
            self.db_index = np.concatenate([self.db_index, np.zeros(pad, dtype=np.int64)])

    @property
    def velocity(self) -> np.ndarray:
        """(N, 2) commanded world velocity, m/s."""
        return self.speed[:, None] * np.stack(
            [np.cos(self.direction), np.sin(self.direction)], axis=1
        )

    def reset(self, idx: np.ndarray, db_index: np.ndarray, reference_velocity: np.ndarray) -> None:
        self._grow(int(idx.max()) + 1 if idx.size else 0)
        self.db_index[idx] = db_index
        self.direction[idx] = np.arctan2(reference_velocity[:, 1], reference_velocity[:, 0])
        self.speed[idx] = np.linalg.norm(reference_velocity, axis=1)
        self.timer[idx] = self.rng.uniform(*self.cfg.interval_s, size=idx.size)
        fresh = idx[self.rng.random(idx.size) < self.cfg.fresh_start_prob]
        if fresh.size:
            self.resample(fresh)

    def advance(self, dt: float) -> np.ndarray:
        """Count down; the characters whose goal (and maybe database) changed now."""
        self.timer -= dt
        due = np.flatnonzero(self.timer <= 0)
        if due.size:
            self.resample(due)
        return due

    def _switch_databases(self, idx: np.ndarray) -> None:
        # Redrawn by the training probabilities, so the mix of databases stays as set.
        redraw = idx[self.rng.random(idx.size) < self.cfg.database_switch_prob]
        if redraw.size:
            self.db_index[redraw] = self.rng.choice(
                len(self.db_names), size=redraw.size, p=self.db_probs
            )

    def resample(self, idx: np.ndarray) -> None:
        self._switch_databases(idx)
        for k in idx:
            lo, hi = self.cfg.speed_mps.get(
                self.db_names[self.db_index[k]], self.cfg.default_speed_mps
            )
            self.speed[k] = (
                0.0 if self.rng.random() < self.cfg.standing_prob else self.rng.uniform(lo, hi)
            )
        self.direction[idx] += self.rng.uniform(
            -self.cfg.turn_rad, self.cfg.turn_rad, size=idx.size
        )
        self.timer[idx] = self.rng.uniform(*self.cfg.interval_s, size=idx.size)

    def set(self, idx: np.ndarray, direction: np.ndarray, speed: np.ndarray) -> None:
        """Goals from outside (a game client or a scripted course)."""
        self.direction[idx] = direction
        self.speed[idx] = speed
        self.timer[idx] = np.inf
