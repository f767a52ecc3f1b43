"""The racon.v1.ControllerService servicer: decode, call the hub, encode. No logic here.

Status codes: a bad first goal is INVALID_ARGUMENT, a full controller RESOURCE_EXHAUSTED,
a stopping one UNAVAILABLE; a checkpoint that is missing is NOT_FOUND and one that cannot
be loaded FAILED_PRECONDITION (the serving policy stays).
"""

from __future__ import annotations

import grpc

from racon.api import controller_convert as convert
from racon.api.v1 import controller_pb2 as pb
from racon.api.v1 import controller_pb2_grpc as pb_grpc
from racon.serving.controller import NoFreeSlot, ShuttingDown
from racon.serving.goals import GoalError
from racon.serving.hub import ControllerHub


class ControllerService(pb_grpc.ControllerServiceServicer):
    def __init__(self, hub: ControllerHub, retriever_description: str) -> None:
        self.hub = hub
        self.retriever_description = retriever_description

    async def Drive(self, request_iterator, context):
        goals = (convert.goal_from_proto(r.goal) async for r in request_iterator)
        try:
            async for event in self.hub.drive(goals):
                yield convert.event_to_proto(event)
        except GoalError as exc:
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))
        except NoFreeSlot as exc:
            await context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, str(exc))
        except ShuttingDown as exc:
            await context.abort(grpc.StatusCode.UNAVAILABLE, str(exc))

    async def GetControllerStatus(self, request, context) -> pb.GetControllerStatusResponse:
        return convert.status_to_proto(self.hub.controller.status(), self.retriever_description)

    async def LoadPolicy(self, request: pb.LoadPolicyRequest, context) -> pb.LoadPolicyResponse:
        try:
            policy = await self.hub.load_policy(request.checkpoint_path)
        except FileNotFoundError as exc:
            await context.abort(grpc.StatusCode.NOT_FOUND, str(exc))
        except Exception as exc:
            await context.abort(grpc.StatusCode.FAILED_PRECONDITION, str(exc))
        return pb.LoadPolicyResponse(
            policy_version=policy.version,
            policy_generation=policy.generation,
            mode=convert.MODES[self.hub.controller.mode],
        )
