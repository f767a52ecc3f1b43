"""One client's character: its goal, its pending pushes, and a one-frame mailbox.

A :class:`Session` is pure state with no I/O: the controller reads its goal at each step
and publishes a frame into it; the stream that serves the client takes what is there.
The mailbox holds only the latest frame, so a client that reads slowly skips stale frames
(counted) instead of growing a queue. Refused goals are kept as error events in a short
bounded queue, delivered before the next frame.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from racon.serving.goals import Goal, GoalError, GoalInput, GoalLimits, resolve

MAX_PENDING_ERRORS = 16


@dataclass(frozen=True)
class ReferenceView:
    """The stitched reference at a frame."""

    database: str
    clip_id: int
    frame_in_clip: int
    qpos: np.ndarray  # (35,) root position, root quaternion wxyz, 28 hinge angles


@dataclass(slots=True)
class Frame:
    """What a character did at one 30 Hz step (all arrays are copies). Each frame belongs
    to one session, which stamps ``frames_dropped`` when the frame is taken; it is mutable
    so that stamp costs an attribute write, not a copy of the frame (100 per step)."""

    session_id: str
    tick: int
    sim_time_s: float
    scheduled_unix_s: float
    scheduled_monotonic_s: float  # the same schedule on this process's monotonic clock
    mode: str  # "kinematic" or "physics"
    policy_version: str
    policy_generation: int
    qpos: np.ndarray  # (35,)
    qvel: np.ndarray  # (34,)
    body_pos: np.ndarray  # (15, 3)
    heading_rad: float
    speed_mps: float
    reference: ReferenceView
    retrieved: bool
    weights: np.ndarray  # (24,)
    goal: Goal
    respawned: bool
    frames_dropped: int = 0


@dataclass(frozen=True)
class FrameColumns:
    """One step's frames by column, in the order of the sessions stepped. The controller
    builds the frames from them; the simulation process sends them instead of the frames,
    since a few arrays pickle in microseconds where 100 frame objects take milliseconds."""

    step: tuple  # (tick, scheduled unix s, scheduled monotonic s, mode, policy version, generation)
    sim_time_s: list[float]
    qpos: np.ndarray  # (S, 35)
    qvel: np.ndarray  # (S, 34)
    body_pos: np.ndarray  # (S, 15, 3)
    heading_rad: list[float]
    speed_mps: list[float]
    reference: list[tuple[str, int, int]]  # database, clip id, frame in the clip
    ref_qpos: np.ndarray  # (S, 35)
    retrieved: list[bool]
    weights: np.ndarray  # (S, 24)
    respawned: list[bool]

    def frames(self, session_ids: list[str], goals: list[Goal]) -> list[Frame]:
        """The frames, given each session's id and the goal it followed in this step."""
        tick, unix_s, mono_s, mode, version, generation = self.step
        return [
            Frame(
                session_id=sid,
                tick=tick,
                sim_time_s=self.sim_time_s[k],
                scheduled_unix_s=unix_s,
                scheduled_monotonic_s=mono_s,
                mode=mode,
                policy_version=version,
                policy_generation=generation,
                qpos=self.qpos[k],
                qvel=self.qvel[k],
                body_pos=self.body_pos[k],
                heading_rad=self.heading_rad[k],
                speed_mps=self.speed_mps[k],
                reference=ReferenceView(*self.reference[k], self.ref_qpos[k]),
                retrieved=self.retrieved[k],
                weights=self.weights[k],
                goal=goals[k],
                respawned=self.respawned[k],
            )
            for k, sid in enumerate(session_ids)
        ]


@dataclass(frozen=True)
class ErrorEvent:
    """A refused goal, sent on its own stream only."""

    kind: str  # "invalid_goal" or "unknown_database"
    message: str
    goal_id: int


class Session:
    def __init__(self, session_id: str, slot: int, goal: Goal, limits: GoalLimits) -> None:
        self.id = session_id
        self.slot = slot
        self.limits = limits
        self.goal = goal  # replaced whole, so a reader on another thread sees old or new
        self.start_tick: int | None = None
        self.frames_dropped = 0
        self.frames_published = 0
        self._impulses: deque[np.ndarray] = deque()
        self._latest: Frame | None = None
        self._errors: deque[ErrorEvent] = deque(maxlen=MAX_PENDING_ERRORS)

    # --- goals (from the client) ------------------------------------------------------

    def update(self, inp: GoalInput) -> Goal:
        """Follow ``inp`` from the next step on, or raise GoalError and change nothing."""
        goal, impulse = resolve(inp, self.goal, self.limits)
        self.goal = goal
        if impulse is not None:
            self.push(impulse)
        return goal

    def push(self, impulse: np.ndarray) -> None:
        """A pelvis velocity change (3,) m/s, already checked, for the next step."""
        self._impulses.append(np.asarray(impulse, dtype=np.float64))

    def refuse(self, error: GoalError) -> None:
        """Queue an error event for the client (the oldest goes when 16 are waiting)."""
        self._errors.append(ErrorEvent(error.kind, str(error), error.goal_id))

    def take_impulse(self) -> np.ndarray | None:
        """The sum of the pushes received since the last step (3,), or None."""
        total = None
        while self._impulses:
            dv = self._impulses.popleft()
            total = dv if total is None else total + dv
        return total

    # --- frames (from the controller) -------------------------------------------------

    def publish(self, frame: Frame) -> None:
        """Make ``frame`` the latest; an unsent older frame is dropped."""
        if self._latest is not None:
            self.frames_dropped += 1
        self._latest = frame
        self.frames_published += 1

    def pending(self) -> bool:
        return self._latest is not None or bool(self._errors)

    def take(self) -> list[Frame | ErrorEvent]:
        """Errors waiting, then the latest frame (stamped with the drop count); empties both."""
        out: list[Frame | ErrorEvent] = list(self._errors)
        self._errors.clear()
        if self._latest is not None:
            self._latest.frames_dropped = self.frames_dropped
            out.append(self._latest)
            self._latest = None
        return out
