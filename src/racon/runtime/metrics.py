"""Prometheus metrics of the retriever (base units: seconds, counts as ``_total``).

Each process makes its own registry (several servers may share a test process); the REST
app serves it at ``GET /metrics``.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

LATENCY_BUCKETS_S = (5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1, 0.5)


class RetrieverMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "racon_retriever_requests_total",
            "gRPC calls by method and status code",
            ["method", "code"],
            registry=self.registry,
        )
        self.duration = Histogram(
            "racon_retriever_request_duration_seconds",
            "time in the servicer per gRPC call",
            ["method"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.queries = Counter(
            "racon_retriever_queries_total",
            "queries answered (a batch counts each of its rows)",
            registry=self.registry,
        )
        self.databases = Gauge(
            "racon_retriever_databases", "databases served", registry=self.registry
        )
        self.index_build = Histogram(
            "racon_retriever_index_build_seconds",
            "time to build one database's index",
            buckets=(0.01, 0.1, 0.5, 1, 2, 5, 10, 30, 60, 300),
            registry=self.registry,
        )

    @contextmanager
    def call(self, method: str):
        """Times a call; the status is OK unless the body raises (abort sets the code)."""
        t0 = time.perf_counter()
        status = {"code": "OK"}
        try:
            yield status
        except BaseException:
            if status["code"] == "OK":
                status["code"] = "UNKNOWN"
            raise
        finally:
            self.duration.labels(method).observe(time.perf_counter() - t0)
            self.requests.labels(method, status["code"]).inc()
