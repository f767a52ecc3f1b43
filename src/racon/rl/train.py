"""The RACon training loop in one process: both policies with PPO, jointly, end to end.

Per iteration: ``horizon`` control steps of all environments (retrieval policy, then the
controller, then physics), the discriminator's prior reward on (s_t, s_t+1, s~_t+2), GAE for
both policies, PPO updates, a discriminator update on demonstration triplets, metrics and
checkpoints (safetensors, with the resolved config and the feature layout).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml
from safetensors.torch import load_file, save_file

from racon.database import registry
from racon.database.features import LOCOMOTION_V1
from racon.env.goals import GoalConfig
from racon.env.observations import DISC_STATE_DIM
from racon.env.racon_env import EnvConfig, RaconEnv, by_database_values
from racon.retrieval.retriever import local_retriever
from racon.rl.averaging import update_average
from racon.rl.discriminator import discriminator_loss, prior_reward, widen_inputs
from racon.rl.experts import Controllers, Retrievers, groups, routed
from racon.rl.networks import Critic, Discriminator, GaussianPolicy, RetrievalPolicy
from racon.rl.ppo import PPOConfig, explained_variance, gae, ppo_update, scheduled_lr
from racon.rl.rollout import REF_TERMS, bootstrap_states, collect_rollout

log = logging.getLogger(__name__)


@dataclass
class RewardConfig:
    """Weights of eq. 1, 2 and 3, and the prior's scale (eq. 5)."""

    ctrl_goal: float = 0.3
    ctrl_ref: float = 0.5
    ctrl_prior: float = 0.2
    retr_goal: float = 0.7
    retr_prior: float = 0.3
    # The project's extension, not the paper's: the goal term of the character's own velocity
    # in the retrieval reward too (eq. 1 has the retrieved state's only), so that the
    # retrieval policy is paid for what the controller makes of its references, lag included.
    retr_goal_character: float = 0.0
    ref_terms: dict = field(
        default_factory=lambda: {"ref_height": 0.2, "ref_rot": 0.3, "ref_avel": 0.1, "ref_loc": 0.4}
    )
    prior_alpha: float = 0.5

    def __post_init__(self) -> None:
        unknown = sorted(set(self.ref_terms) - set(REF_TERMS))
        if unknown:
            raise ValueError(f"unknown reference terms {unknown} (known: {', '.join(REF_TERMS)})")
        # A term a config leaves out is measured and logged but not rewarded.
        self.ref_terms = {k: float(self.ref_terms.get(k, 0.0)) for k in REF_TERMS}


def control_reward(rw: RewardConfig, terms: dict, prior: np.ndarray) -> np.ndarray:
    """Eq. 3 from the rollout's reward terms and the discriminator's prior."""
    ref = sum(rw.ref_terms[k] * terms[k] for k in REF_TERMS)
    return rw.ctrl_goal * terms["goal"] + rw.ctrl_ref * ref + rw.ctrl_prior * prior


def retrieval_reward(rw: RewardConfig, terms: dict, prior: np.ndarray) -> np.ndarray:
    """Eq. 1, plus the character's goal term where ``retr_goal_character`` weights it."""
    return (
        rw.retr_goal * terms["goal_retrieved"]
        + rw.retr_goal_character * terms["goal"]
        + rw.retr_prior * prior
    )


@dataclass
class DiscConfig:
    hidden: list = field(default_factory=lambda: [256, 256])
    lr: float = 1e-4
    gp_weight: float = 5.0
    minibatch: int = 2048
    updates: int = 4  # minibatches per iteration
    retrieval_augmented: bool = True  # False: a plain (s_t, s_t+1) discriminator (ablation)
    # The project's extension, not the paper's: the discriminator also sees a one-hot of the
    # database each sample comes from (the retrieved state's for generated samples), and
    # its demonstrations are drawn from each database as often as the generated samples
    # are. Without it, walking upright while the cartwheel set is in use looks like the
    # locomotion data and earns the full prior reward.
    database_conditioned: bool = False


