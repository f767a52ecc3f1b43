"""The RACon environment, batched over N characters: retrieval (paper 2.1) and control (2.2).

One control step is two half-steps, because the controller observes what the retriever
chose:

    obs_r = env.retrieval_observation()          # s_t, g, raw query
    env.retrieve(weights, flags)                 # a_retr: Q = w ⊙ q, stitch or step
    obs_c = env.control_observation()            # s_t, g, s_ref(t+1)
    result = env.step(pd_residuals)              # a_ctrl -> physics -> rewards, resets

Rewards come back as named terms; the trainer adds the discriminator's prior (which it
owns) and weights them (``RewardWeights``). Terminations say why (fall or time-out).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from racon.database.clipdb import ClipDatabase
from racon.database.features import FIXED_RETRIEVAL_WEIGHTS, weight_vector
from racon.env import observations as obs
from racon.env import rewards
from racon.env.goals import GoalConfig, GoalSampler
from racon.env.spawn import matching_clips, speed_balanced_probs, start_candidates
from racon.motion import quat
from racon.retrieval.query import led_goal_velocity, raw_query
from racon.retrieval.stitch import Alignment, alignment, apply_qpos, apply_qvel
from racon.sim.batch import BatchSim, SimConfig
from racon.sim.humanoid import ROOT_QPOS, layout

# Bodies whose origin below this height means the character fell (hands and feet may touch).
FALL_BODIES = ("pelvis", "torso", "head")
# The fastest speed a led query asks for (EnvConfig.query_speed_gain_by_database): the locomotion
# goals' top speed in training (GoalConfig.speed_mps), near the fastest clips' 4.2 m/s.
QUERY_MAX_SPEED_MPS = 4.0
# The observations take the characters they are for: all of them in training, those with a
# session when serving (parked slots cost nothing).
ALL = slice(None)
# exp(-scale * squared error) of each reference term (racon.env.rewards.reference_terms).
REF_SCALES = {
    "height": 100.0,
    "rot": 10.0,
    "avel": 0.1,
    "loc": 20.0,
    "pose": 2.0,
    "vel": 0.5,  # 1 m/s slower than the reference: 0.61; 2 m/s: 0.14
    "heading": 4.0,  # 10 degrees off the reference's heading: 0.89; 30: 0.33; 60: 0.01
}


@dataclass
class EnvConfig:
    """The environment's settings; every field is stored with each checkpoint."""

    num_envs: int = 256
    databases: tuple[str, ...] = ("locomotion", "cartwheel")
    database_probs: tuple[float, ...] = (0.8, 0.2)
    episode_s: float = 10.0
    action_scale_rad: float = 0.5  # PD targets = reference angles + scale * action
    # False (the AMP baseline): the controller never sees the reference, and its PD
    # targets are the upright zero pose + scale * action; the reference still starts
    # episodes (reference state initialisation).
    reference_in_control: bool = True
    # PD targets = weight * reference angles + scale * action. 0 puts them around the zero
    # pose, as AMP's are, while the controller still sees the reference: a retrieval that
    # jumps the reference's pose no longer jumps the targets, and the controller must learn
    # the pose itself (sessions 10-11 of docs/training.md: it stays up sooner, moves less
    # like the data, and collapsed after 12 M samples); values between blend the two.
    pd_reference_weight: float = 1.0
    # pd_reference_weight per database, for the databases named (the others keep it): the
    # cartwheel set on targets at the reference's pose, where earlier runs rolled, while
    # locomotion keeps the halfway targets that stay up sooner (docs/training.md, session 21).
    pd_reference_weight_by_database: dict = field(default_factory=dict)
    learnable_retriever: bool = True  # False: hand-set weights, retrieve every retrieval_interval
    # The fixed retriever retrieves after this many steps without one (every 11th step).
    retrieval_interval: int = 10
    # The learnable retriever's flag is obeyed only this many steps after its last
    # retrieval (0: always); clip ends and episode starts still retrieve.
    min_retrieval_interval: int = 0
    # Databases retrieved with the fixed retriever's hand-set weights and interval even when
    # the retriever is learnable: a stage that lets the controller learn to follow the
    # cartwheel set's rolling clips, which the learned retrieval policy does not offer
    # (docs/training.md, session 20). The policy's actions for these characters are unused.
    fixed_retrieval_databases: tuple[str, ...] = ()
    # After a character's reference leaves one of these databases, the controller of that
    # database keeps acting this many seconds (TrainConfig.controller_experts; one
    # controller: no effect). A cartwheel's own controller has learned to walk out of its
    # landing; the walking controller, handed a slow and leaning character at once, fell
    # after 4 of 45 landings, and after 1 with a hold of 0.5-2 s (docs/training.md, session 27).
    controller_hold_s_by_database: dict = field(default_factory=dict)
    max_weight_log: float = 3.0  # weights are exp(clip(a, -max, max))
    fall_height_m: float = 0.25
    max_ref_height_gap_m: float = 0.5
    # Training only: for the databases named, an episode also ends, like a fall, when the
    # pelvis tilts this many degrees away from its reference's, so staying upright beside
    # a rolling reference is no longer a way to stay alive (docs/training.md, session 22).
    # {}: off. Not in ENV_FIELDS, so evaluation and serving count falls only.
    max_ref_tilt_gap_deg_by_database: dict = field(default_factory=dict)
    max_turn_per_clip_rad: float = 0.8
    # Frames further ahead (beyond the next one) whose reference the controller also sees,
    # each held at its motion's last frame: with the next frame alone it learns of a turn
    # in the clip only as the clip makes it (docs/training.md, session 30). (): the paper's
    # observation. Changes the control observation's width, so a model keeps its own.
    reference_preview_frames: tuple[int, ...] = ()
    # Every actuator's torque limit (the humanoid's forcerange, DeepMimic's) times this: the
    # shipped controllers work at their limits much of the time, and stronger actuators
    # turned the shipped policy's velocity sooner (docs/training.md, session 32). 1: the
    # humanoid as modelled. The physics changes, so a model keeps its own.
    torque_limit_scale: float = 1.0
    # For the databases named, the query asks for the goal speed plus this gain times the
    # character's shortfall from it (racon.retrieval.query.led_goal_velocity), up to the
    # fastest goal training asks for; the others ask for the goal itself, as the paper's
    # query does. A setting of the served policy, not of its training: the shipped model was
    # trained without it and serves with a gain chosen for it on locomotion alone: its
    # cartwheels fell when their queries led too (docs/training.md, session 38).
    query_speed_gain_by_database: dict = field(default_factory=dict)
    # A config or checkpoint that names only some scales keeps the defaults of the others.
    ref_scales: dict = field(default_factory=lambda: dict(REF_SCALES))
    goals: GoalConfig = field(default_factory=GoalConfig)
    # Episode starts drawn evenly over 0.5 m/s speed bands instead of uniformly over clips
    # (racon.env.spawn): fast starts, where racon_pb5e fell most, trained as often as slow.
    spawn_speed_balanced: bool = False
    threads: int = 2

    def __post_init__(self) -> None:
        scales = self.ref_scales
        if not _number_map(scales, lambda v: v >= 0):
            raise ValueError(
                f"ref_scales must map term names to non-negative numbers, not {scales!r}"
            )
        unknown = sorted(set(scales) - set(REF_SCALES))
        if unknown:
            raise ValueError(f"unknown ref_scales {unknown} (known: {', '.join(REF_SCALES)})")
        self.ref_scales = {**REF_SCALES, **self.ref_scales}
        by_database = self.pd_reference_weight_by_database
        if not isinstance(by_database, dict):
            raise ValueError(
                "pd_reference_weight_by_database must map database names to weights, "
                f"not {by_database!r}"
            )
        for name, weight in {
            "pd_reference_weight": self.pd_reference_weight,
            **by_database,
        }.items():
            if isinstance(weight, bool) or not isinstance(weight, int | float):
                raise ValueError(
                    f"{name}: the PD reference weight must be a number, not {weight!r}"
                )
            if not 0.0 <= weight <= 1.0:
                raise ValueError(
                    f"{name}: the PD reference weight must be within [0, 1], not {weight}"
                )
        gaps = self.max_ref_tilt_gap_deg_by_database
        if not _number_map(gaps, lambda v: 0 < v < 180):
            raise ValueError(
                "max_ref_tilt_gap_deg_by_database must map database names to angles "
                f"between 0 and 180 degrees, not {gaps!r}"
            )
        holds = self.controller_hold_s_by_database
        if not _number_map(holds, lambda v: 0 <= v <= 60):
            raise ValueError(
                "controller_hold_s_by_database must map database names to seconds "
                f"between 0 and 60, not {holds!r}"
            )
        names = self.fixed_retrieval_databases
        # A bare string would match its own substrings below.
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            raise ValueError(
                f"fixed_retrieval_databases must be a list of database names, not {names!r}"
            )
        self.fixed_retrieval_databases = tuple(names)
        preview = self.reference_preview_frames
        if isinstance(preview, str | bytes) or not all(
            isinstance(k, int) and not isinstance(k, bool) for k in preview
        ):
            raise ValueError(
                f"reference_preview_frames must be a list of frame counts, not {preview!r}"
            )
        preview = tuple(preview)
        if list(preview) != sorted(set(preview)) or not all(
            1 < k <= obs.MAX_PREVIEW_FRAMES for k in preview
        ):
            raise ValueError(
                "reference_preview_frames must rise strictly, each from 2 to "
                f"{obs.MAX_PREVIEW_FRAMES} frames ahead, not {list(preview)}"
            )
        self.reference_preview_frames = preview
        scale = self.torque_limit_scale
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not 0.25 <= scale <= 4:
            raise ValueError(f"torque_limit_scale must be a number from 0.25 to 4, not {scale!r}")
        self.torque_limit_scale = float(scale)
        gains = self.query_speed_gain_by_database
        if not _number_map(gains, lambda v: 0 <= v <= 5):
            raise ValueError(
                "query_speed_gain_by_database must map database names to gains from 0 to 5, "
                f"not {gains!r}"
            )


