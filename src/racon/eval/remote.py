"""A goal course driven through a running controller service, one gRPC stream per episode.

The in-process evaluation (``racon.eval.run.run_course``) steps the environment itself. This
module measures what a game client gets instead: each episode is a ``Drive`` stream, the
course's goal for step ``t + 1`` is sent when the frame of step ``t`` arrives, and the
frames are turned into the same :class:`~racon.eval.run.Recording`, so one scoring function
serves both paths. Differences from the in-process run, all on the service's side:

- an episode starts where a session starts: on a random clip's first frame, facing the
  first goal (in process: a random frame of a random clip, facing anywhere);
- a frame holds the state after its step, so ``states[t]`` is one step later than in
  process; the fall step is the first frame marked ``respawned``;
- the course actually served is read back from each frame's goal echo, and the figures are
  measured against it (a goal that reached the controller one tick late counts as such);
- frames carry no velocity of the retrieved reference: ``reference`` is NaN, and the
  reference's velocity error comes out null.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np

from racon.api.controller_client import ControllerClient, goal_request
from racon.api.v1 import controller_pb2 as pb
from racon.env.observations import discriminator_state
from racon.eval.courses import Course
from racon.eval.run import Recording
from racon.motion.quat import tilt_from_upright_deg
from racon.sim.humanoid import ROOT_QPOS, layout


class RemoteEvalError(RuntimeError):
    """The service refused a goal, ended a stream early, or a client read too slowly."""


def _goal(course: Course, names: tuple[str, ...], t: int, e: int) -> pb.DriveRequest:
    return goal_request(
        database=names[course.database[t, e]],
        direction_rad=float(course.direction[t, e]),
        speed_mps=float(course.speed[t, e]),
        goal_id=t + 1,
    )


async def _episode(
    client: ControllerClient,
    course: Course,
    names: tuple[str, ...],
    e: int,
    on_frame: Callable[[int], None] | None,
) -> list[pb.CharacterFrame]:
    """The frames of episode ``e``, one per course step; the next goal is sent per frame."""
    steps = course.speed.shape[0]
    queue: asyncio.Queue = asyncio.Queue()
    queue.put_nowait(_goal(course, names, 0, e))

    async def requests():
        while True:
            yield await queue.get()

    call = client.drive(requests())
    frames: list[pb.CharacterFrame] = []
    try:
        async for resp in call:
            if resp.HasField("error"):
                raise RemoteEvalError(f"episode {e}: goal refused: {resp.error.message}")
            frame = resp.frame
            if frame.frames_dropped:
                raise RemoteEvalError(
                    f"episode {e}: the client read too slowly and {frame.frames_dropped} "
                    "frames were dropped; evaluate fewer episodes or on an idle machine"
                )
            frames.append(frame)
            if on_frame is not None:
                on_frame(len(frames))
            if len(frames) == steps:
                break
            queue.put_nowait(_goal(course, names, len(frames), e))
    finally:
        call.cancel()
    if len(frames) < steps:
        raise RemoteEvalError(f"episode {e}: the stream ended after {len(frames)}/{steps} frames")
    return frames


async def drive_course(
    target: str,
    course: Course,
    names: tuple[str, ...],
    progress: Callable[[int, int], None] | None = None,
) -> list[list[pb.CharacterFrame]]:
    """Every episode of ``course`` as its own stream to the controller at ``target``, all at
    once; ``progress(done, total)`` follows the first episode, every simulated second."""
    steps = course.speed.shape[0]

    def on_first(n: int) -> None:
        if progress is not None and n % 30 == 0:
            progress(n, steps)

    async with ControllerClient(target) as client:
        tasks = [
            _episode(client, course, names, e, on_first if e == 0 else None)
            for e in range(course.speed.shape[1])
        ]
        return list(await asyncio.gather(*tasks))


def recording(
    episodes: list[list[pb.CharacterFrame]], names: tuple[str, ...], name: str
) -> tuple[Recording, Course]:
    """The streamed frames as a Recording, and the course the goal echoes say was served."""
    steps, count = len(episodes[0]), len(episodes)
    nb = layout().num_bodies
    qpos = np.zeros((steps, count, 35))
    qvel = np.zeros((steps, count, 34))
    body = np.zeros((steps, count, nb, 3))
    ref_qpos = np.zeros((steps, count, 35))
    respawned = np.zeros((steps, count), dtype=bool)
    direction = np.zeros((steps, count))
    speed = np.zeros((steps, count))
    database = np.zeros((steps, count), dtype=np.int64)
    for e, frames in enumerate(episodes):
        for t, f in enumerate(frames):
            qpos[t, e, :3] = f.root_position_m
            qpos[t, e, 3:ROOT_QPOS] = f.root_orientation_wxyz
            qpos[t, e, ROOT_QPOS:] = f.joint_angles_rad
            qvel[t, e, :3] = f.root_velocity_mps
            qvel[t, e, 3:6] = f.root_angular_velocity_radps
            body[t, e] = np.reshape(f.body_positions_m, (nb, 3))
            r = f.reference
            ref_qpos[t, e, :3] = r.root_position_m
            ref_qpos[t, e, 3:ROOT_QPOS] = r.root_orientation_wxyz
            ref_qpos[t, e, ROOT_QPOS:] = r.joint_angles_rad
            respawned[t, e] = f.respawned
            direction[t, e] = f.goal.direction_rad
            speed[t, e] = f.goal.speed_mps
            database[t, e] = names.index(f.goal.database)
    fell = respawned.any(axis=0)
    fell_at = np.where(fell, respawned.argmax(axis=0), -1)
    alive = np.arange(steps)[:, None] < np.where(fell, fell_at, steps)[None, :]
    flat = lambda x: x.reshape(steps * count, *x.shape[2:])  # noqa: E731
    states = discriminator_state(flat(qpos), flat(qvel), flat(body)).reshape(steps, count, -1)
    commanded = np.stack([speed * np.cos(direction), speed * np.sin(direction)], axis=-1)
    rec = Recording(
        commanded=commanded,
        actual=qvel[:, :, :2].copy(),
        reference=np.full((steps, count, 2), np.nan),
        states=states.astype(np.float32),
        tilt_deg=tilt_from_upright_deg(qpos[..., 3:ROOT_QPOS]),
        qpos=qpos.astype(np.float32),
        ref_qpos=ref_qpos.astype(np.float32),
        alive=alive,
        fell_at=fell_at,
        lengths=np.where(fell, fell_at + 1, steps),
    )
    return rec, Course(name, direction, speed, database)
