"""Policies, critics and the discriminator: plain MLPs with observation normalisation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch
from torch import nn

from racon.database.features import FIXED_RETRIEVAL_WEIGHTS, weight_vector


def mlp(sizes: list[int], activation=nn.ReLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes[:-1]):
        layers += [nn.Linear(a, b), activation()]
    layers.append(nn.Linear(sizes[-2], sizes[-1]))
    return nn.Sequential(*layers)


class Normalizer(nn.Module):
    """Running mean and variance of inputs (Welford over batches), saved with the model."""

    def __init__(self, dim: int, clip: float = 5.0) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.clip = clip

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        self.var = (
            self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        ) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / torch.sqrt(self.var + 1e-8), -self.clip, self.clip)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian actions; the log standard deviation is a learned state-free vector."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], init_log_std: float) -> None:
        super().__init__()
        self.norm = Normalizer(obs_dim)
        self.mean = mlp([obs_dim, *hidden, act_dim])
        nn.init.zeros_(self.mean[-1].bias)
        self.mean[-1].weight.data.mul_(0.01)  # start near the reference (zero residual)
        self.log_std = nn.Parameter(torch.full((act_dim,), init_log_std))

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.mean(self.norm(obs)), self.log_std.exp())

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions drawn from the distribution, and their log probability."""
        dist = self.distribution(obs)
        actions = dist.sample()
        return actions, dist.log_prob(actions).sum(-1)

    def log_prob(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        dist = self.distribution(obs)
        return dist.log_prob(actions).sum(-1), dist.entropy().sum(-1)


class RetrievalPolicy(nn.Module):
    """Per-feature log-weights (Gaussian) and a retrieve flag (Bernoulli) from one trunk."""

    def __init__(
        self, obs_dim: int, weight_dim: int, hidden: list[int], init_log_std: float
    ) -> None:
        super().__init__()
        self.norm = Normalizer(obs_dim)
        self.head = mlp([obs_dim, *hidden, weight_dim + 1])
        nn.init.zeros_(self.head[-1].bias)
        self.head[-1].weight.data.mul_(0.01)
        # Start from the fixed retriever's hand-set weights (log-weights are the Gaussian's
        # mean), retrieving about every 5 steps (6 times a second).
        self.head[-1].bias.data[:weight_dim] = torch.from_numpy(
            np.log(weight_vector(FIXED_RETRIEVAL_WEIGHTS))[:weight_dim]
        )
        self.head[-1].bias.data[-1] = math.log(0.2 / 0.8)
        self.log_std = nn.Parameter(torch.full((weight_dim,), init_log_std))
        self.weight_dim = weight_dim

    def _dists(self, obs: torch.Tensor):
        out = self.head(self.norm(obs))
        weights = torch.distributions.Normal(out[:, : self.weight_dim], self.log_std.exp())
        flag = torch.distributions.Bernoulli(logits=out[:, self.weight_dim])
        return weights, flag

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions (N, weight_dim + 1): log-weights then the flag (0/1), and their log prob."""
        weights, flag = self._dists(obs)
        w, f = weights.sample(), flag.sample()
        logp = weights.log_prob(w).sum(-1) + flag.log_prob(f)
        return torch.cat([w, f[:, None]], dim=1), logp

    def log_prob(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        weights, flag = self._dists(obs)
        logp = weights.log_prob(actions[:, : self.weight_dim]).sum(-1) + flag.log_prob(
            actions[:, -1]
        )
        return logp, weights.entropy().sum(-1) + flag.entropy()

    def acting(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The log-weights' means (N, weight_dim) and the retrieve probability (N,)."""
        weights, flag = self._dists(obs)
        return weights.mean, flag.probs


class ValueNormalizer(Normalizer):
    """Running mean and variance of the returns a critic is fitted to (no clipping)."""

    def __init__(self) -> None:
        super().__init__(1)

    def normalize(self, returns: torch.Tensor) -> torch.Tensor:
        return (returns - self.mean) / torch.sqrt(self.var + 1e-8)

    def denormalize(self, values: torch.Tensor) -> torch.Tensor:
        return values * torch.sqrt(self.var + 1e-8) + self.mean


class Critic(nn.Module):
    """V(s). With ``normalize_value`` the network predicts returns in units of their running
    standard deviation about their running mean, so its targets keep a scale of about one
    while the returns grow from a few to tens (``forward`` still gives returns)."""

    def __init__(self, obs_dim: int, hidden: list[int], normalize_value: bool = False) -> None:
        super().__init__()
        self.norm = Normalizer(obs_dim)
        self.net = mlp([obs_dim, *hidden, 1])
        self.value_norm = ValueNormalizer() if normalize_value else None

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.net(self.norm(obs)).squeeze(-1)
        return out if self.value_norm is None else self.value_norm.denormalize(out)

    def value_loss(self, obs: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
        """Mean squared error, in the normalised scale when the critic has one."""
        if self.value_norm is None:
            return (self(obs) - returns).pow(2).mean()
        out = self.net(self.norm(obs)).squeeze(-1)
        return (out - self.value_norm.normalize(returns)).pow(2).mean()

    @torch.no_grad()
    def update_value_scale(self, returns: torch.Tensor) -> None:
        """Fold a rollout's returns into the running statistics (no-op without them)."""
        if self.value_norm is not None:
            self.value_norm.update(returns.reshape(-1, 1))


class Discriminator(nn.Module):
    """D(s_t, s_t+1, s~_t+2) as a logit; its input normaliser sees real data only."""

    def __init__(self, in_dim: int, hidden: list[int]) -> None:
        super().__init__()
        self.norm = Normalizer(in_dim)
        self.net = mlp([in_dim, *hidden, 1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(x)).squeeze(-1)
