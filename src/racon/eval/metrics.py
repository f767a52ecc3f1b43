"""Evaluation metrics, pure functions (the paper's Table 1 columns)."""

from __future__ import annotations

import itertools

import numpy as np

from racon.env.rewards import STILL_MPS


def signed_deg(delta_rad):
    """An angle difference in radians as degrees in [-180, 180) (left positive)."""
    return np.degrees((delta_rad + np.pi) % (2 * np.pi) - np.pi)


def velocity_error(commanded: np.ndarray, actual: np.ndarray, alive: np.ndarray) -> float:
    """MVE: mean norm of the horizontal velocity error (m/s) over the steps where ``alive``.

    commanded, actual (T, N, 2); alive (T, N) bool.
    """
    err = np.linalg.norm(commanded - actual, axis=-1)
    return float(err[alive].mean()) if alive.any() else float("nan")


def velocity_error_by_speed(
    commanded: np.ndarray,
    actual: np.ndarray,
    alive: np.ndarray,
    band_mps: float = 0.5,
    settled: np.ndarray | None = None,
) -> list[dict]:
    """MVE per band of commanded speed, with the mean signed speed difference (actual minus
    commanded): whether a character's error comes from running too slowly at the top speeds
    or from everywhere. commanded, actual (T, N, 2); alive (T, N). Bands without a step are
    left out. With ``settled`` (T, N) bool (e.g. steps long after the last goal change), the
    signed difference over those steps alone too (None where a band has none): the speed a
    character holds once it has had time to reach it, apart from its acceleration."""
    goal_speed = np.linalg.norm(commanded, axis=-1)
    err = np.linalg.norm(commanded - actual, axis=-1)
    diff = np.linalg.norm(actual, axis=-1) - goal_speed
    band = np.floor(goal_speed / band_mps + 1e-9).astype(int)
    out = []
    for b in np.unique(band[alive]):
        m = alive & (band == b)
        row = {
            "speed_mps": [round(b * band_mps, 3), round((b + 1) * band_mps, 3)],
            "steps": int(m.sum()),
            "mve_mps": float(err[m].mean()),
            "speed_minus_commanded_mps": float(diff[m].mean()),
        }
        if settled is not None:
            held = m & settled
            row["settled_steps"] = int(held.sum())
            row["settled_speed_minus_commanded_mps"] = (
                float(diff[held].mean()) if held.any() else None
            )
        out.append(row)
    return out


def goal_changed(commanded_speed: np.ndarray, commanded_direction: np.ndarray) -> np.ndarray:
    """(T, E) bool: the commanded speed or direction changed at this step (the course's
    start counting as a change)."""
    changed = np.zeros(commanded_speed.shape, dtype=bool)
    changed[0] = True
    changed[1:] = (np.diff(commanded_speed, axis=0) != 0) | (
        np.diff(commanded_direction, axis=0) != 0
    )
    return changed


def steps_since_change(changed: np.ndarray) -> np.ndarray:
    """(T, E) steps since the last True of ``changed`` (T, E) at or before each step; its
    first row must be all True (as :func:`goal_changed` makes it)."""
    steps = np.arange(changed.shape[0])[:, None]
    last = np.maximum.accumulate(np.where(changed, steps, 0), axis=0)
    return steps - last


def velocity_error_after_change(
    commanded: np.ndarray,
    actual: np.ndarray,
    alive: np.ndarray,
    since: np.ndarray,
    fps: float,
    edges_s: tuple[float, ...] = (1.0, 2.0, 3.0),
) -> list[dict]:
    """MVE by the time since the last goal change, in windows split at ``edges_s`` (the
    last one open-ended): each window's ``share`` of the alive steps and its MVE (None
    where it has no step). Says how much of the MVE is the turning and accelerating after a
    change (which the paper puts its large MVE down to) and how much the speed held after.
    commanded, actual (T, E, 2); alive, since (T, E), since in steps."""
    err = np.linalg.norm(commanded - actual, axis=-1)
    seconds = since / fps
    bounds = (0.0, *edges_s, np.inf)
    total = max(int(alive.sum()), 1)
    out = []
    for lo, hi in itertools.pairwise(bounds):
        m = alive & (seconds >= lo) & (seconds < hi)
        out.append(
            {
                "from_s": lo,
                "to_s": None if np.isinf(hi) else hi,
                "share": float(m.sum() / total),
                "mve_mps": float(err[m].mean()) if m.any() else None,
            }
        )
    return out


def velocity_direction(velocity: np.ndarray) -> np.ndarray:
    """(...) direction in radians of horizontal velocities (..., 2), NaN below ``STILL_MPS``."""
    angle = np.arctan2(velocity[..., 1], velocity[..., 0])
    return np.where(np.linalg.norm(velocity, axis=-1) >= STILL_MPS, angle, np.nan)