@dataclass
class TrainConfig:
    name: str = "racon"
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    horizon: int = 32
    iterations: int = 2000
    max_wall_s: float | None = None  # stop once training time, summed over resumes, reaches it
    gamma: float = 0.97
    # Discounts of their own for the steps that play some databases' references (by the
    # reference's database, as env's per-database settings): a cartwheel's landing pays
    # 2-3 s after the roll starts, which γ = 0.97 weighs by 0.16 or less, while locomotion
    # is trained at 0.97 (at 0.99 it fell more: docs/training.md, sessions 5, 22 and 25).
    gamma_by_database: dict = field(default_factory=dict)
    lam: float = 0.95
    policy_hidden: list = field(default_factory=lambda: [512, 256])
    critic_hidden: list = field(default_factory=lambda: [512, 256])
    # The retrieval policy's and its critic's sizes (null: policy_hidden and critic_hidden):
    # its PPO update runs on every sample like the controller's, so its size sets a share of
    # the iteration's time (benchmarks/train_throughput.py measures it).
    retrieval_hidden: list | None = None
    # Databases whose references get a controller (and critic) of their own, the project's
    # extension (racon.rl.experts): a run continued from a checkpoint without one starts it
    # as a copy of the first controller, which then trains only on the other databases.
    controller_experts: list = field(default_factory=list)
    # Databases whose queries get a retrieval policy (and critic) of their own, started the
    # same way: the locomotion queries can then learn for the stick while the cartwheel
    # retrievals stay as they were (one shared policy trained for the stick made the switch
    # course fall more: docs/training.md, sessions 35-36).
    retrieval_experts: list = field(default_factory=list)
    # Policies kept as they are (by checkpoint name: ctrl, retr, ctrl@DATABASE,
    # retr@DATABASE): they act in the rollouts, but neither they, their critics nor their
    # observation statistics change.
    # A stage that trains one database's expert can so keep the running of the controller
    # it started from (one run's running varies by 0.13 m/s: docs/training.md, session 26).
    frozen: list = field(default_factory=list)
    init_log_std: float = -1.5
    ppo: PPOConfig = field(default_factory=PPOConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    disc: DiscConfig = field(default_factory=DiscConfig)
    checkpoint_every: int = 20
    # Weights-only copies kept every so many seconds of training time (snapshots/), so a run
    # can be evaluated along the way and compared with others at equal budgets.
    snapshot_every_s: float | None = None
    # An exponential moving average of both policies' weights, per iteration (null: none).
    # Training never reads it; checkpoints carry it, and each snapshot is also written with
    # the averaged policies in place of the live ones (averaged/), to evaluate side by side.
    ema_decay: float | None = None
    out_dir: str = "runs"
    torch_threads: int = 2

    def __post_init__(self) -> None:
        for name in ("max_wall_s", "snapshot_every_s"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be positive (or null), not {value}")
        for gamma in [self.gamma, *self.gamma_by_database.values()]:
            if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0 < gamma < 1:
                raise ValueError(f"discounts must lie between 0 and 1, not {gamma!r}")
        for name, names in (
            ("env.fixed_retrieval_databases", self.env.fixed_retrieval_databases),
            ("env.pd_reference_weight_by_database", self.env.pd_reference_weight_by_database),
            ("env.max_ref_tilt_gap_deg_by_database", self.env.max_ref_tilt_gap_deg_by_database),
            ("gamma_by_database", self.gamma_by_database),
            ("controller_experts", self.controller_experts),
            ("retrieval_experts", self.retrieval_experts),
        ):
            untrained = set(names) - set(self.env.databases)
            if untrained:
                raise ValueError(
                    f"{name} names databases not trained on: {', '.join(sorted(untrained))}"
                    f" (env.databases: {', '.join(self.env.databases)})"
                )
        for name in ("controller_experts", "retrieval_experts"):
            names = getattr(self, name)
            if len(set(names)) != len(names):
                raise ValueError(f"{name} repeats a name: {names}")
        policies = {"ctrl", "retr", *(f"ctrl@{name}" for name in self.controller_experts)}
        policies |= {f"retr@{name}" for name in self.retrieval_experts}
        unknown = set(self.frozen) - policies
        if unknown:
            raise ValueError(
                f"frozen names no policy of this run: {', '.join(sorted(unknown))}"
                f" (its policies: {', '.join(sorted(policies))})"
            )
        if self.controller_experts and self.ema_decay is not None:
            raise ValueError("ema_decay averages one controller, not controller_experts")
        if self.retrieval_experts and self.ema_decay is not None:
            raise ValueError("ema_decay averages one retrieval policy, not retrieval_experts")
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(
                f"ema_decay must lie between 0 and 1 (or be null), not {self.ema_decay}"
            )


# --- configs ------------------------------------------------------------------------------

_NESTED = {
    "env": EnvConfig,
    "ppo": PPOConfig,
    "rewards": RewardConfig,
    "disc": DiscConfig,
    "goals": GoalConfig,
}


def _from_dict(cls, data: dict):
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    types = {name: str(f.type) for name, f in fields.items()}
    for key, value in data.items():
        if key not in types:
            raise ValueError(f"{cls.__name__} has no setting '{key}'")
        if isinstance(value, str) and "float" in types[key]:
            try:  # YAML 1.1 reads 3e-4 (no dot) as a string
                value = float(value)
            except ValueError:
                raise ValueError(f"{cls.__name__}.{key} must be a number, not {value!r}") from None
        if key in _NESTED and isinstance(value, dict):
            value = _from_dict(_NESTED[key], value)
        elif types[key] == "dict" and not isinstance(value, dict):
            raise ValueError(f"{cls.__name__}.{key} must be a table of name: value, not {value!r}")
        elif types[key] == "dict":
            # A table of weights or scales names the entries it changes; the others keep
            # their defaults (``--set rewards.ref_terms.ref_vel=0.2`` adds one weight, it
            # does not zero the rest). A zero weight turns a default term off.
            value = {**fields[key].default_factory(), **value}
        elif isinstance(value, list) and key in ("databases", "database_probs"):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


def load_train_config(path: str | Path | None, overrides: list[str] = ()) -> TrainConfig:
    """A config from YAML, with ``key.sub=value`` overrides (values parsed as YAML)."""
    data = yaml.safe_load(Path(path).read_text()) if path else {}
    data = data or {}
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"override '{item}' is not key=value")
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = yaml.safe_load(raw)
    return train_config_from_dict(data)


def train_config_from_dict(data: dict) -> TrainConfig:
    """A TrainConfig from plain data (a YAML file's or a checkpoint's stored config)."""
    return _from_dict(TrainConfig, data)


def config_to_dict(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=list))


