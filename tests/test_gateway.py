"""The web gateway: geometry export, the JSON edge, recordings, and the WebSocket bridge
against a real controller on loopback (ephemeral ports)."""

from __future__ import annotations

import asyncio
import json
import math
import time
from urllib import error, request

import mujoco
import numpy as np
import pytest
import websockets

from racon.api.controller_server import ThreadedController
from racon.api.v1 import controller_pb2 as pb
from racon.gateway import frames as fj
from racon.gateway.bridge import Outbox
from racon.gateway.model import body_poses, export_model
from racon.gateway.recording import FrameRecorder, RecordingError, play, read_recording
from racon.gateway.server import ThreadedGateway
from racon.gateway.settings import GatewaySettings
from racon.serving.settings import ControllerSettings
from racon.sim.humanoid import load_model

DBS = ["cartwheel", "zombie"]


# --- geometry ----------------------------------------------------------------------------


def test_exported_geometry_poses_like_mujoco():
    model = load_model()
    spec = json.loads(json.dumps(export_model(model)))  # what the browser gets
    assert spec["nq"] == model.nq and len(spec["bodies"]) == model.nbody - 1 == 15
    assert len(spec["joint_names"]) == 28
    kinds = {g["type"] for b in spec["bodies"] for g in b["geoms"]}
    assert kinds == {"sphere", "capsule", "box"}  # the floor plane is the world's, not exported
    assert sum(len(b["geoms"]) for b in spec["bodies"]) == 15
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.zeros(model.nq)
        q[:3] = rng.normal(size=3)
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = rng.uniform(-1.5, 1.5, size=model.nq - 7)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos, rot = body_poses(spec, q)
        assert np.abs(pos - data.xpos[1:]).max() < 1e-9
        assert np.abs(np.abs((rot * data.xquat[1:]).sum(axis=1)) - 1).max() < 1e-9


# --- the JSON edge -----------------------------------------------------------------------


def _frame() -> pb.CharacterFrame:
    return pb.CharacterFrame(
        session_id="abc",
        tick=7,
        sim_time_s=0.2,
        mode=pb.CONTROL_MODE_KINEMATIC,
        policy_version="kinematic",
        root_position_m=[1.0, 2.0, 0.9],
        root_orientation_wxyz=[1, 0, 0, 0],
        root_velocity_mps=[0.5, 0, 0],
        joint_angles_rad=[0.1234567] * 28,
        body_positions_m=[0.0] * 45,
        reference=pb.ReferencePose(database="zombie", clip_id=3, joint_angles_rad=[0.0] * 28),
        goal=pb.GoalEcho(goal_id=4, direction_rad=1.0, speed_mps=1.5, database="zombie"),
    )


def test_frames_become_json_with_the_proto_names():
    out = fj.response_to_json(pb.DriveResponse(frame=_frame()))
    assert out["type"] == "frame" and out["mode"] == "kinematic" and out["tick"] == 7
    assert out["joint_angles_rad"][0] == 0.12346 and len(out["body_positions_m"]) == 45
    assert out["reference"]["database"] == "zombie" and out["goal"]["goal_id"] == 4
    json.dumps(out)
    err = fj.response_to_json(
        pb.DriveResponse(
            error=pb.DriveError(kind=pb.DRIVE_ERROR_KIND_UNKNOWN_DATABASE, message="x", goal_id=9)
        )
    )
    assert err == {"type": "error", "kind": "unknown_database", "message": "x", "goal_id": 9}


def test_goal_messages_become_drive_requests():
    r = fj.goal_from_json({"type": "goal", "stick": {"x": 0.5, "y": -0.25}, "goal_id": 3})
    assert r.goal.WhichOneof("command") == "stick" and r.goal.stick.y == -0.25
    assert r.goal.goal_id == 3
    r = fj.goal_from_json(
        {"velocity": {"direction_rad": 1.0, "speed_mps": 2}, "database": "zombie",
         "push": {"x": 1, "y": 0, "z": 0}}
    )  # fmt: skip
    assert r.goal.velocity.speed_mps == 2 and r.goal.database == "zombie"
    assert r.goal.HasField("perturbation") and r.goal.perturbation.delta_vx_mps == 1
    r = fj.goal_from_json({"database": "cartwheel"})
    assert r.goal.WhichOneof("command") is None


