"""The controller service on loopback: real gRPC servers on ephemeral ports, real streams."""

from __future__ import annotations

import asyncio
import gc
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from racon.api import generate
from racon.api.controller_client import ControllerClient, goal_request, wait_healthy
from racon.api.controller_server import ThreadedController
from racon.api.v1 import controller_pb2 as pb
from racon.runtime.ports import free_port
from racon.serving.settings import ControllerSettings

DBS = ["cartwheel", "zombie"]  # the small committed databases: quick to load


def _settings(**kw) -> ControllerSettings:
    base = dict(port=0, metrics_port=None, slots=6, threads=1, databases=DBS, checkpoint_poll_s=0)
    return ControllerSettings(**{**base, **kw})


# Every test of a running server runs against both ways of stepping the characters: in the
# serving process, and in a simulation process of their own (RACON_CONTROLLER_SIM_PROCESS).
MODES = pytest.mark.parametrize("sim_process", [False, True], ids=["in-process", "sim-process"])


@pytest.fixture(scope="module", params=[False, True], ids=["in-process", "sim-process"])
def server(request):
    with ThreadedController(_settings(sim_process=request.param)) as proc:
        yield proc


def _untrained_checkpoint(run_dir: Path, *overrides: str) -> Path:
    """A tiny real checkpoint: the trainer of configs/train/smoke.yaml, saved untrained."""
    from racon.rl.train import Trainer, load_train_config

    cfg = load_train_config(
        "configs/train/smoke.yaml",
        [
            "env.num_envs=2",
            "env.databases=[cartwheel]",
            "env.database_probs=[1.0]",
            "torch_threads=1",
            *overrides,
        ],
    )
    trainer = Trainer(cfg, run_dir)
    path = trainer.save()
    trainer.env.close()
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return _untrained_checkpoint(tmp_path_factory.mktemp("run"))


class Stream:
    """One Drive stream: send goals with ``send``, read frames and errors with ``next``."""

    def __init__(self, client: ControllerClient, first: pb.DriveRequest) -> None:
        self.queue: asyncio.Queue = asyncio.Queue()
        self.queue.put_nowait(first)
        self.call = client.drive(self._requests())
        self._it = self.call.__aiter__()

    async def _requests(self):
        while True:
            item = await self.queue.get()
            if item is None:
                return
            yield item

    def send(self, **kw) -> None:
        self.queue.put_nowait(goal_request(**kw))

    async def next(self, timeout: float = 5.0) -> pb.DriveResponse:
        return await asyncio.wait_for(self._it.__anext__(), timeout)

    async def frames(self, n: int) -> list[pb.CharacterFrame]:
        out = []
        while len(out) < n:
            r = await self.next()
            if r.HasField("frame"):
                out.append(r.frame)
        return out

    def close(self) -> None:
        self.call.cancel()


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 60))


