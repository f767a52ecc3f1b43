"""Goals from game clients: what they send, what the controller follows, and the check
between the two. Pure functions; nothing here touches the simulation.

A client sends a :class:`GoalInput` (a stick or a direction + speed, a database, an
optional push); :func:`resolve` turns it into the :class:`Goal` the character follows, or
raises :class:`GoalError` saying what is wrong. A refused input changes nothing, so a bad
value (NaN, infinity, a speed out of range, an unknown database) never reaches MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

STICK_DEADZONE = 0.05  # below this stick magnitude the character stands, keeping its heading
STICK_LIMIT = math.sqrt(2.0) + 1e-6  # beyond any real stick (square gates reach sqrt 2)


class GoalError(ValueError):
    """A goal that cannot be followed; ``kind`` says why (the wire's DriveErrorKind)."""

    kind = "invalid_goal"

    def __init__(self, message: str, goal_id: int = 0) -> None:
        super().__init__(message)
        self.goal_id = goal_id


class UnknownDatabaseGoal(GoalError):
    kind = "unknown_database"


@dataclass(frozen=True)
class GoalInput:
    """A client's goal as received, unchecked. Units: m/s, rad; stick components unitless."""

    stick: tuple[float, float] | None = None
    direction_rad: float | None = None
    speed_mps: float | None = None
    database: str = ""
    impulse_mps: tuple[float, float, float] | None = None  # pelvis velocity change, world
    goal_id: int = 0


@dataclass(frozen=True)
class Goal:
    """The goal a character follows: commanded heading and speed, and the database."""

    direction_rad: float
    speed_mps: float
    database: str
    goal_id: int = 0

    @property
    def velocity(self) -> np.ndarray:
        """(2,) commanded horizontal world velocity, m/s."""
        return self.speed_mps * np.array(
            [math.cos(self.direction_rad), math.sin(self.direction_rad)]
        )


@dataclass(frozen=True)
class GoalLimits:
    """What the controller accepts."""

    databases: tuple[str, ...]
    max_speed_mps: float = 5.0  # direction + speed goals above this are refused
    max_impulse_mps: float = 3.0  # longer pushes are shortened to this length
    top_speed_mps: dict[str, float] = field(default_factory=dict)  # stick at full deflection
    default_top_speed_mps: float = 2.0


def _finite(values, what: str, goal_id: int) -> None:
    if not all(math.isfinite(v) for v in values):
        raise GoalError(f"{what} must be finite, got {tuple(values)}", goal_id)


def wrap_angle(a: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def resolve(
    inp: GoalInput, current: Goal | None, limits: GoalLimits
) -> tuple[Goal, np.ndarray | None]:
    """The goal to follow after ``inp`` and the push to apply (or None), or GoalError.

    ``current`` is the goal followed so far (None for a session's first goal); fields the
    input leaves out keep their current values.
    """
    gid = int(inp.goal_id)
    database = inp.database or (current.database if current else "")
    if not database:
        raise GoalError("the first goal must name a database", gid)
    if database not in limits.databases:
        served = ", ".join(limits.databases)
        raise UnknownDatabaseGoal(f"unknown database '{database}' (served: {served})", gid)
    direction = current.direction_rad if current else 0.0
    speed = current.speed_mps if current else 0.0
    has_velocity = inp.direction_rad is not None or inp.speed_mps is not None
    if inp.stick is not None and has_velocity:
        raise GoalError("a goal holds a stick or a direction and speed, not both", gid)
    if inp.stick is not None:
        x, y = (float(v) for v in inp.stick)
        _finite((x, y), "stick", gid)
        magnitude = math.hypot(x, y)
        if magnitude > STICK_LIMIT or abs(x) > 1.0 + 1e-6 or abs(y) > 1.0 + 1e-6:
            raise GoalError(f"stick components must be within [-1, 1], got ({x}, {y})", gid)
        top = limits.top_speed_mps.get(database, limits.default_top_speed_mps)
        if magnitude < STICK_DEADZONE:
            speed = 0.0
        else:
            direction = math.atan2(y, x)
            speed = min(magnitude, 1.0) * top
    elif has_velocity:
        if inp.direction_rad is None or inp.speed_mps is None:
            raise GoalError("a velocity goal needs both direction_rad and speed_mps", gid)
        d, s = float(inp.direction_rad), float(inp.speed_mps)
        _finite((d, s), "direction_rad and speed_mps", gid)
        if not 0.0 <= s <= limits.max_speed_mps:
            raise GoalError(f"speed_mps must be within [0, {limits.max_speed_mps}], got {s}", gid)
        direction, speed = wrap_angle(d), s
    impulse = None
    if inp.impulse_mps is not None:
        dv = np.asarray(inp.impulse_mps, dtype=np.float64).reshape(-1)
        if dv.shape != (3,):
            raise GoalError(f"a perturbation has 3 components, got {dv.size}", gid)
        _finite(dv.tolist(), "perturbation", gid)
        norm = float(np.linalg.norm(dv))
        if norm > limits.max_impulse_mps:
            dv = dv * (limits.max_impulse_mps / norm)
        impulse = dv if norm > 0.0 else None
    return Goal(direction, speed, database, gid), impulse