def _number_map(values, within) -> bool:
    """Whether ``values`` is a dict of numbers (bools are not) that each pass ``within``."""
    return isinstance(values, dict) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and within(v)
        for v in values.values()
    )


@dataclass
class StepResult:
    terms: dict[str, np.ndarray]  # named reward terms (N,), before weighting
    done: np.ndarray  # (N,) episode ended this step (fall or time-out)
    fell: np.ndarray  # (N,) ended by a fall: no bootstrapping
    timeout: np.ndarray  # (N,) ended by the time limit: bootstrap from the final state
    disc_fake: np.ndarray  # (N, 3, 53) (s_t, s_t+1, s~_t+2) for the discriminator
    disc_database: np.ndarray  # (N,) the database (table index) s~_t+2 was retrieved from
    final_retrieval_obs: np.ndarray  # observations of s_t+1 before any reset, to bootstrap
    final_control_obs: np.ndarray  # the values of time-outs
    retrieved: np.ndarray  # (N,) a retrieval happened this step
    episode_steps: np.ndarray  # (N,) length of the episodes that ended (0 elsewhere)
    # (N,) ended by tilting away from the reference (max_ref_tilt_gap_deg_by_database), not
    # by a fall: no bootstrapping either.
    left_reference: np.ndarray

    @property
    def terminal(self) -> np.ndarray:
        """(N,) ended without a value to bootstrap from: a fall, or leaving the reference."""
        return self.fell | self.left_reference


