"""The controller: N character slots in one batched simulation, stepped together.

:class:`Controller` is synchronous and free of I/O: sessions are opened and closed from
any thread (they take effect at the next step), and :meth:`Controller.tick` advances every
active character by one 30 Hz control step and returns one frame per session. The async
clock that calls it and the streams that carry the frames live in ``racon.serving.hub``.

One step is the training environment's step (``racon.env.racon_env.RaconEnv``, reused,
not copied): the goals of all sessions are written into the environment's goal arrays,
the raw queries of every character that retrieves go to the retriever as one batch per
database (``RaconEnv.retrieve``), the retrieved clips are stitched onto the characters,
and then either

- physics mode (a trained policy is loaded): the retrieval policy picks the weights and
  the retrieve flag, the control policy the PD targets, and MuJoCo steps every slot at
  once (``BatchSim``, ``mujoco.rollout``); a character that falls is put back on a
  reference pose (reference state initialisation) where it fell; or
- kinematic mode (no policy yet): the character is set to the stitched reference, no
  physics; the fixed retriever (unit weights, every ``retrieval_interval`` steps) picks clips.

Slots without a session are parked: they never retrieve and are put back on their parked
pose after each physics step, so they cost a little simulation and nothing else.

Databases can be added while the controller runs (:meth:`Controller.add_database`): the new
frame table is built off the clock and swapped in between two steps, with the new frames
after the old ones, so every frame index a character holds keeps pointing at the same frame.
"""

from __future__ import annotations

import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from racon.database.clipdb import ClipDatabase, DatabaseError
from racon.database.features import LOCOMOTION_V1
from racon.env.racon_env import EnvConfig, FrameTable, RaconEnv, fallen
from racon.motion import quat
from racon.rl.checkpoint import ENV_FIELDS, Policy, PolicyLoadError, load_policy
from racon.serving.goals import Goal, GoalInput, GoalLimits, resolve
from racon.serving.modes import KINEMATIC, PHYSICS
from racon.serving.session import Frame, FrameColumns, Session
from racon.sim.humanoid import layout


class NoFreeSlot(RuntimeError):
    """Every character slot is taken."""


class ShuttingDown(RuntimeError):
    """The controller no longer opens sessions."""


class DatabaseRefused(ValueError):
    """A database the controller cannot serve; the message says why."""


def check_database(db: ClipDatabase) -> None:
    """DatabaseRefused unless the controller's queries (``raw_query``, locomotion-v1) can be
    answered from ``db``'s keys."""
    try:
        layout = db.layout
    except DatabaseError as exc:
        raise DatabaseRefused(str(exc)) from None
    if (layout.name, layout.width) != (LOCOMOTION_V1.name, LOCOMOTION_V1.width):
        raise DatabaseRefused(
            f"database '{db.name}' has feature layout '{layout.name}' ({layout.width} wide); "
            f"the controller queries '{LOCOMOTION_V1.name}' ({LOCOMOTION_V1.width} wide)"
        )


def _frame_owners(table: FrameTable) -> tuple[np.ndarray, np.ndarray]:
    """For each table frame: the clip of its database it starts (-1: none), its database."""
    clip_of_frame = np.full(table.qpos.shape[0], -1, dtype=np.int64)
    for d, db in enumerate(table.dbs):
        clip_of_frame[table.clip_start(d, np.arange(db.num_clips))] = np.arange(db.num_clips)
    db_of_frame = np.repeat(np.arange(len(table.dbs)), [db.qpos.shape[0] for db in table.dbs])
    return clip_of_frame, db_of_frame


@dataclass(frozen=True)
class _Catalogue:
    """Everything a step reads about the databases, swapped in whole between two steps."""

    table: FrameTable
    limits: GoalLimits
    clip_of_frame: np.ndarray
    db_of_frame: np.ndarray


@dataclass(frozen=True)
class TickResult:
    frames: list[tuple[Session, Frame]]
    columns: FrameColumns | None  # the same frames by column (None: no sessions)
    tick: int
    mode: str
    active: int
    retrievals: int
    falls: int
    step_s: float  # compute time of the step
    retrieval_error: str | None = None


@dataclass(frozen=True)
class ControllerConfig:
    slots: int = 64
    threads: int = 2  # mujoco.rollout threads
    max_speed_mps: float = 5.0
    max_impulse_mps: float = 3.0
    # A character starts (and starts again after a fall) on a clip whose first frame moves
    # as its goal asks (racon.env.spawn.matching_clips); False: on a random clip.
    matched_spawn: bool = True
    seed: int = 0


