"""The retriever's gRPC API on a real server on loopback, and the generated code's drift."""

from __future__ import annotations

import threading
import time

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from racon.api import generate
from racon.api.client import GrpcRetriever
from racon.api.v1 import retriever_pb2 as pb
from racon.api.v1 import retriever_pb2_grpc as pb_grpc
from racon.database import registry
from racon.retrieval import BadQuery, LayoutMismatch, LocalRetriever, Retriever, UnknownDatabase
from racon.runtime.retriever_server import SERVICE_NAME, ThreadedRetriever
from racon.runtime.settings import RetrieverSettings


def test_generated_code_matches_the_protos():
    """`make proto` output is committed; regenerating into a temporary folder changes nothing."""
    assert generate.drift() == [], "run `make proto` and commit src/racon/api/v1"


def test_protos_follow_the_conventions():
    fields = [f for m in pb.DESCRIPTOR.message_types_by_name.values() for f in m.fields]
    assert all(f.name == f.name.lower() for f in fields)
    assert pb.DESCRIPTOR.package == "racon.v1"
    for enum in pb.DESCRIPTOR.enum_types_by_name.values():
        assert enum.values[0].name.endswith("_UNSPECIFIED") and enum.values[0].number == 0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = RetrieverSettings(
        grpc_port=0,
        http_port=0,
        store_dir=tmp_path_factory.mktemp("store"),
        preload=["locomotion", "zombie"],
    )
    with ThreadedRetriever(settings) as process:
        yield process


@pytest.fixture(scope="module")
def client(server):
    with GrpcRetriever(f"127.0.0.1:{server.grpc_port}", timeout_s=10) as c:
        yield c


@pytest.fixture(scope="module")
def local():
    """An in-process retriever over the same databases with the same (default) settings."""
    r = LocalRetriever()
    for name in ("locomotion", "zombie"):
        r.register(name, registry.load(name))
    return r


def _queries(db, n, seed):
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, db.num_clips, n)
    return (db.keys[rows] + 0.3 * db.key_std * rng.standard_normal((n, 24))).astype(np.float32)


pytestmark = pytest.mark.e2e


@pytest.mark.parametrize("database", ["locomotion", "zombie"])
def test_local_and_grpc_retrievers_give_identical_answers(local, client, database):
    assert isinstance(client, Retriever)
    db = local.database(database)
    rng = np.random.default_rng(1)
    queries = _queries(db, 300, seed=2)
    weights = rng.uniform(0, 2, (300, 24)).astype(np.float32)
    cases = [
        dict(queries=queries[:1]),  # one query: Retrieve
        dict(queries=queries[0]),  # (D,) query
        dict(queries=queries[:1], weights=weights[0], k=5),
        dict(queries=queries),  # many: RetrieveBatch
        dict(queries=queries, weights=weights),
        dict(queries=queries, weights=weights[7], k=8),
    ]
    for case in cases:
        a = local.retrieve(database, **case)
        b = client.retrieve(database, **case)
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_array_equal(a.distances, b.distances)
        assert (b.database, b.version) == (database, 1) and b.ids.dtype == np.int64


def test_database_listing_matches_the_local_retriever(local, client):
    remote = {d["name"]: d for d in client.databases()}
    for info in local.databases():
        got = remote[info["name"]]
        for key in ("name", "clips", "layout", "feature_width"):
            assert got[key] == info[key]
        assert got["summary"]["clips"] == info["summary"]["clips"]
        assert got["summary"]["speed_mps"]["median"] == pytest.approx(
            info["summary"]["speed_mps"]["median"]
        )
    assert client.database("zombie")["clips"] == 476


def test_retrieve_can_return_the_clip_frames(client, local):
    db = local.database("zombie")
    result, qpos, qvel = client.retrieve_frames("zombie", db.keys[40], k=2)
    frames = db.clip_frame_indices(result.ids[0])
    np.testing.assert_array_equal(qpos, db.qpos[frames])
    np.testing.assert_array_equal(qvel, db.qvel[frames])
    assert qpos.shape == (2, 15, 35) and qvel.shape == (2, 15, 34)