# --- what a config builds (here and in the rollout workers, which must match) ---------------


def build_env(env_cfg: EnvConfig, seed: int, make_retriever=local_retriever) -> RaconEnv:
    """The environments over ``env_cfg``'s databases, searched by ``make_retriever(dbs)``."""
    dbs = {n: registry.load(n) for n in env_cfg.databases}
    return RaconEnv(env_cfg, dbs, make_retriever(dbs), seed=seed)


def control_policy(cfg: TrainConfig, obs_dim: int, act_dim: int) -> GaussianPolicy:
    return GaussianPolicy(obs_dim, act_dim, cfg.policy_hidden, cfg.init_log_std)


def retrieval_policy(cfg: TrainConfig, obs_dim: int) -> RetrievalPolicy:
    hidden = cfg.retrieval_hidden or cfg.policy_hidden
    return RetrievalPolicy(obs_dim, LOCOMOTION_V1.width, hidden, cfg.init_log_std + 0.5)


def discounts(gamma: float, by_database: dict, names) -> dict[str, float]:
    """Each of ``names``' discount under ``gamma`` and ``gamma_by_database``."""
    return {n: by_database.get(n, gamma) for n in names}


# --- the trainer --------------------------------------------------------------------------


class Trainer:
    def __init__(self, cfg: TrainConfig, run_dir: Path | None = None) -> None:
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        torch.set_num_threads(cfg.torch_threads)
        self.run_dir = Path(run_dir or Path(cfg.out_dir) / cfg.name)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.env = env = build_env(cfg.env, cfg.seed)
        self.retriever = env.retriever
        r_dim = env.retrieval_observation().shape[1]
        c_dim = env.control_observation().shape[1]
        # The order of construction draws each network's initial weights from the seed.
        self.ctrl = control_policy(cfg, c_dim, env.sim.nu)
        scaled = cfg.ppo.normalize_value
        self.ctrl_critic = Critic(c_dim, cfg.critic_hidden, scaled)
        self.retr = retrieval_policy(cfg, r_dim)
        self.retr_critic = Critic(r_dim, cfg.retrieval_hidden or cfg.critic_hidden, scaled)
        disc_in = (3 if cfg.disc.retrieval_augmented else 2) * DISC_STATE_DIM
        if cfg.disc.database_conditioned:
            disc_in += len(cfg.env.databases)
        self.disc = Discriminator(disc_in, cfg.disc.hidden)
        self.opt_ctrl = torch.optim.Adam(
            [*self.ctrl.parameters(), *self.ctrl_critic.parameters()], lr=cfg.ppo.lr
        )
        self.opt_retr = torch.optim.Adam(
            [*self.retr.parameters(), *self.retr_critic.parameters()], lr=cfg.ppo.lr
        )
        self.opt_disc = torch.optim.Adam(self.disc.parameters(), lr=cfg.disc.lr)
        # Built after the rest, so the other networks draw the same initial weights as in a
        # run without them.
        experts = cfg.controller_experts
        self.ctrls = [self.ctrl, *(control_policy(cfg, c_dim, env.sim.nu) for _ in experts)]
        self.ctrl_critics = [
            self.ctrl_critic,
            *(Critic(c_dim, cfg.critic_hidden, scaled) for _ in experts),
        ]
        self.opt_ctrls = [self.opt_ctrl] + [
            torch.optim.Adam([*p.parameters(), *c.parameters()], lr=cfg.ppo.lr)
            for p, c in zip(self.ctrls[1:], self.ctrl_critics[1:], strict=True)
        ]
        self.controllers = Controllers(self.ctrls, experts)
        queried = cfg.retrieval_experts
        r_hidden = cfg.retrieval_hidden or cfg.critic_hidden
        self.retrs = [self.retr, *(retrieval_policy(cfg, r_dim) for _ in queried)]
        self.retr_critics = [self.retr_critic, *(Critic(r_dim, r_hidden, scaled) for _ in queried)]
        self.opt_retrs = [self.opt_retr] + [
            torch.optim.Adam([*p.parameters(), *c.parameters()], lr=cfg.ppo.lr)
            for p, c in zip(self.retrs[1:], self.retr_critics[1:], strict=True)
        ]
        self.retrievers = Retrievers(self.retrs, queried)
        # The averaged policies start as copies (drawing no random numbers, so a run with
        # them is the same run as one without).
        self.averaged = (
            {"ctrl": copy.deepcopy(self.ctrl), "retr": copy.deepcopy(self.retr)}
            if cfg.ema_decay is not None
            else {}
        )
        self.iteration = 0
        self.samples = 0
        self.wall_s = 0.0
        self.rng = np.random.default_rng(cfg.seed + 1)

    # --- persistence -------------------------------------------------------------------

    def modules(self) -> dict[str, torch.nn.Module]:
        return {
            "ctrl": self.ctrl,
            "ctrl_critic": self.ctrl_critic,
            "retr": self.retr,
            "retr_critic": self.retr_critic,
            "disc": self.disc,
            **self._expert_modules(),
            **{f"averaged_{k}": m for k, m in self.averaged.items()},
        }

    def _expert_modules(self) -> dict[str, torch.nn.Module]:
        """The expert policies and critics, named ctrl@DATABASE, ctrl_critic@DATABASE,
        retr@DATABASE and retr_critic@DATABASE."""
        out: dict[str, torch.nn.Module] = {}
        for label, names, policies, critics in self._expert_kinds():
            for name, policy, critic in zip(names, policies[1:], critics[1:], strict=True):
                out[f"{label}@{name}"], out[f"{label}_critic@{name}"] = policy, critic
        return out

    def _expert_kinds(self):
        """(label, expert databases, policies, critics) of the controllers and retrievers."""
        cfg = self.cfg
        return (
            ("ctrl", cfg.controller_experts, self.ctrls, self.ctrl_critics),
            ("retr", cfg.retrieval_experts, self.retrs, self.retr_critics),
        )

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        cfg = self.cfg
        out = {"ctrl": self.opt_ctrl, "retr": self.opt_retr, "disc": self.opt_disc}
        for label, names, opts in (
            ("ctrl", cfg.controller_experts, self.opt_ctrls),
            ("retr", cfg.retrieval_experts, self.opt_retrs),
        ):
            out.update({f"{label}@{name}": o for name, o in zip(names, opts[1:], strict=True)})
        return out

    def save(self, name: str = "last") -> Path:
        path = self._write_weights(self.run_dir / f"{name}.safetensors")
        self._write_averaged(path.name)
        opt = {k: o.state_dict() for k, o in self._optimizers().items()}
        torch.save(opt, self.run_dir / f"{name}.optim.pt")
        (self.run_dir / "config.json").write_text(json.dumps(config_to_dict(self.cfg), indent=1))
        return path

    def snapshot(self) -> Path:
        """Keep this iteration's weights (no optimiser state) under snapshots/, and a copy
        serving the averaged policies under averaged/ when the run keeps an average."""
        name = f"it{self.iteration:05d}.safetensors"
        self._write_averaged(name)
        folder = self.run_dir / "snapshots"
        folder.mkdir(exist_ok=True)
        return self._write_weights(folder / name)

    def _write_averaged(self, name: str) -> None:
        """A copy serving the averaged policies, as averaged/NAME, when the run keeps one."""
        if self.averaged:
            (self.run_dir / "averaged").mkdir(exist_ok=True)
            self._write_weights(self.run_dir / "averaged" / name, serve_averaged=True)

    def _write_weights(self, path: Path, serve_averaged: bool = False) -> Path:
        modules = self.modules()
        if serve_averaged:
            # The averaged policies under the names a served policy is loaded from.
            modules = {k: m for k, m in modules.items() if not k.startswith("averaged_")}
            modules.update(self.averaged)
        tensors = {
            f"{m}.{k}": v.detach().contiguous()
            for m, mod in modules.items()
            for k, v in mod.state_dict().items()
        }
        meta = {
            "config": json.dumps(config_to_dict(self.cfg)),
            "feature_layout": json.dumps(LOCOMOTION_V1.to_json()),
            "iteration": str(self.iteration),
            "samples": str(self.samples),
            "wall_s": f"{self.wall_s:.3f}",
        }
        tmp = path.with_suffix(".tmp")
        save_file(tensors, str(tmp), metadata=meta)
        tmp.replace(path)
        return path

    def load(self, path: Path) -> None:
        from safetensors import safe_open

        tensors = load_file(str(path))
        copied = []
        for m, mod in self.modules().items():
            state = {k[len(m) + 1 :]: v for k, v in tensors.items() if k.startswith(m + ".")}
            if m.startswith("averaged_") and not state:
                # A checkpoint written without an average: start it from the loaded policy.
                state = self.modules()[m.removeprefix("averaged_")].state_dict()
            if "@" in m and not state:
                # A checkpoint without this expert: it starts as a copy of the first.
                state = self.modules()[m.partition("@")[0]].state_dict()
                copied.append(mod)
            if m == "disc":
                # A checkpoint trained without database conditioning, continued with it.
                widened = state["norm.mean"].shape != mod.norm.mean.shape
                state = widen_inputs(state, mod.norm.mean.shape[0])
            mod.load_state_dict(state)
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata()
        self._restart_value_statistics_if_gamma_changed(json.loads(meta["config"]))
        for mod in copied:
            # Its database's returns have their own scale: the first batch sets it.
            if isinstance(mod, Critic) and mod.value_norm is not None:
                mod.value_norm.count.zero_()
        self.iteration = int(meta["iteration"])
        self.samples = int(meta["samples"])
        self.wall_s = float(meta["wall_s"])
        opt_path = path.with_name(path.name.replace(".safetensors", ".optim.pt"))
        if opt_path.exists():
            # Our own file, written by save(); tensors only.
            opt = torch.load(opt_path, weights_only=True)
            for key, optimizer in self._optimizers().items():
                # A widened discriminator's moments start afresh, as do a new expert's.
                if key in opt and not (key == "disc" and widened):
                    optimizer.load_state_dict(opt[key])

    def _restart_value_statistics_if_gamma_changed(self, trained: dict) -> None:
        """A run continued with another γ: its returns have another scale (up to three
        times larger from 0.97 to 0.99), but the value normalisers hold statistics over
        every return seen before and would hardly move, leaving the critics' targets off
        scale (session 10's γ = 0.99 branch: critic loss 0.2 -> 14). Their counts restart,
        so the next batch of returns replaces mean and variance; the critics keep their
        weights, and until that batch values are read on the old scale."""
        cfg = self.cfg
        if trained.get("gamma") is None:
            return
        names = cfg.env.databases
        before = discounts(trained["gamma"], trained.get("gamma_by_database", {}), names)
        now = discounts(cfg.gamma, cfg.gamma_by_database, names)
        changed = {n for n, g in now.items() if g != before[n]}
        if not changed:
            return
        # Each critic restarts when a database it learns from has another discount now.
        acting = set(names) - set(cfg.env.fixed_retrieval_databases)
        retrieving = acting if cfg.env.learnable_retriever else set()
        learns_from = []
        for label, experts, _, critics in self._expert_kinds():
            # Controllers learn on every database, retrieval policies on those they act on.
            own = set(names) if label == "ctrl" else retrieving
            learns_from.append((critics[0], own - set(experts)))
            learns_from += [(c, own & {n}) for n, c in zip(experts, critics[1:], strict=True)]
        for critic, databases in learns_from:
            if critic.value_norm is not None and databases & changed:
                critic.value_norm.count.zero_()
        log.info("discounts of %s changed: value statistics restart", sorted(changed))

    def progress(self) -> float:
        """How far the run is, 0 to 1: by iterations, or by training time if that ends it first."""
        done = self.iteration / max(self.cfg.iterations, 1)
        if self.cfg.max_wall_s is not None:
            done = max(done, self.wall_s / self.cfg.max_wall_s)
        return min(done, 1.0)

    def set_learning_rate(self) -> float:
        lr = scheduled_lr(self.cfg.ppo, self.progress())
        for opt in (*self.opt_ctrls, *self.opt_retrs):
            for group in opt.param_groups:
                group["lr"] = lr
        return lr

    # --- one iteration -----------------------------------------------------------------

    def collect(self) -> dict:
        return collect_rollout(
            self.env,
            self.controllers,
            self.retrievers,
            self.cfg.horizon,
            self.cfg.env.learnable_retriever,
        )

    def iterate(self) -> dict[str, float]:
        t0 = time.perf_counter()
        roll = self.collect()
        return self.learn(roll, t0, time.perf_counter() - t0)

    def learn(self, roll: dict, t0: float, t_collect: float) -> dict[str, float]:
        """Update both policies and the discriminator from a rollout (one or merged)."""
        cfg = self.cfg
        T, N = roll["done"].shape
        flat = lambda x: torch.from_numpy(np.ascontiguousarray(x.reshape(T * N, *x.shape[2:])))  # noqa: E731
        fake = flat(roll["fake"]).float()
        if not cfg.disc.retrieval_augmented:
            fake = fake[:, :2]
        fake = fake.reshape(T * N, -1)
        labels = None
        if cfg.disc.database_conditioned:
            labels = flat(roll["fake_db"]).long()
            fake = torch.cat([fake, self._one_hot(labels)], dim=1)
        prior = prior_reward(self.disc, fake, cfg.rewards.prior_alpha).numpy().reshape(T, N)
        r_ctrl = control_reward(cfg.rewards, roll, prior)
        r_retr = retrieval_reward(cfg.rewards, roll, prior)
        # Which controller acted at each step: its reference's database's, or a held one;
        # which retrieval policy: the queried database's, or a held one.
        names = np.asarray(self.env.table.names)
        experts = self.controllers.experts(names[roll["acting_db"]])
        retrieving = self.retrievers.experts(names[roll["retr_db"]])
        # The retrieval policy learns from the steps where its action decided the retrieval
        # only: on the fixed retriever's databases its action is unused, and its log-probs
        # there would train it on noise (env.fixed_retrieval_databases).
        ctrl = self.ctrls, self.ctrl_critics, self.opt_ctrls
        parts = [("ctrl", *ctrl, "c", r_ctrl, None, experts)]
        if cfg.env.learnable_retriever:
            retr = self.retrs, self.retr_critics, self.opt_retrs
            acted = flat(roll["retr_acted"])
            parts.append(("retr", *retr, "r", r_retr, acted, retrieving))
        # Observation statistics from this rollout, before the update uses them: each
        # expert's from the steps it acted in.
        for label, policies, critics, key, expert in (
            ("ctrl", self.ctrls, self.ctrl_critics, "c", experts),
            ("retr", self.retrs, self.retr_critics, "r", retrieving),
        ):
            x = flat(roll[f"obs_{key}"])
            for k, rows in groups(expert.reshape(-1), len(policies)):
                if self._policy_name(label, k) in cfg.frozen:
                    continue
                policies[k].norm.update(x[rows])
                critics[k].norm.update(x[rows])
        stats: dict[str, float] = {"ppo/lr": self.set_learning_rate()}
        gamma = cfg.gamma
        if cfg.gamma_by_database:
            gamma = by_database_values(
                cfg.gamma_by_database, cfg.gamma, self.env.table.names, roll["fake_db"]
            ).astype(np.float32)
        for label, policies, critics, opts, key, reward, acted, expert in parts:
            obs_key = f"obs_{key}"
            with torch.no_grad():
                values = routed(critics, flat(roll[obs_key]), expert.reshape(-1))
                # The state reached is valued by its own step's controller's critic within
                # an episode, and by this step's at an episode's end (same reference).
                after = bootstrap_states(roll[obs_key], roll[f"fin_{key}"], roll["done"])
                after_expert = bootstrap_states(expert, expert, roll["done"]).reshape(-1)
                next_values = routed(critics, flat(after), after_expert)
            values = values.numpy().reshape(T, N)
            adv, ret = gae(
                reward.astype(np.float32),
                values,
                next_values.numpy().reshape(T, N),
                roll["fell"].astype(np.float32),
                roll["done"].astype(np.float32),
                gamma,
                cfg.lam,
            )
            # How well the critic predicted this rollout's returns, before it is fitted to them,
            # and the scale of those returns: a diverging critic shows here first.
            stats[f"{label}/explained_var"] = explained_variance(values, ret)
            stats[f"{label}/return_mean"] = float(ret.mean())
            stats[f"{label}/return_std"] = float(ret.std())
            stats[f"{label}/reward"] = float(reward.mean())
            if acted is not None:
                stats[f"{label}/acted_share"] = float(acted.float().mean())
            full = {
                "obs": flat(roll[obs_key]),
                "obs_critic": flat(roll[obs_key]),
                "actions": flat(roll[f"act_{key}"]).float(),
                "logp": flat(roll[f"logp_{key}"]).float(),
                "adv": flat(adv),
                "returns": flat(ret),
            }
            for k, rows in groups(expert.reshape(-1), len(policies)):
                name = self._policy_name(label, k)
                if name in cfg.frozen:
                    continue
                critic = critics[k]
                batch = {b: v[rows] for b, v in full.items()}
                # The advantages used the statistics the values were predicted with; the
                # targets of this update are scaled with these returns included.
                critic.update_value_scale(batch["returns"])
                if critic.value_norm is not None:
                    stats[f"{name}/value_scale"] = float(critic.value_norm.var.sqrt())
                if acted is not None:
                    if not acted[rows].any():
                        continue
                    batch = {b: v[acted[rows]] for b, v in batch.items()}
                for stat, v in ppo_update(policies[k], critic, opts[k], batch, cfg.ppo).items():
                    stats[f"{name}/{stat}"] = v
        # Discriminator: demonstrations from the training databases against this rollout.
        if labels is None:
            self.disc.norm.update(self._real(cfg.disc.minibatch * 2))
        else:
            mix = labels[torch.randint(0, labels.shape[0], (cfg.disc.minibatch * 2,))]
            self.disc.norm.update(self._real_like(mix)[0])
        for _ in range(cfg.disc.updates):
            if labels is None:
                real = self._real(cfg.disc.minibatch)
                pick = torch.randint(0, fake.shape[0], (real.shape[0],))
            else:
                # Each database's demonstrations as often as its generated samples.
                pick = torch.randint(0, fake.shape[0], (cfg.disc.minibatch,))
                real, kept = self._real_like(labels[pick])
                pick = pick[kept]
            loss, dstats = discriminator_loss(self.disc, real, fake[pick], cfg.disc.gp_weight)
            self.opt_disc.zero_grad(set_to_none=True)
            loss.backward()
            self.opt_disc.step()
        stats.update(dstats)
        for name, average in self.averaged.items():
            update_average(average, getattr(self, name), cfg.ema_decay)
        elapsed = time.perf_counter() - t0
        self.iteration += 1
        self.samples += T * N
        self.wall_s += elapsed
        lengths = roll["episode_lengths"]
        stats.update(
            {
                "reward/goal": float(roll["goal"].mean()),
                "reward/goal_retrieved": float(roll["goal_retrieved"].mean()),
                "reward/prior": float(prior.mean()),
                **{f"reward/{k}": float(roll[k].mean()) for k in REF_TERMS},
                "episode/length_s": float(np.mean(lengths) / self.env.sim.config.control_hz)
                if lengths
                else float("nan"),
                "episode/falls": roll["reasons"]["fall"],
                "episode/left_reference": roll["reasons"]["left_reference"],
                "episode/timeouts": roll["reasons"]["timeout"],
                "retrieval/rate": float(roll["retrieved"].mean()),
                "perf/samples_per_s": T * N / elapsed,
                "perf/collect_share": t_collect / elapsed,
            }
        )
        return stats

    def _policy_name(self, label: str, k: int) -> str:
        """The checkpoint name of the k-th policy of ``label`` (ctrl, retr): ctrl@DATABASE
        or retr@DATABASE for the policy of its k-th expert database."""
        experts = self.cfg.controller_experts if label == "ctrl" else self.cfg.retrieval_experts
        return label if k == 0 else f"{label}@{experts[k - 1]}"

    def _real(self, count: int, db_index: int | None = None) -> torch.Tensor:
        real = self.env.table.real_triplets(self.rng, count, db_index)
        if not self.cfg.disc.retrieval_augmented:
            real = real[:, :2]
        return torch.from_numpy(real.reshape(real.shape[0], -1)).float()

    def _one_hot(self, labels: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.one_hot(labels, len(self.cfg.env.databases)).float()

    def _real_like(self, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Demonstrations for a database-conditioned discriminator, one per label where the
        database has one to give (``real_triplets`` skips starts too near a motion's end),
        with their one-hot; and the positions in ``labels`` they stand for."""
        parts, kept = [], []
        for d in range(len(self.cfg.env.databases)):
            where = torch.nonzero(labels == d).squeeze(1)
            if where.numel():
                real = self._real(int(where.numel()), d)
                parts.append(torch.cat([real, self._one_hot(labels[where[: len(real)]])], 1))
                kept.append(where[: len(real)])
        return torch.cat(parts), torch.cat(kept)


class MetricsLog:
    """Every metric of every iteration to CSV and TensorBoard event files."""

    def __init__(self, run_dir: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.csv_path = run_dir / "metrics.csv"
        self.writer = SummaryWriter(str(run_dir / "tb"))
        self.fields: list[str] | None = None
        if self.csv_path.exists():
            with self.csv_path.open() as f:
                self.fields = next(csv.reader(f), None)

    def write(self, iteration: int, samples: int, wall_s: float, stats: dict[str, float]) -> None:
        row = {"iteration": iteration, "samples": samples, "wall_s": round(wall_s, 1), **stats}
        if self.fields is None:
            self.fields = list(row)
            with self.csv_path.open("w", newline="") as f:
                csv.writer(f).writerow(self.fields)
        elif added := [k for k in row if k not in self.fields]:
            # A metric that first appears now (an expert's, once its database is played):
            # the file is rewritten with the wider header, earlier rows blank there.
            with self.csv_path.open(newline="") as f:
                rows = list(csv.DictReader(f))
            self.fields += added
            tmp = self.csv_path.with_suffix(".tmp")
            with tmp.open("w", newline="") as f:
                writer = csv.DictWriter(f, self.fields, restval="")
                writer.writeheader()
                writer.writerows(rows)
            tmp.replace(self.csv_path)
        with self.csv_path.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])
        for k, v in stats.items():
            self.writer.add_scalar(k, v, samples)
        self.writer.flush()
