"""PPO pieces: advantage estimation (pure) and the clipped-objective update."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminal: np.ndarray,
    done: np.ndarray,
    gamma: float | np.ndarray,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over (T, N) arrays.

    ``gamma`` is one discount, or a (T, N) array of each step's own
    (``TrainConfig.gamma_by_database``).

    ``next_values[t]`` is V(s_t+1) of the state reached (before any reset), ``terminal`` marks
    falls (no bootstrap), ``done`` marks any episode end (the trace stops there; time-outs
    still bootstrap from ``next_values``). Returns advantages and returns.
    """
    steps = rewards.shape[0]
    adv = np.zeros_like(rewards)
    last = np.zeros(rewards.shape[1], dtype=rewards.dtype)
    discount = np.broadcast_to(np.asarray(gamma, dtype=rewards.dtype), rewards.shape)
    for t in reversed(range(steps)):
        g = discount[t]
        delta = rewards[t] + g * next_values[t] * (1.0 - terminal[t]) - values[t]
        last = delta + g * lam * (1.0 - done[t]) * last
        adv[t] = last
    return adv, adv + values


def explained_variance(predicted: np.ndarray, target: np.ndarray) -> float:
    """1 - Var(target - predicted) / Var(target): 1 for a perfect critic, 0 for one that
    predicts the mean, negative for one worse than that (NaN when the targets are constant)."""
    var = float(np.var(target))
    if var == 0.0:
        return float("nan")
    return 1.0 - float(np.var(target - predicted)) / var


@dataclass
class PPOConfig:
    clip: float = 0.2
    epochs: int = 4
    minibatch: int = 4096
    lr: float = 3e-4
    value_coef: float = 1.0
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    target_kl: float = 0.05  # stop the epochs early past this
    # Anneal the policies' learning rate linearly from lr to lr_end over the run (None: fixed).
    lr_end: float | None = None
    # Fit the critics to returns scaled by their running mean and deviation (Critic).
    normalize_value: bool = False


def scheduled_lr(cfg: PPOConfig, progress: float) -> float:
    """The learning rate at ``progress`` (0 at the start of the run, 1 at its end)."""
    if cfg.lr_end is None:
        return cfg.lr
    t = min(max(progress, 0.0), 1.0)
    return cfg.lr + (cfg.lr_end - cfg.lr) * t


def ppo_update(
    policy, critic, optimizer, batch: dict[str, torch.Tensor], cfg: PPOConfig
) -> dict[str, float]:
    """Clipped-surrogate epochs over minibatches of one rollout."""
    n = batch["obs"].shape[0]
    adv = batch["adv"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    stats = {
        "policy_loss": 0.0,
        "value_loss": 0.0,
        "entropy": 0.0,
        "kl": 0.0,
        "clip_frac": 0.0,
        "critic_grad_norm": 0.0,
    }
    updates = 0
    for _ in range(cfg.epochs):
        perm = torch.randperm(n)
        epoch_kl = []
        for start in range(0, n, cfg.minibatch):
            mb = perm[start : start + cfg.minibatch]
            logp, entropy = policy.log_prob(batch["obs"][mb], batch["actions"][mb])
            ratio = torch.exp(logp - batch["logp"][mb])
            surrogate = torch.min(
                ratio * adv[mb], torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * adv[mb]
            )
            value_loss = critic.value_loss(batch["obs_critic"][mb], batch["returns"][mb])
            loss = (
                -surrogate.mean() + cfg.value_coef * value_loss - cfg.entropy_coef * entropy.mean()
            )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            # Clipped separately: the value loss is larger by orders of magnitude early on and
            # would otherwise scale the policy's gradient down with its own.
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            critic_grad = torch.nn.utils.clip_grad_norm_(critic.parameters(), cfg.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                kl = (batch["logp"][mb] - logp).mean().item()
                stats["policy_loss"] += -surrogate.mean().item()
                stats["value_loss"] += value_loss.item()
                stats["entropy"] += entropy.mean().item()
                stats["kl"] += kl
                stats["clip_frac"] += ((ratio - 1).abs() > cfg.clip).float().mean().item()
                stats["critic_grad_norm"] += critic_grad.item()  # before clipping
            epoch_kl.append(kl)
            updates += 1
        if np.mean(epoch_kl) > cfg.target_kl:
            break
    return {k: v / max(updates, 1) for k, v in stats.items()}
