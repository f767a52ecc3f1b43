"""Many humanoids stepped together, in C, on all cores.

All state lives in one array of MuJoCo "full physics" states (N, 70): time, qpos, qvel.
A control step holds each character's PD targets for ``substeps`` physics steps, run by
``mujoco.rollout`` on a persistent thread pool; only the forward kinematics needed for
observations is done per character afterwards.

:meth:`BatchSim.step_pipelined` steps the characters in two halves: the physics of the
first half runs (in C, without the GIL) while the caller computes the second half's PD
targets, so policy inference, which runs on one core, overlaps the simulation instead of
leaving the second core idle.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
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


class BatchSim:
    def __init__(self, config: SimConfig, model: mujoco.MjModel | None = None) -> None:
        self.model = model or load_model()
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
        half = (self.num + 1) // 2
        self.halves = (slice(0, half), slice(half, self.num))
        # Pipelined steps: the halves' physics runs on this one worker, in order.
        self._worker: ThreadPoolExecutor | None = None
        self._fk = mujoco.MjData(self.model)
        self._out_state = np.empty((self.num, self.substeps, nstate))
        self._out_sensor = np.empty((self.num, self.substeps, self.model.nsensordata))
        nb = self.model.nbody - 1
        self.body_pos = np.zeros((self.num, nb, 3))
        self.body_quat = np.zeros((self.num, nb, 4))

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

    def step(self, ctrl: np.ndarray) -> None:
        """One control step: ``ctrl`` (N, 28) PD targets held for every physics substep."""
        everyone = slice(0, self.num)
        self._rollout(ctrl, everyone)
        self._finish(everyone)

    def step_pipelined(self, targets: Callable[[slice], np.ndarray]) -> None:
        """One control step like :meth:`step`, with ``targets(rows)`` giving the PD targets
        of a slice of characters: called for the first half, whose physics then starts on
        a worker thread, and for the second half meanwhile. ``targets`` may read the state
        of its own rows only (the other half may be mid-step). Returns when both are done.

        Only ``mujoco.rollout``, which releases the GIL, runs on the worker: the kinematics
        of the first half, a Python loop, runs here while the second half's physics runs.
        """
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix="batchsim")
        pending = []
        try:
            for rows in self.halves:
                ctrl = targets(rows)
                pending.append((rows, self._worker.submit(self._rollout, ctrl, rows)))
        finally:
            for _, job in pending:
                job.exception()  # wait, whatever happened
        for rows, job in pending:
            job.result()
            self._finish(rows)

    def _rollout(self, ctrl: np.ndarray, rows: slice) -> None:
        # Row slices of C-ordered arrays are contiguous views: rollout reads and writes them
        # in place, and two halves never touch the same rows.
        self._runner.rollout(
            self.model,
            self._datas,
            self.state[rows],
            ctrl[:, None, :],
            nstep=self.substeps,
            initial_warmstart=self.warmstart[rows],
            state=self._out_state[rows],
            sensordata=self._out_sensor[rows],
        )

    def _finish(self, rows: slice) -> None:
        self.state[rows] = self._out_state[rows, -1]
        self.update_kinematics(rows)

    def update_kinematics(self, idx: np.ndarray | slice | None = None) -> None:
        """Body poses of characters ``idx`` (all by default) from their qpos."""
        model, data, kinematics = self.model, self._fk, mujoco.mj_kinematics
        # One Python round trip per character: the views are bound once, not per character
        # (each attribute read of MjData builds a new array; a quarter of this loop's time).
        qpos, xpos, xquat = data.qpos, data.xpos[1:], data.xquat[1:]
        states, body_pos, body_quat = self.qpos, self.body_pos, self.body_quat
        if idx is None:
            idx = slice(0, self.num)
        for i in range(*idx.indices(self.num)) if isinstance(idx, slice) else np.atleast_1d(idx):
            qpos[:] = states[i]
            kinematics(model, data)
            body_pos[i] = xpos
            body_quat[i] = xquat

    def close(self) -> None:
        if self._worker is not None:
            self._worker.shutdown()
        self._runner.close()
