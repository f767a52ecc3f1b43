"""The coordinator's bookkeeping: workers, tasks, deadlines, the rollout pool, when to learn.

No network code and no clock of its own (every method takes ``now``, seconds on a monotonic
clock), so the rules are tested without servers. One iteration of synchronous PPO:

1. policy version ``v`` is published; each live worker asks for a task (``next_task``) and
   gets "collect with ``v``" and a deadline (``rollout_deadline_s`` from now);
2. workers submit rollouts (``submit``); a valid one goes into the pool;
3. the batch is ready (``ready``) when the pool holds at least ``min_rollouts`` usable
   rollouts and no live worker still collects with a usable version; a worker whose deadline
   passes is dropped (``expire``) and the others are not kept waiting;
4. the driver takes the batch (``take_batch``), learns, and calls ``published`` with ``v+1``.

Staleness: a rollout collected with version ``u`` is usable for the update of version ``v``
when ``v - u <= max_staleness``; older ones are discarded (verdict STALE). With the default
``max_staleness = 0`` training is exactly on-policy: a worker that has collected with ``v``
waits until ``v+1`` exists. With ``max_staleness >= 1`` a worker whose rollout was taken into
an update starts collecting again with the version being improved, so collection overlaps
learning at the price of rollouts one version old (PPO's ratio is computed against the
behaviour policy's stored log-probabilities, so they are still used correctly, only clipped
sooner). A worker holds at most one rollout in the pool.

A worker that joins late is handed the current version at its first ``next_task``; a worker
that was dropped is unknown from then on (its calls fail with ``UnknownWorker``) and must
register again.
"""

from __future__ import annotations

import enum
import uuid
from collections import deque
from dataclasses import dataclass, field

from racon.distributed.errors import BadRequest, TrainerFull, UnknownWorker


class WorkerState(enum.Enum):
    IDLE = "idle"
    COLLECTING = "collecting"
    SUBMITTED = "submitted"


class Action(enum.Enum):
    COLLECT = "collect"
    WAIT = "wait"
    STOP = "stop"


class Verdict(enum.Enum):
    ACCEPTED = "accepted"
    STALE = "stale"
    UNEXPECTED = "unexpected"


@dataclass
class CoordinatorConfig:
    horizon: int
    iterations: int  # train until the policy version reaches this
    default_envs: int  # environments of a worker that does not say
    seed: int = 0
    rollout_deadline_s: float = 60.0
    idle_timeout_s: float = 60.0
    max_staleness: int = 0
    min_rollouts: int = 1
    max_workers: int = 64
    max_envs_per_worker: int = 8192


@dataclass
class Task:
    id: str
    version: int
    handed_at: float
    deadline: float


@dataclass
class Worker:
    id: str
    name: str
    num_envs: int
    seed: int
    joined_at: float
    last_seen: float
    state: WorkerState = WorkerState.IDLE
    task: Task | None = None
    last_version: int = -1  # version of the last task handed to it
    accepted: int = 0
    discarded: int = 0
    rejected: int = 0
    samples: int = 0


@dataclass
class Pooled:
    worker_id: str
    version: int
    rollout: dict
    samples: int
    collect_s: float


@dataclass
class Assignment:  # the answer of next_task
    action: Action
    task: Task | None = None


@dataclass
class Batch:
    rollouts: list[dict]
    versions: list[int]
    workers: list[str]
    samples: int
    t0: float  # when collection for this update started
    t_collect: float  # seconds from t0 until the batch was complete


@dataclass
class Counters:
    accepted: int = 0
    discarded: int = 0
    rejected: int = 0
    joined: int = 0
    dropped: int = 0


