"""One Drive stream with a goal queue: ``send`` goals at any time, iterate the responses."""

from __future__ import annotations

import asyncio
import itertools

from racon.api.controller_client import ControllerClient, goal_request
from racon.api.v1 import controller_pb2 as pb


class DriveStream:
    """A character on the controller: goals go up a queue, responses come back.

    ``send(**kw)`` takes the keywords of ``goal_request`` (``database``, ``direction_rad``,
    ``speed_mps``, ``stick``, ``impulse_mps``) and numbers each goal (``goal_id``).
    """

    def __init__(self, client: ControllerClient, **first_goal) -> None:
        self._queue: asyncio.Queue = asyncio.Queue()
        self._ids = itertools.count(1)
        self.last_goal_id = 0
        self.send(**first_goal)
        self.call = client.drive(self._requests())

    async def _requests(self):
        while True:
            item = await self._queue.get()
            if item is None:
                return
            yield item

    def send(self, **goal) -> int:
        goal_id = next(self._ids)
        self._queue.put_nowait(goal_request(goal_id=goal_id, **goal))
        self.last_goal_id = goal_id
        return goal_id

    def __aiter__(self):
        return self.call.__aiter__()

    def close(self) -> None:
        """Leave: the goal stream ends and the call is cancelled (the slot is freed)."""
        self._queue.put_nowait(None)
        self.call.cancel()


def is_frame(resp: pb.DriveResponse) -> bool:
    return resp.WhichOneof("event") == "frame"
