"""Grafting: one run's controller made another run's expert for one database.

A chain that trains cartwheels after walking loses running (docs/training.md, sessions
24-26), and its walking before that stage is already trained. A graft keeps both: the
base checkpoint's policies (its walking, its retrieval policy), and the donor's controller
and critic as the controller of one database's references (``TrainConfig.controller_experts``),
with the donor's discriminator, which has learned that database's demonstrations. The donor's
config comes with it: the expert acts under the environment settings it was trained with.

A graft's training time is both runs' together, unless the donor was trained on from the
base, whose time is then already in the donor's (the 2 h budget counts summed time).
"""

from __future__ import annotations

import json

import torch

from racon.rl.checkpoint import _module_state
from racon.rl.train import discounts

MOVED = ("ctrl", "ctrl_critic")
COUNTED = ("iteration", "samples", "wall_s")


def graft(
    base: tuple[dict[str, torch.Tensor], dict[str, str]],
    donor: tuple[dict[str, torch.Tensor], dict[str, str]],
    database: str,
    donor_from_base: bool,
) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """The tensors and metadata of the base checkpoint with the donor's controller as the
    expert of ``database``. Each is (tensors, safetensors metadata) as ``racon train``
    writes them. Raises ValueError when the two cannot be joined."""
    (base_t, base_meta), (donor_t, donor_meta) = base, donor
    for role, meta in (("base", base_meta), ("donor", donor_meta)):
        missing = [k for k in ("config", "feature_layout", *COUNTED) if k not in meta]
        if missing:
            raise ValueError(
                f"the {role} has no {', '.join(missing)} in its metadata: "
                "not a checkpoint written by racon train"
            )
    base_cfg, cfg = json.loads(base_meta["config"]), json.loads(donor_meta["config"])
    if database not in cfg["env"]["databases"]:
        raise ValueError(
            f"the donor was not trained on {database!r} "
            f"(its databases: {', '.join(cfg['env']['databases'])})"
        )
    experts = list(base_cfg.get("controller_experts", []))
    if database in experts:
        raise ValueError(f"the base already has a controller for {database!r}")
    if cfg.get("controller_experts"):
        raise ValueError("the donor has experts of its own; graft from a single controller")
    for key in ("policy_hidden", "critic_hidden", "init_log_std", "retrieval_hidden"):
        if base_cfg.get(key) != cfg.get(key):
            raise ValueError(
                f"base and donor differ in {key}: {base_cfg.get(key)} against {cfg.get(key)}"
            )
    if base_meta.get("feature_layout") != donor_meta.get("feature_layout"):
        raise ValueError("base and donor were trained with different feature layouts")
    out = {k: v for k, v in base_t.items() if k.split(".", 1)[0] != "disc"}
    out.update({f"disc.{k}": v for k, v in _module_state(donor_t, "disc").items()})
    for name in MOVED:
        moved = _module_state(donor_t, name)
        out.update({f"{name}@{database}.{k}": v for k, v in moved.items()})
    # Each database is discounted as the policies that learned it were: the base's for
    # everything but the grafted database, the donor's for that one.
    names = cfg["env"]["databases"]
    base_gamma = discounts(base_cfg["gamma"], base_cfg.get("gamma_by_database", {}), names)
    donor_gamma = discounts(cfg["gamma"], cfg.get("gamma_by_database", {}), names)
    cfg["gamma"] = base_cfg["gamma"]
    cfg["gamma_by_database"] = {
        n: g for n, g in base_gamma.items() if g != base_cfg["gamma"] and n != database
    } | {database: donor_gamma[database]}
    cfg["controller_experts"] = [*experts, database]
    if donor_from_base:
        counted = {k: donor_meta[k] for k in COUNTED}
        if float(counted["wall_s"]) < float(base_meta["wall_s"]):
            raise ValueError("the donor trained for less time than the base it is said to continue")
    else:
        counted = {
            "iteration": donor_meta["iteration"],
            "samples": str(int(base_meta["samples"]) + int(donor_meta["samples"])),
            "wall_s": f"{float(base_meta['wall_s']) + float(donor_meta['wall_s']):.3f}",
        }
    meta = {
        "config": json.dumps(cfg),
        "feature_layout": base_meta["feature_layout"],
        **counted,
        "grafted": json.dumps(
            {
                "database": database,
                "donor_from_base": donor_from_base,
                **{
                    f"{role}_{k}": m[k]
                    for role, m in (("base", base_meta), ("donor", donor_meta))
                    for k in COUNTED
                },
            }
        ),
    }
    return out, meta
