"""The trainer service end to end: a trainer process, two worker processes (one retrieving
through a retriever service on loopback), a worker killed mid-rollout, a late joiner, a
corrupt upload, the status command, and a clean stop. Ports are ephemeral; Redis (when one
answers on 127.0.0.1:6379) gets a key prefix of its own."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import grpc
import pytest
from safetensors import safe_open
from typer.testing import CliRunner

from racon.api.v1 import trainer_pb2 as pb
from racon.api.v1 import trainer_pb2_grpc as pb_grpc
from racon.cli import app
from racon.distributed.client import TrainerClient
from racon.distributed.codec import load_policy_bytes
from racon.distributed.coordinator import Action
from racon.distributed.errors import BadRollout
from racon.distributed.learner import build_policies
from racon.distributed.publish import latest_policy
from racon.env.observations import CONTROL_OBS_DIM, RETRIEVAL_OBS_DIM
from racon.rl.train import load_train_config
from racon.runtime.grpc_options import channel_options
from racon.runtime.retriever_server import ThreadedRetriever
from racon.runtime.settings import RetrieverSettings

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "train" / "smoke.yaml"
REDIS_URL = "redis://127.0.0.1:6379/0"
DEADLINE_S = 8.0  # a rollout of the smoke config takes about 0.3 s here
IDLE_S = 30.0


def _redis_prefix():
    try:
        import redis

        redis.Redis.from_url(REDIS_URL, socket_connect_timeout=1).ping()
    except Exception:
        return None
    return f"racon-test-{uuid.uuid4().hex[:10]}:policy:"


def _racon(*args: str, log: Path, env: dict) -> subprocess.Popen:
    cmd = [sys.executable, "-c", "from racon.cli import app; app()", *args]
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env, cwd=REPO)


def _until(what: str, predicate, timeout_s: float, logs: list[Path], every_s: float = 0.2):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    tails = "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in logs if p.exists())
    raise AssertionError(f"timed out waiting for {what}\n{tails}")


def _worker(status: dict, name: str) -> dict | None:
    return next((w for w in status["workers"] if w["name"] == name), None)


@pytest.fixture(scope="module")
def retriever(tmp_path_factory):
    settings = RetrieverSettings(
        grpc_port=0,
        http_port=0,
        store_dir=tmp_path_factory.mktemp("store"),
        preload=["locomotion", "cartwheel"],
    )
    with ThreadedRetriever(settings) as process:
        yield f"127.0.0.1:{process.grpc_port}"


def test_distributed_training_survives_a_killed_worker(tmp_path, retriever):
    prefix = _redis_prefix()
    env = {
        **os.environ,
        "RACON_TRAINER_LINGER_S": "10",
        "RACON_TRAINER_POLL_WAIT_S": "2",
        "RACON_WORKER_WAIT_S": "2",
        "RACON_WORKER_CONNECT_TIMEOUT_S": "60",
        "RACON_WORKER_ENV_THREADS": "1",
        "PYTHONUNBUFFERED": "1",
    }
    if prefix:
        env["RACON_TRAINER_POLICY_PREFIX"] = prefix
    run, port_file = tmp_path / "run", tmp_path / "port"
    logs = [tmp_path / n for n in ("trainer.log", "A.log", "B.log")]
    serve = [
        "trainer", "serve", str(SMOKE), "--set", "iterations=500", "--port", "0",
        "--port-file", str(port_file), "--run-dir", str(run),
        "--rollout-deadline-s", str(DEADLINE_S), "--idle-timeout-s", str(IDLE_S),
        *(["--redis", REDIS_URL] if prefix else []),
    ]  # fmt: skip
    procs = {"trainer": _racon(*serve, log=logs[0], env=env)}
    try:
        port = int(_until("the port file", lambda: port_file.exists() and port_file.read_text(),
                          90, logs))  # fmt: skip
        target = f"127.0.0.1:{port}"
        procs["A"] = _racon("trainer", "worker", "--trainer", target, "--name", "A",
                            log=logs[1], env=env)  # fmt: skip
        procs["B"] = _racon("trainer", "worker", "--trainer", target, "--name", "B",
                            "--retriever", retriever, log=logs[2], env=env)  # fmt: skip
        client = TrainerClient(target, timeout_s=10)

        # Two workers train together.
        def both_trained():
            st = client.status()
            ws = [_worker(st, n) for n in "AB"]
            return st["iteration"] >= 2 and all(w and w["rollouts_accepted"] for w in ws) and st

        st = _until("two workers training", both_trained, 90, logs)
        assert st["state"] in ("collecting", "learning") and st["samples"] >= 2 * 16 * 8
        assert st["metrics"]["perf/workers"] in (1.0, 2.0) and "reward/goal" in st["metrics"]

        # A corrupt rollout is refused with INVALID_ARGUMENT; training goes on.
        before = client.status()["iteration"]
        fake = client.register("corrupt-uploader", 16)
        stub = pb_grpc.TrainerServiceStub(grpc.insecure_channel(target, options=channel_options()))
        garbage = b"\x93NUMPY but not really" * 100
        chunks = [
            pb.RolloutChunk(header=pb.RolloutHeader(worker_id=fake.worker_id, task_id="x",
                                                    payload_bytes=len(garbage))),
            pb.RolloutChunk(data=garbage),
        ]  # fmt: skip
        with pytest.raises(grpc.RpcError) as err:
            stub.SubmitRollout(iter(chunks), timeout=10)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        with pytest.raises(BadRollout, match="missing"):
            client.submit(fake.worker_id, "x", 0, b"PK\x05\x06" + bytes(18))
        client.leave(fake.worker_id)
        st = client.status()
        assert st["rollouts_rejected_total"] == 2

        # A worker joining late gets the current version (and the weights Redis holds).
        late = client.register("late", 4)
        v_before = client.status()["policy_version"]
        answer = _until("a task for the late worker",  # WAIT while an update runs
                        lambda: (a := client.get_policy(late.worker_id, -1, wait_s=5)).action
                        is not Action.WAIT and a, 60, logs, every_s=0)  # fmt: skip
        v_after = client.status()["policy_version"]
        assert answer.action is Action.COLLECT and v_before <= answer.version <= v_after
        assert answer.version >= 2 and answer.weights
        cfg = load_train_config(SMOKE)
        ctrl, retr = build_policies(cfg, RETRIEVAL_OBS_DIM, CONTROL_OBS_DIM, 28)
        load_policy_bytes(answer.weights, ctrl, retr)
        if prefix:
            version, blob = latest_policy(REDIS_URL, "smoke", prefix)
            assert version >= answer.version
            if version == answer.version:
                assert blob == answer.weights
        client.leave(late.worker_id)
        _until("training after the corrupt upload",
               lambda: client.status()["iteration"] >= before + 2, 60, logs)  # fmt: skip

        # Kill A while it collects: it is dropped after the deadline, B trains on.
        def a_collecting():
            asked = time.monotonic()
            w = _worker(client.status(), "A") or {}
            return w.get("state") == "collecting" and {**w, "asked": asked}

        seen = _until("A collecting", a_collecting, 30, logs, every_s=0.02)
        procs["A"].send_signal(signal.SIGKILL)
        procs["A"].wait(10)
        # Rarely A finished its rollout between our look and the kill; then it is dropped
        # as a silent worker instead, after IDLE_S.
        mid_rollout = (_worker(client.status(), "A") or {}).get("state") == "collecting"
        st = _until("A dropped",
                    lambda: (s := client.status()) and _worker(s, "A") is None and s,
                    (DEADLINE_S if mid_rollout else IDLE_S) + 30, logs)  # fmt: skip
        if mid_rollout:
            assert time.monotonic() - seen["asked"] >= seen["deadline_in_s"] - 0.3  # deadline
            assert any("(A) dropped: no rollout" in e for e in st["events"])
        assert st["workers_dropped_total"] >= 1
        b_before = _worker(st, "B")["rollouts_accepted"]
        it_dropped = st["iteration"]
        st = _until("B training alone",
                    lambda: (s := client.status())["iteration"] >= it_dropped + 2 and s,
                    60, logs)  # fmt: skip
        assert _worker(st, "B")["rollouts_accepted"] >= b_before + 1  # one may be pooled
        assert st["metrics"]["perf/workers"] == 1.0

        # The status command.
        out = CliRunner().invoke(app, ["trainer", "status", "--trainer", target, "--json"])
        assert out.exit_code == 0, out.output
        shown = json.loads(out.output)
        assert shown["run_name"] == "smoke" and shown["iteration"] >= it_dropped + 2
        assert [w["name"] for w in shown["workers"]] == ["B"]
        out = CliRunner().invoke(app, ["trainer", "status", "--trainer", target])
        assert out.exit_code == 0 and "samples/s" in out.output and "B" in out.output

        # SIGTERM: the update in progress finishes, a checkpoint is written, B is told STOP.
        procs["trainer"].send_signal(signal.SIGTERM)
        assert procs["trainer"].wait(60) == 0, logs[0].read_text()[-3000:]
        assert procs["B"].wait(60) == 0, logs[2].read_text()[-3000:]
        with safe_open(str(run / "last.safetensors"), framework="pt") as f:
            meta = f.metadata()
        final = int(meta["iteration"])
        assert final >= it_dropped + 2 and json.loads(meta["config"])["name"] == "smoke"
        rows = (run / "metrics.csv").read_text().strip().splitlines()
        assert len(rows) == final + 1  # header and one row per update
    except BaseException:
        for p in logs:  # shown by pytest with the failure
            print(f"--- {p.name}\n{p.read_text()[-4000:] if p.exists() else ''}")
        raise
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)
        if prefix:
            import redis

            r = redis.Redis.from_url(REDIS_URL)
            for key in r.scan_iter(match=f"{prefix}*"):
                r.delete(key)
            r.close()
