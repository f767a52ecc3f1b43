"""Prometheus metrics of the controller (base units: seconds, counts as ``_total``)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

PERIOD_S = 1.0 / 30.0
_TIME_BUCKETS = (0.001, 0.002, 0.005, 0.01, 0.015, 0.02, 0.025, PERIOD_S, 0.05, 0.1, 0.25, 1.0)
_GC_BUCKETS = (0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, PERIOD_S, 0.05, 0.1, 0.25)


class ControllerMetrics:
    """One set per controller, on its own registry (several can live in one process)."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        r = self.registry = registry or CollectorRegistry()
        self.step_seconds = Histogram(
            "racon_controller_step_seconds",
            "Compute time of one control step of all characters",
            buckets=_TIME_BUCKETS,
            registry=r,
        )
        self.tick_lateness_seconds = Histogram(
            "racon_controller_tick_lateness_seconds",
            "How late a control step started after its planned start (schedule less lead)",
            buckets=_TIME_BUCKETS,
            registry=r,
        )
        self.frame_lateness_seconds = Histogram(
            "racon_controller_frame_lateness_seconds",
            "Time from a frame's schedule until it was handed to its stream",
            buckets=_TIME_BUCKETS,
            registry=r,
        )
        self.sessions = Gauge(
            "racon_controller_sessions", "Characters driven by a stream", registry=r
        )
        self.retrievals = Counter(
            "racon_controller_retrievals", "Clips retrieved and stitched", registry=r
        )
        self.retrieval_errors = Counter(
            "racon_controller_retrieval_errors", "Steps whose retrieval call failed", registry=r
        )
        self.frames_sent = Counter(
            "racon_controller_frames_sent", "Frames handed to streams", registry=r
        )
        self.frames_dropped = Counter(
            "racon_controller_frames_dropped", "Stale frames skipped for slow clients", registry=r
        )
        self.ticks_skipped = Counter(
            "racon_controller_ticks_skipped",
            "Control steps skipped because the clock fell behind",
            registry=r,
        )
        self.falls = Counter(
            "racon_controller_falls", "Characters that fell and respawned", registry=r
        )
        self.goal_errors = Counter(
            "racon_controller_goal_errors", "Goals refused", ["kind"], registry=r
        )
        self.policy_loads = Counter(
            "racon_controller_policy_loads", "Checkpoint loads", ["result"], registry=r
        )
        self.policy_generation = Gauge(
            "racon_controller_policy_generation",
            "Policies loaded so far (0: kinematic)",
            registry=r,
        )
        self.gc_pause_seconds = Histogram(
            "racon_controller_gc_pause_seconds",
            "Garbage-collector pauses of the serving process, by generation",
            ["generation"],
            buckets=_GC_BUCKETS,
            registry=r,
        )
        # Made now, so that all three generations show in /metrics before their first pause.
        self._gc_children = [self.gc_pause_seconds.labels(str(g)) for g in range(3)]

    def observe_gc_pauses(self, pauses: list[tuple[int, float]]) -> None:
        for generation, seconds in pauses:
            self._gc_children[generation].observe(seconds)
