"""Distributed training: a coordinator that owns the learner and rollout workers that act.

Pure parts (no network code): ``codec`` (rollouts as npz, policies as safetensors),
``coordinator`` (who collects what, deadlines, staleness, when to learn), ``learner`` (the
``racon.rl.train.Trainer`` without stepping its own environments), ``worker`` (the acting
loop over any client), ``publish`` (policy versions to Redis). The gRPC edge: ``service``
(servicer), ``server`` (the trainer process), ``client`` (the workers' and the CLI's client).
"""
