"""The coordinator's learner: ``racon.rl.train.Trainer`` fed with workers' rollouts.

The trainer's own environment is never stepped here; ``Trainer.learn`` only uses it for the
demonstration frames of the discriminator and the control rate. It is therefore built with
``LEARNER_ENVS`` characters and one simulation thread, and the full training config is put
back on the trainer afterwards, so checkpoints record the config the workers ran.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from racon.distributed.codec import RolloutSpec, encode_policy
from racon.rl.rollout import merge
from racon.rl.train import (
    MetricsLog,
    TrainConfig,
    Trainer,
    config_to_dict,
    control_policy,
    retrieval_policy,
)

LEARNER_ENVS = 1


def build_policies(cfg: TrainConfig, obs_r: int, obs_c: int, act_c: int):
    """The controller and retrieval policies as ``Trainer`` builds them."""
    return control_policy(cfg, obs_c, act_c), retrieval_policy(cfg, obs_r)


def check_distributed(cfg: TrainConfig) -> None:
    """Refuse what the distributed trainer cannot run, before anything starts."""
    for name in ("controller_experts", "retrieval_experts"):
        if getattr(cfg, name):
            # Workers receive one controller's and one retrieval policy's weights
            # (codec.POLICY_MODULES).
            raise ValueError(f"{name} is not supported by the distributed trainer")


class Learner:
    def __init__(self, cfg: TrainConfig, run_dir: Path | None = None, resume: bool = False):
        check_distributed(cfg)
        small = dataclasses.replace(
            cfg, env=dataclasses.replace(cfg.env, num_envs=LEARNER_ENVS, threads=1)
        )
        self.trainer = Trainer(small, run_dir)
        self.trainer.cfg = cfg
        self.cfg = cfg
        self.resumed_from: Path | None = None
        last = self.trainer.run_dir / "last.safetensors"
        if resume and last.exists():
            self.trainer.load(last)
            self.resumed_from = last
        self.log = MetricsLog(self.trainer.run_dir)
        self.config_dict = config_to_dict(cfg)

    @property
    def iteration(self) -> int:
        return self.trainer.iteration

    @property
    def samples(self) -> int:
        return self.trainer.samples

    @property
    def wall_s(self) -> float:
        return self.trainer.wall_s

    @property
    def run_dir(self) -> Path:
        return self.trainer.run_dir

    def spec(self) -> RolloutSpec:
        t = self.trainer
        return RolloutSpec(
            horizon=self.cfg.horizon,
            obs_r=int(t.retr.norm.mean.shape[0]),
            act_r=int(t.retr.weight_dim + 1),
            obs_c=int(t.ctrl.norm.mean.shape[0]),
            act_c=int(t.ctrl.log_std.shape[0]),
            databases=len(self.cfg.env.databases),
        )

    def policy_bytes(self) -> bytes:
        """The current policies as safetensors bytes; the version is the iteration."""
        t = self.trainer
        return encode_policy(t.ctrl, t.retr, self.config_dict, t.iteration, t.iteration, t.samples)

    def learn(self, rollouts: list[dict], t0: float, t_collect: float) -> dict[str, float]:
        """One update from the rollouts of several workers; metrics are logged like
        ``racon train`` (CSV and TensorBoard in the run folder)."""
        roll = rollouts[0] if len(rollouts) == 1 else merge(rollouts)
        stats = self.trainer.learn(roll, t0, t_collect)
        stats["perf/workers"] = float(len(rollouts))
        self.log.write(self.trainer.iteration, self.trainer.samples, self.trainer.wall_s, stats)
        return stats

    def save(self) -> Path:
        return self.trainer.save()
