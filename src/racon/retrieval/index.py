"""Nearest-neighbour indexes over database keys: HNSW for serving, brute force for truth.

Both answer ``search(queries (N, D) float32, k) -> (ids (N, k) int64, distances (N, k)
float32)``. Distances are **squared** Euclidean distances for both (what hnswlib's ``l2``
space returns), nearest first, so the two indexes can be compared number for number.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, fields
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class KnnIndex(Protocol):
    dim: int

    def __len__(self) -> int: ...

    def search(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """ids (N, k) int64 and squared L2 distances (N, k) float32, nearest first."""
        ...


def _as_keys(keys: np.ndarray) -> np.ndarray:
    keys = np.ascontiguousarray(keys, dtype=np.float32)
    if keys.ndim != 2 or keys.shape[0] == 0:
        raise ValueError(f"keys must be a non-empty (N, D) array, got shape {keys.shape}")
    if not np.all(np.isfinite(keys)):
        raise ValueError("keys hold NaN or infinite values")
    return keys


def _as_queries(queries: np.ndarray, dim: int, k: int, size: int) -> np.ndarray:
    queries = np.ascontiguousarray(queries, dtype=np.float32)
    if queries.ndim == 1:
        queries = queries[None, :]
    if queries.ndim != 2 or queries.shape[1] != dim:
        raise ValueError(f"queries must be (N, {dim}), got shape {queries.shape}")
    if not 1 <= k <= size:
        raise ValueError(f"k must be between 1 and the number of keys ({size}), got {k}")
    return queries


class ExactIndex:
    """Brute force in numpy: the ground truth the HNSW index is measured against."""

    def __init__(self, keys: np.ndarray, chunk: int | None = None):
        self.keys = _as_keys(keys)
        self.dim = int(self.keys.shape[1])
        self._sq = np.einsum("ij,ij->i", self.keys, self.keys, dtype=np.float64)
        self._keys64 = self.keys.astype(np.float64)
        # Queries per block: about 16 M distances (128 MB) at a time, whatever the size.
        self.chunk = chunk or int(np.clip(16_000_000 // len(self.keys), 1, 256))

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    @property
    def nbytes(self) -> int:
        return int(self.keys.nbytes + self._keys64.nbytes + self._sq.nbytes)

    def search(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        q = _as_queries(queries, self.dim, k, len(self)).astype(np.float64)
        ids = np.empty((q.shape[0], k), dtype=np.int64)
        dist = np.empty((q.shape[0], k), dtype=np.float32)
        for start in range(0, q.shape[0], self.chunk):
            block = q[start : start + self.chunk]
            # |q - x|^2 = |q|^2 - 2 q.x + |x|^2, in float64 so near ties keep their order.
            d = self._sq[None, :] - 2.0 * block @ self._keys64.T
            d += np.einsum("ij,ij->i", block, block)[:, None]
            if k < d.shape[1]:
                part = np.argpartition(d, k - 1, axis=1)[:, :k]
            else:
                part = np.broadcast_to(np.arange(d.shape[1]), d.shape).copy()
            pd = np.take_along_axis(d, part, axis=1)
            order = np.argsort(pd, axis=1, kind="stable")
            ids[start : start + len(block)] = np.take_along_axis(part, order, axis=1)
            dist[start : start + len(block)] = np.maximum(np.take_along_axis(pd, order, axis=1), 0)
        return ids, dist


LARGE_INDEX = 200_000  # keys; above this the automatic ef doubles


@dataclass(frozen=True)
class HnswSettings:
    """hnswlib parameters. The defaults come from ``racon bench retrieval`` (docs/retriever.md,
    benchmarks/results/retrieval.json): recall@1 >= 0.99 against the exact index for held-out
    real Bandai queries, plain and randomly weighted, at 50k keys (ef 128) and 1M keys (ef
    256; at 128 the weighted queries, which lie off the key manifold, fell to 0.989)."""

    M: int = 16  # links per node; memory grows linearly with it
    ef_construction: int = 200  # candidate list while building: build time vs graph quality
    ef: int | None = None  # candidate list while searching; None: auto_ef(keys). Raised to k.
    seed: int = 0  # random levels of the graph, fixed so builds are reproducible
    threads: int = 0  # threads for batched searches; 0 = all cores
    # Builds insert one key at a time: hnswlib's parallel insertion makes the graph depend on
    # thread timing, and replicas that build the same database must give the same answers.

    def ef_for(self, size: int) -> int:
        return self.ef if self.ef is not None else auto_ef(size)

    @classmethod
    def from_kwargs(cls, **settings) -> HnswSettings:
        known = {f.name for f in fields(cls)}
        unknown = set(settings) - known
        if unknown:
            raise ValueError(
                f"unknown HNSW settings {sorted(unknown)} (known: {', '.join(sorted(known))})"
            )
        return cls(**settings)

    def to_json(self) -> dict:
        return asdict(self)


class HnswIndex:
    """hnswlib graph in L2 space over the keys; labels are row indices of ``keys``."""

    def __init__(self, keys: np.ndarray, settings: HnswSettings | None = None):
        import hnswlib

        keys = _as_keys(keys)
        self.settings = settings or HnswSettings()
        self.dim = int(keys.shape[1])
        self._size = int(keys.shape[0])
        self._threads = self.settings.threads or os.cpu_count() or 1
        index = hnswlib.Index(space="l2", dim=self.dim)
        index.init_index(
            max_elements=self._size,
            M=self.settings.M,
            ef_construction=self.settings.ef_construction,
            random_seed=self.settings.seed,
        )
        index.add_items(keys, np.arange(self._size), num_threads=1)
        self.ef = self.settings.ef_for(self._size)
        index.set_ef(self.ef)
        self._index = index

    def __len__(self) -> int:
        return self._size

    @property
    def nbytes(self) -> int:
        """Approximate memory of the graph and vectors (hnswlib's own layout)."""
        m = self.settings.M
        per_node = self.dim * 4 + 8 + 4 + (2 * m) * 4 + 4  # vector, label, level 0 links
        upper = (m * 4 + 4) / np.log(m) if m > 1 else 0  # expected upper-level links
        return int(self._size * (per_node + upper))

    def set_ef(self, ef: int) -> None:
        """Change the search ef (benchmarks' sweeps); not while other threads search."""
        self.ef = int(ef)
        self._index.set_ef(self.ef)

    def search(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        q = _as_queries(queries, self.dim, k, self._size)
        # hnswlib starts its threads on every call: on 2 cores, two threads search 16 queries
        # in 0.72x one's time and 8 in the same time (benchmarks/search_threads.py).
        threads = 1 if q.shape[0] < 16 else self._threads
        # hnswlib searches with max(ef, k) candidates, so a large k needs no set_ef (which
        # would race with concurrent searches).
        labels, dist = self._index.knn_query(q, k=k, num_threads=threads)
        return labels.astype(np.int64), dist.astype(np.float32, copy=False)


def auto_ef(size: int) -> int:
    """The search ef the benchmark found sufficient for an index of ``size`` keys."""
    return 128 if size <= LARGE_INDEX else 256


INDEX_KINDS = {"hnsw": HnswIndex, "exact": ExactIndex}


def build_index(keys: np.ndarray, kind: str = "hnsw", **settings) -> KnnIndex:
    """An index of ``kind`` ('hnsw' or 'exact') over ``keys`` (N, D)."""
    if kind == "hnsw":
        return HnswIndex(keys, HnswSettings.from_kwargs(**settings))
    if kind == "exact":
        if settings:
            raise ValueError(f"the exact index takes no settings, got {sorted(settings)}")
        return ExactIndex(keys)
    raise ValueError(f"unknown index kind '{kind}' (known: {', '.join(INDEX_KINDS)})")
