"""The controller following Redis while streams run: databases registered in the retriever's
store at run time, and policy versions the trainer publishes. Real Redis (the shared one at
127.0.0.1:6379, under a key prefix of this test, deleted afterwards), real gRPC and REST
servers on loopback, on ephemeral ports."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hashlib
import logging
import time
import uuid
from pathlib import Path

import grpc
import pytest
import torch

from racon.api.controller_client import ControllerClient, goal_request
from racon.api.controller_server import ThreadedController
from racon.api.rest_client import RestClient, zip_database
from racon.api.v1 import controller_pb2 as pb
from racon.database import features, registry
from racon.distributed.codec import encode_policy
from racon.distributed.learner import build_policies
from racon.distributed.publish import PolicyPublisher
from racon.env.observations import CONTROL_OBS_DIM, RETRIEVAL_OBS_DIM
from racon.retrieval.store import RedisStore, StoreError
from racon.rl.train import TrainConfig, config_to_dict
from racon.runtime.retriever_server import ThreadedRetriever
from racon.runtime.settings import RetrieverSettings
from racon.serving.settings import ControllerSettings

pytestmark = pytest.mark.e2e

REDIS = "redis://127.0.0.1:6379/0"
ZOMBIE = Path(__file__).resolve().parents[1] / "data" / "databases" / "zombie"


@pytest.fixture
def prefix():
    """A key prefix of this test on the shared Redis; every key under it is deleted after."""
    prefix = f"racon-test-{uuid.uuid4().hex[:10]}:"
    try:
        store = RedisStore(REDIS, prefix=prefix)
    except StoreError as exc:
        pytest.skip(f"no Redis: {exc}")
    try:
        yield prefix
    finally:
        store.purge()
        store.close()


def _settings(prefix: str, **kw) -> ControllerSettings:
    base = dict(
        port=0, metrics_port=None, slots=3, threads=1, databases=["cartwheel"],
        checkpoint_poll_s=0, redis_url=REDIS, redis_prefix=prefix, registry_poll_s=0.2,
    )  # fmt: skip
    return ControllerSettings(**{**base, **kw})


class Stream:
    """One Drive stream read in the background: every frame and error event is kept."""

    def __init__(self, client: ControllerClient, first: pb.DriveRequest) -> None:
        self.queue: asyncio.Queue = asyncio.Queue()
        self.queue.put_nowait(first)
        self.call = client.drive(self._requests())
        self.frames: list[pb.CharacterFrame] = []
        self.errors: list[pb.DriveError] = []
        self._changed = asyncio.Event()
        self.reader = asyncio.ensure_future(self._read())

    async def _requests(self):
        while True:
            yield await self.queue.get()

    async def _read(self) -> None:
        async for r in self.call:
            if r.HasField("error"):
                self.errors.append(r.error)
            else:
                self.frames.append(r.frame)
            self._changed.set()

    def send(self, **kw) -> None:
        self.queue.put_nowait(goal_request(**kw))

    async def until(self, predicate, what: str, timeout: float = 15.0):
        """Wait until ``predicate()`` is true (it returns what it found), the stream still up."""
        deadline = time.monotonic() + timeout
        while True:
            self._changed.clear()
            found = predicate()
            if found:
                return found
            if self.reader.done():
                self.reader.result()  # raises the stream's error
                raise AssertionError(f"the stream ended while waiting for {what}")
            left = deadline - time.monotonic()
            assert left > 0, f"timed out waiting for {what}"
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), left)

    def close(self) -> None:
        self.call.cancel()


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 90))


def target(proc) -> str:
    return f"127.0.0.1:{proc.port}"


async def _status_until(client: ControllerClient, predicate, what: str, timeout: float = 15.0):
    deadline = time.monotonic() + timeout
    while True:
        status = await client.status()
        if predicate(status):
            return status
        assert time.monotonic() < deadline, f"timed out waiting for {what}: {status}"
        await asyncio.sleep(0.05)


# --- databases ----------------------------------------------------------------------------------


def test_a_database_registered_at_run_time_reaches_running_and_new_streams(
    prefix, monkeypatch, caplog
):
    caplog.set_level(logging.INFO, logger="racon.serving.databases")
    retriever_settings = RetrieverSettings(
        grpc_port=0, http_port=0, redis_url=REDIS, redis_prefix=prefix, preload=["cartwheel"],
        poll_s=0.2,
    )  # fmt: skip
    with ThreadedRetriever(retriever_settings) as retriever:
        address = f"127.0.0.1:{retriever.grpc_port}"
        # In this process, whatever the default: the refusal below is read from the store
        # follower's log, which SIM_PROCESS would write in the simulation process.
        settings = _settings(prefix, retriever_address=address, sim_process=False)
        with ThreadedController(settings) as proc:

            async def main():
                async with ControllerClient(target(proc)) as client:
                    assert list((await client.status()).databases) == ["cartwheel"]
                    s = Stream(client, goal_request(database="cartwheel", speed_mps=1.0, goal_id=1))
                    try:
                        await s.until(lambda: s.frames, "a first frame")
                        s.send(database="zombie-live", goal_id=2)  # not registered yet
                        err = await s.until(lambda: s.errors, "the refusal")
                        assert err[0].kind == pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE
                        rest = RestClient(f"http://127.0.0.1:{retriever.http_port}")
                        reply = await asyncio.to_thread(
                            rest.register, "zombie-live", [("z.zip", zip_database(ZOMBIE))]
                        )
                        assert reply.status == 201, reply.body
                        await _status_until(
                            client, lambda st: "zombie-live" in st.databases, "the new database"
                        )
                        s.send(database="zombie-live", goal_id=3)

                        def switched():
                            new = [f for f in s.frames if f.goal.goal_id == 3]
                            return [f for f in new if f.retrieved] and new

                        new = await s.until(switched, "a retrieval from the new database")
                        first = next(k for k, f in enumerate(new) if f.retrieved)
                        assert new[first].reference.database == "zombie-live"
                        assert all(f.reference.database == "cartwheel" for f in new[:first])
                        assert len(s.errors) == 1  # only the refusal before registration
                        # A new stream may start on it; an unknown name is still refused.
                        t = Stream(client, goal_request(database="zombie-live", speed_mps=1.0))
                        f = await t.until(lambda: t.frames, "the new stream's first frame")
                        assert f[0].reference.database == "zombie-live"
                        t.close()
                        bad = Stream(client, goal_request(database="ballet"))
                        with pytest.raises(grpc.aio.AioRpcError) as exc:
                            await bad.reader
                        assert exc.value.code() == grpc.StatusCode.INVALID_ARGUMENT
                        # Another feature layout is refused with the reason in the log.
                        monkeypatch.setitem(features.LAYOUTS, "test-v2", dataclasses.replace(
                            features.LOCOMOTION_V1, name="test-v2"
                        ))  # fmt: skip
                        odd = registry.load("cartwheel")
                        layout = {**odd.manifest["feature_layout"], "name": "test-v2"}
                        odd = dataclasses.replace(
                            odd, manifest={**odd.manifest, "feature_layout": layout}
                        )
                        store = RedisStore(REDIS, prefix=prefix)
                        await asyncio.to_thread(store.put, "odd-layout", odd)
                        store.close()

                        def refused():
                            return [
                                r.getMessage()
                                for r in caplog.records
                                if "odd-layout" in r.getMessage() and "not served" in r.getMessage()
                            ]

                        why = await s.until(refused, "the refusal in the log")
                        assert "feature layout 'test-v2'" in why[0]
                        status = await client.status()
                        assert list(status.databases) == ["cartwheel", "zombie-live"]
                        # One stream all along, and it never ended.
                        count = len(s.frames)
                        await s.until(lambda: len(s.frames) > count + 3, "more frames")
                        assert len({f.session_id for f in s.frames}) == 1
                        assert not s.reader.done()
                    finally:
                        s.close()

            run(main())


# --- policies ------------------------------------------------------------------------------------


def _policy_bytes(run: str, version: int) -> bytes:
    """A tiny untrained policy of ``run`` as the trainer publishes it (distinct per version)."""
    torch.manual_seed(version)
    cfg = TrainConfig(name=run, policy_hidden=[16, 16])
    ctrl, retr = build_policies(cfg, RETRIEVAL_OBS_DIM, CONTROL_OBS_DIM, 28)
    return encode_policy(ctrl, retr, config_to_dict(cfg), version, version, samples=0)


def _version(run: str, version: int, blob: bytes) -> str:
    return f"{run}@{version}:{hashlib.sha256(blob).hexdigest()[:10]}"


def test_published_versions_are_hot_swapped_and_a_corrupt_one_keeps_the_last(prefix):
    run_name, policies = "ctl-feed", f"{prefix}policy:"
    publisher = PolicyPublisher(REDIS, run_name, prefix=policies)
    first = _policy_bytes(run_name, 1)
    publisher.publish(1, first, iteration=1, samples=0)  # there before the controller starts
    settings = _settings(prefix, slots=2, policy_run=run_name, policy_prefix=policies)
    try:
        with ThreadedController(settings) as proc:

            async def main():
                async with ControllerClient(target(proc)) as client:
                    s = Stream(client, goal_request(database="cartwheel", speed_mps=1.0))
                    try:
                        f = (await s.until(lambda: s.frames, "a first frame"))[0]
                        assert f.mode == pb.CONTROL_MODE_PHYSICS
                        assert f.policy_version == _version(run_name, 1, first)
                        second = _policy_bytes(run_name, 2)
                        publisher.publish(2, second, iteration=2, samples=0)
                        v2 = _version(run_name, 2, second)
                        await s.until(
                            lambda: s.frames[-1].policy_version == v2, "version 2 in the frames"
                        )
                        assert s.frames[-1].mode == pb.CONTROL_MODE_PHYSICS
                        publisher.publish(3, b"\x08\x00\x00\x00\x00\x00\x00\x00junk", 3, 0)
                        status = await _status_until(
                            client, lambda st: st.last_policy_error, "the corrupt version's error"
                        )
                        assert f"{policies}{run_name}:v3" in status.last_policy_error
                        assert status.policy_version == v2 and status.policy_generation == 2
                        assert status.checkpoint_path == f"{policies}{run_name}:v2"
                        failed = proc.metrics.registry.get_sample_value(
                            "racon_controller_policy_loads_total", {"result": "failed"}
                        )
                        assert failed == 1
                        count = len(s.frames)
                        await s.until(lambda: len(s.frames) > count + 5, "more frames")
                        assert all(
                            f.policy_version == v2 and f.mode == pb.CONTROL_MODE_PHYSICS
                            for f in s.frames[count:]
                        )
                        assert len({f.session_id for f in s.frames}) == 1 and not s.errors
                        assert not s.reader.done()
                    finally:
                        s.close()

            run(main())
    finally:
        publisher.close()