@dataclass
class Coordinator:
    cfg: CoordinatorConfig
    version: int = 0  # the published policy version (= the learner's iteration)
    workers: dict[str, Worker] = field(default_factory=dict)
    pool: list[Pooled] = field(default_factory=list)
    learning: bool = False
    counters: Counters = field(default_factory=Counters)
    events: deque = field(default_factory=lambda: deque(maxlen=20))
    published_at: float | None = None
    collect_started: float | None = None
    _next_index: int = 0

    def __post_init__(self) -> None:
        self.finished = self.version >= self.cfg.iterations

    # --- workers ------------------------------------------------------------------------

    def register(self, name: str, num_envs: int, now: float) -> Worker:
        if len(self.workers) >= self.cfg.max_workers:
            raise TrainerFull(f"the trainer has {self.cfg.max_workers} workers already")
        n = num_envs or self.cfg.default_envs
        if not 1 <= n <= self.cfg.max_envs_per_worker:
            raise BadRequest(f"num_envs {n} is not in 1..{self.cfg.max_envs_per_worker}")
        index = self._next_index
        self._next_index += 1
        worker = Worker(
            id=f"w{index}-{uuid.uuid4().hex[:8]}",
            name=name or f"worker-{index}",
            num_envs=n,
            seed=self.cfg.seed + 1009 * (index + 1),
            joined_at=now,
            last_seen=now,
        )
        self.workers[worker.id] = worker
        self.counters.joined += 1
        self._event(now, f"{worker.id} ({worker.name}, {n} envs) joined at v{self.version}")
        return worker

    def worker(self, worker_id: str, now: float) -> Worker:
        """The worker (and it was seen now), or UnknownWorker."""
        try:
            w = self.workers[worker_id]
        except KeyError:
            raise UnknownWorker(f"no worker '{worker_id}' (dropped or never registered)") from None
        w.last_seen = now
        return w

    def leave(self, worker_id: str, now: float) -> None:
        w = self.worker(worker_id, now)
        self._drop(w, now, "left")

    def _drop(self, w: Worker, now: float, why: str) -> None:
        del self.workers[w.id]
        if why != "left":
            self.counters.dropped += 1
        self._event(now, f"{w.id} ({w.name}) {'left' if why == 'left' else 'dropped: ' + why}")

    def expire(self, now: float) -> list[str]:
        """Drop workers past their rollout deadline or silent too long; their ids."""
        gone = []
        for w in list(self.workers.values()):
            if w.task is not None and now > w.task.deadline:
                self._drop(w, now, f"no rollout for v{w.task.version} within the deadline")
                gone.append(w.id)
            elif w.task is None and now - w.last_seen > self.cfg.idle_timeout_s:
                self._drop(w, now, f"silent for {now - w.last_seen:.0f} s")
                gone.append(w.id)
        return gone

    # --- tasks and rollouts -------------------------------------------------------------

    def _pooled(self, worker_id: str) -> bool:
        return any(p.worker_id == worker_id for p in self.pool)

    def next_task(self, worker_id: str, now: float) -> Assignment:
        w = self.worker(worker_id, now)
        if self.finished:
            return Assignment(Action.STOP)
        if w.task is not None:  # the worker lost our answer: the same task, same deadline
            return Assignment(Action.COLLECT, w.task)
        if self._pooled(w.id):
            return Assignment(Action.WAIT)
        if self.version + self.cfg.max_staleness <= w.last_version:
            return Assignment(Action.WAIT)  # collected with this version already: wait for the next
        if self.learning and (
            self.cfg.max_staleness == 0 or self.version + 1 >= self.cfg.iterations
        ):
            # A rollout started now would be a version old when it arrives, or (during the
            # last update) used by nothing.
            return Assignment(Action.WAIT)
        task = Task(
            id=uuid.uuid4().hex[:12],
            version=self.version,
            handed_at=now,
            deadline=now + self.cfg.rollout_deadline_s,
        )
        w.task, w.last_version, w.state = task, self.version, WorkerState.COLLECTING
        if self.collect_started is None and not self.learning:
            self.collect_started = now
        return Assignment(Action.COLLECT, task)

    def expected_envs(self, worker_id: str, now: float) -> int:
        return self.worker(worker_id, now).num_envs

    def usable(self, version: int) -> bool:
        return self.version - version <= self.cfg.max_staleness

    def submit(
        self,
        worker_id: str,
        task_id: str,
        version: int,
        rollout: dict,
        samples: int,
        collect_s: float,
        now: float,
    ) -> Verdict:
        """Pool a decoded, valid rollout (or say why it is discarded)."""
        w = self.worker(worker_id, now)
        task, w.task = w.task, None
        w.state = WorkerState.IDLE
        if task is None or task.id != task_id or task.version != version:
            w.discarded += 1
            self.counters.discarded += 1
            return Verdict.UNEXPECTED
        if self.finished or not self.usable(version):
            w.discarded += 1
            self.counters.discarded += 1
            return Verdict.STALE
        self.pool.append(Pooled(w.id, version, rollout, samples, collect_s))
        w.state = WorkerState.SUBMITTED
        w.accepted += 1
        w.samples += samples
        self.counters.accepted += 1
        return Verdict.ACCEPTED

    def reject(self, worker_id: str, reason: str, now: float) -> None:
        """A payload failed to decode: count it, and free the worker to collect again."""
        w = self.workers.get(worker_id)
        self.counters.rejected += 1
        if w is None:
            return
        w.rejected += 1
        if w.task is not None:
            self.release(worker_id, now)
        self._event(now, f"{w.id} ({w.name}) rollout rejected: {reason}")

    def release(self, worker_id: str, now: float) -> None:
        """Forget the worker's task (it may collect again with the current version)."""
        w = self.worker(worker_id, now)
        w.task, w.last_version, w.state = None, -1, WorkerState.IDLE

    # --- updates ------------------------------------------------------------------------

    def ready(self) -> bool:
        """Whether the pool makes a batch and nobody collecting a usable rollout is awaited."""
        if self.learning or self.finished:
            return False
        if sum(self.usable(p.version) for p in self.pool) < self.cfg.min_rollouts:
            return False
        return not any(
            w.task is not None and self.usable(w.task.version) for w in self.workers.values()
        )

    def take_batch(self, now: float) -> Batch:
        use = [p for p in self.pool if self.usable(p.version)]
        stale = len(self.pool) - len(use)
        if stale:
            self.counters.discarded += stale
        self.pool = []
        self.learning = True
        starts = [t for t in (self.published_at, self.collect_started) if t is not None]
        t0 = max(starts) if starts else now
        for w in self.workers.values():
            if w.state is WorkerState.SUBMITTED:
                w.state = WorkerState.IDLE
        return Batch(
            rollouts=[p.rollout for p in use],
            versions=[p.version for p in use],
            workers=[p.worker_id for p in use],
            samples=sum(p.samples for p in use),
            t0=t0,
            t_collect=now - t0,
        )

    def published(self, version: int, now: float) -> None:
        """The update finished: ``version`` is the current policy."""
        self.version = version
        self.learning = False
        self.published_at = now
        self.collect_started = None
        if version >= self.cfg.iterations:
            self.finished = True
            self._event(now, f"finished at v{version}")

    def stop(self, now: float) -> None:
        """End training early (the process is asked to stop): workers are told STOP."""
        if not self.finished:
            self.finished = True
            self._event(now, f"stopped at v{self.version}")

    def learn_failed(self, now: float, reason: str) -> None:
        self.learning = False
        self._event(now, f"update failed: {reason}")

    def state(self) -> str:
        if self.finished:
            return "finished"
        return "learning" if self.learning else "collecting"

    def _event(self, now: float, text: str) -> None:
        self.events.append((now, text))
