"""Trained policies loaded from the trainer's checkpoints, acting for serving and
evaluation.

A checkpoint is the safetensors file ``racon.rl.train.Trainer.save`` writes: the weights of
every module under ``ctrl.``, ``retr.``, ... and the metadata ``config`` (the resolved
training config, JSON) and ``feature_layout``. The controller and retrieval policies are
rebuilt from that config and loaded strictly, so a file that does not match (other sizes,
missing tensors, another feature layout, non-finite weights) is refused with a message and
whatever was serving keeps serving. Actions are the Gaussian means (no exploration noise
at serving time); the retrieve flag is drawn with the policy's probability, as in training.
The flag's mode (``p > 0.5``) is not the policy's behaviour: a policy that retrieves with
p = 0.2 at every step retrieves about every fifth step when trained, and never by its mode
(docs/training.md, session 13).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from racon.database.features import LOCOMOTION_V1
from racon.env.observations import RETRIEVAL_OBS_DIM, control_obs_dim
from racon.env.racon_env import EnvConfig
from racon.rl.experts import Controllers, Retrievers
from racon.rl.networks import GaussianPolicy, RetrievalPolicy
from racon.rl.rollout import ACTION_CLIP
from racon.sim.humanoid import layout

# EnvConfig fields that change how the policies' actions are interpreted; a loaded policy
# brings the values it was trained with.
ENV_FIELDS = (
    "action_scale_rad",
    "reference_in_control",
    "pd_reference_weight",
    "pd_reference_weight_by_database",
    "learnable_retriever",
    "retrieval_interval",
    "min_retrieval_interval",
    "fixed_retrieval_databases",
    "controller_hold_s_by_database",
    "max_weight_log",
    "max_turn_per_clip_rad",
    "fall_height_m",
    "max_ref_height_gap_m",
    "reference_preview_frames",
    "torque_limit_scale",
    "query_speed_gain_by_database",
)


FLAG_RULES = ("sample", "mode")  # how a served policy turns its retrieve probability into a flag

SHIPPED = Path("models/racon/last.safetensors")  # the trained model, in the checkout


def shipped_checkpoint() -> Path | None:
    """The committed trained model, when running from a checkout that has it."""
    from racon.database.registry import repo_root

    root = repo_root()
    return root / SHIPPED if root is not None and (root / SHIPPED).is_file() else None


class PolicyLoadError(ValueError):
    """A checkpoint that cannot serve; the message names the file and the reason."""


@dataclass(frozen=True)
class Policy:
    ctrl: GaussianPolicy
    retr: RetrievalPolicy
    version: str  # "<run name>@<iteration>:<sha256 prefix>"
    path: str
    env_settings: dict
    generation: int = 0  # set by the holder when it starts serving
    # How far training had got: iteration, samples, wall_s (from the metadata; empty if absent).
    trained: dict = field(default_factory=dict)
    # Controllers of their own for some databases' references (TrainConfig.controller_experts).
    experts: dict[str, GaussianPolicy] = field(default_factory=dict)
    # Retrieval policies of their own for some databases' queries (retrieval_experts).
    retrieval_experts: dict[str, RetrievalPolicy] = field(default_factory=dict)

    @torch.inference_mode()
    def retrieval_actions(
        self,
        obs: np.ndarray,
        rng: np.random.Generator,
        flag: str = "sample",
        databases: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Log-weights (N, 24), the means, and retrieve flags (N,) bool: drawn from ``rng``
        (``flag="sample"``), or ``p > 0.5`` (``"mode"``, how evaluations ran before).
        ``databases`` (N,) names the database whose retrieval policy weights each
        character's query (``RaconEnv.retrieving_database_names``), which picks it when the
        policy has retrieval experts (required then)."""
        if flag not in FLAG_RULES:
            raise ValueError(f"unknown retrieve-flag rule {flag!r} (known: {FLAG_RULES})")
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        if not self.retrieval_experts:
            log_w, p = self.retr.acting(x)
        elif databases is None:
            raise ValueError(f"{self.version} has a retrieval policy per database: name each one")
        else:
            experts = self.retrieval_experts
            retrievers = Retrievers([self.retr, *experts.values()], list(experts))
            log_w, p = retrievers.acting(x, retrievers.experts(np.asarray(databases)))
        p = p.numpy()
        return log_w.numpy(), (p > 0.5) if flag == "mode" else (rng.random(len(p)) < p)

    @torch.inference_mode()
    def control_actions(self, obs: np.ndarray, databases: np.ndarray | None = None) -> np.ndarray:
        """PD residual actions (N, 28): the Gaussian mean, clipped like the trainer's.
        ``databases`` (N,) names the database of each character's reference, which picks
        its controller when the policy has experts (required then)."""
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        if not self.experts:
            mean = self.ctrl.mean(self.ctrl.norm(x))
        elif databases is None:
            raise ValueError(f"{self.version} has a controller per database: name each one")
        else:
            controllers = Controllers([self.ctrl, *self.experts.values()], list(self.experts))
            mean = controllers.mean(x, controllers.experts(np.asarray(databases)))
        return np.clip(mean.numpy(), -ACTION_CLIP, ACTION_CLIP)