@pytest.mark.parametrize(
    "msg",
    [
        {"stick": {"x": 1, "y": 0}, "velocity": {"speed_mps": 1}},
        {"stick": {"x": "fast", "y": 0}},
        {"stick": {"x": True, "y": 0}},
        {"stick": [1, 0]},
        {"database": 5},
        {"database": "x" * 200},
        {"goal_id": -1},
        {"goal_id": 1.5},
        {"goal_id": 2**60},
    ],
)
def test_malformed_goals_are_refused(msg):
    with pytest.raises(fj.MessageError):
        fj.goal_from_json(msg)


@pytest.mark.parametrize(
    "text",
    [
        '{"type": "goal", "stick": {"x": NaN}}',
        '{"type":"goal","speed":1e400}',
        "[1]",
        "{",
        '{"a":1}',
    ],
)
def test_unparseable_messages_are_refused(text):
    with pytest.raises(fj.MessageError):
        fj.parse_message(text)


def test_outbox_keeps_the_latest_frame_and_every_error():
    async def main():
        box = Outbox()
        for k in range(5):
            box.put_frame({"type": "frame", "tick": k})
        box.put({"type": "error", "kind": "invalid_goal"})
        out = await box.take()
        assert [m["type"] for m in out] == ["error", "frame"]
        assert out[1]["tick"] == 4 and out[1]["gateway_dropped"] == 4
        box.close()
        assert await box.take() == []

    asyncio.run(main())


# --- recordings --------------------------------------------------------------------------


def _fake(session: str, k: int) -> dict:
    return {"type": "frame", "session_id": session, "sim_time_s": k / 30, "tick": k,
            "reference": {"database": "zombie"}}  # fmt: skip


def test_recordings_round_trip_and_replay_at_pace(tmp_path):
    path = tmp_path / "rec.jsonl"
    with FrameRecorder(path, source="test", controller={"databases": DBS}) as rec:
        for k in range(12):
            rec.write(_fake("a" if k % 3 else "b", k))
        rec.write({"type": "error", "kind": "invalid_goal", "message": "m"})
    first = read_recording(path)
    assert first.session_id == "b" and first.sessions == ["b", "a"] and len(first.frames) == 4
    a = read_recording(path, "a")
    assert [f["tick"] for f in a.frames] == [1, 2, 4, 5, 7, 8, 10, 11]
    assert a.summary()["databases"] == ["zombie"] and a.header["controller"]["databases"] == DBS
    with pytest.raises(RecordingError, match="no session"):
        read_recording(path, "zzz")
    sent = []

    async def send(f):
        sent.append((time.monotonic(), f))

    t0 = time.monotonic()
    assert asyncio.run(play(a, send, speed=2.0, loop=False)) == 8
    # sim time 1/30 .. 11/30 s at twice the pace: about 0.17 s in all
    assert 0.1 < sent[-1][0] - t0 < 0.6
    assert [f["replay"]["index"] for _, f in sent] == list(range(8))


@pytest.mark.parametrize(
    "content, match",
    [
        ("", "empty"),
        ('{"type": "frame"}\n', "no header"),
        ('{"type": "header", "format": "racon-frames", "version": 99}\n', "version 99"),
        ('{"type": "header", "format": "racon-frames", "version": 1}\nnot json\n', "not JSON"),
        ('{"type": "header", "format": "racon-frames", "version": 1}\n', "no frames"),
    ],
)
def test_bad_recordings_say_what_is_wrong(tmp_path, content, match):
    path = tmp_path / "bad.jsonl"
    path.write_text(content)
    with pytest.raises(RecordingError, match=match):
        read_recording(path)


# --- the bridge against a real controller --------------------------------------------------


@pytest.fixture(scope="module")
def controller():
    settings = ControllerSettings(
        port=0, metrics_port=None, slots=4, threads=1, databases=DBS, checkpoint_poll_s=0
    )
    with ThreadedController(settings) as proc:
        yield proc