def fallen(
    body_pos: np.ndarray, qpos: np.ndarray, ref_qpos: np.ndarray, state: np.ndarray, cfg: EnvConfig
) -> np.ndarray:
    """(N,) the characters that fell: pelvis, torso or head origin below the fall height,
    the pelvis too far from the reference's height, or a non-finite physics state."""
    low = body_pos[:, layout().body_indices(FALL_BODIES), 2].min(axis=1)
    return (
        (low < cfg.fall_height_m)
        | (np.abs(qpos[:, 2] - ref_qpos[:, 2]) > cfg.max_ref_height_gap_m)
        | ~np.all(np.isfinite(state), axis=1)
    )


def by_database_values(
    by_database: dict[str, float], default: float, names: list[str], database: np.ndarray
) -> np.ndarray:
    """A per-database setting's value for each entry of ``database`` (indices into
    ``names``), ``default`` for databases ``by_database`` does not name."""
    return np.array([by_database.get(name, default) for name in names])[database]


class FrameTable:
    """The frames of the training databases concatenated, with per-database offsets."""

    def __init__(self, dbs: list[ClipDatabase]) -> None:
        self.dbs = dbs
        self.names = [db.name for db in dbs]
        self.offsets = np.cumsum([0] + [db.qpos.shape[0] for db in dbs])[:-1]
        self.qpos = np.concatenate([db.qpos for db in dbs]).astype(np.float64)
        self.qvel = np.concatenate([db.qvel for db in dbs]).astype(np.float64)
        self.body_pos = np.concatenate([db.body_pos for db in dbs]).astype(np.float64)
        # For each frame, one past the last frame of its motion.
        ends = np.empty(self.qpos.shape[0], dtype=np.int64)
        for db, off in zip(dbs, self.offsets, strict=True):
            for start, length in zip(db.motion_start, db.motion_length, strict=True):
                ends[off + start : off + start + length] = off + start + length
        self.motion_end = ends
        self.clip_frames = np.array([db.clip_frames for db in dbs])
        self._start_velocity: dict[int, np.ndarray] = {}

    def clip_start(self, db_index: int, clips: np.ndarray) -> np.ndarray:
        return self.offsets[db_index] + self.dbs[db_index].clip_start[clips]

    def matched_starts(
        self, db_index: int, goal_local: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """(M,) first frames of clips of database ``db_index`` that move as the goals
        (M, 2), in the heading each character will start with, ask (``matching_clips``)."""
        if db_index not in self._start_velocity:
            first = self.clip_start(db_index, np.arange(self.dbs[db_index].num_clips))
            velocity = obs.in_heading_frame(self.qpos[first, 3:ROOT_QPOS], self.qvel[first, :3])
            self._start_velocity[db_index] = velocity[:, :2]
        clips = matching_clips(self._start_velocity[db_index], goal_local, rng)
        return self.clip_start(db_index, clips)

    def database_of(self, frames: np.ndarray) -> np.ndarray:
        """The database (index into ``dbs``) each table frame belongs to."""
        return np.searchsorted(self.offsets, frames, side="right") - 1

    def disc_states(self, frames: np.ndarray) -> np.ndarray:
        return obs.discriminator_state(self.qpos[frames], self.qvel[frames], self.body_pos[frames])

    def real_triplets(self, rng: np.random.Generator, count: int, db_index: int | None = None):
        """(count, 3, 53) consecutive demonstration states (s_t, s_t+1, s_t+2)."""
        lo, hi = 0, self.qpos.shape[0]
        if db_index is not None:
            lo = self.offsets[db_index]
            hi = lo + self.dbs[db_index].qpos.shape[0]
        starts = rng.integers(lo, hi, size=4 * count)
        starts = starts[starts + 2 < self.motion_end[starts]][:count]
        frames = starts[:, None] + np.arange(3)
        return self.disc_states(frames.reshape(-1)).reshape(len(starts), 3, -1)


class RaconEnv:
    def __init__(
        self, config: EnvConfig, databases: dict[str, ClipDatabase], retriever, seed: int = 0
    ):
        self.cfg = config
        self.rng = np.random.default_rng(seed)
        self.table = FrameTable([databases[n] for n in config.databases])
        self.retriever = retriever
        self.sim = BatchSim(
            SimConfig(
                num_envs=config.num_envs,
                threads=config.threads,
                torque_limit_scale=config.torque_limit_scale,
            )
        )
        self.n = config.num_envs
        self.max_steps = round(config.episode_s * self.sim.config.control_hz)
        probs = np.asarray(config.database_probs, dtype=float)
        self.db_probs = probs / probs.sum()
        self.goals = GoalSampler(
            config.goals, self.table.names, self.rng, n=config.num_envs, db_probs=self.db_probs
        )
        n = self.n
        self.db_index = np.zeros(n, dtype=np.int64)
        self.ref_frame = np.zeros(n, dtype=np.int64)
        self.ref_rot = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.ref_source = np.zeros((n, 3))
        self.ref_target = np.zeros((n, 3))
        self.since_retrieval = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.retrieved = np.zeros(n, dtype=bool)
        self.last_weights = np.ones((n, 24), dtype=np.float32)
        # The database whose controller acts (acting_database_names), and the steps left of a hold.
        self.acting_db = np.zeros(n, dtype=np.int64)
        self.hold_left = np.zeros(n, dtype=np.int64)
        self._starts = self._speed_balanced_starts() if config.spawn_speed_balanced else None
        self.reset(np.arange(n))

    # --- episode starts -------------------------------------------------------------

    def _speed_balanced_starts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per database, its start candidates (table frames) and their cumulative
        probabilities (a draw is one search, not a pass over every candidate)."""
        t, out = self.table, []
        for d, db in enumerate(t.dbs):
            frames = t.offsets[d] + start_candidates(db.clip_start, db.clip_frames)
            probs = speed_balanced_probs(np.linalg.norm(t.qvel[frames, :2], axis=1))
            out.append((frames, np.cumsum(probs)))
        return out

    def _start_frame(self, d: int) -> int:
        if self._starts is not None:
            frames, cdf = self._starts[d]
            pick = np.searchsorted(cdf, self.rng.random() * cdf[-1], side="right")
            return int(frames[min(pick, frames.size - 1)])
        t, db = self.table, self.table.dbs[d]
        clip = self.rng.integers(db.num_clips)
        return int(t.offsets[d] + db.clip_start[clip] + self.rng.integers(0, db.clip_frames - 3))

    def reset(self, idx: np.ndarray) -> None:
        """Reference state initialisation: a database frame, turned to a random heading."""
        if idx.size == 0:
            return
        t = self.table
        self.db_index[idx] = self.rng.choice(len(t.dbs), size=idx.size, p=self.db_probs)
        frames = np.array([self._start_frame(d) for d in self.db_index[idx]], dtype=np.int64)
        yaw = self.rng.uniform(-np.pi, np.pi, idx.size)
        self.place(idx, frames, np.zeros((idx.size, 3)), yaw)
        self.goals.reset(idx, self.db_index[idx], self._reference_velocity(idx))

    def place(
        self, idx: np.ndarray, frames: np.ndarray, root_pos: np.ndarray, heading: np.ndarray
    ) -> None:
        """Characters ``idx`` start a new episode in the table frames ``frames``, moved to
        ``root_pos`` (its horizontal part) and turned to face ``heading``."""
        t = self.table
        start = t.qpos[frames]
        align = alignment(start[:, :3], start[:, 3:7], root_pos, quat.from_yaw(heading))
        qpos = apply_qpos(align, start[:, None])[:, 0]
        qvel = apply_qvel(align, t.qvel[frames][:, None])[:, 0]
        self.sim.reset(idx, qpos, qvel)
        self.set_reference(idx, frames, align)
        self.steps[idx] = 0
        self.since_retrieval[idx] = 0
        self.acting_db[idx] = self.reference_databases(idx)
        self.hold_left[idx] = 0

    def set_reference(self, idx: np.ndarray, frames: np.ndarray, align: Alignment) -> None:
        """Characters ``idx`` now follow the database frames ``frames``, moved by ``align``."""
        self.ref_frame[idx] = frames
        self.ref_rot[idx] = align.rotation
        self.ref_source[idx] = align.source
        self.ref_target[idx] = align.target

    def _alignment(self, idx: np.ndarray | slice = slice(None)) -> Alignment:
        rot = self.ref_rot[idx]
        return Alignment(
            rotation=rot,
            delta_yaw=quat.yaw(rot),
            source=self.ref_source[idx],
            target=self.ref_target[idx],
        )

    def reference_state(self, offset: int, idx: np.ndarray | slice = slice(None)):
        """qpos, qvel, body positions of the stitched reference ``offset`` frames ahead."""
        frames = self.ref_frame[idx] + offset
        align = self._alignment(idx)
        t = self.table
        qpos = apply_qpos(align, t.qpos[frames][:, None])[:, 0]
        qvel = apply_qvel(align, t.qvel[frames][:, None])[:, 0]
        body = align.points(t.body_pos[frames], frames_axis=1)
        return qpos, qvel, body

    def _reference_velocity(self, idx: np.ndarray) -> np.ndarray:
        _, qvel, _ = self.reference_state(1, idx)
        return qvel[:, :2]

    # --- retrieval half-step --------------------------------------------------------

    def query(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """Raw queries (N, 24) from the characters' states and goals (the keys' extractor)."""
        qpos, qvel = self.sim.qpos[idx], self.sim.qvel[idx]
        velocity = self.goals.velocity[idx]
        moving = np.linalg.norm(velocity, axis=1) > rewards.STILL_MPS
        gains = by_database_values(
            self.cfg.query_speed_gain_by_database, 0.0, self.table.names, self.db_index[idx]
        )
        if gains.any():
            speed = np.linalg.norm(qvel[:, :2], axis=1)
            velocity = led_goal_velocity(velocity, speed, gains, QUERY_MAX_SPEED_MPS)
        root_quat = qpos[:, 3:ROOT_QPOS]
        goal_local = obs.goal(root_quat, velocity)
        dyaw = np.angle(np.exp(1j * (self.goals.direction[idx] - quat.yaw(root_quat))))
        turn = np.clip(dyaw, -self.cfg.max_turn_per_clip_rad, self.cfg.max_turn_per_clip_rad)
        return raw_query(
            qpos[:, :3],
            root_quat,
            qvel[:, :3],
            self.sim.body_pos[idx],
            goal_local,
            np.where(moving, turn, 0.0),
        )

    def character_observation(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        sim = self.sim
        return obs.character(sim.qpos[idx], sim.qvel[idx], sim.body_pos[idx])

    def retrieval_observation(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """(N, 108 + 2 + 24 + 1): character, goal, raw query, share of the clip left."""
        frame = self.ref_frame[idx]
        left = (self.table.motion_end[frame] - frame).astype(float)
        return np.concatenate(
            [
                self.character_observation(idx),
                obs.goal(self.sim.qpos[idx, 3:ROOT_QPOS], self.goals.velocity[idx]),
                self.query(idx),
                np.minimum(left / 15.0, 2.0)[:, None],
            ],
            axis=1,
        ).astype(np.float32)

    def retrieve(self, weight_actions: np.ndarray | None, flags: np.ndarray | None) -> None:
        """Apply the retrieval action; retrieval is forced at episode starts and clip ends."""
        before = self.reference_databases()
        self._retrieve(weight_actions, flags)
        self._hand_over(before)

    def _hand_over(self, before: np.ndarray) -> None:
        """After this step's retrievals: the controller of each reference's database acts,
        except for the steps of a hold after the reference left a database that has one."""
        now = self.reference_databases()
        # Read from the config at each step, as the per-database settings are: serving
        # swaps settings with the policy and registers databases while running.
        hold_s = by_database_values(
            self.cfg.controller_hold_s_by_database, 0.0, self.table.names, before
        )
        steps = np.round(hold_s * self.sim.config.control_hz).astype(np.int64)
        left = (now != before) & (steps > 0)
        self.hold_left[~left] -= 1
        self.acting_db[left] = before[left]
        self.hold_left[left] = steps[left]
        over = (self.hold_left <= 0) | (now == self.acting_db)
        self.acting_db[over] = now[over]
        self.hold_left[over] = 0

    def _retrieve(self, weight_actions: np.ndarray | None, flags: np.ndarray | None) -> None:
        n = self.n
        exhausted = self.ref_frame + 3 >= self.table.motion_end[self.ref_frame]
        if self.cfg.learnable_retriever and flags is not None:
            # since_retrieval counts the steps after the last retrieval's, so + 1.
            wait = self.since_retrieval + 1 < self.cfg.min_retrieval_interval
            want = flags.astype(bool) & ~wait
            weights = np.exp(
                np.clip(weight_actions, -self.cfg.max_weight_log, self.cfg.max_weight_log)
            )
            fixed = self._fixed_retrieval()
            # A character switched away from such a database while following one of its
            # references plays that reference out first, as it would have there: a
            # retrieval from another database mid-roll left upside-down characters with
            # a walking clip to follow (docs/training.md, session 24).
            playing = self._fixed_retrieval(of_reference=True)
            timed = fixed | playing
            if timed.any():
                want[timed] = self.since_retrieval[timed] >= self.cfg.retrieval_interval
                # A character switched to such a database retrieves from it at once: waiting
                # out the interval left it following a stale walking clip for up to 3 s, and
                # the cartwheels that started so late fell 4 times as often (session 27).
                want[fixed & ~playing] = True
                weights[fixed] = weight_vector(FIXED_RETRIEVAL_WEIGHTS)
        else:
            want = self.since_retrieval >= self.cfg.retrieval_interval
            weights = np.tile(weight_vector(FIXED_RETRIEVAL_WEIGHTS), (n, 1))
        want = want | exhausted | (self.steps == 0)
        self.retrieved = want
        self.last_weights = weights.astype(np.float32)
        idx_all = np.flatnonzero(want)
        if idx_all.size == 0:
            self.since_retrieval += 1
            return
        queries = self.query(idx_all)
        qpos = self.sim.qpos
        for d, name in enumerate(self.table.names):
            mine = self.db_index[idx_all] == d
            idx = idx_all[mine]
            if idx.size == 0:
                continue
            found = self.retriever.retrieve(name, queries[mine], weights[idx], k=1)
            frames = self.table.clip_start(d, found.ids[:, 0])
            clip = self.table.qpos[frames]
            align = alignment(clip[:, :3], clip[:, 3:7], qpos[idx, :3], qpos[idx, 3:7])
            self.set_reference(idx, frames, align)
        self.since_retrieval[want] = 0
        self.since_retrieval[~want] += 1

    def retrieval_policy_acts(self) -> np.ndarray:
        """(N,) the characters whose retrieval the policy's action decides at this step:
        none without a learnable retriever, and none of the databases on the fixed one."""
        if not self.cfg.learnable_retriever:
            return np.zeros(self.n, dtype=bool)
        return ~self._fixed_retrieval()

    def _fixed_retrieval(self, of_reference: bool = False) -> np.ndarray:
        """(N,) the characters whose database (the one their goal names, or with
        ``of_reference`` the one of the reference they follow) is retrieved with the fixed
        retriever."""
        names = self.cfg.fixed_retrieval_databases
        if not names:
            return np.zeros(self.n, dtype=bool)
        chosen = [d for d, name in enumerate(self.table.names) if name in names]
        db = self.reference_databases() if of_reference else self.db_index
        return np.isin(db, chosen)

    # --- control half-step ----------------------------------------------------------

    def control_observation(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """(N, 108 + 2 + 80 k): character, goal, and the reference one step ahead, then
        at each of ``reference_preview_frames`` (k blocks in all)."""
        qpos = self.sim.qpos[idx]
        ahead = (1, *self.cfg.reference_preview_frames)
        if self.cfg.reference_in_control:
            frame, t, align = self.ref_frame[idx], self.table, self._alignment(idx)
            last = t.motion_end[frame] - 1
            refs = [
                obs.reference(
                    qpos,
                    t.qpos[frames],
                    t.qvel[frames],
                    t.body_pos[frames],
                    align.delta_yaw,
                    align.source,
                    align.target,
                )
                for frames in (np.minimum(frame + k, last) for k in ahead)
            ]
        else:  # same width, one network code
            refs = [np.zeros((qpos.shape[0], obs.REFERENCE_DIM * len(ahead)))]
        return np.concatenate(
            [
                self.character_observation(idx),
                obs.goal(qpos[:, 3:ROOT_QPOS], self.goals.velocity[idx]),
                *refs,
            ],
            axis=1,
        ).astype(np.float32)

    def pd_targets(self, actions: np.ndarray, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """PD targets within the joint limits: residuals around the reference's next pose
        scaled by ``pd_reference_weight``, or around the zero pose without a reference."""
        lay = layout()
        if self.cfg.reference_in_control:
            next_pose = self.table.qpos[self.ref_frame[idx] + 1, ROOT_QPOS:]
            base = self._pd_reference_weights(idx) * next_pose
        else:
            base = np.zeros((actions.shape[0], len(lay.lower)))
        return np.clip(base + self.cfg.action_scale_rad * actions, lay.lower, lay.upper)

    def _pd_reference_weights(self, idx: np.ndarray | slice = ALL) -> np.ndarray | float:
        """pd_reference_weight, or (N, 1) per character where some databases have their own."""
        by_database = self.cfg.pd_reference_weight_by_database
        if not by_database:
            return self.cfg.pd_reference_weight
        return self._per_character(by_database, self.cfg.pd_reference_weight)[idx, None]

    def _per_character(self, by_database: dict, default: float) -> np.ndarray:
        """(N,) each character's value of a per-database setting (``default`` for databases
        it does not name), by the database of the reference it follows."""
        # By the reference's database, not the goal's: after a switch the old reference plays
        # on until the next retrieval, and a cartwheel's settings belong to its references
        # (by the goal's, characters switched back mid-roll fell: docs/training.md, session 24).
        # From the table's names at each call: the controller adds databases while serving.
        names = self.table.names
        return by_database_values(by_database, default, names, self.reference_databases())

    def reference_databases(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """(N,) the database (index into ``table.names``) of the reference each follows."""
        return self.table.database_of(self.ref_frame[idx])

    def reference_database_names(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """(N,) the name of the database of the reference each character follows."""
        return np.asarray(self.table.names)[self.reference_databases(idx)]

    def retrieving_databases(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """(N,) the database whose retrieval policy weights each character's next query
        (TrainConfig.retrieval_experts): the queried one, except while the controller of a
        database with a hold acts (controller_hold_s_by_database), whose policies then both
        act: the retrieval that leaves it, and those during the hold. A policy trained for
        the stick offered references after landing a cartwheel that the cartwheel
        controller, trained with the first policy's, fell from more (docs/training.md,
        session 36)."""
        acting = self.acting_db[idx]
        held = by_database_values(
            self.cfg.controller_hold_s_by_database, 0.0, self.table.names, acting
        )
        return np.where(held > 0, acting, self.db_index[idx])

    def retrieving_database_names(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        return np.asarray(self.table.names)[self.retrieving_databases(idx)]

    def acting_database_names(self, idx: np.ndarray | slice = ALL) -> np.ndarray:
        """(N,) the name of the database whose controller acts for each character: its
        reference's, or during a hold (controller_hold_s_by_database) the one it left."""
        return np.asarray(self.table.names)[self.acting_db[idx]]

    def step(self, actions: np.ndarray) -> StepResult:
        sim = self.sim
        if not np.all(np.isfinite(actions)):
            raise ValueError("non-finite actions")
        before = obs.discriminator_state(sim.qpos, sim.qvel, sim.body_pos)
        goal_velocity = self.goals.velocity.copy()
        retr_qpos, retr_qvel, retr_body = self.reference_state(1)
        sim.step(self.pd_targets(actions))
        self.ref_frame += 1
        self.steps += 1
        qpos, qvel, body = sim.qpos, sim.qvel, sim.body_pos
        after = obs.discriminator_state(qpos, qvel, body)
        ahead_qpos, ahead_qvel, ahead_body = self.reference_state(1)
        ahead = obs.discriminator_state(ahead_qpos, ahead_qvel, ahead_body)
        ahead_database = self.table.database_of(self.ref_frame)
        terms = rewards.reference_terms(
            qpos, qvel, body, retr_qpos, retr_qvel, retr_body, self.cfg.ref_scales
        )
        terms["goal"] = rewards.goal(qvel[:, :2], goal_velocity)
        terms["goal_retrieved"] = rewards.goal(retr_qvel[:, :2], goal_velocity)
        fell = fallen(body, qpos, retr_qpos, sim.state, self.cfg)
        left = self._left_reference(qpos, retr_qpos) & ~fell
        timeout = (self.steps >= self.max_steps) & ~fell & ~left
        done = fell | left | timeout
        final_r = self.retrieval_observation()
        final_c = self.control_observation()
        lengths = np.where(done, self.steps, 0)
        changed = self.goals.advance(sim.control_dt)
        # A database switch takes effect at the next retrieval, as a player's does.
        self.db_index[changed] = self.goals.db_index[changed]
        self.reset(np.flatnonzero(done))
        return StepResult(
            terms=terms,
            done=done,
            fell=fell,
            timeout=timeout,
            disc_fake=np.stack([before, after, ahead], axis=1).astype(np.float32),
            disc_database=ahead_database,
            final_retrieval_obs=final_r,
            final_control_obs=final_c,
            retrieved=self.retrieved.copy(),
            episode_steps=lengths,
            left_reference=left,
        )

    def _left_reference(self, qpos: np.ndarray, ref_qpos: np.ndarray) -> np.ndarray:
        """(N,) characters of the databases in ``max_ref_tilt_gap_deg_by_database`` whose
        pelvis tilts further from their reference's than that database allows."""
        gaps = self.cfg.max_ref_tilt_gap_deg_by_database
        if not gaps:
            return np.zeros(self.n, dtype=bool)
        limit = self._per_character(gaps, np.inf)
        gap = obs.tilt_gap_deg(qpos[:, 3:ROOT_QPOS], ref_qpos[:, 3:ROOT_QPOS])
        return gap > limit

    def close(self) -> None:
        self.sim.close()
