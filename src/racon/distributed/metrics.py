"""Prometheus metrics of the trainer (base units: seconds; counters end in ``_total``)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

_UPDATE_BUCKETS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)


class TrainerMetrics:
    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        r = self.registry = registry or CollectorRegistry()
        self.iterations = Counter("racon_trainer_iterations", "Updates learned", registry=r)
        self.samples = Counter(
            "racon_trainer_samples", "Environment samples learned from", registry=r
        )
        self.rollouts = Counter(
            "racon_trainer_rollouts",
            "Rollouts received, by verdict (accepted, stale, unexpected, rejected)",
            ["verdict"],
            registry=r,
        )
        self.workers = Gauge("racon_trainer_workers", "Registered workers", registry=r)
        self.workers_dropped = Counter(
            "racon_trainer_workers_dropped", "Workers dropped after a deadline", registry=r
        )
        self.update_seconds = Histogram(
            "racon_trainer_update_seconds",
            "Time of one update (learn, serialise, publish, checkpoint)",
            buckets=_UPDATE_BUCKETS,
            registry=r,
        )
        self.iteration_seconds = Histogram(
            "racon_trainer_iteration_seconds",
            "Time from the first task of a version to its successor's publication",
            buckets=_UPDATE_BUCKETS,
            registry=r,
        )
        self.samples_per_second = Gauge(
            "racon_trainer_samples_per_second", "End-to-end rate of the last iteration", registry=r
        )
        self.policy_version = Gauge(
            "racon_trainer_policy_version", "The published policy version", registry=r
        )
        self.publish_errors = Counter(
            "racon_trainer_publish_errors", "Policy versions Redis did not take", registry=r
        )
