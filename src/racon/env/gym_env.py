"""A gymnasium-compatible single-character wrapper, for users outside the project.

The agent is the controller (PD residuals around the retrieved reference); retrieval uses
the fixed retriever's hand-set weights on its schedule, so the environment is self-contained.
Rewards are the control reward of eq. 3 without the prior (which needs a discriminator):
``w_g r_g + w_ref r_ref`` with the default weights of ``racon.rl.train.RewardConfig``.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import gymnasium as gym
import numpy as np

from racon.database import registry
from racon.env.racon_env import EnvConfig, RaconEnv
from racon.retrieval.retriever import LocalRetriever
from racon.rl.rollout import REF_TERMS
from racon.rl.train import RewardConfig


class RaconGymEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(
        self, databases: tuple[str, ...] = ("locomotion",), episode_s: float = 10.0
    ) -> None:
        self._cfg = dataclasses.replace(
            EnvConfig(),
            num_envs=1,
            databases=databases,
            database_probs=(1.0,) * len(databases),
            episode_s=episode_s,
            learnable_retriever=False,
            threads=1,
        )
        dbs = {n: registry.load(n) for n in databases}
        self._retriever = LocalRetriever()
        for name, db in dbs.items():
            self._retriever.register(name, db)
        self._dbs = dbs
        self._env: RaconEnv | None = None
        self._weights = RewardConfig()
        self._make(seed=0)
        dim = self._observe().shape[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self._env.sim.nu,), dtype=np.float32)

    def _make(self, seed: int) -> None:
        if self._env is not None:
            self._env.close()
        self._env = RaconEnv(self._cfg, self._dbs, self._retriever, seed=seed)

    def _observe(self) -> np.ndarray:
        self._env.retrieve(None, None)
        return self._env.control_observation()[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._make(seed)
        else:
            self._env.reset(np.array([0]))
        return self._observe(), {}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)[None]
        res = self._env.step(action)
        w = self._weights
        ref = sum(w.ref_terms[k] * res.terms[k][0] for k in REF_TERMS)
        reward = float(w.ctrl_goal * res.terms["goal"][0] + w.ctrl_ref * ref)
        info = {k: float(v[0]) for k, v in res.terms.items()}
        obs = self._observe()  # after an episode end, this is the next episode's start
        return obs, reward, bool(res.terminal[0]), bool(res.timeout[0]), info

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None
