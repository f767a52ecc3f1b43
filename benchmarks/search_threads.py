"""Benchmark: one batched HNSW search on one thread against two, by batch size.

The controller sends one tick's retrievals as one batch (about 20 queries a tick with 100
characters, 60 with 256 in training), and ``HnswIndex.search`` picks how many threads
hnswlib's ``knn_query`` uses from the batch's size. hnswlib starts its threads afresh on
every call, so a small batch can be slower on two threads than on one. This measures the
crossover on the committed ``locomotion`` database's index (the keys the controller and
training search), with weighted queries like the retrieval policy's, one and two threads
interleaved in rounds so that a background load hits both alike. Both give the same answers
(each query is searched on its own); only the time differs.

    python benchmarks/search_threads.py [--out benchmarks/results/search_threads.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from racon.database import registry
from racon.retrieval.retriever import local_retriever


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database", default="locomotion")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=200, help="searches per measurement")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/search_threads.json"))
    args = parser.parse_args()

    db = registry.load(args.database)
    index = local_retriever({args.database: db}).entry(args.database).index
    rng = np.random.default_rng(0)
    # Real states of the database as queries, normalised like the retriever's and weighted
    # by random per-feature weights in the range the retrieval policy's actions give.
    keys = (db.keys - db.key_mean) / db.key_std
    sizes = (8, 16, 24, 32, 48, 64, 128, 256)
    per_size: dict[int, dict[int, list[float]]] = {n: {1: [], 2: []} for n in sizes}
    for _ in range(args.rounds):
        for n in sizes:
            rows = rng.integers(0, len(keys), n)
            weights = np.exp(rng.uniform(-1.0, 1.0, (n, keys.shape[1])))
            q = (weights * keys[rows]).astype(np.float32)
            answers = {}
            for threads in (1, 2):
                index._index.knn_query(q, k=1, num_threads=threads)  # warm
                t0 = time.perf_counter()
                for _ in range(args.calls):
                    labels, _ = index._index.knn_query(q, k=1, num_threads=threads)
                per_size[n][threads].append((time.perf_counter() - t0) / args.calls)
                answers[threads] = labels
            if not np.array_equal(answers[1], answers[2]):
                raise SystemExit(f"batch of {n}: one and two threads gave different answers")
    result = {
        "benchmark": "search_threads",
        "database": args.database,
        "keys": len(index),
        "ef": index.ef,
        "rounds": args.rounds,
        "calls_per_measurement": args.calls,
        "by_batch_size": [
            {
                "queries": n,
                "one_thread_ms": round(float(np.median(per_size[n][1])) * 1e3, 4),
                "two_threads_ms": round(float(np.median(per_size[n][2])) * 1e3, 4),
                "two_over_one": round(
                    float(np.median(per_size[n][2]) / np.median(per_size[n][1])), 3
                ),
            }
            for n in sizes
        ],
        "loadavg_1m_at_end": round(os.getloadavg()[0], 2),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(json.dumps(result, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
