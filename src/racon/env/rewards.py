"""Reward terms, pure functions over batched arrays; each returns (N,) in [0, 1].

The control reward (paper eq. 3) is ``w_g r_g + w_ref r_ref + w_prior r_prior`` with the
reference reward of eq. 2 built from root height, root tilt (independent of yaw), root
angular velocity in the root frame and end-effector positions relative to the root; a
fifth term, the joint-angle pose error of DeepMimic and DReCon-style tracking, is measured
too and weighted only by the tracking baseline's config; a sixth, the root's horizontal
velocity against the reference's, and a seventh, the pelvis's heading against the
reference's (a departure from eq. 2, which is yaw-independent), are measured and weighted
by no shipped config. The
retrieval reward (eq. 1) is ``w_g r~_g + w_prior r_prior`` with the goal term measured on
the retrieved reference instead of the character.
"""

from __future__ import annotations

import numpy as np

from racon.env.observations import in_heading_frame, local_up
from racon.motion import quat
from racon.sim.humanoid import END_EFFECTORS, ROOT_QPOS, layout

STILL_MPS = 0.1  # below this commanded speed, direction is meaningless


def goal_distance(velocity: np.ndarray, goal_velocity: np.ndarray) -> np.ndarray:
    """d(g, q): (1 - cosine similarity) of the horizontal velocities plus their norm difference."""
    v_norm = np.linalg.norm(velocity, axis=1)
    g_norm = np.linalg.norm(goal_velocity, axis=1)
    cos = np.sum(velocity * goal_velocity, axis=1) / np.maximum(v_norm * g_norm, 1e-6)
    direction = np.where(g_norm > STILL_MPS, 1.0 - cos, 0.0)
    return direction + np.abs(v_norm - g_norm)


def goal(velocity: np.ndarray, goal_velocity: np.ndarray) -> np.ndarray:
    return np.exp(-goal_distance(velocity, goal_velocity))


def reference_terms(
    qpos: np.ndarray,
    qvel: np.ndarray,
    body_pos: np.ndarray,
    ref_qpos: np.ndarray,
    ref_qvel: np.ndarray,
    ref_body_pos: np.ndarray,
    scales: dict[str, float],
) -> dict[str, np.ndarray]:
    """The four terms of eq. 2, and three more, as exp(-scale * squared error): the joint-angle
    pose term; the root's horizontal velocity, each in its own heading frame (eq. 2 has
    no term for how fast the root moves: a character can match the reference's limbs
    relative to its root while running slower than it); and the heading, the pelvis's yaw
    against the reference's in the world (every term of eq. 2 is blind to yaw, so a
    character can turn behind its reference at no cost to the reference reward)."""
    height = (qpos[:, 2] - ref_qpos[:, 2]) ** 2
    tilt = np.sum(
        (local_up(qpos[:, 3:ROOT_QPOS]) - local_up(ref_qpos[:, 3:ROOT_QPOS])) ** 2, axis=1
    )
    avel = np.sum((qvel[:, 3:6] - ref_qvel[:, 3:6]) ** 2, axis=1)
    ee = layout().body_indices(END_EFFECTORS)
    # End effectors relative to the root, and the root's velocity last, each turned into
    # its own heading frame in one call (one heading per character, not two).
    ours = in_heading_frame(
        qpos[:, 3:ROOT_QPOS],
        np.concatenate([body_pos[:, ee] - qpos[:, None, :3], qvel[:, None, :3]], axis=1),
    )
    theirs = in_heading_frame(
        ref_qpos[:, 3:ROOT_QPOS],
        np.concatenate(
            [ref_body_pos[:, ee] - ref_qpos[:, None, :3], ref_qvel[:, None, :3]], axis=1
        ),
    )
    loc = np.sum((ours[:, :-1] - theirs[:, :-1]) ** 2, axis=(1, 2))
    pose = np.sum((qpos[:, ROOT_QPOS:] - ref_qpos[:, ROOT_QPOS:]) ** 2, axis=1)
    vel = np.sum((ours[:, -1, :2] - theirs[:, -1, :2]) ** 2, axis=1)
    heading = quat.yaw_gap(qpos[:, 3:ROOT_QPOS], ref_qpos[:, 3:ROOT_QPOS]) ** 2
    return {
        "ref_height": np.exp(-scales["height"] * height),
        "ref_rot": np.exp(-scales["rot"] * tilt),
        "ref_avel": np.exp(-scales["avel"] * avel),
        "ref_loc": np.exp(-scales["loc"] * loc),
        "ref_pose": np.exp(-scales["pose"] * pose),
        "ref_vel": np.exp(-scales["vel"] * vel),
        "ref_heading": np.exp(-scales["heading"] * heading),
    }


def prior(disc_probability: np.ndarray, alpha: float, eps: float = 1e-4) -> np.ndarray:
    """Eq. 5: -alpha log(max(1 - D, eps)) for discriminator outputs D in [0, 1]."""
    return -alpha * np.log(np.maximum(1.0 - disc_probability, eps))
