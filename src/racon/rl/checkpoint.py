"""Loading trained policies from a checkpoint written by ``Trainer.save``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from racon.env.observations import CHARACTER_DIM, GOAL_DIM, REFERENCE_DIM
from racon.rl.networks import GaussianPolicy, RetrievalPolicy
from racon.sim.humanoid import layout

RETRIEVAL_OBS_DIM = CHARACTER_DIM + GOAL_DIM + 24 + 1
CONTROL_OBS_DIM = CHARACTER_DIM + GOAL_DIM + REFERENCE_DIM


@dataclass
class Policies:
    config: dict  # the training config, as stored
    ctrl: GaussianPolicy
    retr: RetrievalPolicy
    iteration: int
    samples: int
    path: str


def load_policies(path: str | Path) -> Policies:
    """Both policies of a checkpoint; raises ValueError with the reason if it cannot load."""
    path = Path(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
        config = json.loads(meta["config"])
        layout_meta = json.loads(meta["feature_layout"])
    except (OSError, KeyError, ValueError, RuntimeError, SafetensorError) as exc:
        raise ValueError(f"{path}: not a readable RACon checkpoint ({exc})") from exc
    if layout_meta.get("width") != 24:
        raise ValueError(f"{path}: feature layout {layout_meta.get('name')} is not supported")
    hidden = config["policy_hidden"]
    ctrl = GaussianPolicy(CONTROL_OBS_DIM, layout().num_dofs, hidden, config["init_log_std"])
    retr = RetrievalPolicy(RETRIEVAL_OBS_DIM, 24, hidden, config["init_log_std"])
    try:
        ctrl.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("ctrl.")})
        retr.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("retr.")})
    except RuntimeError as exc:
        raise ValueError(f"{path}: weights do not match the networks ({exc})") from exc
    ctrl.eval()
    retr.eval()
    return Policies(
        config=config,
        ctrl=ctrl,
        retr=retr,
        iteration=int(meta.get("iteration", 0)),
        samples=int(meta.get("samples", 0)),
        path=str(path),
    )


@torch.no_grad()
def act(policies: Policies, retrieval_obs, control_obs_fn):
    """Deterministic actions: the retrieval mode, then the controller's mean on the result.

    ``control_obs_fn(weights, flags)`` applies the retrieval and returns the control obs.
    """
    r = policies.retr.mode(torch.as_tensor(retrieval_obs)).numpy()
    obs_c = control_obs_fn(r[:, :-1], r[:, -1] > 0.5)
    mean = policies.ctrl.mean(policies.ctrl.norm(torch.as_tensor(obs_c))).numpy()
    return r, mean