def test_errors_have_status_codes_and_the_client_raises_library_errors(server, client):
    channel = grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}")
    stub = pb_grpc.RetrieverServiceStub(channel)
    ok = [0.0] * 24
    cases = [
        (pb.RetrieveRequest(database="nope", query=ok), grpc.StatusCode.NOT_FOUND),
        (pb.RetrieveRequest(database="zombie", query=ok[:23]), grpc.StatusCode.INVALID_ARGUMENT),
        (
            pb.RetrieveRequest(database="zombie", query=[float("nan")] * 24),
            grpc.StatusCode.INVALID_ARGUMENT,
        ),
        (
            pb.RetrieveRequest(database="zombie", query=ok, feature_layout="other-v9"),
            grpc.StatusCode.INVALID_ARGUMENT,
        ),
        (
            pb.RetrieveRequest(database="zombie", query=ok, k=100000),
            grpc.StatusCode.INVALID_ARGUMENT,
        ),
    ]
    for request, code in cases:
        with pytest.raises(grpc.RpcError) as info:
            stub.Retrieve(request, timeout=5)
        assert info.value.code() == code, request
    with pytest.raises(grpc.RpcError) as info:
        stub.RetrieveBatch(
            pb.RetrieveBatchRequest(database="zombie", num_queries=2, queries=ok * 2 + [1.0]),
            timeout=5,
        )
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(grpc.RpcError) as info:
        stub.GetDatabase(pb.GetDatabaseRequest(name="nope"), timeout=5)
    assert info.value.code() == grpc.StatusCode.NOT_FOUND
    channel.close()
    q = np.zeros((3, 24), np.float32)
    with pytest.raises(UnknownDatabase, match="nope"):
        client.retrieve("nope", q)
    with pytest.raises(LayoutMismatch, match="width 23"):
        client.retrieve("zombie", q[:, :23])
    with pytest.raises(LayoutMismatch, match="width 23"):
        client.retrieve("zombie", q[0, :23])
    with pytest.raises(BadQuery, match="NaN"):
        client.retrieve("zombie", np.full((2, 24), np.inf, np.float32))
    with pytest.raises(UnknownDatabase):
        client.database("nope")


def test_health_and_reflection(server):
    channel = grpc.insecure_channel(f"127.0.0.1:{server.grpc_port}")
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", SERVICE_NAME):
        reply = health.Check(health_pb2.HealthCheckRequest(service=service), timeout=5)
        assert reply.status == health_pb2.HealthCheckResponse.SERVING
    stub = reflection_pb2_grpc.ServerReflectionStub(channel)
    replies = stub.ServerReflectionInfo(
        iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5
    )
    names = {s.name for r in replies for s in r.list_services_response.service}
    assert {SERVICE_NAME, "grpc.health.v1.Health"} <= names
    channel.close()


def test_watch_reports_existing_and_new_databases(server, client):
    events = []
    stream = client.watch(include_existing=True, timeout_s=20)

    def consume():
        for event in stream:
            events.append(event)
            if event.kind == "removed":
                return

    t = threading.Thread(target=consume, daemon=True)
    t.start()
    deadline = time.time() + 10
    while len(events) < 2 and time.time() < deadline:
        time.sleep(0.02)
    assert {(e.kind, e.name) for e in events} >= {
        ("existing", "locomotion"),
        ("existing", "zombie"),
    }
    cartwheel = registry.load("cartwheel")
    info = server.store.put("watched", cartwheel)
    server.follower.sync_once()
    server.store.delete("watched")
    server.follower.sync_once()
    t.join(timeout=10)
    kinds = [(e.kind, e.name, e.version) for e in events if e.name == "watched"]
    assert kinds == [("registered", "watched", info.version), ("removed", "watched", info.version)]
    registered = next(e for e in events if e.kind == "registered")
    clips = cartwheel.num_clips
    assert registered.info["clips"] == clips and registered.info["summary"]["clips"] == clips


def test_metrics_count_calls_by_method_and_code(server, client):
    from urllib import request

    with pytest.raises(UnknownDatabase):
        client.retrieve("nope", np.zeros(24, np.float32))
    client.retrieve("zombie", np.zeros((2, 24), np.float32))
    with request.urlopen(f"http://127.0.0.1:{server.http_port}/metrics", timeout=5) as r:
        text = r.read().decode()
    assert 'racon_retriever_requests_total{code="NOT_FOUND",method="Retrieve"}' in text
    assert 'racon_retriever_requests_total{code="OK",method="RetrieveBatch"}' in text
    assert "racon_retriever_request_duration_seconds_bucket" in text
    assert "racon_retriever_databases 2.0" in text