class Controller:
    def __init__(
        self,
        databases: dict[str, ClipDatabase],
        retriever,
        config: ControllerConfig = ControllerConfig(),
    ) -> None:
        if not databases:
            raise ValueError("the controller needs at least one database")
        names = tuple(databases)
        self.config = config
        env_cfg = EnvConfig(
            num_envs=config.slots,
            databases=names,
            database_probs=(1.0,) * len(names),
            threads=config.threads,
        )
        self.env = RaconEnv(env_cfg, databases, retriever, seed=config.seed)
        self.retriever = retriever
        self.rng = np.random.default_rng(config.seed + 7)
        self._goal_config = env_cfg.goals
        self.limits = self._goal_limits(names)
        self._base_env = {k: getattr(env_cfg, k) for k in ENV_FIELDS}
        self.control_hz = self.env.sim.config.control_hz
        n = config.slots
        self.capacity = n
        self.control_dim = self.env.control_observation().shape[1]
        self.retrieval_dim = self.env.retrieval_observation().shape[1]
        self.policy: Policy | None = None  # replaced whole; a step reads it once
        self.generation = 0
        self.checkpoint_path = ""
        self.last_policy_error = ""
        self._applied: Policy | None = None
        self._lock = threading.Lock()
        self._load_lock = threading.Lock()
        self._add_lock = threading.Lock()  # one database addition at a time
        self._free = list(range(n - 1, -1, -1))
        self._opening: list[Session] = []
        self._closing: list[Session] = []
        self._sessions: dict[int, Session] = {}
        self._shutting_down = False
        self.active = np.zeros(n, dtype=bool)
        self.tick_count = 0
        # Which clip of which database each table frame starts (-1: not a clip start).
        self._clip_of_frame, self._db_of_frame = _frame_owners(self.env.table)
        # The newest catalogue (what additions build on) and the one waiting for the step.
        self._latest = _Catalogue(
            self.env.table, self.limits, self._clip_of_frame, self._db_of_frame
        )
        self._pending: _Catalogue | None = None
        self.ref_clip = np.zeros(n, dtype=np.int64)
        self.ref_start = np.zeros(n, dtype=np.int64)
        # Park every slot on the first clip of the first database.
        every = np.arange(n)
        self._spawn(every, np.zeros(n, dtype=np.int64), np.zeros((n, 3)), np.zeros(n), clip=0)
        self._parked_state = self.env.sim.state.copy()
        self._parked_frame = self.env.ref_frame.copy()

    # --- sessions (any thread) -----------------------------------------------------------

    @property
    def database_names(self) -> tuple[str, ...]:
        return self.limits.databases

    @property
    def mode(self) -> str:
        return KINEMATIC if self.policy is None else PHYSICS

    @property
    def sessions(self) -> int:
        with self._lock:
            return len(self._sessions) + len(self._opening) - len(self._closing)

    def open(self, inp: GoalInput) -> Session:
        """A session for a first goal (GoalError if it is bad); it starts at the next step."""
        goal, impulse = resolve(inp, None, self.limits)
        session = self.open_session(uuid.uuid4().hex[:12], goal)
        if impulse is not None:
            session.push(impulse)
        return session

    def open_session(self, session_id: str, goal: Goal) -> Session:
        """A session for a goal already resolved (by :meth:`open`, or by the process that
        drives this controller from another one); it starts at the next step."""
        with self._lock:
            if self._shutting_down:
                raise ShuttingDown("the controller is shutting down")
            if not self._free:
                raise NoFreeSlot(f"all {self.capacity} character slots are taken")
            session = Session(session_id, self._free.pop(), goal, self.limits)
            self._opening.append(session)
        return session

    def close(self, session: Session) -> None:
        """End a session; its slot is parked at the next step."""
        with self._lock:
            if session in self._opening:
                self._opening.remove(session)
                self._free.append(session.slot)
            elif self._sessions.get(session.slot) is session and session not in self._closing:
                self._closing.append(session)

    def shut_down(self) -> None:
        """Open no more sessions (those running go on until their streams end)."""
        with self._lock:
            self._shutting_down = True

    # --- databases (any thread) ----------------------------------------------------------

    def _goal_limits(self, names: tuple[str, ...]) -> GoalLimits:
        goals, cfg = self._goal_config, self.config
        return GoalLimits(
            databases=names,
            max_speed_mps=cfg.max_speed_mps,
            max_impulse_mps=cfg.max_impulse_mps,
            top_speed_mps={
                n: float(goals.speed_mps.get(n, goals.default_speed_mps)[1]) for n in names
            },
            default_top_speed_mps=float(goals.default_speed_mps[1]),
        )

    def add_database(self, db: ClipDatabase) -> None:
        """Serve ``db`` under its name from the next step on, or raise DatabaseRefused.

        The frame table is rebuilt here, on the caller's thread, and swapped in by the step
        (like sessions opening). The new frames go after the existing ones, so the offsets
        of the databases served, and every reference frame a character holds, do not move.
        """
        check_database(db)
        with self._add_lock:
            base = self._latest
            if db.name in base.limits.databases:
                raise DatabaseRefused(f"database '{db.name}' is served already")
            table = FrameTable([*base.table.dbs, db])
            catalogue = _Catalogue(
                table, self._goal_limits((*base.limits.databases, db.name)), *_frame_owners(table)
            )
            self._latest = catalogue
            with self._lock:
                self._pending = catalogue

    def _apply_databases(self) -> None:
        with self._lock:
            catalogue, self._pending = self._pending, None
            if catalogue is None:
                return
            # Goals naming the new database are accepted from here on; the step that reads
            # them runs after this swap.
            self.limits = catalogue.limits
            for s in (*self._sessions.values(), *self._opening):
                s.limits = catalogue.limits
        env = self.env
        env.table = catalogue.table
        env.goals.db_names = catalogue.table.names
        # RaconEnv.reset (training's random episode starts) never picks an added database.
        added = len(catalogue.table.dbs) - env.db_probs.size
        env.db_probs = np.append(env.db_probs, np.zeros(added))
        self._clip_of_frame, self._db_of_frame = catalogue.clip_of_frame, catalogue.db_of_frame

    # --- policies (any thread) -----------------------------------------------------------

    def load_checkpoint(self, path: str | Path) -> Policy:
        """Load and swap in a checkpoint; on any failure the serving policy stays."""
        return self._swap(str(path), lambda: self._load_file(path))

    def load_policy_bytes(self, blob: bytes, source: str) -> Policy:
        """Load and swap in a policy's safetensors bytes (a version the trainer published);
        ``source`` names them in the status and in errors. On failure the policy stays."""

        def load() -> Policy:
            # load_policy reads files (safetensors, never a pickle) and makes every check a
            # checkpoint gets; the published bytes are such a file's contents.
            with tempfile.TemporaryDirectory(prefix="racon-policy-") as tmp:
                path = Path(tmp) / "policy.safetensors"
                path.write_bytes(blob)
                try:
                    policy = self._load_file(path)
                except PolicyLoadError as exc:
                    raise PolicyLoadError(str(exc).replace(str(path), source)) from None
            return replace(policy, path=source)

        return self._swap(source, load)

    def _load_file(self, path: str | Path) -> Policy:
        # The control width is the checkpoint's own: a reference preview widens it, and the
        # policy's settings bring the preview to this env (_apply_policy_settings).
        return load_policy(path, retrieval_dim=self.retrieval_dim, num_actuators=self.env.sim.nu)

    def _swap(self, source: str, load) -> Policy:
        with self._load_lock:
            try:
                policy = load()
            except Exception as exc:
                self.last_policy_error = str(exc)
                raise
            self.generation += 1
            policy = replace(policy, generation=self.generation)
            self.policy = policy
            self.checkpoint_path = source
            self.last_policy_error = ""
            return policy

    def _apply_policy_settings(self, policy: Policy | None) -> None:
        if policy is self._applied:
            return
        extra = policy.env_settings if policy is not None else {}
        for key, base in self._base_env.items():
            setattr(self.env.cfg, key, type(base)(extra.get(key, base)))
        # The one setting that lives in the physics model rather than in the env's reads.
        self.env.sim.set_torque_limit_scale(self.env.cfg.torque_limit_scale)
        self._applied = policy

    # --- the step (one thread) -----------------------------------------------------------

    def _spawn(
        self,
        idx: np.ndarray,
        db_index: np.ndarray,
        root_pos: np.ndarray,
        heading: np.ndarray,
        goal_velocity: np.ndarray | None = None,
        clip: int | None = None,
    ) -> None:
        """Reference state initialisation: slots ``idx`` start on a clip of their database,
        moved to ``root_pos`` (horizontal part) facing ``heading``; they retrieve next step.
        The clip is ``clip`` for all, or one whose first frame moves as ``goal_velocity``
        (M, 2, world frame) asks, or a random one where ``matched_spawn`` is off."""
        if idx.size == 0:
            return
        env, table = self.env, self.env.table
        frames = np.empty(idx.size, dtype=np.int64)
        for d in np.unique(db_index).tolist():
            here = db_index == d
            if clip is not None:
                frames[here] = table.clip_start(d, np.full(np.count_nonzero(here), clip))
            elif self.config.matched_spawn and goal_velocity is not None:
                world = np.pad(goal_velocity[here], ((0, 0), (0, 1)))
                local = quat.rotate_z(-heading[here], world)[:, :2]
                frames[here] = table.matched_starts(d, local, self.rng)
            else:
                clips = self.rng.integers(table.dbs[d].num_clips, size=np.count_nonzero(here))
                frames[here] = table.clip_start(d, clips)
        env.place(idx, frames, root_pos, heading)
        env.db_index[idx] = db_index
        self.ref_clip[idx] = self._clip_of_frame[frames]
        self.ref_start[idx] = frames

    def _admit(self) -> None:
        with self._lock:
            opening, closing = self._opening, self._closing
            self._opening, self._closing = [], []
        sim = self.env.sim
        for s in closing:
            del self._sessions[s.slot]
            self.active[s.slot] = False
            sim.state[s.slot] = self._parked_state[s.slot]
            sim.update_kinematics(np.array([s.slot]))
            self.env.ref_frame[s.slot] = self._parked_frame[s.slot]
            with self._lock:
                self._free.append(s.slot)
        for s in opening:
            self._sessions[s.slot] = s
            self.active[s.slot] = True
            s.start_tick = self.tick_count
            db = np.array([self.database_names.index(s.goal.database)])
            heading = np.array([s.goal.direction_rad])
            goal = s.goal.speed_mps * np.stack([np.cos(heading), np.sin(heading)], axis=1)
            self._spawn(np.array([s.slot]), db, np.zeros((1, 3)), heading, goal)

    def tick(
        self, scheduled_monotonic_s: float | None = None, scheduled_unix_s: float | None = None
    ) -> TickResult:
        """Advance every active character by one control step; one frame per session."""
        t0 = time.perf_counter()
        if scheduled_monotonic_s is None:
            scheduled_monotonic_s = time.monotonic()
        if scheduled_unix_s is None:
            scheduled_unix_s = time.time()
        env, sim = self.env, self.env.sim
        self._apply_databases()
        self._admit()
        policy = self.policy
        self._apply_policy_settings(policy)
        mode = KINEMATIC if policy is None else PHYSICS
        idx = np.flatnonzero(self.active)
        sessions = [self._sessions[i] for i in idx]
        goals: list[Goal] = [s.goal for s in sessions]
        names = self.database_names
        if idx.size:
            env.goals.set(
                idx,
                np.array([g.direction_rad for g in goals]),
                np.array([g.speed_mps for g in goals]),
            )
            env.db_index[idx] = [names.index(g.database) for g in goals]
        parked = ~self.active
        env.steps[parked] = 1  # parked slots never retrieve
        env.since_retrieval[parked] = -(10**9)
        if mode == PHYSICS:
            for k, s in zip(idx, sessions, strict=True):
                dv = s.take_impulse()
                if dv is not None:
                    sim.qvel[k, :3] += dv
        else:
            for s in sessions:
                s.take_impulse()  # no physics to push

        # Retrieval half-step: all queries of this step, one batch per database.
        retrieval_error = None
        try:
            if mode == PHYSICS:
                env.retrieve(*self._retrieval_actions(policy, idx))
            else:
                env.retrieve(None, None)
        except Exception as exc:  # a retriever that fails must not stop the characters
            retrieval_error = f"{type(exc).__name__}: {exc}"
            env.retrieved[:] = False
        retrieved = env.retrieved & self.active
        new = np.flatnonzero(retrieved)
        self.ref_clip[new] = self._clip_of_frame[env.ref_frame[new]]
        self.ref_start[new] = env.ref_frame[new]

        # Control half-step.
        table = env.table
        can_step = env.ref_frame[idx] + 2 < table.motion_end[env.ref_frame[idx]]
        fell = np.zeros(idx.size, dtype=bool)
        ref_qpos = np.zeros((idx.size, sim.nq))
        if mode == PHYSICS and idx.size:
            # Parked slots are not stepped: they stay in their parked state.
            actions = policy.control_actions(
                env.control_observation(idx), env.acting_database_names(idx)
            )
            actions[~np.isfinite(actions).all(axis=1)] = 0.0
            sim.step(env.pd_targets(actions, idx), idx)
            env.ref_frame[idx[can_step]] += 1
            env.steps[idx] += 1
            ref_qpos = env.reference_state(0, idx)[0]
            qpos = sim.qpos[idx]
            fell = fallen(sim.body_pos[idx], qpos, ref_qpos, sim.state[idx], env.cfg)
            down = idx[fell]
            if down.size:
                where = np.nan_to_num(sim.qpos[down, :3], nan=0.0, posinf=0.0, neginf=0.0)
                heading = np.nan_to_num(quat.yaw(np.nan_to_num(sim.qpos[down, 3:7], nan=1.0)))
                goal = env.goals.velocity[down]
                self._spawn(down, env.db_index[down], where, heading, goal)
                ref_qpos[fell] = env.reference_state(0, down)[0]
        elif mode == KINEMATIC and idx.size:
            env.ref_frame[idx[can_step]] += 1
            env.steps[idx] += 1
            ref_qpos, ref_qvel, _ = env.reference_state(0, idx)
            sim.reset(idx, ref_qpos, ref_qvel)

        columns, frames = self._frames(
            idx,
            sessions,
            goals,
            mode,
            policy,
            fell,
            retrieved,
            ref_qpos,
            scheduled_monotonic_s,
            scheduled_unix_s,
        )
        result = TickResult(
            frames=frames,
            columns=columns,
            tick=self.tick_count,
            mode=mode,
            active=int(idx.size),
            retrievals=int(retrieved.sum()),
            falls=int(fell.sum()),
            step_s=time.perf_counter() - t0,
            retrieval_error=retrieval_error,
        )
        self.tick_count += 1
        return result

    def _retrieval_actions(self, policy, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Log-weights and retrieve flags of every slot, from the retrieval policy run for
        the characters with a session only; parked slots get zeros and no flag."""
        log_w = np.zeros_like(self.env.last_weights, dtype=np.float64)
        flags = np.zeros(self.capacity, dtype=bool)
        if idx.size:
            log_w[idx], flags[idx] = policy.retrieval_actions(
                self.env.retrieval_observation(idx),
                self.rng,
                databases=self.env.retrieving_database_names(idx),
            )
        return log_w, flags

    def _frames(
        self, idx, sessions, goals, mode, policy, fell, retrieved, ref_qpos, sched_mono, sched_unix
    ):
        if idx.size == 0:
            return None, []
        env, sim = self.env, self.env.sim
        qpos, qvel, body = sim.qpos[idx], sim.qvel[idx], sim.body_pos[idx].copy()
        heading = quat.yaw(qpos[:, 3:7]).tolist()
        speed = np.nan_to_num(np.linalg.norm(qvel[:, :2], axis=1)).tolist()
        weights = env.last_weights[idx]
        names = self.database_names
        ref_db = [names[d] for d in self._db_of_frame[self.ref_start[idx]]]
        clip = self.ref_clip[idx].tolist()
        in_clip = (env.ref_frame[idx] - self.ref_start[idx]).tolist()
        was_retrieved = retrieved[idx].tolist()
        respawned = fell.tolist()
        version = policy.version if policy is not None else KINEMATIC
        generation = policy.generation if policy is not None else 0
        tick, hz = self.tick_count, self.control_hz
        columns = FrameColumns(
            step=(tick, sched_unix, sched_mono, mode, version, generation),
            sim_time_s=[(tick - s.start_tick + 1) / hz for s in sessions],
            qpos=qpos,
            qvel=qvel,
            body_pos=body,
            heading_rad=heading,
            speed_mps=speed,
            reference=list(zip(ref_db, clip, in_clip, strict=True)),
            ref_qpos=ref_qpos,
            retrieved=was_retrieved,
            weights=weights,
            respawned=respawned,
        )
        frames = columns.frames([s.id for s in sessions], goals)
        return columns, list(zip(sessions, frames, strict=True))

    # --- status --------------------------------------------------------------------------

    def status(self) -> dict:
        policy = self.policy
        return {
            "mode": self.mode,
            "policy_version": policy.version if policy else KINEMATIC,
            "policy_generation": policy.generation if policy else 0,
            "checkpoint_path": self.checkpoint_path,
            "last_policy_error": self.last_policy_error,
            "sessions": self.sessions,
            "capacity": self.capacity,
            "databases": list(self.database_names),
            "joint_names": list(layout().joint_names),
            "body_names": list(layout().body_names),
            "control_hz": self.control_hz,
            "tick": self.tick_count,
            "max_speed_mps": self.limits.max_speed_mps,
            "max_impulse_mps": self.limits.max_impulse_mps,
        }

    def close_all(self) -> None:
        self.env.close()