@pytest.fixture(scope="module")
def gateway(controller, tmp_path_factory):
    record = tmp_path_factory.mktemp("rec") / "view.jsonl"
    settings = GatewaySettings(
        port=0,
        controller_address=f"127.0.0.1:{controller.port}",
        retriever_url="http://127.0.0.1:9",  # nothing listens: the picker says so
        record=record,
        web_dir=tmp_path_factory.mktemp("web"),  # empty: the page explains how to build it
    )
    with ThreadedGateway(settings) as server:
        yield server


def _get(url: str):
    try:
        with request.urlopen(url, timeout=10) as resp:
            return resp.status, resp.headers.get("content-type", ""), resp.read()
    except error.HTTPError as exc:
        return exc.code, exc.headers.get("content-type", ""), exc.read()


@pytest.mark.e2e
def test_http_routes(gateway):
    status, ctype, body = _get(gateway.url + "api/model")
    assert status == 200 and json.loads(body)["format"] == "racon-humanoid-geometry"
    status, _, body = _get(gateway.url + "api/config")
    assert json.loads(body)["mode"] == "live"
    status, _, body = _get(gateway.url + "api/status")
    assert status == 200 and json.loads(body)["databases"] == DBS
    status, _, body = _get(gateway.url + "api/databases")
    listed = json.loads(body)
    assert [d["name"] for d in listed["databases"]] == DBS
    assert all(d["controller"] and d["retriever"] is None for d in listed["databases"])
    assert listed["retriever_error"]
    status, ctype, body = _get(gateway.url)
    assert status == 503 and b"make web" in body
    status, ctype, _ = _get(gateway.url + "nope.js")
    assert status == 404 and ctype.startswith("application/problem+json")


async def _drive(url: str, first: dict, script, origin: str | None = None):
    headers = {"Origin": origin} if origin else None
    async with websockets.connect(url, additional_headers=headers) as ws:
        hello = json.loads(await ws.recv())
        await ws.send(json.dumps({"type": "goal", **first}))
        return hello, await script(ws)


async def _messages(ws, n_frames: int, timeout: float = 10.0) -> list[dict]:
    out, frames = [], 0
    deadline = time.monotonic() + timeout
    while frames < n_frames:
        msg = json.loads(await asyncio.wait_for(ws.recv(), deadline - time.monotonic()))
        out.append(msg)
        frames += msg["type"] == "frame"
    return out


@pytest.mark.e2e
def test_websocket_bridge_frames_goals_errors_and_pings(gateway):
    url = f"ws://127.0.0.1:{gateway.port}/ws/drive"

    async def script(ws):
        start = time.monotonic()
        first = await _messages(ws, 30)
        elapsed = time.monotonic() - start
        await ws.send(json.dumps({"type": "goal", "velocity": {"direction_rad": 1.0,
                                  "speed_mps": 0.8}, "goal_id": 2}))  # fmt: skip
        await ws.send(json.dumps({"type": "goal", "database": "nope", "goal_id": 3}))
        await ws.send('{"type": "goal", "stick": {"x": NaN, "y": 0}}')
        await ws.send(json.dumps({"type": "ping", "t": 42}))
        await ws.send(json.dumps({"type": "warp"}))
        await ws.send(json.dumps({"type": "goal", "database": "zombie", "goal_id": 4}))
        later = await _messages(ws, 60)
        return first, elapsed, later

    hello, (first, elapsed, later) = asyncio.run(
        _drive(url, {"database": "cartwheel", "stick": {"x": 0.0, "y": 0.0}, "goal_id": 1}, script)
    )
    assert hello["type"] == "hello" and hello["controller"]["databases"] == DBS
    frames = [m for m in first if m["type"] == "frame"]
    assert len(frames) == 30 and 0.5 < elapsed < 3.0  # 30 Hz, with room for a busy machine
    assert frames[-1]["goal"]["database"] == "cartwheel" and frames[-1]["mode"] == "kinematic"
    assert len(frames[-1]["joint_angles_rad"]) == 28
    kinds = [(m["type"], m.get("kind")) for m in later if m["type"] != "frame"]
    assert ("error", "unknown_database") in kinds and ("pong", None) in kinds
    assert kinds.count(("error", "invalid_message")) == 2  # NaN, unknown type
    pong = next(m for m in later if m["type"] == "pong")
    assert pong["t"] == 42
    frames = [m for m in later if m["type"] == "frame"]
    assert frames[-1]["goal"]["goal_id"] == 4 and frames[-1]["goal"]["database"] == "zombie"
    assert frames[-1]["goal"]["speed_mps"] == pytest.approx(0.8)  # database-only keeps speed
    assert frames[-1]["goal"]["direction_rad"] == pytest.approx(1.0, abs=1e-4)
    assert frames[-1]["reference"]["database"] == "zombie"  # retrieved within 2 s
    # The recorder of `racon view --record` saw the same frames.
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        gateway.ctx.recorder._file.flush()
        try:
            rec = read_recording(gateway.settings.record)
            if len(rec.frames) >= 90:
                break
        except RecordingError:
            pass
        time.sleep(0.2)
    assert len(rec.frames) >= 90 and rec.header["source"].startswith("racon view")


