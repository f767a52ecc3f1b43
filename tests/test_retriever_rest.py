"""The retriever's REST API on a real server: registration from uploads, errors, tokens."""

from __future__ import annotations

import io
import json
import socket
import time
import uuid
import zipfile

import numpy as np
import pytest

from racon.api.client import GrpcRetriever
from racon.api.rest_client import RestClient, multipart, zip_database
from racon.database import registry
from racon.retrieval import UnknownDatabase
from racon.retrieval.store import RedisStore, StoreError
from racon.runtime.ports import free_port
from racon.runtime.retriever_server import ThreadedRetriever
from racon.runtime.settings import RetrieverSettings

pytestmark = pytest.mark.e2e
TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    settings = RetrieverSettings(
        grpc_port=0,
        http_port=0,
        store_dir=tmp_path_factory.mktemp("store"),
        preload=["locomotion"],
        admin_token=TOKEN,
        max_upload_bytes=8 * 1024 * 1024,
    )
    with ThreadedRetriever(settings) as process:
        yield process


@pytest.fixture(scope="module")
def api(server):
    return RestClient(f"http://127.0.0.1:{server.http_port}", token=TOKEN)


@pytest.fixture(scope="module")
def zombie_zip() -> bytes:
    return zip_database(registry.find("zombie"))


def _names(api) -> dict[str, int]:
    return {d["name"]: d["version"] for d in api.list().body["databases"]}


def _assert_problem(reply, status: int, *words: str):
    assert reply.status == status, reply.body
    assert reply.content_type.startswith("application/problem+json")
    assert {"type", "title", "status", "detail"} <= set(reply.body)
    assert reply.body["status"] == status
    for w in words:
        assert w in reply.body["detail"], reply.body["detail"]


def test_register_a_zipped_database_then_a_new_version_and_delete(server, api, zombie_zip):
    reply = api.register("zombie", [("zombie.zip", zombie_zip)])
    assert reply.status == 201, reply.body
    info = reply.body["database"]
    assert (info["name"], info["version"], info["clips"]) == ("zombie", 1, 476)
    assert info["summary"]["clips"] == 476 and reply.body["replaced_version"] is None
    # Served on gRPC as soon as the call returns.
    with GrpcRetriever(f"127.0.0.1:{server.grpc_port}") as g:
        db = registry.load("zombie")
        assert g.retrieve("zombie", db.keys[:3]).version == 1
        before = _names(api)
        dup = api.register("zombie", [("zombie.zip", zombie_zip)])
        _assert_problem(dup, 409, "exists")
        assert _names(api) == before
        again = api.register("zombie", [("zombie.zip", zombie_zip)], replace=True)
        assert again.status == 201 and again.body["database"]["version"] == 2
        assert again.body["replaced_version"] == 1
        assert g.retrieve("zombie", db.keys[:3]).version == 2
        assert api.get("zombie").body["version"] == 2
        gone = api.delete("zombie")
        assert gone.status == 200 and gone.body == {"name": "zombie", "version": 2}
        with pytest.raises(UnknownDatabase):
            g.retrieve("zombie", db.keys[:3])
    _assert_problem(api.get("zombie"), 404, "zombie")
    _assert_problem(api.delete("zombie"), 404)


def test_register_deepmimic_json_motion(api):
    import pybullet_data

    path = f"{pybullet_data.getDataPath()}/data/motions/humanoid3d_walk.txt"
    with open(path, "rb") as fh:
        reply = api.register(
            "dm-walk", [("walk.txt", fh.read())], mirror=False, licence="deepmimic"
        )
    assert reply.status == 201, reply.body
    assert reply.body["database"]["clips"] > 0 and reply.body["database"]["version"] == 1
    assert api.delete("dm-walk").status == 200


@pytest.mark.shared_data
def test_register_the_zombie_bvh_files_with_the_cmu31_skeleton(mocap, server):
    api = RestClient(f"http://127.0.0.1:{server.http_port}", token=TOKEN)
    files = [(n, (mocap / "cmu_bvh" / n).read_bytes()) for n in ("104_41.bvh", "104_43.bvh")]
    reply = api.register("zombie-bvh", files, skeleton="cmu31", licence="cmu")
    assert reply.status == 201, reply.body
    # The same clips as the committed zombie database built from the same files.
    assert reply.body["database"]["clips"] == registry.load("zombie").num_clips
    assert api.delete("zombie-bvh").status == 200


