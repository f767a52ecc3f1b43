"""Several replicas on one machine: `racon up --retrievers 2 --controllers 2 --redis URL`.

Real processes on loopback, real Redis: the shared one at 127.0.0.1:6379 under a key
prefix of this run (deleted afterwards), and, for the Redis restart, a redis-server of
this test's own on another port (the shared one is never restarted).

The first four tests share one replica set (started once, about 30 s on this machine) and
run in file order: registration (served by the other retriever, then by every controller),
then SIGKILL of retriever-0, then SIGTERM of controller-0; each needs only what the tests
before it leave running. The last two start their own: a Redis restart, and the folder
store of `racon up` without Redis followed by the controller.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from racon.api.client import GrpcRetriever
from racon.api.controller_client import goal_request
from racon.api.rest_client import RestClient, zip_database
from racon.api.v1 import controller_pb2_grpc
from racon.cli_deploy import CONTROLLER_SERVICE
from racon.runtime.grpc_options import channel_options

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[1]
SHARED_REDIS = "redis://127.0.0.1:6379/0"
ZOMBIE = REPO / "data" / "databases" / "zombie"
FRAME_GAP_LIMIT_S = 0.100


# --- helpers --------------------------------------------------------------------------------


def _redis_up(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5) as s:
            s.sendall(b"PING\r\n")
            return s.recv(16).startswith(b"+PONG")
    except OSError:
        return False


def _free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _port_block(step: int = 10, width: int = 4, replicas: int = 2) -> int:
    """A base port B with B + k and B + k + i * step free for k < width, i < replicas."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000)
        if all(_free(base + k + i * step) for k in range(width) for i in range(replicas)):
            return base
    raise RuntimeError("no free block of ports")


@dataclass
class Cluster:
    """A running `racon up` with replicas; pids and addresses from its status file."""

    proc: subprocess.Popen
    status: dict
    log: Path
    redis_url: str
    prefix: str

    def retriever(self, i: int) -> dict:
        return self.status["retrievers"][i]

    def controller(self, i: int) -> dict:
        return self.status["controllers"][i]

    def log_tail(self, n: int = 60) -> str:
        with contextlib.suppress(OSError):
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])
        return ""


def _start_cluster(
    tmp: Path,
    redis_url: str | None,
    retrievers: int,
    controllers: int,
    databases: str,
    slots: int,
    env: dict[str, str] | None = None,
) -> Cluster:
    """``racon up`` with these replicas; without ``redis_url`` they use the folder store
    that ``env``'s RACON_RETRIEVER_STORE_DIR names."""
    base, step = _port_block(), 10
    prefix = f"racon-test-{uuid.uuid4().hex[:10]}:"
    status_file, log = tmp / "status.json", tmp / "up.log"
    env = {
        **os.environ,
        "RACON_RETRIEVER_REDIS_PREFIX": prefix,
        "RACON_RETRIEVER_POLL_S": "1",
        "RACON_CONTROLLER_THREADS": "1",
        "RACON_CONTROLLER_TORCH_THREADS": "1",
        "RACON_DB_PATH": str(REPO / "data" / "databases"),
        **(env or {}),
    }
    env.pop("RACON_REDIS_URL", None)
    redis_args = ["--redis", redis_url] if redis_url else []
    args = [
        sys.executable, "-c", "from racon.cli import app; app()", "up",
        "--retrievers", str(retrievers), "--controllers", str(controllers),
        *redis_args, "--databases", databases, "--slots", str(slots),
        "--retriever-port", str(base), "--retriever-http-port", str(base + 1),
        "--controller-port", str(base + 2), "--metrics-port", str(base + 3),
        "--port-step", str(step), "--status-file", str(status_file), "--timeout-s", "150",
    ]  # fmt: skip
    with log.open("wb") as out:
        proc = subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 170
    while not status_file.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"racon up did not come up:\n{log.read_text()[-4000:]}")
        time.sleep(0.2)
    return Cluster(proc, json.loads(status_file.read_text()), log, redis_url, prefix)