@pytest.mark.e2e
def test_bad_first_goal_ends_the_session_with_its_status(gateway):
    url = f"ws://127.0.0.1:{gateway.port}/ws/drive"

    async def script(ws):
        msgs = []
        with pytest.raises(websockets.ConnectionClosed) as closed:
            while True:
                msgs.append(json.loads(await asyncio.wait_for(ws.recv(), 10)))
        return msgs, closed.value.rcvd.code

    _, (msgs, code) = asyncio.run(_drive(url, {"database": "nope"}, script))
    assert msgs[-1]["type"] == "end" and msgs[-1]["code"] == "INVALID_ARGUMENT"
    assert code == 1008


@pytest.mark.e2e
def test_foreign_origins_cannot_open_sessions(gateway):
    url = f"ws://127.0.0.1:{gateway.port}/ws/drive"

    async def main():
        with pytest.raises(websockets.InvalidStatus):
            async with websockets.connect(
                url, additional_headers={"Origin": "http://evil.example"}
            ):
                pass
        own = f"http://127.0.0.1:{gateway.port}"
        async with websockets.connect(url, additional_headers={"Origin": own}) as ws:
            assert json.loads(await ws.recv())["type"] == "hello"

    asyncio.run(main())


@pytest.mark.e2e
def test_replay_mode_serves_a_recording(tmp_path):
    path = tmp_path / "rec.jsonl"
    with FrameRecorder(path, source="test") as rec:
        for k in range(20):
            rec.write(_fake("s1", k))
    settings = GatewaySettings(port=0, replay=path, replay_speed=4.0, web_dir=tmp_path)
    with ThreadedGateway(settings) as gw:
        _, _, body = _get(gw.url + "api/config")
        config = json.loads(body)
        assert config["mode"] == "replay" and config["recording"]["frames"] == 20
        _, _, body = _get(gw.url + "api/databases")
        assert [d["name"] for d in json.loads(body)["databases"]] == ["zombie"]

        async def main():
            async with websockets.connect(f"ws://127.0.0.1:{gw.port}/ws/replay") as ws:
                hello = json.loads(await ws.recv())
                got = [json.loads(await asyncio.wait_for(ws.recv(), 5)) for _ in range(25)]
            async with websockets.connect(f"ws://127.0.0.1:{gw.port}/ws/drive") as ws:
                end = json.loads(await ws.recv())
            return hello, got, end

        hello, got, end = asyncio.run(main())
    assert hello["mode"] == "replay"
    assert [f["tick"] for f in got[:20]] == list(range(20))
    assert got[20]["replay"]["loop"] == 1 and got[20]["tick"] == 0  # it starts over
    assert end["type"] == "end" and end["code"] == "FAILED_PRECONDITION"
    assert math.isclose(read_recording(path).duration_s, 19 / 30)