def _module_state(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}


def load_policy(
    path: str | Path,
    control_dim: int | None = None,
    retrieval_dim: int = RETRIEVAL_OBS_DIM,
    num_actuators: int | None = None,
) -> Policy:
    """Rebuild both policies from a checkpoint, or raise PolicyLoadError. ``control_dim``
    defaults to the width of the control observation the checkpoint was trained with."""
    path = Path(path)
    num_actuators = num_actuators or layout().num_dofs
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyLoadError(f"{path}: not a readable safetensors file ({exc})") from exc
    try:
        cfg = json.loads(meta["config"])
        stored_layout = json.loads(meta.get("feature_layout", "null"))
    except (KeyError, json.JSONDecodeError) as exc:
        raise PolicyLoadError(f"{path}: no training config in the metadata ({exc})") from exc
    if not stored_layout or stored_layout.get("name") != LOCOMOTION_V1.name:
        raise PolicyLoadError(
            f"{path}: trained with feature layout {stored_layout and stored_layout.get('name')!r}, "
            f"this controller queries '{LOCOMOTION_V1.name}'"
        )
    try:
        hidden = [int(h) for h in cfg["policy_hidden"]]
        log_std = float(cfg["init_log_std"])
        env = cfg.get("env", {})
        if control_dim is None:
            preview = EnvConfig(reference_preview_frames=env.get("reference_preview_frames", ()))
            control_dim = control_obs_dim(preview.reference_preview_frames)
        ctrl = GaussianPolicy(control_dim, num_actuators, hidden, log_std)
        retr_hidden = [int(h) for h in cfg.get("retrieval_hidden") or hidden]
        retr = RetrievalPolicy(retrieval_dim, LOCOMOTION_V1.width, retr_hidden, log_std + 0.5)
        ctrl.load_state_dict(_module_state(tensors, "ctrl"), strict=True)
        retr.load_state_dict(_module_state(tensors, "retr"), strict=True)
        experts = {}
        for name in cfg.get("controller_experts", []):
            experts[str(name)] = GaussianPolicy(control_dim, num_actuators, hidden, log_std)
            experts[str(name)].load_state_dict(_module_state(tensors, f"ctrl@{name}"), strict=True)
        retrieval_experts = {}
        for name in cfg.get("retrieval_experts", []):
            policy = RetrievalPolicy(retrieval_dim, LOCOMOTION_V1.width, retr_hidden, log_std + 0.5)
            policy.load_state_dict(_module_state(tensors, f"retr@{name}"), strict=True)
            retrieval_experts[str(name)] = policy
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PolicyLoadError(f"{path}: does not fit this controller ({exc})") from exc
    for name, mod in (
        ("ctrl", ctrl),
        ("retr", retr),
        *((f"ctrl@{n}", e) for n, e in experts.items()),
        *((f"retr@{n}", e) for n, e in retrieval_experts.items()),
    ):
        for key, value in mod.state_dict().items():
            if value.is_floating_point() and not torch.isfinite(value).all():
                raise PolicyLoadError(f"{path}: {name}.{key} holds NaN or infinite values")
    for mod in (ctrl, retr, *experts.values(), *retrieval_experts.values()):
        mod.eval()
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:10]
    version = f"{cfg.get('name', path.parent.name)}@{meta.get('iteration', '?')}:{digest}"
    settings = {k: env[k] for k in ENV_FIELDS if k in env}
    return Policy(
        ctrl=ctrl,
        retr=retr,
        version=version,
        path=str(path),
        env_settings=settings,
        trained=_training_progress(meta),
        experts=experts,
        retrieval_experts=retrieval_experts,
    )


def _training_progress(meta: dict) -> dict:
    out = {}
    for key, kind in (("iteration", int), ("samples", int), ("wall_s", float)):
        try:
            out[key] = kind(meta[key])
        except (KeyError, ValueError):
            pass
    return out
