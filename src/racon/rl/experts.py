"""Policies per database (``TrainConfig.controller_experts``, ``retrieval_experts``):
routing rows to them.

The project's extension, not the paper's: the paper trains one controller and one
retrieval policy for every database. Here some databases can get a policy of their own,
and each row of a batch acts with the policy of its database: a controller by the database
its reference comes from, a retrieval policy by the database it queries (or, during a
controller hold, the held one: ``RaconEnv.retrieving_databases``). Every other database
(including those registered while serving) uses the first. Training one database then
leaves the first policy's weights alone: with one controller for both, every schedule that
trained cartwheels after walking lost running (docs/training.md, sessions 23-25), and with
one retrieval policy, training it for the stick made more characters fall on the switch
course (sessions 35-36).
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


class Experts:
    """The policies of one kind in a run: the first for every database not named, then one
    per name of ``expert_databases``. Each has ``sample(obs) -> (actions, log_prob)``."""

    kind = "policies"

    def __init__(self, policies: Sequence[torch.nn.Module], expert_databases: Sequence[str]):
        if len(policies) != len(expert_databases) + 1:
            raise ValueError(
                f"{len(policies)} {self.kind} for {len(expert_databases)} expert databases"
            )
        self.policies = list(policies)
        self.expert_databases = list(expert_databases)

    def experts(self, databases: np.ndarray) -> np.ndarray:
        return expert_index(self.expert_databases, databases)

    def sample(self, obs: torch.Tensor, experts: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions drawn from each row's policy, and their log-probabilities."""
        parts = groups(experts, len(self.policies))
        if len(parts) == 1:
            return self.policies[parts[0][0]].sample(obs[parts[0][1]])
        act = logp = None
        for k, rows in parts:
            a, lp = self.policies[k].sample(obs[rows])
            if act is None:
                act, logp = a.new_empty((obs.shape[0], a.shape[1])), lp.new_empty(obs.shape[0])
            act[rows], logp[rows] = a, lp
        return act, logp


class Controllers(Experts):
    kind = "controllers"

    def mean(self, obs: torch.Tensor, experts: np.ndarray) -> torch.Tensor:
        """Each row's controller's mean action (no exploration noise)."""
        return routed([lambda x, p=p: p.mean(p.norm(x)) for p in self.policies], obs, experts)


class Retrievers(Experts):
    kind = "retrieval policies"

    def acting(self, obs: torch.Tensor, experts: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Each row's retrieval policy's log-weight means (N, W) and retrieve probability (N,)."""

        def both(policy):
            def run(x):
                log_w, p = policy.acting(x)
                return torch.cat([log_w, p[:, None]], dim=1)

            return run

        out = routed([both(p) for p in self.policies], obs, experts)
        return out[:, :-1], out[:, -1]
