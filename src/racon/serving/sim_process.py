"""The controller's simulation in a process of its own (``RACON_CONTROLLER_SIM_PROCESS``).

Why: in one process the step's thread and the event loop that sends the frames share one
GIL. The step gives it up inside MuJoCo, torch and hnswlib and must take it back after
each of those calls; while the loop is converting and sending 100 frames, each take-back
can wait up to the interpreter's switch interval (5 ms), so the step takes longer than
its compute (``benchmarks/gil_contention.py``). Here the simulation process holds the
:class:`~racon.serving.controller.Controller` and steps it; the serving process keeps the
sessions, the clock, gRPC and the metrics, and the two share no interpreter.

:class:`ProcessController` is what the hub and the server use in the serving process, with
the Controller's interface (open, close, tick, status, policy loads). Sessions are opened,
closed and given goals there, at once and without waiting on the other process; each
``tick`` sends them along with the step's request, and the step's frames come back in its
answer. Goals are checked in the serving process (``resolve``) before they travel, so the
simulation process only ever sees goals that passed. Policy loads go over a second pipe,
answered by a thread of the simulation process, so a load never waits for a step.

The simulation process builds what it steps with the builder it is given (the server's
``build_simulation``: databases, retriever, store follower, controller), so databases
registered at run time are followed there; the serving process learns the new names (and
accepts goals naming them) from the first step's answer after they were added.

Messages are pickled Python objects between the two processes of one service: goals,
frames by column (``FrameColumns``), status, checkpoint paths and published policy bytes
(which only the safetensors loader reads). Nothing a client sent is unpickled.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import signal
import threading
import uuid
from collections import deque
from dataclasses import dataclass

from racon.rl.checkpoint import PolicyLoadError
from racon.runtime.gc_pauses import freeze_survivors
from racon.serving.controller import NoFreeSlot, ShuttingDown, TickResult
from racon.serving.goals import GoalInput, GoalLimits, resolve
from racon.serving.modes import KINEMATIC
from racon.serving.session import Session

log = logging.getLogger(__name__)

START_TIMEOUT_S = 300.0  # databases, indices and torch load in the new process first


class SimulationLost(RuntimeError):
    """The simulation process ended: no more steps."""


@dataclass(frozen=True)
class LoadedPolicy:
    """What the serving process learns of a policy the simulation process loaded."""

    version: str
    generation: int
    path: str


# --- the simulation process -------------------------------------------------------------


def run_simulation(build, settings, steps, control) -> None:
    """The simulation process: build, then answer step requests until told to stop."""
    from racon.runtime.logs import setup_logging

    # Ctrl-C reaches the whole process group: the serving process ends this one in order.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    setup_logging(settings.log_level)
    try:
        simulation = build(settings)
    except Exception as exc:
        steps.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    ctl = simulation.controller
    if settings.gc_freeze:  # as the serving process does (racon.api.controller_server)
        freeze_survivors()
    steps.send(
        (
            "ready",
            {
                "retriever_description": simulation.retriever_description,
                "capacity": ctl.capacity,
                "control_hz": ctl.control_hz,
                "limits": ctl.limits,
                "status": ctl.status(),
            },
        )
    )
    threading.Thread(
        target=_answer_policy_loads, args=(ctl, control), name="policy-loads", daemon=True
    ).start()
    try:
        _step_loop(ctl, steps)
    finally:
        simulation.close()


def _step_loop(ctl, steps) -> None:
    sessions: dict[str, Session] = {}
    waiting: deque[str] = deque()  # opened in the serving process, no free slot here yet
    held: dict[str, list] = {}  # pushes for waiting sessions, applied when they open
    limits = ctl.limits
    while True:
        try:
            request = steps.recv()
        except EOFError:  # the serving process is gone
            return
        if request is None:
            return
        due, due_unix, opened, closed, goals, impulses = request
        for sid in closed:
            if sid in waiting:
                waiting.remove(sid)
                held.pop(sid, None)
            elif sid in sessions:
                ctl.close(sessions.pop(sid))
        waiting.extend(opened)
        for sid, dv in impulses.items():
            if sid in sessions or sid in waiting:  # none kept for a session closed meanwhile
                held.setdefault(sid, []).append(dv)
        # A slot closed this step is free only after the step, so an open may wait one.
        while waiting:
            try:
                sessions[waiting[0]] = ctl.open_session(waiting[0], goals[waiting[0]])
            except NoFreeSlot:
                break
            waiting.popleft()
        for sid, session in sessions.items():
            session.goal = goals[sid]
            for dv in held.pop(sid, ()):
                session.push(dv)
        try:
            result = ctl.tick(due, due_unix)
        except Exception as exc:
            steps.send(("error", f"{type(exc).__name__}: {exc}"))
            continue
        changed = ctl.limits if ctl.limits is not limits else None
        limits = ctl.limits
        steps.send(
            (
                "ok",
                {
                    "ids": [s.id for s, _ in result.frames],
                    "columns": result.columns,
                    "tick": result.tick,
                    "mode": result.mode,
                    "active": result.active,
                    "retrievals": result.retrievals,
                    "falls": result.falls,
                    "step_s": result.step_s,
                    "retrieval_error": result.retrieval_error,
                    "limits": changed,
                    "status": ctl.status(),
                },
            )
        )


def _answer_policy_loads(ctl, control) -> None:
    while True:
        try:
            kind, args = control.recv()
        except EOFError:
            return
        try:
            load = ctl.load_checkpoint if kind == "checkpoint" else ctl.load_policy_bytes
            policy = load(*args)
            answer = ("ok", LoadedPolicy(policy.version, policy.generation, policy.path))
        except Exception as exc:
            answer = ("error", (type(exc).__name__, str(exc)))
        control.send((answer, ctl.status()))


# --- the serving process ----------------------------------------------------------------


class ProcessController:
    """The Controller's interface, served by a simulation process (see the module)."""

    def __init__(self, settings, build) -> None:
        ctx = mp.get_context("spawn")  # this process runs threads and gRPC: never fork it
        self._steps, child_steps = ctx.Pipe()
        self._control, child_control = ctx.Pipe()
        self._process = ctx.Process(
            target=run_simulation,
            args=(build, settings, child_steps, child_control),
            name="racon-simulation",
            daemon=True,
        )
        self._process.start()
        child_steps.close()
        child_control.close()
        if not self._steps.poll(START_TIMEOUT_S):
            self._process.kill()
            raise SimulationLost(f"the simulation process did not start in {START_TIMEOUT_S} s")
        kind, info = self._steps.recv()
        if kind != "ready":
            self._process.join(timeout=10)
            raise SimulationLost(f"the simulation process did not start: {info}")
        log.info("simulation process %d ready", self._process.pid)
        self.retriever_description = info["retriever_description"]
        self.capacity = info["capacity"]
        self.control_hz = info["control_hz"]
        self.limits: GoalLimits = info["limits"]
        self._status: dict = info["status"]
        self._lock = threading.Lock()  # sessions, from the event loop and the step thread
        self._control_lock = threading.Lock()  # one policy load at a time
        self._sessions: dict[str, Session] = {}
        self._opening: list[Session] = []
        self._closing: list[Session] = []
        self._shutting_down = False
        self._lost = ""

    # --- the Controller's interface -------------------------------------------------------

    @property
    def database_names(self) -> tuple[str, ...]:
        return self.limits.databases

    @property
    def mode(self) -> str:
        return self._status.get("mode", KINEMATIC)

    @property
    def sessions(self) -> int:
        with self._lock:
            return len(self._sessions) + len(self._opening) - len(self._closing)

    def open(self, inp: GoalInput) -> Session:
        goal, impulse = resolve(inp, None, self.limits)
        with self._lock:
            if self._shutting_down or self._lost:
                raise ShuttingDown(self._lost or "the controller is shutting down")
            taken = len(self._sessions) + len(self._opening) - len(self._closing)
            if taken >= self.capacity:
                raise NoFreeSlot(f"all {self.capacity} character slots are taken")
            session = Session(uuid.uuid4().hex[:12], -1, goal, self.limits)
            self._opening.append(session)
        if impulse is not None:
            session.push(impulse)
        return session

    def close(self, session: Session) -> None:
        with self._lock:
            if session in self._opening:
                self._opening.remove(session)
            elif self._sessions.get(session.id) is session and session not in self._closing:
                self._closing.append(session)

    def shut_down(self) -> None:
        with self._lock:
            self._shutting_down = True

    def status(self) -> dict:
        return {**self._status, "sessions": self.sessions, "capacity": self.capacity}

    def tick(self, scheduled_monotonic_s: float, scheduled_unix_s: float) -> TickResult:
        """One step in the simulation process; blocks this (the step's) thread until then."""
        with self._lock:
            opening, closing = self._opening, self._closing
            self._opening, self._closing = [], []
            for s in closing:
                del self._sessions[s.id]
            for s in opening:
                self._sessions[s.id] = s
            sessions = dict(self._sessions)
        goals = {sid: s.goal for sid, s in sessions.items()}
        impulses = {}
        for sid, s in sessions.items():
            dv = s.take_impulse()
            if dv is not None:
                impulses[sid] = dv
        request = (
            scheduled_monotonic_s,
            scheduled_unix_s,
            [s.id for s in opening],
            [s.id for s in closing],
            goals,
            impulses,
        )
        try:
            self._steps.send(request)
            kind, answer = self._steps.recv()
        except (EOFError, OSError) as exc:
            self._lose(f"the simulation process ended ({type(exc).__name__})")
            raise SimulationLost(self._lost) from None
        if kind != "ok":  # this step only: the next one is tried as in one process
            raise RuntimeError(f"the simulation step failed: {answer}")
        self._status = answer["status"]
        ids, columns = answer["ids"], answer["columns"]
        frames = columns.frames(ids, [goals[sid] for sid in ids]) if ids else []
        if answer["limits"] is not None:
            self._new_limits(answer["limits"])
        return TickResult(
            frames=list(zip((sessions[sid] for sid in ids), frames, strict=True)),
            columns=columns,
            tick=answer["tick"],
            mode=answer["mode"],
            active=answer["active"],
            retrievals=answer["retrievals"],
            falls=answer["falls"],
            step_s=answer["step_s"],
            retrieval_error=answer["retrieval_error"],
        )

    def load_checkpoint(self, path) -> LoadedPolicy:
        return self._load("checkpoint", (str(path),))

    def load_policy_bytes(self, blob: bytes, source: str) -> LoadedPolicy:
        return self._load("bytes", (blob, source))

    def close_all(self) -> None:
        """Stop the simulation process (it closes what it built) and wait for it."""
        try:
            self._steps.send(None)
        except (OSError, ValueError):
            pass
        self._process.join(timeout=30)
        if self._process.is_alive():
            self._process.kill()
        self._steps.close()
        self._control.close()

    # --- inside ---------------------------------------------------------------------------

    def _new_limits(self, limits: GoalLimits) -> None:
        # Goals naming an added database are accepted from here on, as the in-process
        # controller does from the step that swaps the database in.
        with self._lock:
            self.limits = limits
            for s in (*self._sessions.values(), *self._opening):
                s.limits = limits

    def _load(self, kind: str, args: tuple) -> LoadedPolicy:
        with self._control_lock:
            try:
                self._control.send((kind, args))
                (outcome, value), status = self._control.recv()
            except (EOFError, OSError) as exc:
                self._lose(f"the simulation process ended ({type(exc).__name__})")
                raise SimulationLost(self._lost) from None
        self._status = status
        if outcome == "ok":
            return value
        name, message = value
        raise _LOAD_ERRORS.get(name, RuntimeError)(message)

    def _lose(self, why: str) -> None:
        if not self._lost:
            log.error("%s: no more steps; new streams are refused", why)
        self._lost = why


# The load errors the server answers with their own status codes keep their type.
_LOAD_ERRORS = {"FileNotFoundError": FileNotFoundError, "PolicyLoadError": PolicyLoadError}
