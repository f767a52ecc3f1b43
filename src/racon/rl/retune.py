"""Retuning: a trained checkpoint with other serving settings, its weights unchanged.

Some environment settings change how a trained policy is served, not what it learned: the
query's speed lead (``EnvConfig.query_speed_gain``) is one, measured best for the shipped
model after its training ended (docs/training.md, session 38). A retuned checkpoint carries
the setting in its config, so ``racon eval``, ``racon up`` and a resumed run all use it, and
keeps its training counters: no sample or second of training is added.
"""

from __future__ import annotations

import json

from racon.env.racon_env import EnvConfig

# The settings a retune may change; every other one is as the policy was trained.
RETUNABLE = ("query_speed_gain_by_database",)


def retune(meta: dict[str, str], settings: dict[str, object]) -> dict[str, str]:
    """Safetensors metadata of a ``racon train`` checkpoint with ``settings`` in its
    environment config, and a ``retuned`` entry listing what changed from what. Raises
    ValueError for a setting outside ``RETUNABLE``, a bad value or metadata without a
    config."""
    unknown = sorted(set(settings) - set(RETUNABLE))
    if unknown:
        raise ValueError(f"cannot retune {unknown} (retunable: {', '.join(RETUNABLE)})")
    if "config" not in meta:
        raise ValueError("no config in the metadata: not a checkpoint written by racon train")
    cfg = json.loads(meta["config"])
    env = dict(cfg.get("env", {}))
    # Validated as the environment would: a value it refuses is refused here.
    resolved = EnvConfig(**settings)
    changes = {}
    for key in settings:
        value = getattr(resolved, key)
        changes[key] = {"from": env.get(key, getattr(EnvConfig(), key)), "to": value}
        env[key] = value
    cfg["env"] = env
    history = json.loads(meta.get("retuned", "[]"))
    return {**meta, "config": json.dumps(cfg), "retuned": json.dumps([*history, changes])}
