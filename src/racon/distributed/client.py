"""The trainer service's gRPC client (workers and ``racon trainer status``).

Every call carries an explicit deadline; status codes come back as the library's exceptions
(``UnknownWorker``, ``BadRollout``, ``TrainerFull``, ``BadRequest``) or ``TrainerUnavailable``
when the trainer could not answer.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import grpc

from racon.api.v1 import trainer_pb2 as pb
from racon.api.v1 import trainer_pb2_grpc as pb_grpc
from racon.distributed.coordinator import Action, Verdict
from racon.distributed.errors import (
    BadRequest,
    BadRollout,
    TrainerFull,
    TrainerUnavailable,
    UnknownWorker,
)
from racon.runtime.grpc_client import BlockingClient
from racon.runtime.grpc_errors import ServiceErrors
from racon.runtime.grpc_options import DEFAULT_DEADLINE_S, channel_options

CHUNK_BYTES = 1 << 20
ERRORS = ServiceErrors(
    service="trainer",
    by_name={cls.__name__: cls for cls in (UnknownWorker, BadRollout, TrainerFull, BadRequest)},
    not_found=UnknownWorker,
    invalid_argument=BadRequest,
    unavailable=TrainerUnavailable,
)
ACTIONS = {
    pb.POLICY_ACTION_COLLECT: Action.COLLECT,
    pb.POLICY_ACTION_WAIT: Action.WAIT,
    pb.POLICY_ACTION_STOP: Action.STOP,
}
VERDICTS = {
    pb.ROLLOUT_VERDICT_ACCEPTED: Verdict.ACCEPTED,
    pb.ROLLOUT_VERDICT_STALE: Verdict.STALE,
    pb.ROLLOUT_VERDICT_UNEXPECTED: Verdict.UNEXPECTED,
}
STATES = {
    pb.TRAINING_STATE_COLLECTING: "collecting",
    pb.TRAINING_STATE_LEARNING: "learning",
    pb.TRAINING_STATE_FINISHED: "finished",
}
WORKER_STATES = {
    pb.WORKER_STATE_IDLE: "idle",
    pb.WORKER_STATE_COLLECTING: "collecting",
    pb.WORKER_STATE_SUBMITTED: "submitted",
}


@dataclass
class Registration:
    worker_id: str
    config: str  # JSON
    num_envs: int
    seed: int
    horizon: int
    rollout_deadline_s: float
    idle_timeout_s: float
    policy_version: int


@dataclass
class PolicyAnswer:
    action: Action
    version: int
    weights: bytes  # empty: the worker holds this version already
    task_id: str
    deadline_s: float


def chunks(header: pb.RolloutHeader, payload: bytes) -> Iterator[pb.RolloutChunk]:
    yield pb.RolloutChunk(header=header)
    view = memoryview(payload)
    for start in range(0, len(payload), CHUNK_BYTES):
        yield pb.RolloutChunk(data=bytes(view[start : start + CHUNK_BYTES]))


def status_dict(resp: pb.GetStatusResponse) -> dict:
    """A GetStatusResponse as plain Python values (for ``--json`` and tests)."""
    return {
        "run_name": resp.run_name,
        "state": STATES.get(resp.state, "unspecified"),
        "iteration": resp.iteration,
        "target_iterations": resp.target_iterations,
        "policy_version": resp.policy_version,
        "samples": resp.samples,
        "samples_per_s": resp.samples_per_s,
        "mean_samples_per_s": resp.mean_samples_per_s,
        "wall_s": resp.wall_s,
        "metrics": dict(resp.metrics),
        "workers": [
            {
                "worker_id": w.worker_id,
                "name": w.name,
                "state": WORKER_STATES.get(w.state, "unspecified"),
                "num_envs": w.num_envs,
                "policy_version": w.policy_version,
                "rollouts_accepted": w.rollouts_accepted,
                "rollouts_discarded": w.rollouts_discarded,
                "rollouts_rejected": w.rollouts_rejected,
                "samples": w.samples,
                "joined_s_ago": w.joined_s_ago,
                "last_seen_s_ago": w.last_seen_s_ago,
                "deadline_in_s": w.deadline_in_s,
            }
            for w in resp.workers
        ],
        "rollouts_accepted_total": resp.rollouts_accepted_total,
        "rollouts_discarded_total": resp.rollouts_discarded_total,
        "rollouts_rejected_total": resp.rollouts_rejected_total,
        "workers_joined_total": resp.workers_joined_total,
        "workers_dropped_total": resp.workers_dropped_total,
        "max_staleness": resp.max_staleness,
        "checkpoint_path": resp.checkpoint_path,
        "redis_key": resp.redis_key,
        "events": list(resp.events),
    }


class TrainerClient(BlockingClient):
    def __init__(
        self,
        target: str,
        timeout_s: float = DEFAULT_DEADLINE_S,
        submit_timeout_s: float = 120.0,
    ):
        channel = grpc.insecure_channel(target, options=channel_options())
        super().__init__(target, channel, timeout_s, ERRORS)
        self.submit_timeout_s = submit_timeout_s
        self._stub = pb_grpc.TrainerServiceStub(channel)

    def register(self, name: str, num_envs: int = 0) -> Registration:
        r = self._call(
            self._stub.RegisterWorker, pb.RegisterWorkerRequest(name=name, num_envs=num_envs)
        )
        return Registration(
            worker_id=r.worker_id,
            config=r.config_json,
            num_envs=r.num_envs,
            seed=r.seed,
            horizon=r.horizon,
            rollout_deadline_s=r.rollout_deadline_s,
            idle_timeout_s=r.idle_timeout_s,
            policy_version=r.policy_version,
        )

    def get_policy(self, worker_id: str, have_version: int, wait_s: float = 5.0) -> PolicyAnswer:
        r = self._call(
            self._stub.GetPolicy,
            pb.GetPolicyRequest(worker_id=worker_id, have_version=have_version, wait_s=wait_s),
            timeout_s=wait_s + self.timeout_s,
        )
        return PolicyAnswer(
            action=ACTIONS.get(r.action, Action.WAIT),
            version=r.policy_version,
            weights=r.weights_safetensors,
            task_id=r.task_id,
            deadline_s=r.deadline_s,
        )

    def submit(
        self, worker_id: str, task_id: str, version: int, payload: bytes, collect_s: float = 0.0
    ) -> tuple[Verdict, int, str]:
        header = pb.RolloutHeader(
            worker_id=worker_id,
            task_id=task_id,
            policy_version=version,
            payload_bytes=len(payload),
            collect_s=collect_s,
        )
        try:
            r = self._stub.SubmitRollout(chunks(header, payload), timeout=self.submit_timeout_s)
        except grpc.RpcError as err:
            raise self.errors.translate(err) from None
        return VERDICTS.get(r.verdict, Verdict.UNEXPECTED), r.policy_version, r.detail

    def leave(self, worker_id: str) -> None:
        self._call(self._stub.LeaveWorker, pb.LeaveWorkerRequest(worker_id=worker_id))

    def status(self) -> dict:
        return status_dict(self._call(self._stub.GetStatus, pb.GetStatusRequest()))
