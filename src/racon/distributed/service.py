"""The racon.v1.TrainerService servicer: decode, call the TrainerHub, encode.

No training logic lives here. Library errors become status codes with the error class in the
trailing metadata key ``racon-error``: UnknownWorker → NOT_FOUND, BadRollout and BadRequest
→ INVALID_ARGUMENT, TrainerFull and oversized uploads → RESOURCE_EXHAUSTED.
"""

from __future__ import annotations

import grpc

from racon.api.v1 import trainer_pb2 as pb
from racon.api.v1 import trainer_pb2_grpc as pb_grpc
from racon.distributed.coordinator import Action, Verdict
from racon.distributed.errors import BadRequest, BadRollout, TrainerFull, UnknownWorker
from racon.distributed.server import TrainerHub
from racon.runtime.grpc_errors import error_metadata

_CODES = {
    UnknownWorker: grpc.StatusCode.NOT_FOUND,
    BadRollout: grpc.StatusCode.INVALID_ARGUMENT,
    BadRequest: grpc.StatusCode.INVALID_ARGUMENT,
    TrainerFull: grpc.StatusCode.RESOURCE_EXHAUSTED,
}
_LIBRARY_ERRORS = tuple(_CODES)
_ACTIONS = {
    Action.COLLECT: pb.POLICY_ACTION_COLLECT,
    Action.WAIT: pb.POLICY_ACTION_WAIT,
    Action.STOP: pb.POLICY_ACTION_STOP,
}
_VERDICTS = {
    Verdict.ACCEPTED: pb.ROLLOUT_VERDICT_ACCEPTED,
    Verdict.STALE: pb.ROLLOUT_VERDICT_STALE,
    Verdict.UNEXPECTED: pb.ROLLOUT_VERDICT_UNEXPECTED,
}
_STATES = {
    "collecting": pb.TRAINING_STATE_COLLECTING,
    "learning": pb.TRAINING_STATE_LEARNING,
    "finished": pb.TRAINING_STATE_FINISHED,
}
_WORKER_STATES = {
    "idle": pb.WORKER_STATE_IDLE,
    "collecting": pb.WORKER_STATE_COLLECTING,
    "submitted": pb.WORKER_STATE_SUBMITTED,
}


async def _abort(context, exc: Exception, code: grpc.StatusCode | None = None):
    await context.abort(code or _CODES[type(exc)], str(exc), trailing_metadata=error_metadata(exc))


class TrainerService(pb_grpc.TrainerServiceServicer):
    def __init__(self, hub: TrainerHub):
        self.hub = hub

    async def RegisterWorker(self, request: pb.RegisterWorkerRequest, context):
        try:
            j = self.hub.register(request.name, request.num_envs)
        except _LIBRARY_ERRORS as exc:
            await _abort(context, exc)
        return pb.RegisterWorkerResponse(
            worker_id=j.worker.id,
            config_json=j.config_json,
            num_envs=j.worker.num_envs,
            seed=j.worker.seed,
            horizon=j.horizon,
            rollout_deadline_s=j.rollout_deadline_s,
            idle_timeout_s=j.idle_timeout_s,
            policy_version=j.policy_version,
        )

    async def GetPolicy(self, request: pb.GetPolicyRequest, context):
        try:
            answer, blob = await self.hub.next_task(
                request.worker_id, request.have_version, request.wait_s
            )
        except _LIBRARY_ERRORS as exc:
            await _abort(context, exc)
        out = pb.GetPolicyResponse(action=_ACTIONS[answer.action])
        if answer.task is not None:
            out.policy_version = answer.task.version
            out.task_id = answer.task.id
            out.weights_safetensors = blob
            out.deadline_s = max(answer.task.deadline - self.hub.clock(), 0.0)
        else:
            out.policy_version = self.hub.coord.version
        return out

    async def SubmitRollout(self, request_iterator, context):
        header = None
        parts: list[bytes] = []
        size = 0
        async for chunk in request_iterator:
            if chunk.HasField("header"):
                if header is not None:
                    await _abort(context, BadRollout("a second header chunk"))
                header = chunk.header
                try:
                    self.hub.coord.worker(header.worker_id, self.hub.clock())
                except UnknownWorker as exc:
                    await _abort(context, exc)
                continue
            if header is None:
                await _abort(context, BadRollout("the first chunk must be the header"))
            size += len(chunk.data)
            if size > header.payload_bytes or size > self.hub.settings.max_rollout_bytes:
                await _abort(
                    context,
                    BadRollout(f"payload larger than announced ({header.payload_bytes} bytes) "
                               f"or than the trainer accepts"),
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                )  # fmt: skip
            parts.append(chunk.data)
        if header is None:
            await _abort(context, BadRollout("no header chunk"))
        if size != header.payload_bytes:
            await _abort(
                context, BadRollout(f"{size} payload bytes, {header.payload_bytes} announced")
            )
        try:
            verdict = await self.hub.submit(
                header.worker_id,
                header.task_id,
                header.policy_version,
                b"".join(parts),
                header.collect_s,
            )
        except _LIBRARY_ERRORS as exc:
            await _abort(context, exc)
        return pb.SubmitRolloutResponse(
            verdict=_VERDICTS[verdict],
            policy_version=self.hub.coord.version,
            detail=verdict.value,
        )

    async def LeaveWorker(self, request: pb.LeaveWorkerRequest, context):
        try:
            self.hub.leave(request.worker_id)
        except _LIBRARY_ERRORS as exc:
            await _abort(context, exc)
        return pb.LeaveWorkerResponse()

    async def GetStatus(self, request, context) -> pb.GetStatusResponse:
        s = self.hub.status()
        workers = [
            pb.WorkerStatus(**{**w, "state": _WORKER_STATES[w["state"]]}) for w in s.pop("workers")
        ]
        return pb.GetStatusResponse(**{**s, "state": _STATES[s["state"]]}, workers=workers)
