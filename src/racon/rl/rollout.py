"""Acting: one rollout of both policies in a batched environment, as plain arrays.

The same function runs in the trainer's process and in remote rollout workers; a learner
merges the arrays of several workers along the environment axis (``merge``).
"""

from __future__ import annotations

import numpy as np
import torch

from racon.env.racon_env import RaconEnv
from racon.rl.experts import Controllers, Retrievers

REF_TERMS = (
    "ref_height",
    "ref_rot",
    "ref_avel",
    "ref_loc",
    "ref_pose",
    "ref_vel",
    "ref_heading",
)
STEP_KEYS = (
    "obs_r",
    "act_r",
    "logp_r",
    "obs_c",
    "act_c",
    "logp_c",
    "fin_r",
    "fin_c",
    "fell",
    "done",
    "fake",
    "fake_db",
    "acting_db",
    "retr_db",
    "goal",
    "goal_retrieved",
    *REF_TERMS,
    "retrieved",
    "retr_acted",
)
# Why episodes ended, counted per rollout: "fell" in STEP_KEYS marks the first two, which
# are not bootstrapped (leaving the reference: EnvConfig.max_ref_tilt_gap_deg_by_database).
REASONS = ("fall", "left_reference", "timeout")
ACTION_CLIP = 3.0


@torch.no_grad()
def collect_rollout(
    env: RaconEnv, ctrl: Controllers, retr: Retrievers, horizon: int, learnable_retriever: bool
) -> dict:
    """``horizon`` steps of every environment: (T, N, ...) arrays, episode lengths, reasons.
    ``acting_db`` is the database whose controller acted at each control step: its
    reference's, or during a hold the one the reference left (``RaconEnv.acting_db``);
    ``retr_db`` the database whose retrieval policy acted (``RaconEnv.retrieving_databases``)."""
    names = np.asarray(env.table.names)
    buf: dict[str, list] = {k: [] for k in STEP_KEYS}
    ended: list[int] = []
    reasons = dict.fromkeys(REASONS, 0)
    for _ in range(horizon):
        obs_r = env.retrieval_observation()
        retr_db = env.retrieving_databases()
        act_r, logp_r = retr.sample(torch.from_numpy(obs_r), retr.experts(names[retr_db]))
        a_r = act_r.numpy()
        retr_acted = env.retrieval_policy_acts()
        env.retrieve(a_r[:, :-1], a_r[:, -1] > 0.5 if learnable_retriever else None)
        obs_c = env.control_observation()
        acting_db = env.acting_db.copy()
        act_c, logp_c = ctrl.sample(torch.from_numpy(obs_c), ctrl.experts(names[acting_db]))
        res = env.step(np.clip(act_c.numpy(), -ACTION_CLIP, ACTION_CLIP))
        step = {
            "obs_r": obs_r,
            "act_r": a_r,
            "logp_r": logp_r.numpy(),
            "obs_c": obs_c,
            "act_c": act_c.numpy(),
            "logp_c": logp_c.numpy(),
            "fin_r": res.final_retrieval_obs,
            "fin_c": res.final_control_obs,
            "fell": res.terminal,  # no bootstrapping: a fall, or leaving the reference
            "done": res.done,
            "fake": res.disc_fake,
            "fake_db": res.disc_database,
            "acting_db": acting_db,
            "retr_db": retr_db,
            "retrieved": res.retrieved,
            "retr_acted": retr_acted,
            **{t: res.terms[t] for t in ("goal", "goal_retrieved", *REF_TERMS)},
        }
        for key, value in step.items():
            buf[key].append(value)
        ended.extend(res.episode_steps[res.done].tolist())
        reasons["fall"] += int(res.fell.sum())
        reasons["left_reference"] += int(res.left_reference.sum())
        reasons["timeout"] += int(res.timeout.sum())
    out = {k: np.stack(v) for k, v in buf.items()}
    out["episode_lengths"] = ended
    out["reasons"] = reasons
    return out


def bootstrap_states(obs: np.ndarray, final: np.ndarray, done: np.ndarray) -> np.ndarray:
    """(T, N, ...) the state each step's value is bootstrapped from: the next step's own
    observation within an episode, the final observation where the episode ended or the
    rollout stops.

    The final observation is taken before the next step's goal change and retrieval. For
    the controller the two differ at every retrieval (the reference jumps), and in states
    where the retrieval policy retrieves at every step its critic never trains on the
    pre-retrieval ones: bootstrapping from them there fed its own extrapolation back into
    its targets until the values diverged (docs/training.md, session 12).
    """
    states = final.copy()
    within = ~done[:-1].astype(bool)
    states[:-1][within] = obs[1:][within]
    return states


def merge(rollouts: list[dict]) -> dict:
    """Rollouts of several workers (same horizon) as one, concatenated along the env axis."""
    out = {k: np.concatenate([r[k] for r in rollouts], axis=1) for k in STEP_KEYS}
    out["episode_lengths"] = [n for r in rollouts for n in r["episode_lengths"]]
    out["reasons"] = {k: sum(r["reasons"][k] for r in rollouts) for k in REASONS}
    return out