def turn_response_s(
    commanded: np.ndarray,
    direction: np.ndarray,
    alive: np.ndarray,
    changed: np.ndarray,
    fps: float,
    min_turn_deg: float = 45.0,
    min_speed_mps: float = 1.0,
    within_deg: float = 30.0,
) -> list[float | None]:
    """How long turns take: for each goal change that turns the commanded direction by more
    than ``min_turn_deg`` and asks for at least ``min_speed_mps`` (from a goal that moved;
    the start is not a turn), the seconds until ``direction`` (T, E) radians, NaN where
    there is none (e.g. :func:`velocity_direction`, or a heading) first comes within
    ``within_deg`` of the goal's, or None if it did not before the next change, the end or a
    fall. In episode order, then time. commanded (T, E, 2); alive, changed (T, E) bool,
    ``changed`` as :func:`goal_changed` makes it."""
    goal_speed = np.linalg.norm(commanded, axis=-1)
    goal_dir = np.arctan2(commanded[..., 1], commanded[..., 0])
    with np.errstate(invalid="ignore"):
        gap_deg = np.abs(signed_deg(direction - goal_dir))
        close = alive & (gap_deg <= within_deg)
    steps = changed.shape[0]
    out: list[float | None] = []
    for n in range(changed.shape[1]):
        at = np.flatnonzero(changed[:, n])
        for t, end in zip(at, [*at[1:], steps], strict=True):
            if t == 0 or not alive[t, n] or goal_speed[t - 1, n] < STILL_MPS:
                continue
            turn = goal_dir[t, n] - goal_dir[t - 1, n]
            turn_deg = abs(signed_deg(turn))
            if turn_deg <= min_turn_deg or goal_speed[t, n] < min_speed_mps:
                continue
            hit = np.flatnonzero(close[t:end, n])
            out.append(float(hit[0] / fps) if hit.size else None)
    return out


def termination_rate(fell: np.ndarray) -> float:
    """TRate: share of episodes that ended in a fall. fell (E,) bool."""
    return float(np.mean(fell)) if fell.size else float("nan")


def mean_length(lengths: np.ndarray, max_length: int) -> float:
    """Len: mean episode length as a share of the maximum. lengths (E,) steps."""
    return (
        float(np.mean(np.minimum(lengths, max_length)) / max_length)
        if lengths.size
        else float("nan")
    )


def error_after_steps(
    commanded_speed: np.ndarray,
    actual: np.ndarray,
    alive: np.ndarray,
    fps: float,
    window_s: float = 3.0,
) -> np.ndarray:
    """Mean speed error (m/s) as a function of time since the last commanded speed change,
    over ``window_s`` seconds: (window_frames,) with NaN where no sample exists. Frames
    before an episode's first change are not counted (nothing was stepped yet)."""
    frames = round(window_s * fps)
    speed = np.linalg.norm(actual, axis=-1)
    total = np.zeros(frames)
    count = np.zeros(frames)
    for n in range(commanded_speed.shape[1]):
        last_change = None
        for t in range(1, commanded_speed.shape[0]):
            if commanded_speed[t, n] != commanded_speed[t - 1, n]:
                last_change = t
            if last_change is None:
                continue
            k = t - last_change
            if k < frames and alive[t, n]:
                total[k] += abs(speed[t, n] - commanded_speed[t, n])
                count[k] += 1
    with np.errstate(invalid="ignore"):
        return total / count


def goal_changes_before(
    commanded_speed: np.ndarray, commanded_direction: np.ndarray, at: np.ndarray
) -> list[dict]:
    """For each episode ``n`` with ``at[n] >= 0`` (a step, e.g. of its fall), in episode
    order: the last change of its commanded speed or direction at or before that step (the
    course's start counting as one), as ``episode``, ``steps_since``, ``speed_before_mps``,
    ``speed_after_mps`` and ``turn_deg`` (signed, left positive; both None at the start).
    (T, E) commands, at (E,). Falls cluster after goal changes when the character cannot
    follow the reference that a new goal retrieves; which changes, says where to look."""
    changed = goal_changed(commanded_speed, commanded_direction)
    out = []
    for n in np.flatnonzero(at >= 0):
        last = int(np.flatnonzero(changed[: at[n] + 1, n])[-1])
        before = None if last == 0 else last - 1
        turn = None
        if before is not None:
            delta = commanded_direction[last, n] - commanded_direction[before, n]
            turn = float(signed_deg(delta))
        out.append(
            {
                "episode": int(n),
                "steps_since": int(at[n] - last),
                "speed_before_mps": None if before is None else float(commanded_speed[before, n]),
                "speed_after_mps": float(commanded_speed[last, n]),
                "turn_deg": turn,
            }
        )
    return out


def start_motion(
    velocity: np.ndarray, goal_velocity: np.ndarray, still_mps: float = STILL_MPS
) -> tuple[np.ndarray, np.ndarray]:
    """What an episode's start asks: (E,) speeds of the (E, 2) horizontal velocities it starts
    with, and the signed turn in degrees (left positive) from that motion to the first goal's
    direction, NaN where either moves slower than ``still_mps`` (no direction to turn from or
    to). A start frame moving one way with a first goal the other is a U-turn at that speed."""
    speed = np.linalg.norm(velocity, axis=1)
    delta = np.arctan2(goal_velocity[:, 1], goal_velocity[:, 0]) - np.arctan2(
        velocity[:, 1], velocity[:, 0]
    )
    turn = signed_deg(delta)
    moving = (speed >= still_mps) & (np.linalg.norm(goal_velocity, axis=1) >= still_mps)
    return speed, np.where(moving, turn, np.nan)


def median_peak_tilt(tilt: np.ndarray, alive: np.ndarray, counted: np.ndarray) -> float | None:
    """The median over the ``counted`` episodes (E,) of each one's largest tilt (T, E) over
    the steps where it is ``alive`` (T, E); None when no episode is counted."""
    peak = np.where(alive, tilt, -np.inf).max(axis=0)[counted]
    return float(np.median(peak)) if peak.size else None