@pytest.mark.shared_data
def test_register_an_amass_npz(mocap, api):
    data = (mocap / "amass" / "amass_sample_male_5s.npz").read_bytes()
    reply = api.register("amass-sample", [("sample.npz", data)], licence="amass")
    assert reply.status == 201, reply.body
    assert api.delete("amass-sample").status == 200


def _pickled_npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, poses=np.array([{"x": 1}], dtype=object), trans=np.zeros((3, 3)))
    return buf.getvalue()


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


BAD_UPLOADS = [
    ("path trick", dict(files=[("../evil.bvh", b"HIERARCHY")]), 400, "plain file name"),
    ("folder in name", dict(files=[("a/b.bvh", b"HIERARCHY")]), 400, "plain file name"),
    ("hidden name", dict(files=[(".bashrc.bvh", b"x")]), 400, "not allowed"),
    ("unknown skeleton", dict(files=[("a.bvh", b"x")], skeleton="octopus8"), 422, "octopus8"),
    ("skeleton path", dict(files=[("a.bvh", b"x")], skeleton="../../etc/passwd"), 422, "unknown"),
    ("truncated bvh", dict(files=[("t.bvh", b"HIERARCHY\nROOT Hips\n{\n")]), 422, "t.bvh"),
    ("pickled npz", dict(files=[("p.npz", _pickled_npz())]), 422, "pickle"),
    ("not an npz", dict(files=[("n.npz", b"\x80\x04garbage")]), 422, "n.npz"),
    ("bad json", dict(files=[("m.json", b"{not json")]), 422, "m.json"),
    ("bad zip", dict(files=[("db.zip", b"PK\x03\x04broken")]), 422, "zip"),
    ("zip slip", dict(files=[("db.zip", _zip({"../manifest.json": b"{}"}))]), 400, "outside"),
    ("zip without db", dict(files=[("db.zip", _zip({"readme.txt": b"hi"}))]), 422, "manifest"),
    ("wrong type", dict(files=[("x.exe", b"MZ")]), 415, ".exe"),
    ("no name", dict(name="Bad Name!", files=[("a.bvh", b"x")]), 422, "invalid database name"),
    ("bad licence", dict(files=[("a.bvh", b"x")], licence="mine"), 422, "licence"),
]


@pytest.mark.parametrize("case", BAD_UPLOADS, ids=[c[0] for c in BAD_UPLOADS])
def test_bad_uploads_get_a_problem_and_leave_the_registry_unchanged(server, api, case):
    _, kwargs, status, word = case
    before = _names(api)
    stored_before = server.store.list()
    kwargs = dict(kwargs)
    name = kwargs.pop("name", "bad-upload")
    reply = api.register(name, kwargs.pop("files"), **kwargs)
    _assert_problem(reply, status, word)
    assert _names(api) == before and server.store.list() == stored_before


def _raw_post(port: int, body: bytes, ctype: str, chunked: bool) -> str:
    """POST over a bare socket and return the status line. The body is sent only until the
    server answers (with Content-Length, not at all: the header alone must be refused), so
    that unread data does not make the server's close reset the connection."""
    import select

    framing = "Transfer-Encoding: chunked" if chunked else f"Content-Length: {len(body)}"
    head = (
        f"POST /databases HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
        f"Content-Type: {ctype}\r\n{framing}\r\n\r\n"
    )
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(head.encode())
        if chunked:
            for i in range(0, len(body), 65536):
                if select.select([s], [], [], 0)[0]:
                    break  # answered already
                chunk = body[i : i + 65536]
                s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
        return s.recv(4096).decode(errors="replace").split("\r\n", 1)[0]


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_oversized_uploads_get_413(server, api, chunked):
    before = _names(api)
    body, ctype = multipart({"name": "big"}, [("big.bvh", b"0" * (9 * 1024 * 1024))])
    assert _raw_post(server.http_port, body, ctype, chunked).startswith("HTTP/1.1 413")
    assert _names(api) == before


