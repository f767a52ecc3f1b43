"""Controllers per database (``TrainConfig.controller_experts``): routing rows to them.

The project's extension, not the paper's: the paper trains one controller for every
database. Here some databases' references can get a controller of their own, and each row
of a batch acts with the controller of the database its reference comes from; every other
database (including those registered while serving) uses the first. Training a second
database then leaves the first controller's weights alone: with one network for both,
every schedule that trained cartwheels after walking lost running (docs/training.md,
sessions 23-25).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch


def expert_index(expert_databases: Sequence[str], databases: np.ndarray) -> np.ndarray:
    """For each database name in ``databases`` (any shape), which controller acts: k + 1
    for the k-th of ``expert_databases``, 0 for databases it does not name."""
    out = np.zeros(np.shape(databases), dtype=np.int64)
    for k, name in enumerate(expert_databases):
        out[databases == name] = k + 1
    return out


def groups(experts: np.ndarray, count: int) -> list[tuple[int, torch.Tensor | slice]]:
    """(expert, rows of a tensor) of each of ``count`` experts with rows in the (N,)
    ``experts``; one expert holding every row gets a plain slice, so a single controller
    acts on the batch itself (no copy, and the same random draws as without routing)."""
    if count == 1 or not experts.size:
        return [(0, slice(None))]
    if (experts == experts[0]).all():
        return [(int(experts[0]), slice(None))]
    return [
        (k, torch.from_numpy(rows))
        for k in range(count)
        if (rows := np.flatnonzero(experts == k)).size
    ]


def routed(modules: Sequence[Callable], x: torch.Tensor, experts: np.ndarray):
    """Each row of ``x`` through ``modules[experts[row]]`` (outputs with a leading N)."""
    parts = groups(experts, len(modules))
    if len(parts) == 1:
        return modules[parts[0][0]](x)
    outs = [(rows, modules[k](x[rows])) for k, rows in parts]
    out = outs[0][1].new_empty((x.shape[0], *outs[0][1].shape[1:]))
    for rows, value in outs:
        out[rows] = value
    return out


class Controllers:
    """The controller policies of a run: the first for every database not named, then one
    per name of ``expert_databases``."""

    def __init__(self, policies: Sequence[torch.nn.Module], expert_databases: Sequence[str]):
        if len(policies) != len(expert_databases) + 1:
            raise ValueError(
                f"{len(policies)} controllers for {len(expert_databases)} expert databases"
            )
        self.policies = list(policies)
        self.expert_databases = list(expert_databases)

    def experts(self, databases: np.ndarray) -> np.ndarray:
        return expert_index(self.expert_databases, databases)

    def sample(self, obs: torch.Tensor, experts: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions drawn from each row's controller, and their log-probabilities."""
        parts = groups(experts, len(self.policies))
        act = logp = None
        for k, rows in parts:
            dist = self.policies[k].distribution(obs[rows])
            a = dist.sample()
            lp = dist.log_prob(a).sum(-1)
            if len(parts) == 1:
                return a, lp
            if act is None:
                act, logp = a.new_empty((obs.shape[0], a.shape[1])), lp.new_empty(obs.shape[0])
            act[rows], logp[rows] = a, lp
        return act, logp

    def mean(self, obs: torch.Tensor, experts: np.ndarray) -> torch.Tensor:
        """Each row's controller's mean action (no exploration noise)."""
        return routed([lambda x, p=p: p.mean(p.norm(x)) for p in self.policies], obs, experts)