def _stop_cluster(c: Cluster) -> None:
    if c.proc.poll() is None:
        c.proc.send_signal(signal.SIGTERM)
        try:
            c.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()
    for r in [*c.status["retrievers"], *c.status["controllers"]]:  # nothing left behind
        with contextlib.suppress(ProcessLookupError):
            os.kill(r["pid"], signal.SIGKILL)
    if not c.redis_url:
        return
    with contextlib.suppress(Exception):
        from racon.retrieval.store import RedisStore

        store = RedisStore(c.redis_url, prefix=c.prefix)
        store.purge()
        store.close()


def _gone(pid: int) -> bool:
    """The process has exited (a zombie not yet reaped by its parent counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _queries_total(rest: str) -> float:
    """racon_retriever_queries_total from a retriever's /metrics."""
    with urllib.request.urlopen(f"{rest}/metrics", timeout=5) as resp:
        text = resp.read().decode()
    m = re.search(r"^racon_retriever_queries_total (\S+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


def _metric(url: str, name: str) -> float:
    with urllib.request.urlopen(url, timeout=5) as resp:
        text = resp.read().decode()
    m = re.search(rf"^{name} (\S+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


@dataclass
class Driver:
    """One game client: a Drive stream on ``addresses[0]``; when that stream ends (the
    controller is going away) it opens the same goal on the next address, as a game would."""

    addresses: list[str]
    database: str
    direction_rad: float
    speed_mps: float = 1.0
    times: list[float] = field(default_factory=list)  # receive time of every frame
    where: list[int] = field(default_factory=list)  # index of the address each came from
    goals: list[tuple[str, float]] = field(default_factory=list)
    drive_errors: list[str] = field(default_factory=list)
    ends: list[tuple[int, str, float]] = field(default_factory=list)  # (address, code, time)

    async def run(self, stop: asyncio.Event) -> None:
        for k, address in enumerate(self.addresses):
            async with grpc.aio.insecure_channel(address, options=channel_options()) as ch:
                stub = controller_pb2_grpc.ControllerServiceStub(ch)
                first = goal_request(
                    database=self.database,
                    direction_rad=self.direction_rad,
                    speed_mps=self.speed_mps,
                )

                async def requests(first=first):
                    yield first
                    await stop.wait()

                call = stub.Drive(requests(), timeout=600)
                reader = asyncio.ensure_future(self._read(call, k))
                stopper = asyncio.ensure_future(stop.wait())
                await asyncio.wait({reader, stopper}, return_when=asyncio.FIRST_COMPLETED)
                if not reader.done():
                    call.cancel()
                    with contextlib.suppress(asyncio.CancelledError, grpc.RpcError):
                        await reader
                    stopper.cancel()
                    return
                stopper.cancel()
                code = await call.code()
                self.ends.append((k, code.name, time.monotonic()))
                if stop.is_set():
                    return

    async def _read(self, call, k: int) -> None:
        with contextlib.suppress(grpc.RpcError):  # the code is read from the call
            async for resp in call:
                if resp.HasField("error"):
                    self.drive_errors.append(resp.error.message)
                    continue
                self.times.append(time.monotonic())
                self.where.append(k)
                self.goals.append((resp.frame.goal.database, resp.frame.goal.speed_mps))

    def max_gap(self, since: float = 0.0, until: float = float("inf")) -> float:
        return self.worst_gap(since, until)[0]

    def worst_gap(self, since: float = 0.0, until: float = float("inf")):
        """(largest gap between two frames received in [since, until], when it ended)."""
        t = [x for x in self.times if since <= x <= until]
        return max(((b - a, b) for a, b in itertools.pairwise(t)), default=(0.0, since))


@dataclass
class BareLoop:
    """A bare 30 Hz timer loop in the test process: what the VM does by itself (DESIGN
    section 3). Its oversleeps are printed next to the stream gaps of the same window."""

    ticks: list[float] = field(default_factory=list)

    async def run(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            self.ticks.append(time.monotonic())
            await asyncio.sleep(1 / 30)

    def max_gap(self, since: float = 0.0, until: float = float("inf")) -> float:
        t = [x for x in self.ticks if since <= x <= until]
        return max((b - a for a, b in itertools.pairwise(t)), default=0.0)


async def _goal_accepted(address: str, database: str) -> bool:
    """Whether a Drive stream opened with ``database`` in its first goal gets a frame that
    follows it (False: the controller refused the name, INVALID_ARGUMENT)."""
    async with grpc.aio.insecure_channel(address, options=channel_options()) as ch:
        stub = controller_pb2_grpc.ControllerServiceStub(ch)
        done = asyncio.Event()

        async def requests():
            yield goal_request(database=database, direction_rad=0.0, speed_mps=1.0)
            await done.wait()

        call = stub.Drive(requests(), timeout=30)
        try:
            async for resp in call:
                if resp.HasField("frame"):
                    return resp.frame.goal.database == database
        except grpc.aio.AioRpcError as exc:
            if exc.code() == grpc.StatusCode.INVALID_ARGUMENT:
                return False
            raise
        finally:
            done.set()
            call.cancel()
    return False


def _until_accepted(address: str, database: str, timeout_s: float) -> float:
    """Seconds until a first goal naming ``database`` is accepted by the controller."""
    t0 = time.monotonic()
    while not asyncio.run(_goal_accepted(address, database)):
        assert time.monotonic() - t0 < timeout_s, f"{address} never served {database}"
        time.sleep(0.1)
    return time.monotonic() - t0


def _check_gap(gap: float, bare: float, what: str, before: float = 0.0) -> None:
    """No frame gap over 100 ms, unless this VM shows such stalls without the failure under
    test: a bare timer loop stalled as long in the same window, or the same streams had as
    large a gap before the failure was caused."""
    if gap <= FRAME_GAP_LIMIT_S:
        return
    control = max(bare, before)
    assert gap <= control + 1 / 30, (
        f"{what}: frame gap {gap * 1000:.0f} ms (limit {FRAME_GAP_LIMIT_S * 1000:.0f} ms; "
        f"a bare 30 Hz loop in the same window: {bare * 1000:.0f} ms; the same streams "
        f"before: {before * 1000:.0f} ms)"
    )
    print(
        f"{what}: a {gap * 1000:.0f} ms gap, but without the failure the VM stalled "
        f"{control * 1000:.0f} ms"
    )


# --- the shared replica set -----------------------------------------------------------------


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    if not _redis_up(6379):
        pytest.skip("no Redis at 127.0.0.1:6379 (.ci/run starts one)")
    c = _start_cluster(
        tmp_path_factory.mktemp("replicas"),
        SHARED_REDIS,
        retrievers=2,
        controllers=2,
        databases="locomotion,zombie",
        slots=8,
    )
    try:
        yield c
    finally:
        _stop_cluster(c)


def test_replicas_start_with_their_own_ports_and_every_retriever(cluster):
    st = cluster.status
    assert [r["name"] for r in st["retrievers"]] == ["retriever-0", "retriever-1"]
    assert [c["name"] for c in st["controllers"]] == ["controller-0", "controller-1"]
    target = ",".join(r["grpc"] for r in st["retrievers"])
    assert all(c["retriever"] == target for c in st["controllers"])
    assert st["store"] == "redis" and st["redis"] == SHARED_REDIS
    for r in st["retrievers"]:
        with GrpcRetriever(r["grpc"], timeout_s=5) as client:
            assert {"locomotion", "zombie"} <= {d["name"] for d in client.databases()}


def test_a_database_registered_on_one_retriever_is_served_by_the_other_within_2s(cluster):
    blob = zip_database(ZOMBIE)
    for src, dst, name in ((0, 1, "zombie-r0"), (1, 0, "zombie-r1")):
        reply = RestClient(cluster.retriever(src)["rest"]).register(name, [("z.zip", blob)])
        assert reply.status == 201, reply.body
        t0 = time.monotonic()
        with GrpcRetriever(cluster.retriever(dst)["grpc"], timeout_s=2) as other:
            while True:
                with contextlib.suppress(LookupError):
                    info = other.database(name)
                    break
                assert time.monotonic() - t0 < 2.0, f"{name} not served by retriever-{dst}"
                time.sleep(0.02)
        elapsed = time.monotonic() - t0
        assert info["version"] == reply.body["database"]["version"]
        print(f"\n{name}: registered on retriever-{src}, served by retriever-{dst} "
              f"{elapsed * 1000:.0f} ms after the 201")  # fmt: skip
        assert elapsed < 2.0


def test_a_database_registered_on_a_retriever_reaches_every_controller_without_restart(cluster):
    # The controllers follow the retrievers' Redis store, under the same key prefix.
    assert cluster.status["redis_prefix"] == cluster.prefix
    controllers = [cluster.controller(j)["grpc"] for j in range(2)]
    pids = [cluster.controller(j)["pid"] for j in range(2)]
    name = "zombie-live"
    assert not any(asyncio.run(_goal_accepted(a, name)) for a in controllers)  # unknown yet
    reply = RestClient(cluster.retriever(1)["rest"]).register(
        name, [("z.zip", zip_database(ZOMBIE))]
    )
    assert reply.status == 201, reply.body
    waits = [_until_accepted(a, name, timeout_s=20.0) for a in controllers]
    print(f"\n{name}: a first goal naming it accepted by the controllers "
          f"{', '.join(f'{w:.2f}' for w in waits)} s after the 201")  # fmt: skip
    assert all(not _gone(pid) for pid in pids)  # the same processes: no restart


def test_controllers_spread_queries_and_survive_sigkill_of_a_retriever(cluster):
    r0, r1 = cluster.retriever(0), cluster.retriever(1)
    c0, c1 = cluster.controller(0), cluster.controller(1)
    assert not _gone(r0["pid"]) and not _gone(r1["pid"]), "both retrievers must be running"
    errors_before = [_metric(c["metrics"], "racon_controller_retrieval_errors_total")
                     for c in (c0, c1)]  # fmt: skip

    async def main():
        stop = asyncio.Event()
        drivers = [
            Driver([(c0, c1)[i % 2]["grpc"]], ("locomotion", "zombie")[i % 2], 0.8 * i)
            for i in range(8)
        ]
        tasks = [asyncio.ensure_future(d.run(stop)) for d in drivers]
        bare = BareLoop()
        bare_task = asyncio.ensure_future(bare.run(stop))
        await asyncio.sleep(2.0)  # every stream running
        q0 = await asyncio.to_thread(lambda: [_queries_total(r["rest"]) for r in (r0, r1)])
        await asyncio.sleep(3.0)
        q1 = await asyncio.to_thread(lambda: [_queries_total(r["rest"]) for r in (r0, r1)])
        t_kill = time.monotonic()
        os.kill(r0["pid"], signal.SIGKILL)
        await asyncio.sleep(4.0)
        q2 = await asyncio.to_thread(_queries_total, r1["rest"])
        t_end = time.monotonic()
        stop.set()
        await asyncio.gather(*tasks, bare_task)
        return drivers, q0, q1, q2, t_kill, t_end, bare

    drivers, q0, q1, q2, t_kill, t_end, bare = asyncio.run(main())
    spread = [b - a for a, b in zip(q0, q1, strict=True)]
    errors_after = [_metric(c["metrics"], "racon_controller_retrieval_errors_total")
                    for c in (c0, c1)]  # fmt: skip
    before = max(d.max_gap(until=t_kill) for d in drivers)
    after, after_at = max(d.worst_gap(since=t_kill - 0.2, until=t_end) for d in drivers)
    bare_before = bare.max_gap(until=t_kill)
    bare_after = bare.max_gap(since=t_kill - 0.2, until=t_end)
    print(
        f"\nqueries over 3 s: retriever-0 {spread[0]:.0f}, retriever-1 {spread[1]:.0f}; "
        f"after the kill retriever-1 {q2 - q1[1]:.0f} more in 4 s; "
        f"largest frame gap before the kill {before * 1000:.0f} ms (bare 30 Hz loop "
        f"{bare_before * 1000:.0f} ms), after {after * 1000:.0f} ms, ending "
        f"{after_at - t_kill:.2f} s after the kill (bare loop "
        f"{bare_after * 1000:.0f} ms); retrieval errors "
        f"{sum(errors_after) - sum(errors_before):.0f}"
    )
    assert _gone(r0["pid"])
    assert min(spread) > 0.2 * sum(spread), f"queries not spread: {spread}"
    assert q2 > q1[1], "retriever-1 took no queries after retriever-0 died"
    for d in drivers:
        assert d.ends == [] and d.drive_errors == [], (d.ends, d.drive_errors)
        # Frames keep coming at the rate this stream had just before the kill: a loaded or
        # slow machine lowers both (the frame rate, like the gaps, is charged to the kill
        # only beyond what the same stream showed without it).
        rate_before = sum(t_kill - 3.0 < t <= t_kill for t in d.times) / 3.0
        rate_after = sum(t > t_kill for t in d.times) / (t_end - t_kill)
        assert rate_before > 0 and rate_after >= 0.6 * rate_before, (rate_before, rate_after)
    _check_gap(after, bare_after, "SIGKILL of retriever-0", before)


def test_sigterm_on_a_controller_drains_it_and_clients_resume_on_the_other(cluster):
    c0, c1 = cluster.controller(0), cluster.controller(1)
    assert not _gone(c0["pid"]) and not _gone(c1["pid"]), "both controllers must be running"

    async def main():
        stop = asyncio.Event()
        drivers = [Driver([c0["grpc"], c1["grpc"]], "locomotion", 1.0 * i, 1.5) for i in range(4)]
        tasks = [asyncio.ensure_future(d.run(stop)) for d in drivers]
        health: list[tuple[float, int]] = []

        async def watch():
            async with grpc.aio.insecure_channel(c0["grpc"]) as ch:
                stub = health_pb2_grpc.HealthStub(ch)
                call = stub.Watch(health_pb2.HealthCheckRequest(service=CONTROLLER_SERVICE))
                with contextlib.suppress(grpc.RpcError, asyncio.CancelledError):
                    async for msg in call:
                        health.append((time.monotonic(), msg.status))

        watcher = asyncio.ensure_future(watch())
        await asyncio.sleep(2.0)
        assert health and health[-1][1] == health_pb2.HealthCheckResponse.SERVING
        t_term = time.monotonic()
        os.kill(c0["pid"], signal.SIGTERM)
        t_exit = None
        while time.monotonic() - t_term < 25.0:
            if _gone(c0["pid"]):
                t_exit = time.monotonic()
                break
            await asyncio.sleep(0.05)
        await asyncio.sleep(max(0.0, 3.0 - (time.monotonic() - t_term)))  # time on controller-1
        stop.set()
        await asyncio.gather(*tasks)
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        return drivers, health, t_term, t_exit

    drivers, health, t_term, t_exit = asyncio.run(main())
    not_serving = [t for t, s in health if s == health_pb2.HealthCheckResponse.NOT_SERVING]
    assert not_serving, f"health never said NOT_SERVING: {health}"
    t_ns = not_serving[0] - t_term
    switches = []
    for d in drivers:
        assert d.drive_errors == []
        assert len(d.ends) == 1, d.ends  # the stream on controller-0 ended, then no other
        k, code, _ = d.ends[0]
        assert k == 0 and code in ("OK", "UNAVAILABLE"), d.ends
        last_a = max(t for t, w in zip(d.times, d.where, strict=True) if w == 0)
        on_b = [t for t, w in zip(d.times, d.where, strict=True) if w == 1]
        assert len(on_b) >= 30, "the client did not resume on controller-1"
        assert d.goals[-1] == ("locomotion", 1.5)
        switches.append(on_b[0] - last_a)
    print(
        f"\nSIGTERM on controller-0: NOT_SERVING after {t_ns * 1000:.0f} ms, exit after "
        f"{(t_exit - t_term) if t_exit else float('nan'):.2f} s; streams ended "
        f"{sorted({d.ends[0][1] for d in drivers})}, clients resumed on controller-1 "
        f"{max(switches) * 1000:.0f} ms (worst) after their last frame"
    )
    assert t_ns < 1.0
    assert t_exit is not None and t_exit - t_term < 25.0


# --- Redis restarted under load --------------------------------------------------------------


@pytest.fixture
def own_redis(tmp_path):
    """A redis-server of this test (append-only, fsync at every write) on a free port."""
    exe = shutil.which("redis-server")
    if exe is None:
        pytest.skip("redis-server is not installed")
    port = _port_block(width=1, replicas=1)
    folder = tmp_path / "redis"
    folder.mkdir()
    args = [exe, "--bind", "127.0.0.1", "--port", str(port), "--dir", str(folder),
            "--appendonly", "yes", "--appendfsync", "always", "--save", "",
            "--protected-mode", "no"]  # fmt: skip
    state = {"proc": None}

    def start():
        state["proc"] = subprocess.Popen(args, stdout=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while not _redis_up(port):
            assert time.monotonic() < deadline, "redis-server did not start"
            time.sleep(0.02)

    def crash():
        state["proc"].kill()
        state["proc"].wait()

    start()
    yield f"redis://127.0.0.1:{port}/0", start, crash
    if state["proc"].poll() is None:
        state["proc"].terminate()
        state["proc"].wait(timeout=10)


def test_redis_restart_under_load_loses_nothing_and_registrations_come_back(own_redis, tmp_path):
    url, start_redis, crash_redis = own_redis
    c = _start_cluster(tmp_path, url, retrievers=2, controllers=1, databases="zombie", slots=8)
    try:
        r0, r1, ctl = c.retriever(0), c.retriever(1), c.controller(0)
        blob = zip_database(ZOMBIE)
        rest0 = RestClient(r0["rest"], timeout_s=30)
        reply = rest0.register("before-crash", [("z.zip", blob)])
        assert reply.status == 201, reply.body
        _until_accepted(ctl["grpc"], "before-crash", timeout_s=10.0)

        async def main():
            stop = asyncio.Event()
            drivers = [Driver([ctl["grpc"]], "zombie", 1.5 * i) for i in range(4)]
            bare = BareLoop()
            tasks = [asyncio.ensure_future(d.run(stop)) for d in drivers]
            tasks.append(asyncio.ensure_future(bare.run(stop)))
            await asyncio.sleep(1.5)
            t_crash = time.monotonic()
            await asyncio.to_thread(crash_redis)
            await asyncio.sleep(1.0)

            # Redis is down: queries are answered from memory by both retrievers.
            def served(r):
                with GrpcRetriever(r["grpc"], timeout_s=2) as g:
                    return sorted(d["name"] for d in g.databases())

            served_down = [await asyncio.to_thread(served, r) for r in (r0, r1)]
            down_reply = await asyncio.to_thread(rest0.register, "during-crash", [("z.zip", blob)])
            await asyncio.sleep(1.0)
            await asyncio.to_thread(start_redis)
            t_back = time.monotonic()
            attempts, reply = 0, None
            while time.monotonic() - t_back < 15.0:
                attempts += 1
                reply = await asyncio.to_thread(rest0.register, "after-crash", [("z.zip", blob)])
                if reply.status == 201:
                    break
                await asyncio.sleep(0.25)
            t_ok = time.monotonic()
            # The streams run on while the controller takes the new database in.
            await asyncio.to_thread(_until_accepted, ctl["grpc"], "after-crash", 10.0)
            await asyncio.sleep(1.0)
            stop.set()
            await asyncio.gather(*tasks)
            return drivers, bare, served_down, down_reply, reply, attempts, t_crash, t_back, t_ok

        (drivers, bare, served_down, down_reply, reply, attempts, t_crash, t_back, t_ok) = (
            asyncio.run(main())
        )
        print(
            f"\nRedis down {t_back - t_crash:.1f} s: registration answered "
            f"{down_reply.status}; after Redis was back a registration succeeded after "
            f"{t_ok - t_back:.2f} s ({attempts} attempts); largest frame gap while it was "
            f"down {max(d.max_gap(t_crash, t_back) for d in drivers) * 1000:.0f} ms, over the "
            f"whole run {max(d.max_gap() for d in drivers) * 1000:.0f} ms, ending "
            f"{max(d.worst_gap() for d in drivers)[1] - t_crash:.2f} s after the crash "
            f"(bare 30 Hz loop {bare.max_gap() * 1000:.0f} ms)"
        )
        assert all(names == ["before-crash", "zombie"] for names in served_down), served_down
        assert down_reply.status == 503, down_reply.body
        assert down_reply.body["type"] == "urn:racon:problem:registry-unavailable"
        assert reply is not None and reply.status == 201, reply and reply.body
        assert t_ok - t_back < 10.0
        for d in drivers:
            assert d.ends == [] and d.drive_errors == []
            # The issue asks that the services keep serving from memory while Redis is
            # down (no frame-gap figure): frames keep coming, well inside a second, then
            # and while the controller takes in what was registered after Redis came back.
            _check_gap(d.max_gap(), bare.max_gap(), "Redis restart and a database taken in")
        # Nothing registered was lost, and the other replica follows again.
        from racon.retrieval.store import RedisStore

        store = RedisStore(url, prefix=c.prefix)
        try:
            assert set(store.list()) == {"zombie", "before-crash", "after-crash"}
        finally:
            store.close()
        t0 = time.monotonic()
        with GrpcRetriever(r1["grpc"], timeout_s=2) as g:
            while "after-crash" not in {d["name"] for d in g.databases()}:
                assert time.monotonic() - t0 < 5.0, "retriever-1 does not follow Redis again"
                time.sleep(0.05)
    finally:
        _stop_cluster(c)


# --- without Redis: the folder store -------------------------------------------------------


def test_without_redis_the_controller_follows_the_retrievers_folder_store(tmp_path):
    store = tmp_path / "store"
    c = _start_cluster(
        tmp_path, None, retrievers=1, controllers=1, databases="locomotion", slots=2,
        env={"RACON_RETRIEVER_STORE_DIR": str(store)},
    )  # fmt: skip
    try:
        assert (c.status["store"], c.status["store_dir"]) == ("folder", str(store))
        ctl = c.controller(0)
        name = "zombie-folder"
        assert not asyncio.run(_goal_accepted(ctl["grpc"], name))
        reply = RestClient(c.retriever(0)["rest"], timeout_s=30).register(
            name, [("z.zip", zip_database(ZOMBIE))]
        )
        assert reply.status == 201, reply.body
        wait = _until_accepted(ctl["grpc"], name, timeout_s=20.0)
        print(f"\n{name}: accepted by the controller {wait:.2f} s after the 201 (folder store)")
        assert not _gone(ctl["pid"])
    finally:
        _stop_cluster(c)
