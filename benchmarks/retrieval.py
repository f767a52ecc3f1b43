"""Retrieval benchmark (`racon bench retrieval`): prints a JSON summary, writes
benchmarks/results/retrieval.json.

Measured in one run, against the exact (brute-force) index as ground truth:

- 50k keys: real Bandai locomotion features (the three bandai_* databases merged, 50,000
  of their 60,100 clips indexed; the 10,100 others are the queries: real states the index
  has never seen). Recall@1 of the default HNSW settings, an ef sweep, single-query p50/p99
  in process, index build time and memory.
- 1M keys: the same real normalised keys, each repeated 20 times with small Gaussian noise
  (sigma 0.05 key standard deviations; augmented, not captured), same figures.
- over gRPC on loopback, against a retriever in its own process: Retrieve p50/p99 next to an
  empty request (grpc.health.v1 Check) to the same server, interleaved in the same run;
  RetrieveBatch of 256 queries, queries/s.
- POST /databases of the 50k-clip database (zipped `racon db build` folder): from the
  start of the upload to the first gRPC answer from it.

Needs the Bandai databases (`racon db build configs/databases/bandai_*.yaml`, cached in
~/.cache/racon/databases); `--quick` runs everything small on the committed databases.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from racon.database import registry
from racon.database.build import MIN_KEY_STD
from racon.database.clipdb import ClipDatabase
from racon.retrieval import ExactIndex, HnswIndex, HnswSettings, LocalRetriever, normalize

RESULTS = Path(__file__).resolve().parent / "results" / "retrieval.json"
BANDAI = ("bandai_walk", "bandai_turns", "bandai_run")
QUICK = ("locomotion", "cartwheel", "zombie")


def rss_bytes() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def percentiles_us(samples_s: list[float]) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {
        "p50_us": round(float(np.percentile(a, 50)), 1),
        "p90_us": round(float(np.percentile(a, 90)), 1),
        "p99_us": round(float(np.percentile(a, 99)), 1),
        "n": int(a.size),
    }


def merge(dbs: list[ClipDatabase], name: str, clips: np.ndarray | None = None) -> ClipDatabase:
    """One database holding every motion of ``dbs``; only ``clips`` (indices into the
    concatenated clips) are kept as clips when given. Key statistics are recomputed."""
    frame_off = np.cumsum([0] + [d.qpos.shape[0] for d in dbs[:-1]])
    motion_off = np.cumsum([0] + [d.motion_start.size for d in dbs[:-1]])
    clip_start = np.concatenate([d.clip_start + o for d, o in zip(dbs, frame_off, strict=True)])
    clip_motion = np.concatenate(
        [d.clip_motion + o for d, o in zip(dbs, motion_off, strict=True)]
    ).astype(np.int32)
    keys = np.concatenate([d.keys for d in dbs])
    if clips is not None:
        clip_start, clip_motion, keys = clip_start[clips], clip_motion[clips], keys[clips]
    mean = keys.mean(axis=0).round(5)
    std = np.maximum(keys.std(axis=0), MIN_KEY_STD).round(5)
    qpos = np.concatenate([d.qpos for d in dbs])
    base = dbs[0].manifest
    manifest = {
        **base,
        "name": name,
        "description": "benchmark: " + " + ".join(d.name for d in dbs),
        "num_clips": int(keys.shape[0]),
        "num_motions": int(sum(d.motion_start.size for d in dbs)),
        "num_frames": int(qpos.shape[0]),
        "duration_s": round(qpos.shape[0] / dbs[0].fps, 2),
        "key_mean": mean.tolist(),
        "key_std": std.tolist(),
        "licences": {k: v for d in dbs for k, v in d.manifest["licences"].items()},
        "sources": [s for d in dbs for s in d.manifest["sources"]],
        "motions": [m for d in dbs for m in d.manifest["motions"]],
    }
    db = ClipDatabase(
        manifest=manifest,
        qpos=qpos,
        motion_start=np.concatenate(
            [d.motion_start + o for d, o in zip(dbs, frame_off, strict=True)]
        ),
        motion_length=np.concatenate([d.motion_length for d in dbs]),
        clip_start=clip_start,
        clip_motion=clip_motion,
        keys=keys,
        key_mean=mean.astype(np.float32),
        key_std=std.astype(np.float32),
    )
    db.validate()
    return db


def recall_at_1(ids: np.ndarray, dist: np.ndarray, truth_ids, truth_dist) -> float:
    """Hits of the nearest neighbour; an equally near key (a duplicate) counts as a hit."""
    hit = (ids[:, 0] == truth_ids[:, 0]) | np.isclose(
        dist[:, 0], truth_dist[:, 0], rtol=1e-5, atol=1e-7
    )
    return round(float(hit.mean()), 5)


def index_figures(
    keys: np.ndarray,
    queries: dict[str, np.ndarray],
    settings: HnswSettings,
    ef_sweep: tuple[int, ...],
    latency_n: int,
) -> tuple[dict, HnswIndex]:
    out: dict = {"keys": int(keys.shape[0]), "dim": int(keys.shape[1])}
    rss0 = rss_bytes()
    t0 = time.perf_counter()
    hnsw = HnswIndex(keys, settings)
    out["build_s"] = round(time.perf_counter() - t0, 2)
    out["build_rss_delta_mb"] = round((rss_bytes() - rss0) / 2**20, 1)
    out["index_bytes_estimate_mb"] = round(hnsw.nbytes / 2**20, 1)
    out["keys_mb"] = round(keys.nbytes / 2**20, 1)
    exact = ExactIndex(keys)
    truth = {}
    t0 = time.perf_counter()
    for kind, q in queries.items():
        truth[kind] = exact.search(q)
    out["exact_batch_s_per_query_us"] = round(
        (time.perf_counter() - t0) / sum(len(q) for q in queries.values()) * 1e6, 1
    )
    del exact
    out["recall_at_1"] = {
        kind: recall_at_1(*hnsw.search(q), *truth[kind]) for kind, q in queries.items()
    }
    sweep = []
    for ef in ef_sweep:
        hnsw.set_ef(ef)
        row = {"ef": ef}
        for kind, q in queries.items():
            row[f"recall_{kind}"] = recall_at_1(*hnsw.search(q), *truth[kind])
        lat = []
        q = queries["held_out"]
        for i in range(min(latency_n, len(q))):
            t = time.perf_counter()
            hnsw.search(q[i : i + 1])
            lat.append(time.perf_counter() - t)
        row.update(percentiles_us(lat))
        sweep.append(row)
    default_ef = settings.ef_for(len(hnsw))
    hnsw.set_ef(default_ef)
    out["ef"] = default_ef
    out["ef_sweep"] = sweep
    return out, hnsw


def single_query_latency(retriever: LocalRetriever, name: str, raw: np.ndarray, n: int) -> dict:
    """LocalRetriever.retrieve of one raw query: validation, normalisation, search."""
    for i in range(200):  # warm up
        retriever.retrieve(name, raw[i % len(raw)])
    lat = []
    for i in range(n):
        q = raw[i % len(raw)]
        t = time.perf_counter()
        retriever.retrieve(name, q)
        lat.append(time.perf_counter() - t)
    return percentiles_us(lat)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(db_path: Path, preload: str, store: Path) -> tuple[subprocess.Popen, int, int]:
    grpc_port, http_port = free_port(), free_port()
    env = {**os.environ, "RACON_DB_PATH": f"{db_path}:{registry.default_dir()}"}
    command = [sys.executable, "-c", "from racon.cli import app; app()", "retriever", "serve"]
    command += ["--grpc-port", str(grpc_port), "--http-port", str(http_port)]
    command += ["--store", str(store), "--preload", preload]
    proc = subprocess.Popen(
        command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    from urllib import error, request

    deadline = time.time() + 300
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"retriever exited: {proc.stderr.read()[-2000:]}")
        try:
            with request.urlopen(f"http://127.0.0.1:{http_port}/readyz", timeout=1) as r:
                if r.status == 200:
                    return proc, grpc_port, http_port
        except (error.URLError, OSError):
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("retriever did not become ready")


def grpc_figures(grpc_port: int, name: str, raw: np.ndarray, n: int, batches: int) -> dict:
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    from racon.api import convert
    from racon.api.v1 import retriever_pb2_grpc as pb_grpc
    from racon.runtime.grpc_options import channel_options

    channel = grpc.insecure_channel(f"127.0.0.1:{grpc_port}", options=channel_options())
    grpc.channel_ready_future(channel).result(timeout=30)
    stub = pb_grpc.RetrieverServiceStub(channel)
    health = health_pb2_grpc.HealthStub(channel)
    empty = health_pb2.HealthCheckRequest()
    requests = [
        convert.retrieve_request(name, raw[i], None, 1, "locomotion-v1") for i in range(256)
    ]
    for i in range(300):  # warm up both paths
        health.Check(empty, timeout=5)
        stub.Retrieve(requests[i % 256], timeout=5)
    t_empty, t_retr = [], []
    for i in range(n):  # interleaved, so both see the same machine noise
        t = time.perf_counter()
        health.Check(empty, timeout=5)
        t_empty.append(time.perf_counter() - t)
        t = time.perf_counter()
        stub.Retrieve(requests[i % 256], timeout=5)
        t_retr.append(time.perf_counter() - t)
    e, r = percentiles_us(t_empty), percentiles_us(t_retr)
    out = {
        "empty_request": e,
        "retrieve": r,
        "ratio_p50": round(r["p50_us"] / e["p50_us"], 3),
        "ratio_p99": round(r["p99_us"] / e["p99_us"], 3),
    }
    batch = convert.batch_request(name, raw[:256], None, 1, "locomotion-v1")
    for _ in range(5):
        stub.RetrieveBatch(batch, timeout=10)
    t = time.perf_counter()
    for _ in range(batches):
        stub.RetrieveBatch(batch, timeout=10)
    elapsed = time.perf_counter() - t
    out["retrieve_batch_256"] = {
        "batches": batches,
        "queries_per_s": round(batches * 256 / elapsed),
        "ms_per_batch": round(elapsed / batches * 1e3, 2),
    }
    channel.close()
    return out


def post_figures(http_port: int, grpc_port: int, folder: Path, name: str, probe) -> dict:
    from racon.api.client import GrpcRetriever
    from racon.api.rest_client import RestClient, zip_database

    t0 = time.perf_counter()
    archive = zip_database(folder)
    t_zip = time.perf_counter() - t0
    t0 = time.perf_counter()
    reply = RestClient(f"http://127.0.0.1:{http_port}", timeout_s=600).register(
        name, [(f"{name}.zip", archive)]
    )
    if reply.status != 201:
        raise RuntimeError(f"POST /databases failed: {reply.status} {reply.body}")
    with GrpcRetriever(f"127.0.0.1:{grpc_port}", timeout_s=10) as g:
        result = g.retrieve(name, probe)
    served = time.perf_counter() - t0
    return {
        "clips": reply.body["database"]["clips"],
        "upload_mb": round(len(archive) / 2**20, 1),
        "zip_s": round(t_zip, 2),
        "upload_to_served_s": round(served, 2),
        "server_timings_s": reply.body["timings_s"],
        "answered_version": result.version,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small run on the committed databases")
    ap.add_argument("--skip-1m", action="store_true", help="leave out the 1M-key figures")
    ap.add_argument("--skip-services", action="store_true", help="leave out gRPC and REST")
    ap.add_argument("--out", type=Path, default=None, help=f"results file (default {RESULTS})")
    args = ap.parse_args()
    out_path = args.out or (None if args.quick else RESULTS)

    started = time.perf_counter()
    rng = np.random.default_rng(0)
    names = QUICK if args.quick else BANDAI
    dbs = [registry.load(n) for n in names]
    total = sum(d.num_clips for d in dbs)
    n_index = min(50_000, total - 2000) if not args.quick else int(total * 0.8)
    perm = rng.permutation(total)
    indexed, held_out = np.sort(perm[:n_index]), perm[n_index:]
    name = "bench-50k" if not args.quick else "bench-quick"
    db = merge(dbs, name, indexed)
    all_raw = np.concatenate([d.keys for d in dbs])
    raw_held = all_raw[held_out][:2000].astype(np.float32)
    weights = rng.uniform(0.5, 1.5, raw_held.shape).astype(np.float32)
    settings = HnswSettings()
    report: dict = {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
        },
        "hnsw_settings": dataclasses.asdict(settings),
        "data": {
            "databases": list(names),
            "clips_total": int(total),
            "indexed": int(n_index),
            "queries": "held-out real clip keys (never indexed)",
        },
    }
    keys = db.normalized_keys()
    queries = {
        "held_out": normalize(db, raw_held),
        "weighted": weights * normalize(db, raw_held),
    }
    print(f"[50k] {n_index} keys from {total} clips of {', '.join(names)}", file=sys.stderr)
    figures, _ = index_figures(keys, queries, settings, (16, 32, 64, 128, 256), 3000)
    retriever = LocalRetriever()
    retriever.register(name, db)
    figures["local_retrieve_single"] = single_query_latency(retriever, name, raw_held, 5000)
    report["k50"] = figures

    if not args.skip_1m:
        size = 1_000_000 if not args.quick else 3 * n_index
        copies = -(-size // n_index)
        print(f"[1M] {size} keys: {n_index} real + noisy copies", file=sys.stderr)
        big = np.concatenate(
            [keys] + [keys + 0.05 * rng.standard_normal(keys.shape).astype(np.float32)
                      for _ in range(copies - 1)]
        )[:size].astype(np.float32)  # fmt: skip
        qn = queries["held_out"][:1000]
        big_queries = {"held_out": qn, "weighted": queries["weighted"][:1000]}
        figures, hnsw = index_figures(big, big_queries, settings, (64, 128, 256), 2000)
        figures["augmentation"] = (
            f"the {n_index} real keys, then noisy copies (+N(0, 0.05^2) in normalised units)"
        )
        del hnsw, big
        report["m1"] = figures

    if not args.skip_services:
        tmp = Path(tempfile.mkdtemp(prefix="racon-bench-"))
        try:
            db.save(tmp / "dbs" / name)
            print("[services] starting a retriever process", file=sys.stderr)
            proc, grpc_port, http_port = start_server(tmp / "dbs", name, tmp / "store")
            try:
                report["grpc"] = grpc_figures(grpc_port, name, raw_held, 3000, 100)
                print("[services] POST /databases of the 50k database", file=sys.stderr)
                report["post_databases"] = post_figures(
                    http_port, grpc_port, tmp / "dbs" / name, f"{name}-upload", raw_held[:1]
                )
            finally:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=30)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    report["targets"] = targets(report)
    report["wall_s"] = round(time.perf_counter() - started, 1)
    text = json.dumps(report, indent=1)
    print(text)
    if out_path:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(text + "\n")


def targets(r: dict) -> dict:
    """The issue's targets, met or not, from the figures above."""
    t = {}
    k50 = r["k50"]
    t["recall_at_1_50k>=0.99"] = min(k50["recall_at_1"].values()) >= 0.99
    t["local_p99_50k<=200us"] = k50["local_retrieve_single"]["p99_us"] <= 200
    if "m1" in r:
        t["recall_at_1_1m>=0.99"] = min(r["m1"]["recall_at_1"].values()) >= 0.99
    if "grpc" in r:
        g = r["grpc"]
        t["grpc_p50_within_1.5x_empty"] = g["ratio_p50"] <= 1.5
        t["grpc_p99_within_1.5x_empty"] = g["ratio_p99"] <= 1.5
        t["batch256>=20000qps"] = g["retrieve_batch_256"]["queries_per_s"] >= 20_000
    if "post_databases" in r:
        t["post_50k<=30s"] = r["post_databases"]["upload_to_served_s"] <= 30
    return t


if __name__ == "__main__":
    main()
