"""Run trained policies on a course and measure them."""

from __future__ import annotations

import dataclasses

import numpy as np

from racon.database import registry
from racon.env.goals import GoalConfig
from racon.env.racon_env import EnvConfig, RaconEnv
from racon.eval import metrics
from racon.eval.courses import Course
from racon.retrieval.retriever import LocalRetriever
from racon.rl.checkpoint import Policy


def evaluate(policy: Policy, course: Course, databases: tuple[str, ...], seed: int = 0) -> dict:
    """One episode per course column, all in parallel; the first episode of each slot counts."""
    steps, episodes = course.speed.shape
    env_cfg = dataclasses.replace(
        EnvConfig(**policy.env_settings),
        num_envs=episodes,
        databases=databases,
        database_probs=(1.0,) * len(databases),
        episode_s=steps / 30.0 + 1.0,
        goals=GoalConfig(),
    )
    dbs = {n: registry.load(n) for n in databases}
    retriever = LocalRetriever()
    for name, db in dbs.items():
        retriever.register(name, db)
    env = RaconEnv(env_cfg, dbs, retriever, seed=seed)
    alive = np.ones(episodes, dtype=bool)
    lengths = np.full(episodes, steps)
    fell = np.zeros(episodes, dtype=bool)
    commanded = np.zeros((steps, episodes, 2))
    actual = np.zeros((steps, episodes, 2))
    reference = np.zeros((steps, episodes, 2))
    alive_t = np.zeros((steps, episodes), dtype=bool)
    idx = np.arange(episodes)
    for t in range(steps):
        env.db_index[:] = course.database[t]
        env.goals.set(idx, course.direction[t], course.speed[t])

        commanded[t] = env.goals.velocity
        actual[t] = env.sim.qvel[:, :2]
        alive_t[t] = alive
        env.retrieve(*policy.retrieval_actions(env.retrieval_observation()))
        action = policy.control_actions(env.control_observation())
        _, ref_qvel, _ = env.reference_state(1)
        reference[t] = ref_qvel[:, :2]
        res = env.step(action)
        ended = alive & res.done
        fell[ended & res.fell] = True
        lengths[ended] = t + 1
        alive &= ~res.done
    env.close()
    return {
        "episodes": episodes,
        "seconds": steps / 30.0,
        "trate": metrics.termination_rate(fell),
        "len": metrics.mean_length(lengths, steps),
        "mve_mps": metrics.velocity_error(commanded, actual, alive_t),
        "mve_reference_mps": metrics.velocity_error(commanded, reference, alive_t),
        "speed_error_after_step_mps": [
            None if np.isnan(x) else round(float(x), 3)
            for x in metrics.error_after_steps(course.speed, actual, alive_t, 30.0)[::15]
        ],
    }