def test_admin_routes_need_the_token(server, zombie_zip):
    base = f"http://127.0.0.1:{server.http_port}"
    for client in (RestClient(base), RestClient(base, token="wrong")):
        _assert_problem(client.register("zombie", [("z.zip", zombie_zip)]), 401)
        _assert_problem(client.delete("locomotion"), 401)
        assert client.list().status == 200  # reading needs no token
    assert "locomotion" in _names(RestClient(base))


def test_openapi_describes_the_routes_and_problems(server):
    reply = RestClient(f"http://127.0.0.1:{server.http_port}")._send("GET", "/openapi.json")
    spec = reply.body
    assert {"/databases", "/databases/{name}"} <= set(spec["paths"])
    post = spec["paths"]["/databases"]["post"]
    assert {"201", "401", "409", "413", "422"} <= set(post["responses"])
    assert "application/problem+json" in post["responses"]["409"]["content"]


def test_unknown_routes_are_problems_too(api):
    _assert_problem(api._send("GET", "/nothing-here"), 404)


def test_two_replicas_on_redis_converge_after_a_post(tmp_path, zombie_zip):
    prefix = f"racon-test-{uuid.uuid4().hex[:12]}:"
    try:
        RedisStore("redis://127.0.0.1:6379/0", prefix=prefix).close()
    except StoreError as exc:
        pytest.skip(f"no Redis: {exc}")
    settings = dict(
        grpc_port=0, http_port=0, redis_url="redis://127.0.0.1:6379/0", redis_prefix=prefix,
        preload=[], poll_s=0.5,
    )  # fmt: skip
    try:
        with (
            ThreadedRetriever(RetrieverSettings(**settings)) as a,
            ThreadedRetriever(RetrieverSettings(**settings)) as b,
        ):
            t0 = time.perf_counter()
            reply = RestClient(f"http://127.0.0.1:{a.http_port}").register(
                "zombie", [("zombie.zip", zombie_zip)]
            )
            assert reply.status == 201, reply.body
            with GrpcRetriever(f"127.0.0.1:{b.grpc_port}") as g:
                while time.perf_counter() - t0 < 2.0:
                    if any(d["name"] == "zombie" for d in g.databases()):
                        break
                    time.sleep(0.02)
                assert g.retrieve("zombie", registry.load("zombie").keys[:2]).version == 1
            assert time.perf_counter() - t0 < 2.0
        info = json.loads(json.dumps(reply.body))
        assert info["database"]["name"] == "zombie"
    finally:
        RedisStore("redis://127.0.0.1:6379/0", prefix=prefix).purge()


def test_racon_retriever_serve_starts_serves_and_stops_on_sigterm(tmp_path):
    import signal
    import subprocess
    import sys

    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    grpc_port, http_port = free_port(), free_port()
    cmd = [sys.executable, "-c", "from racon.cli import app; app()", "retriever", "serve"]
    cmd += ["--grpc-port", str(grpc_port), "--http-port", str(http_port)]
    cmd += ["--store", str(tmp_path / "store"), "--preload", "zombie"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        api = RestClient(f"http://127.0.0.1:{http_port}", timeout_s=2)
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            try:
                if api._send("GET", "/readyz").status == 200:
                    break
            except OSError:
                pass
            time.sleep(0.2)
        assert _names(api) == {"zombie": 1}
        with grpc.insecure_channel(f"127.0.0.1:{grpc_port}") as channel:
            reply = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(), timeout=5
            )
            assert reply.status == health_pb2.HealthCheckResponse.SERVING
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "stopping" in out


def test_invalid_settings_stop_the_process_before_it_listens(monkeypatch):
    from typer.testing import CliRunner

    from racon.cli import app

    monkeypatch.setenv("RACON_RETRIEVER_HTTP_PORT", "99999")
    result = CliRunner().invoke(app, ["retriever", "serve"])
    assert result.exit_code == 2 and "http_port" in result.output
