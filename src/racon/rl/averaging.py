"""An exponential moving average of a network's weights, kept beside the trained one.

PPO's policy at any one iteration is one sample along a noisy path: evaluations of
snapshots a few hundred iterations apart differed by more than their own noise (2 % to 8 %
TRate between the 1.25 h and 2 h snapshots of racon_pb5d, docs/training.md). An average of
the recent weights is a cheap way to serve a policy from the middle of that path. Training
never reads it: the rollouts and updates use the live weights, so a run with an average is
the same run as one without.

The average starts from the initial weights, whose share after ``t`` iterations is
``decay ** t``: at 0.995, 10 % after 450 iterations and under 1 % after 920, so early
snapshots of the average lag the live policy and late ones do not.
"""

from __future__ import annotations

import torch


@torch.no_grad()
def update_average(average: torch.nn.Module, live: torch.nn.Module, decay: float) -> None:
    """``average <- decay * average + (1 - decay) * live`` for the parameters.

    Buffers (the observation normaliser's running statistics) are copied, not averaged: the
    averaged weights act on observations normalised as the live policy sees them now.
    """
    for avg, cur in zip(average.parameters(), live.parameters(), strict=True):
        avg.lerp_(cur, 1.0 - decay)
    for avg, cur in zip(average.buffers(), live.buffers(), strict=True):
        avg.copy_(cur)
