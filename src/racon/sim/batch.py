"""Many humanoids stepped together, in C, on all cores.

All state lives in one array of MuJoCo "full physics" states (N, 70): time, qpos, qvel.
A control step holds each character's PD targets for ``substeps`` physics steps, run by
``mujoco.rollout`` on a persistent thread pool; only the forward kinematics needed for
observations is done per character afterwards.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from racon.sim.humanoid import load_model

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
CONTROL_HZ = 30.0


@dataclass(frozen=True)
class SimConfig:
    num_envs: int = 256
    control_hz: float = CONTROL_HZ
    threads: int = 2
    torque_limit_scale: float = 1.0  # every actuator's forcerange times this


class BatchSim:
    def __init__(self, config: SimConfig, model: mujoco.MjModel | None = None) -> None:
        # A copy: load_model's is cached and shared, and the torque limits are set per sim.
        self.model = copy.copy(model or load_model())
        self._forcerange = self.model.actuator_forcerange.copy()
        self.set_torque_limit_scale(config.torque_limit_scale)
        self.config = config
        self.substeps = round(1.0 / (config.control_hz * self.model.opt.timestep))
        if abs(self.substeps * self.model.opt.timestep * config.control_hz - 1.0) > 1e-6:
            raise ValueError("the physics time step must divide the control period")
        self.num = config.num_envs
        self.nq, self.nv, self.nu = self.model.nq, self.model.nv, self.model.nu
        nstate = mujoco.mj_stateSize(self.model, STATE_SPEC)
        if nstate != 1 + self.nq + self.nv:
            raise ValueError(f"unexpected MuJoCo state size {nstate}")
        self.state = np.zeros((self.num, nstate))
        self.warmstart = np.zeros((self.num, self.nv))
        self._datas = [mujoco.MjData(self.model) for _ in range(config.threads)]
        self._runner = rollout.Rollout(nthread=config.threads)
        self._fk = mujoco.MjData(self.model)
        self._out_state = np.empty((self.num, self.substeps, nstate))
        nb = self.model.nbody - 1
        self.body_pos = np.zeros((self.num, nb, 3))

    def set_torque_limit_scale(self, scale: float) -> None:
        """Every actuator's torque limit set to ``scale`` times the model's own."""
        self.model.actuator_forcerange[:] = self._forcerange * scale

    @property
    def qpos(self) -> np.ndarray:
        return self.state[:, 1 : 1 + self.nq]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[:, 1 + self.nq :]

    @property
    def control_dt(self) -> float:
        return 1.0 / self.config.control_hz

    def reset(self, idx: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put characters ``idx`` into the given states (reference state initialisation)."""
        self.state[idx, 0] = 0.0
        self.state[idx, 1 : 1 + self.nq] = qpos
        self.state[idx, 1 + self.nq :] = qvel
        self.warmstart[idx] = 0.0
        self.update_kinematics(idx)

    def step(self, ctrl: np.ndarray, idx: np.ndarray | None = None) -> None:
        """One control step: ``ctrl`` (N, 28) PD targets held for every physics substep; or
        (len(idx), 28) for the characters ``idx`` alone, the others left as they are."""
        rows = slice(None) if idx is None else idx
        state = self.state[rows]
        if state.shape[0] == 0:
            return
        out = self._out_state[: state.shape[0]]
        self._runner.rollout(
            self.model,
            self._datas,
            state,
            ctrl[:, None, :],
            nstep=self.substeps,
            initial_warmstart=self.warmstart[rows],
            state=out,
        )
        self.state[rows] = out[:, -1]
        self.update_kinematics(idx)

    def update_kinematics(self, idx: np.ndarray | None = None) -> None:
        """Body positions of characters ``idx`` (all by default) from their qpos."""
        model, data, kinematics = self.model, self._fk, mujoco.mj_kinematics
        # One Python round trip per character: the views are bound once, not per character
        # (each attribute read of MjData builds a new array; a quarter of this loop's time).
        # Only positions are kept: nothing reads the bodies' orientations, and copying them
        # was a sixth of this loop. A numpy version over all characters at once (batched
        # 3x3 products down the tree) agreed to 1e-15 m but took 3.5 times as long.
        qpos, xpos = data.qpos, data.xpos[1:]
        states, body_pos = self.qpos, self.body_pos
        for i in range(self.num) if idx is None else np.atleast_1d(idx).tolist():
            qpos[:] = states[i]
            kinematics(model, data)
            body_pos[i] = xpos

    def close(self) -> None:
        self._runner.close()
