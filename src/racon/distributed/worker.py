"""A rollout worker: join a trainer, collect with the policy it hands out, send it back.

The acting is ``racon.rl.rollout.collect_rollout`` on the worker's own ``RaconEnv`` batch,
the same function ``racon train`` runs in one process. The loop talks to the trainer through
any object with the ``TrainerClient`` methods, so it is tested without a network too.

What the worker does when things go wrong:
- its id is unknown (the trainer dropped it after a deadline, or restarted): it registers
  again and keeps its environments (rebuilt only if the training config changed);
- the trainer is unreachable: it retries for ``connect_timeout_s``, then gives up (exit 1);
- its rollout is refused as malformed: logged and counted; it asks for the next task;
- the trainer says STOP (training finished): it leaves and returns.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from racon.distributed.codec import encode_rollout, load_policy_bytes
from racon.distributed.coordinator import Action, Verdict
from racon.distributed.errors import BadRollout, TrainerUnavailable, UnknownWorker
from racon.distributed.learner import build_policies
from racon.retrieval.retriever import local_retriever
from racon.rl import train as rl_train
from racon.rl.experts import Controllers, Retrievers
from racon.rl.rollout import collect_rollout

log = logging.getLogger(__name__)


class TrainerLost(ConnectionError):
    """The trainer stayed unreachable for longer than the worker waits."""


def train_config_from_json(text: str) -> rl_train.TrainConfig:
    """The TrainConfig a trainer sent (JSON of ``config_to_dict``)."""
    return rl_train.train_config_from_dict(json.loads(text))


def remote_retriever(target: str, timeout_s: float = 10.0) -> Callable[[dict], object]:
    """A retriever factory for a retriever service at ``target`` serving the databases."""

    def make(dbs: dict):
        from racon.api.client import GrpcRetriever

        client = GrpcRetriever(target, timeout_s=timeout_s)
        client.wait_ready(timeout_s)
        served = {d["name"] for d in client.databases()}
        missing = sorted(set(dbs) - served)
        if missing:
            raise RuntimeError(f"the retriever at {target} does not serve {missing}")
        return client

    return make


@dataclass
class WorkerReport:
    rollouts: int = 0
    accepted: int = 0
    discarded: int = 0
    rejected: int = 0
    samples: int = 0
    registrations: int = 0
    collect_s: float = 0.0


class RolloutWorker:
    def __init__(
        self,
        client,
        name: str,
        num_envs: int = 0,
        make_retriever: Callable[[dict], object] = local_retriever,
        torch_threads: int = 1,
        env_threads: int | None = None,
        wait_s: float = 5.0,
        connect_timeout_s: float = 120.0,
        stop: threading.Event | None = None,
    ) -> None:
        self.client = client
        self.name = name
        self.num_envs = num_envs
        self.make_retriever = make_retriever
        self.torch_threads = torch_threads
        self.env_threads = env_threads
        self.wait_s = wait_s
        self.connect_timeout_s = connect_timeout_s
        self.stop = stop or threading.Event()
        self.report = WorkerReport()
        self.worker_id = ""
        self.version = -1  # the version whose weights the networks hold
        self._config_text: str | None = None
        self._unreachable_since: float | None = None

    # --- joining ------------------------------------------------------------------------

    def _reachable(self, ok: bool) -> None:
        if ok:
            self._unreachable_since = None
            return
        now = time.monotonic()
        if self._unreachable_since is None:
            self._unreachable_since = now
        elif now - self._unreachable_since > self.connect_timeout_s:
            raise TrainerLost(f"no trainer for {now - self._unreachable_since:.0f} s; giving up")
        self.stop.wait(1.0)

    def _join(self) -> None:
        while True:
            try:
                reg = self.client.register(self.name, self.num_envs)
                break
            except TrainerUnavailable as exc:
                if self._unreachable_since is None:
                    log.info("waiting for the trainer: %s", exc)
                self._reachable(False)
        self._reachable(True)
        self.report.registrations += 1
        self.worker_id = reg.worker_id
        self.horizon = reg.horizon
        if reg.config != self._config_text:
            self._build(reg)
            self._config_text = reg.config
        log.info(
            "joined as %s: %d envs, horizon %d, trainer at v%d",
            reg.worker_id,
            reg.num_envs,
            reg.horizon,
            reg.policy_version,
        )

    def _build(self, reg) -> None:
        cfg = train_config_from_json(reg.config)
        env_cfg = dataclasses.replace(
            cfg.env, num_envs=reg.num_envs, threads=self.env_threads or cfg.env.threads
        )
        self.env = rl_train.build_env(env_cfg, int(reg.seed), self.make_retriever)
        self.cfg = cfg
        self.ctrl, self.retr = build_policies(
            cfg,
            self.env.retrieval_observation().shape[1],
            self.env.control_observation().shape[1],
            self.env.sim.nu,
        )
        self.version = -1

    # --- the loop -----------------------------------------------------------------------

    def run(self) -> WorkerReport:
        torch.set_num_threads(self.torch_threads)
        self._join()
        try:
            while not self.stop.is_set():
                try:
                    answer = self.client.get_policy(self.worker_id, self.version, self.wait_s)
                except UnknownWorker as exc:
                    log.warning("%s; registering again", exc)
                    self._join()
                    continue
                except TrainerUnavailable as exc:
                    if self._unreachable_since is None:
                        log.warning("trainer unreachable (retrying): %s", exc)
                    self._reachable(False)
                    continue
                self._reachable(True)
                if answer.action is Action.STOP:
                    log.info("training finished; leaving")
                    break
                if answer.action is Action.WAIT:
                    continue
                self._collect_and_submit(answer)
        finally:
            if self.worker_id:
                try:
                    self.client.leave(self.worker_id)
                except Exception as exc:  # leaving is a courtesy; the trainer drops us anyway
                    log.debug("leave failed: %s", exc)
        return self.report

    def _collect_and_submit(self, answer) -> None:
        if answer.weights:
            load_policy_bytes(answer.weights, self.ctrl, self.retr)
            self.version = answer.version
        elif answer.version != self.version:
            raise RuntimeError(f"task for v{answer.version} came without its weights")
        t = time.perf_counter()
        roll = collect_rollout(
            self.env,
            Controllers([self.ctrl], []),
            Retrievers([self.retr], []),
            self.cfg.horizon,
            self.cfg.env.learnable_retriever,
        )
        collect_s = time.perf_counter() - t
        payload = encode_rollout(roll)
        samples = int(roll["done"].size)
        self.report.rollouts += 1
        self.report.collect_s += collect_s
        try:
            verdict, current, _ = self.client.submit(
                self.worker_id, answer.task_id, answer.version, payload, collect_s
            )
        except UnknownWorker as exc:
            log.warning("rollout for v%d not taken: %s; registering again", answer.version, exc)
            self._join()
            return
        except BadRollout as exc:
            self.report.rejected += 1
            log.error("the trainer refused our rollout: %s", exc)
            return
        except TrainerUnavailable as exc:
            log.warning("rollout for v%d lost: %s", answer.version, exc)
            self._reachable(False)
            return
        if verdict is Verdict.ACCEPTED:
            self.report.accepted += 1
            self.report.samples += samples
        else:
            self.report.discarded += 1
        log.debug(
            "v%d: %d samples in %.2f s, %s (trainer at v%d)",
            answer.version,
            samples,
            collect_s,
            verdict.value,
            current,
        )
