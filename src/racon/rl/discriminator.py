"""The retrieval-augmented discriminator (paper section 2.3, eq. 4 and 5)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def discriminator_loss(
    disc, real: torch.Tensor, fake: torch.Tensor, gp_weight: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 4: binary cross-entropy, real samples labelled 1, generated 0, plus a gradient
    penalty (w_gp / 2) E ||grad D(real)||^2 on the demonstrations."""
    real = real.detach().requires_grad_(True)
    real_logit = disc(real)
    fake_logit = disc(fake.detach())
    bce = F.binary_cross_entropy_with_logits(
        real_logit, torch.ones_like(real_logit)
    ) + F.binary_cross_entropy_with_logits(fake_logit, torch.zeros_like(fake_logit))
    grad = torch.autograd.grad(real_logit.sum(), real, create_graph=True)[0]
    penalty = grad.pow(2).sum(-1).mean()
    loss = bce + 0.5 * gp_weight * penalty
    with torch.no_grad():
        acc = 0.5 * ((real_logit > 0).float().mean() + (fake_logit < 0).float().mean())
    return loss, {
        "disc_loss": bce.item(),
        "disc_grad_penalty": penalty.item(),
        "disc_accuracy": acc.item(),
        "disc_real": torch.sigmoid(real_logit).mean().item(),
        "disc_fake": torch.sigmoid(fake_logit).mean().item(),
    }


@torch.no_grad()
def prior_reward(disc, fake: torch.Tensor, alpha: float, eps: float = 1e-4) -> torch.Tensor:
    """Eq. 5: r_prior = -alpha log(max(1 - D(s_t, s_t+1, s~_t+2), eps))."""
    prob = torch.sigmoid(disc(fake))
    return -alpha * torch.log(torch.clamp(1.0 - prob, min=eps))


def widen_inputs(state: dict[str, torch.Tensor], in_dim: int) -> dict[str, torch.Tensor]:
    """A ``Discriminator`` state dict given ``in_dim`` inputs: the added inputs (the one-hot
    of a database-conditioned discriminator) get zero weights in the first layer and a
    unit normaliser, so the widened discriminator answers as before for any value of them.
    This lets a conditioned discriminator start from a checkpoint trained without it."""
    old = state["norm.mean"].shape[0]
    if old == in_dim:
        return state
    if old > in_dim:
        raise ValueError(f"the discriminator has {old} inputs, more than {in_dim}")
    extra = in_dim - old
    out = dict(state)
    out["norm.mean"] = torch.cat([state["norm.mean"], torch.zeros(extra)])
    out["norm.var"] = torch.cat([state["norm.var"], torch.ones(extra)])
    weight = state["net.0.weight"]
    out["net.0.weight"] = torch.cat([weight, weight.new_zeros(weight.shape[0], extra)], dim=1)
    return out