async def no_sessions_left(proc, timeout_s: float = 10.0) -> None:
    """Until the shared server has no session and has freed their slots: streams an earlier
    test cancelled end once the server sees them end, and their slots are freed at the step
    after that (``Controller.close``), either of which a fast test can overtake."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    async with ControllerClient(target(proc)) as client:
        while (status := await client.status()).sessions:
            assert loop.time() < deadline, "sessions were not released"
            await asyncio.sleep(0.02)
        # The step in progress may have admitted its sessions before they closed: wait for
        # one that started after.
        while (await client.status()).tick < status.tick + 2:
            assert loop.time() < deadline, "the controller stopped stepping"
            await asyncio.sleep(0.02)


def target(proc) -> str:
    return f"127.0.0.1:{proc.port}"


# --- generated code --------------------------------------------------------------------------


def test_generated_controller_code_matches_the_proto():
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate.generate(Path(tmp) / "v1")
        for path in fresh:
            if path.name.startswith("controller_"):
                committed = (generate.TARGET / path.name).read_text()
                assert generate.comparable(committed) == generate.comparable(path.read_text()), (
                    f"{path.name} is stale: run `make proto`"
                )


def test_controller_proto_follows_the_conventions():
    assert pb.DESCRIPTOR.package == "racon.v1"
    fields = [f for m in pb.DESCRIPTOR.message_types_by_name.values() for f in m.fields]
    assert fields and all(f.name == f.name.lower() for f in fields)
    for enum in pb.DESCRIPTOR.enum_types_by_name.values():
        assert enum.values[0].name.endswith("_UNSPECIFIED") and enum.values[0].number == 0


# --- streams ---------------------------------------------------------------------------------


@pytest.mark.e2e
def test_health_reflection_and_status(server):
    async def main():
        async with grpc.aio.insecure_channel(target(server)) as ch:
            health = health_pb2_grpc.HealthStub(ch)
            resp = await health.Check(
                health_pb2.HealthCheckRequest(service="racon.v1.ControllerService"), timeout=5
            )
            assert resp.status == health_pb2.HealthCheckResponse.SERVING
        async with ControllerClient(target(server)) as client:
            status = await client.status()
            assert status.mode == pb.CONTROL_MODE_KINEMATIC and status.policy_version == "kinematic"
            assert list(status.databases) == DBS and len(status.joint_names) == 28
            assert status.retriever == "in-process" and status.control_hz == 30

    run(main())
    from grpc_reflection.v1alpha.proto_reflection_descriptor_database import (
        ProtoReflectionDescriptorDatabase,
    )

    with grpc.insecure_channel(target(server)) as ch:
        services = ProtoReflectionDescriptorDatabase(ch).get_services()
    assert "racon.v1.ControllerService" in services and "grpc.health.v1.Health" in services


@pytest.mark.e2e
def test_goal_echo_concurrent_streams_and_kinematic_mode(server):
    async def main():
        async with ControllerClient(target(server)) as client:
            streams = [
                Stream(
                    client,
                    goal_request(database=DBS[k % 2], direction_rad=k, speed_mps=1.0, goal_id=1),
                )
                for k in range(3)
            ]
            try:
                firsts = [await s.frames(3) for s in streams]
                assert len({f[-1].session_id for f in firsts}) == 3
                for frames in firsts:
                    for f in frames:
                        assert (
                            f.mode == pb.CONTROL_MODE_KINEMATIC and f.policy_version == "kinematic"
                        )
                        # Kinematic: the character is the stitched reference.
                        assert list(f.root_position_m) == pytest.approx(
                            list(f.reference.root_position_m)
                        )
                        assert len(f.joint_angles_rad) == 28 and len(f.body_positions_m) == 45
                streams[0].send(direction_rad=2.0, speed_mps=1.5, goal_id=2)
                # The goal echo changes in the next frame computed after it arrived (a frame
                # already being computed when it arrived may still show the old one).
                echo = [f.goal.goal_id for f in await streams[0].frames(3)]
                assert 2 in echo[:2] and echo[-1] == 2
                f = (await streams[0].frames(1))[0]
                assert f.goal.direction_rad == pytest.approx(
                    2.0
                ) and f.goal.speed_mps == pytest.approx(1.5)
                for s in streams[1:]:
                    assert all(f.goal.goal_id == 1 for f in await s.frames(3))
                # The shared clock: ticks advance by one frame at a time.
                ticks = [f.tick for f in await streams[1].frames(5)]
                assert ticks == list(range(ticks[0], ticks[0] + 5))
            finally:
                for s in streams:
                    s.close()

    run(main())
    # Streaming allocates: the youngest generation was collected, and the clock timed it.
    collections = server.metrics.registry.get_sample_value(
        "racon_controller_gc_pause_seconds_count", {"generation": "0"}
    )
    assert collections > 0


def test_gc_freeze_freezes_what_start_up_left_alive():
    gc.unfreeze()  # what the servers of earlier tests froze
    try:
        with ThreadedController(_settings(gc_freeze=False)):
            assert gc.get_freeze_count() == 0
        with ThreadedController(_settings(gc_freeze=True)) as proc:
            assert gc.get_freeze_count() > 10_000  # torch, MuJoCo, gRPC, the databases
            assert proc.controller.mode == "kinematic"
    finally:
        gc.unfreeze()


def test_one_client_spreads_its_streams_over_several_controllers(server):
    """A target naming two controllers: new streams alternate between them (round robin over
    the replicas that report SERVING), as a viewer behind a scaled controller needs."""

    async def main():
        with ThreadedController(_settings()) as other:
            both = f"{target(server)},{target(other)}"
            async with ControllerClient(both) as client:
                # The first call connects the channel to every replica; round robin then
                # takes each replica once its health watch says SERVING.
                await client.status()
                await asyncio.sleep(1.0)
                streams = [Stream(client, goal_request(database=DBS[0])) for _ in range(4)]
                try:
                    for s in streams:
                        await s.frames(1)
                    counts = []
                    for proc in (server, other):
                        async with ControllerClient(target(proc)) as one:
                            counts.append((await one.status()).sessions)
                    assert counts == [2, 2]
                finally:
                    for s in streams:
                        s.close()

    run(main())


@pytest.mark.e2e
def test_database_switch_shows_at_the_next_retrieval(server):
    async def main():
        async with ControllerClient(target(server)) as client:
            s = Stream(client, goal_request(database="zombie", direction_rad=0.0, speed_mps=1.0))
            try:
                f = (await s.frames(1))[0]
                assert f.reference.database == "zombie"
                s.send(database="cartwheel")
                seen = []
                for f in await s.frames(30):
                    seen.append(f)
                    if f.goal.database == "cartwheel" and f.retrieved:
                        break
                switched = [f for f in seen if f.goal.database == "cartwheel"]
                assert switched and switched[-1].retrieved
                assert all(f.reference.database == "zombie" for f in switched[:-1])
                assert switched[-1].reference.database == "cartwheel"
            finally:
                s.close()

    run(main())


@pytest.mark.e2e
def test_a_database_stored_at_run_time_reaches_the_simulation_process(tmp_path):
    from racon.database import registry
    from racon.retrieval.store import FileStore

    store = FileStore(tmp_path / "store")
    settings = _settings(
        databases=["cartwheel"],
        slots=2,
        sim_process=True,
        store_dir=tmp_path / "store",
        registry_poll_s=0.2,
    )
    with ThreadedController(settings) as proc:

        async def main():
            async with ControllerClient(target(proc)) as client:
                s = Stream(client, goal_request(database="cartwheel", speed_mps=1.0, goal_id=1))
                try:
                    await s.frames(1)
                    s.send(database="zombie-late", speed_mps=1.0, goal_id=2)
                    while not (r := await s.next()).HasField("error"):
                        pass
                    assert r.error.kind == pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE
                    assert r.error.goal_id == 2
                    # Followed by the simulation process; the serving one learns the name
                    # from the next step's answer and accepts goals naming it.
                    await asyncio.to_thread(store.put, "zombie-late", registry.load("zombie"))
                    for _ in range(100):
                        if "zombie-late" in (await client.status()).databases:
                            break
                        await asyncio.sleep(0.1)
                    s.send(database="zombie-late", speed_mps=1.0, goal_id=3)
                    for _ in range(90):
                        r = await s.next()
                        assert not r.HasField("error"), r.error.message
                        if r.frame.reference.database == "zombie-late":
                            break
                    assert r.frame.goal.goal_id == 3 and r.frame.retrieved
                finally:
                    s.close()

        run(main())
    store.close()


@pytest.mark.e2e
def test_bad_goals_fail_only_their_own_stream(server):
    async def main():
        async with ControllerClient(target(server)) as client:
            good = Stream(client, goal_request(database="zombie", direction_rad=0.0, speed_mps=1.0))
            later_bad = Stream(
                client, goal_request(database="zombie", direction_rad=1.0, speed_mps=1.0, goal_id=1)
            )
            try:
                await good.frames(2)
                await later_bad.frames(2)
                for k, first in enumerate(
                    [
                        goal_request(database="zombie", direction_rad=math.nan, speed_mps=1.0),
                        goal_request(database="zombie", direction_rad=0.0, speed_mps=math.inf),
                        goal_request(database="zombie", direction_rad=0.0, speed_mps=99.0),
                        goal_request(database="ballet", direction_rad=0.0, speed_mps=1.0),
                    ]
                ):
                    bad = Stream(client, first)
                    with pytest.raises(grpc.aio.AioRpcError) as err:
                        await bad.frames(1)
                    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, k
                # A bad goal on a running stream: an error event, the stream and its goal go on.
                later_bad.send(direction_rad=0.0, speed_mps=math.nan, goal_id=2)
                later_bad.send(database="ballet", goal_id=3)
                later_bad.send(impulse_mps=(math.inf, 0.0, 0.0), goal_id=4)
                errors, frames = [], []
                while len(errors) < 3:
                    r = await later_bad.next()
                    (errors.append(r.error) if r.HasField("error") else frames.append(r.frame))
                assert [e.goal_id for e in errors] == [2, 3, 4]
                assert errors[1].kind == pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE
                assert errors[0].kind == pb.DRIVE_ERROR_KIND_INVALID_GOAL
                after = await later_bad.frames(3)
                assert all(
                    f.goal.goal_id == 1 and f.goal.direction_rad == pytest.approx(1.0)
                    for f in after
                )
                assert all(math.isfinite(v) for f in after for v in f.root_position_m)
                assert len(await good.frames(5)) == 5
            finally:
                good.close()
                later_bad.close()
            status = await client.status()
            assert status.mode == pb.CONTROL_MODE_KINEMATIC

    run(main())


@pytest.mark.e2e
def test_full_controller_is_resource_exhausted_not_queued(server):
    async def main():
        await no_sessions_left(server)
        async with ControllerClient(target(server)) as client:
            streams = [Stream(client, goal_request(database="zombie")) for _ in range(6)]
            try:
                for s in streams:
                    await s.frames(1)
                extra = Stream(client, goal_request(database="zombie"))
                with pytest.raises(grpc.aio.AioRpcError) as err:
                    await extra.frames(1)
                assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            finally:
                for s in streams:
                    s.close()

    run(main())


# --- policies --------------------------------------------------------------------------------


@pytest.mark.e2e
@MODES
def test_checkpoint_switches_to_physics_and_a_broken_one_keeps_it(
    checkpoint, tmp_path, sim_process
):
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00not json")
    settings = _settings(databases=["cartwheel"], slots=2, sim_process=sim_process)
    with ThreadedController(settings) as proc:

        async def main():
            async with ControllerClient(target(proc)) as client:
                s = Stream(
                    client, goal_request(database="cartwheel", direction_rad=0.0, speed_mps=1.0)
                )
                try:
                    assert (await s.frames(1))[0].mode == pb.CONTROL_MODE_KINEMATIC
                    loaded = await client.load_policy(str(checkpoint))
                    assert loaded.mode == pb.CONTROL_MODE_PHYSICS and loaded.policy_generation == 1
                    assert loaded.policy_version.startswith("smoke@0:")
                    frames = await s.frames(40)  # the same stream goes on, now under physics
                    assert frames[-1].mode == pb.CONTROL_MODE_PHYSICS
                    assert frames[-1].policy_version == loaded.policy_version
                    assert frames[0].session_id == frames[-1].session_id
                    for bad, code in (
                        (broken, grpc.StatusCode.FAILED_PRECONDITION),
                        (tmp_path / "missing.safetensors", grpc.StatusCode.NOT_FOUND),
                    ):
                        with pytest.raises(grpc.aio.AioRpcError) as err:
                            await client.load_policy(str(bad))
                        assert err.value.code() == code
                    status = await client.status()
                    assert (
                        status.policy_version == loaded.policy_version
                        and status.policy_generation == 1
                    )
                    assert (
                        status.mode == pb.CONTROL_MODE_PHYSICS
                        and "missing.safetensors" in status.last_policy_error
                    )
                    f = (await s.frames(2))[-1]
                    assert (
                        f.mode == pb.CONTROL_MODE_PHYSICS
                        and f.policy_version == loaded.policy_version
                    )
                    assert all(math.isfinite(v) for v in f.joint_angles_rad)
                finally:
                    s.close()

        run(main())


@pytest.mark.e2e
def test_a_policy_with_a_reference_preview_is_served_and_swapped_both_ways(checkpoint, tmp_path):
    """A preview widens the control observation: the controller takes the width and the
    preview from the checkpoint, and a plain policy after it gets the plain observation."""
    preview = _untrained_checkpoint(tmp_path, "env.reference_preview_frames=[5,10]")
    settings = _settings(databases=["cartwheel"], slots=2, sim_process=True)
    with ThreadedController(settings) as proc:

        async def main():
            async with ControllerClient(target(proc)) as client:
                s = Stream(
                    client, goal_request(database="cartwheel", direction_rad=0.0, speed_mps=1.0)
                )
                try:
                    for path in (preview, checkpoint, preview):
                        loaded = await client.load_policy(str(path))
                        assert loaded.mode == pb.CONTROL_MODE_PHYSICS
                        frames = await s.frames(20)
                        assert frames[-1].policy_version == loaded.policy_version
                        assert all(math.isfinite(v) for v in frames[-1].joint_angles_rad)
                    assert (await client.status()).last_policy_error == ""
                finally:
                    s.close()

        run(main())


@pytest.mark.e2e
@MODES
def test_pushes_reach_the_character_from_the_first_goal_and_mid_stream(checkpoint, sim_process):
    # An upward push of 3 m/s throws the pelvis up by 0.27-0.37 m within ten frames, where
    # the calm zombie walk rises by less than 0.01 m. Heights over ten frames, not the
    # velocity of the frame after the push: a loaded machine may send a later frame in its
    # place (a slow client gets the latest), and the velocity decays within frames.
    up = (0.0, 0.0, 3.0)

    def rise(frames) -> float:
        heights = [f.root_position_m[2] for f in frames]
        return max(heights) - heights[0]

    settings = _settings(databases=["zombie"], slots=2, sim_process=sim_process)
    with ThreadedController(settings) as proc:

        async def main():
            async with ControllerClient(target(proc)) as client:
                await client.load_policy(str(checkpoint))  # pushes act in physics mode only
                plain = Stream(
                    client, goal_request(database="zombie", direction_rad=0.0, speed_mps=1.0)
                )
                # Opened with a push: in sim-process mode the push travels with the open, before
                # the session exists in the simulation process.
                pushed = Stream(
                    client,
                    goal_request(
                        database="zombie", direction_rad=0.0, speed_mps=1.0, impulse_mps=up
                    ),
                )
                try:
                    calm = await plain.frames(10)
                    assert calm[0].mode == pb.CONTROL_MODE_PHYSICS
                    first = await pushed.frames(10)
                    plain.send(direction_rad=0.0, speed_mps=1.0, impulse_mps=up, goal_id=2)
                    before = (await plain.frames(1))[0]
                    frame = (await plain.frames(1))[0]
                    while frame.goal.goal_id != 2:  # frames of before the push, in flight
                        before, frame = frame, (await plain.frames(1))[0]
                    mid = [before, frame, *await plain.frames(9)]
                    assert rise(calm) < 0.1
                    assert rise(first) > 0.15
                    assert rise(mid) > 0.15
                finally:
                    plain.close()
                    pushed.close()

        run(main())


@pytest.mark.e2e
@MODES
def test_a_watched_checkpoint_loads_once_and_again_when_replaced(checkpoint, tmp_path, sim_process):
    watched = tmp_path / "last.safetensors"
    shutil.copyfile(checkpoint, watched)
    settings = _settings(
        databases=["cartwheel"],
        slots=1,
        checkpoint=watched,
        checkpoint_poll_s=0.05,
        sim_process=sim_process,
    )
    with ThreadedController(settings) as proc:

        async def generation_after(seconds: float) -> int:
            await asyncio.sleep(seconds)
            async with ControllerClient(target(proc)) as client:
                return (await client.status()).policy_generation

        # Loaded at start; the watcher's polls since have not loaded the same file again.
        assert run(generation_after(0.5)) == 1
        # The trainer replaces the file atomically: the new one is loaded, once.
        fresh = tmp_path / "fresh.safetensors"
        shutil.copyfile(checkpoint, fresh)
        os.utime(fresh, ns=(watched.stat().st_mtime_ns + 10**9,) * 2)
        os.replace(fresh, watched)
        assert run(generation_after(0.8)) == 2


# --- shutdown --------------------------------------------------------------------------------


def _serve(port: int, sim_process: bool) -> subprocess.Popen:
    """A real ``racon controller serve`` process on ``port``, its log on a pipe."""
    env = {
        **os.environ,
        "RACON_CONTROLLER_PORT": str(port),
        "RACON_CONTROLLER_METRICS_PORT": "0",
        "RACON_CONTROLLER_DATABASES": "cartwheel",
        "RACON_CONTROLLER_SLOTS": "2",
        "RACON_CONTROLLER_THREADS": "1",
        "RACON_CONTROLLER_SIM_PROCESS": str(sim_process).lower(),
    }
    return subprocess.Popen(
        [sys.executable, "-c", "from racon.cli import app; app()", "controller", "serve"],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.e2e
@MODES
def test_sigterm_turns_not_serving_and_ends_streams_cleanly(tmp_path, sim_process):
    port = free_port()
    proc = _serve(port, sim_process)
    try:
        addr = f"127.0.0.1:{port}"

        async def main():
            assert await wait_healthy(addr, timeout_s=60)
            async with ControllerClient(addr) as client:
                s = Stream(
                    client, goal_request(database="cartwheel", speed_mps=1.0, direction_rad=0.0)
                )
                await s.frames(3)
                proc.send_signal(signal.SIGTERM)
                count = 0
                async for _ in s.call:  # ends without an error: the server closed it with OK
                    count += 1
                assert await s.call.code() == grpc.StatusCode.OK
                assert count < 30 * 5

        run(main())
        assert proc.wait(timeout=30) == 0
        log = proc.stderr.read()
        assert "NOT_SERVING" in log
        if sim_process:  # the simulation process ended with the server, none is left behind
            pid = int(re.search(r"simulation process (\d+) ready", log).group(1))
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_lost_simulation_process_turns_health_not_serving_and_refuses_new_streams():
    with ThreadedController(_settings(sim_process=True, slots=2)) as proc:
        os.kill(proc.controller._process.pid, signal.SIGKILL)

        async def main():
            async with grpc.aio.insecure_channel(target(proc)) as ch:
                health = health_pb2_grpc.HealthStub(ch)
                ask = health_pb2.HealthCheckRequest(service="racon.v1.ControllerService")
                for _ in range(100):
                    resp = await health.Check(ask, timeout=5)
                    if resp.status == health_pb2.HealthCheckResponse.NOT_SERVING:
                        break
                    await asyncio.sleep(0.05)
                assert resp.status == health_pb2.HealthCheckResponse.NOT_SERVING
            async with ControllerClient(target(proc)) as client:
                s = Stream(client, goal_request(database="cartwheel", speed_mps=1.0))
                with pytest.raises(grpc.aio.AioRpcError) as exc:
                    await s.frames(1)
                # The client's channel checks health itself, so the call may not even leave.
                assert exc.value.code() == grpc.StatusCode.UNAVAILABLE

        run(main())


@pytest.mark.e2e
def test_a_lost_simulation_process_ends_the_streams_and_the_server_with_an_error():
    """SIM_PROCESS: if the simulation process dies, running streams end with UNAVAILABLE
    naming the reason, and the server stops with exit code 1 for its supervisor to see."""
    port = free_port()
    proc = _serve(port, sim_process=True)
    try:
        addr = f"127.0.0.1:{port}"
        lines: list[str] = []

        def simulation_pid() -> int:
            for line in proc.stderr:  # logged before health turns SERVING
                lines.append(line)
                found = re.search(r"simulation process (\d+) ready", line)
                if found:
                    return int(found.group(1))
            raise AssertionError("no simulation process in the log: " + "".join(lines))

        pid = simulation_pid()

        async def main():
            assert await wait_healthy(addr, timeout_s=60)
            async with ControllerClient(addr) as client:
                s = Stream(client, goal_request(database="cartwheel", speed_mps=1.0))
                await s.frames(3)
                os.kill(pid, signal.SIGKILL)
                with pytest.raises(grpc.aio.AioRpcError) as exc:
                    async for _ in s.call:
                        pass
                assert exc.value.code() == grpc.StatusCode.UNAVAILABLE
                assert "simulation process ended" in exc.value.details()

        run(main())
        assert proc.wait(timeout=30) == 1
        log = "".join(lines) + proc.stderr.read()
        assert "stopping, exit code 1: the simulation process ended" in log
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.e2e
def test_drive_command_follows_a_scripted_course(server, tmp_path):
    from typer.testing import CliRunner

    from racon.cli import app

    course = tmp_path / "course.yaml"
    course.write_text(
        "- {at_s: 0, direction_deg: 0, speed_mps: 1.0, database: zombie}\n"
        "- {at_s: 0.5, direction_deg: 90, speed_mps: 1.0, database: cartwheel}\n"
    )
    args = ["drive", "--address", target(server), "--course", str(course), "--duration-s", "1.5"]
    run(no_sessions_left(server))
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output.strip().splitlines()[-1])
    assert summary["frames"] >= 30 and summary["mode"] == "kinematic" and summary["retrievals"] >= 1
