"""The trainer process: the learner, the coordinator's rules, and the gRPC server on one loop.

``TrainerHub`` runs on one asyncio loop. The coordinator's state is only touched on that
loop; the update (``Learner.learn``, serialising the weights, publishing to Redis, writing
checkpoints) and the decoding of rollouts run in worker threads, so status calls, deadlines
and uploads are served while the learner works. Times are ``time.perf_counter`` seconds,
the clock ``Trainer.learn`` measures with.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from racon.api.v1 import trainer_pb2, trainer_pb2_grpc
from racon.distributed.codec import decode_rollout, rollout_samples
from racon.distributed.coordinator import (
    Action,
    Assignment,
    Batch,
    Coordinator,
    CoordinatorConfig,
    Verdict,
    Worker,
)
from racon.distributed.errors import BadRollout
from racon.distributed.learner import Learner
from racon.distributed.metrics import TrainerMetrics
from racon.distributed.publish import PolicyPublisher, PublishError
from racon.distributed.settings import TrainerSettings
from racon.rl.train import TrainConfig
from racon.runtime.grpc_server import GrpcServer, start_grpc_server

log = logging.getLogger(__name__)
SERVICE_NAME = trainer_pb2.DESCRIPTOR.services_by_name["TrainerService"].full_name
clock = time.perf_counter


@dataclass
class Joined:
    worker: Worker
    config_json: str
    horizon: int
    rollout_deadline_s: float
    idle_timeout_s: float
    policy_version: int


@dataclass
class UpdateResult:
    stats: dict[str, float]
    version: int
    blob: bytes
    redis_key: str | None
    checkpoint: Path | None
    seconds: float


class TrainerHub:
    def __init__(
        self,
        cfg: TrainConfig,
        settings: TrainerSettings,
        learner: Learner,
        publisher: PolicyPublisher | None = None,
        metrics: TrainerMetrics | None = None,
        on_update: Callable[[int, dict], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.settings = settings
        self.learner = learner
        self.publisher = publisher
        self.metrics = metrics or TrainerMetrics()
        self.on_update = on_update
        self.clock = clock
        s = settings
        self.coord = Coordinator(
            CoordinatorConfig(
                horizon=cfg.horizon,
                iterations=cfg.iterations,
                default_envs=cfg.env.num_envs,
                seed=cfg.seed,
                rollout_deadline_s=s.rollout_deadline_s,
                idle_timeout_s=s.idle_timeout_s,
                max_staleness=s.max_staleness,
                min_rollouts=s.min_rollouts,
                max_workers=s.max_workers,
                max_envs_per_worker=s.max_envs_per_worker,
            ),
            version=learner.iteration,
        )
        self.spec = learner.spec()
        self.config_json = json.dumps(learner.config_dict)
        self.weights: dict[int, bytes] = {learner.iteration: learner.policy_bytes()}
        self.last_stats: dict[str, float] = {}
        self.last_rate = 0.0
        self.run_samples = 0
        self.run_wall_s = 0.0
        self.checkpoint_path = ""
        self.redis_key = ""
        self.started = clock()
        self._changed = asyncio.Event()
        self.finished = asyncio.Event()
        self.stop_requested = False
        if publisher is not None:  # serving controllers can start from the initial policy
            self._publish(learner.iteration, self.weights[learner.iteration])

    # --- waking long polls ----------------------------------------------------------

    def notify(self) -> None:
        self._changed.set()
        self._changed = asyncio.Event()

    async def wait_change(self, timeout_s: float) -> None:
        event = self._changed
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(event.wait(), max(timeout_s, 0.0))

    # --- what the servicer calls --------------------------------------------------------

    def register(self, name: str, num_envs: int) -> Joined:
        w = self.coord.register(name, num_envs, clock())
        self.metrics.workers.set(len(self.coord.workers))
        log.info("worker %s (%s) joined with %d envs", w.id, w.name, w.num_envs)
        self.notify()
        return Joined(
            worker=w,
            config_json=self.config_json,
            horizon=self.cfg.horizon,
            rollout_deadline_s=self.settings.rollout_deadline_s,
            idle_timeout_s=self.settings.idle_timeout_s,
            policy_version=self.coord.version,
        )

    async def next_task(
        self, worker_id: str, have_version: int, wait_s: float
    ) -> tuple[Assignment, bytes]:
        """A task (with weights unless the worker has them), WAIT after ``wait_s``, or STOP."""
        end = clock() + min(max(wait_s, 0.0), self.settings.poll_wait_s)
        while True:
            answer = self.coord.next_task(worker_id, clock())
            if answer.action is Action.COLLECT and answer.task.version not in self.weights:
                self.coord.release(worker_id, clock())  # a re-asked task of a version gone
                continue
            if answer.action is not Action.WAIT or clock() >= end:
                break
            await self.wait_change(end - clock())
        blob = b""
        if answer.action is Action.COLLECT:
            if answer.task.version != have_version:
                blob = self.weights[answer.task.version]
            self.notify()
        return answer, blob

    async def submit(
        self, worker_id: str, task_id: str, version: int, payload: bytes, collect_s: float
    ) -> Verdict:
        num_envs = self.coord.expected_envs(worker_id, clock())  # UnknownWorker first
        limit = min(self.settings.max_rollout_bytes, self.spec.max_payload_bytes(num_envs))
        try:
            roll = await asyncio.to_thread(decode_rollout, payload, self.spec, num_envs, limit)
        except BadRollout as exc:
            self.coord.reject(worker_id, str(exc), clock())
            self.metrics.rollouts.labels("rejected").inc()
            log.warning("rollout from %s rejected: %s", worker_id, exc)
            self.notify()
            raise
        verdict = self.coord.submit(
            worker_id, task_id, version, roll, rollout_samples(roll), collect_s, clock()
        )
        self.metrics.rollouts.labels(verdict.value).inc()
        if verdict is not Verdict.ACCEPTED:
            log.info("rollout from %s for v%d %s", worker_id, version, verdict.value)
        self.notify()
        return verdict

    def leave(self, worker_id: str) -> None:
        self.coord.leave(worker_id, clock())
        self.metrics.workers.set(len(self.coord.workers))
        self.notify()

    def status(self) -> dict:
        now = clock()
        c = self.coord
        return {
            "run_name": self.cfg.name,
            "state": c.state(),
            "iteration": self.learner.iteration,
            "target_iterations": self.cfg.iterations,
            "policy_version": c.version,
            "samples": self.learner.samples,
            "samples_per_s": self.last_rate,
            "mean_samples_per_s": self.run_samples / self.run_wall_s if self.run_wall_s else 0.0,
            "wall_s": self.learner.wall_s,
            "metrics": {k: float(v) for k, v in self.last_stats.items()},
            "workers": [
                {
                    "worker_id": w.id,
                    "name": w.name,
                    "state": w.state.value,
                    "num_envs": w.num_envs,
                    "policy_version": w.last_version,
                    "rollouts_accepted": w.accepted,
                    "rollouts_discarded": w.discarded,
                    "rollouts_rejected": w.rejected,
                    "samples": w.samples,
                    "joined_s_ago": now - w.joined_at,
                    "last_seen_s_ago": now - w.last_seen,
                    "deadline_in_s": (w.task.deadline - now) if w.task else 0.0,
                }
                for w in c.workers.values()
            ],
            "rollouts_accepted_total": c.counters.accepted,
            "rollouts_discarded_total": c.counters.discarded,
            "rollouts_rejected_total": c.counters.rejected,
            "workers_joined_total": c.counters.joined,
            "workers_dropped_total": c.counters.dropped,
            "max_staleness": self.settings.max_staleness,
            "checkpoint_path": self.checkpoint_path,
            "redis_key": self.redis_key,
            "events": [f"{t - self.started:8.1f}s  {text}" for t, text in c.events],
        }

    # --- the training loop ----------------------------------------------------------

    def _publish(self, version: int, blob: bytes) -> None:
        try:
            self.redis_key = self.publisher.publish(
                version, blob, self.learner.iteration, self.learner.samples
            )
        except PublishError as exc:
            self.metrics.publish_errors.inc()
            log.error("%s (training goes on; the checkpoint file still is written)", exc)

    def _update(self, batch: Batch) -> UpdateResult:
        """Runs in a thread: learn, serialise, publish, checkpoint."""
        t = clock()
        stats = self.learner.learn(batch.rollouts, batch.t0, batch.t_collect)
        version = self.learner.iteration
        blob = self.learner.policy_bytes()
        if self.publisher is not None:
            self._publish(version, blob)
        path = None
        if version % self.cfg.checkpoint_every == 0 or version >= self.cfg.iterations:
            path = self.learner.save()
        return UpdateResult(stats, version, blob, self.redis_key or None, path, clock() - t)

    def _expire(self) -> None:
        dropped = self.coord.expire(clock())
        if dropped:
            self.metrics.workers_dropped.inc(len(dropped))
            self.metrics.workers.set(len(self.coord.workers))
            for wid in dropped:
                log.warning("worker %s dropped: %s", wid, self.coord.events[-1][1])
            self.notify()

    async def run(self) -> None:
        """Train until the config's iterations are reached (then linger, answering STOP)."""
        c = self.coord
        log.info(
            "training %s from v%d to v%d (max staleness %d)",
            self.cfg.name,
            c.version,
            self.cfg.iterations,
            self.settings.max_staleness,
        )
        while not c.finished and not self.stop_requested:
            self._expire()
            if not c.ready():
                await self.wait_change(self.settings.tick_s)
                continue
            batch = c.take_batch(clock())
            self.notify()
            try:
                result = await asyncio.to_thread(self._update, batch)
            except Exception as exc:
                c.learn_failed(clock(), repr(exc))
                raise
            self._published(batch, result)
        if self.stop_requested:
            c.stop(clock())
        if self.learner.iteration and (self.stop_requested or not self.checkpoint_path):
            self.checkpoint_path = str(await asyncio.to_thread(self.learner.save))
            log.info("checkpoint %s", self.checkpoint_path)
        log.info("training %s at v%d; workers are told to stop", c.state(), c.version)
        await self._linger()
        self.finished.set()

    async def _linger(self) -> None:
        """Answer STOP to the workers until they left or ``linger_s`` passed."""
        self.notify()
        deadline = clock() + self.settings.linger_s
        while self.coord.workers and clock() < deadline:
            self._expire()
            await self.wait_change(min(self.settings.tick_s, deadline - clock()))

    def _published(self, batch: Batch, result: UpdateResult) -> None:
        now = clock()
        self.weights[result.version] = result.blob
        for v in [v for v in self.weights if v < result.version - self.settings.max_staleness - 1]:
            del self.weights[v]
        self.coord.published(result.version, now)
        self.last_stats = result.stats
        elapsed = now - batch.t0
        self.last_rate = batch.samples / elapsed if elapsed > 0 else 0.0
        self.run_samples += batch.samples
        self.run_wall_s += elapsed
        if result.checkpoint is not None:
            self.checkpoint_path = str(result.checkpoint)
        m = self.metrics
        m.iterations.inc()
        m.samples.inc(batch.samples)
        m.update_seconds.observe(result.seconds)
        m.iteration_seconds.observe(elapsed)
        m.samples_per_second.set(self.last_rate)
        m.policy_version.set(result.version)
        log.info(
            "v%d: %d samples from %d rollouts (versions %s) in %.2f s (collect %.2f s, "
            "update %.2f s): %.0f samples/s, goal %.2f",
            result.version,
            batch.samples,
            len(batch.rollouts),
            sorted(set(batch.versions)),
            elapsed,
            batch.t_collect,
            result.seconds,
            self.last_rate,
            result.stats.get("reward/goal", float("nan")),
        )
        self.notify()
        if self.on_update is not None:
            self.on_update(
                result.version, {**result.stats, "perf/e2e_samples_per_s": self.last_rate}
            )


# --- the process ----------------------------------------------------------------------


class TrainerProcess:
    """Build the learner, listen, train; health turns SERVING once the learner is ready."""

    def __init__(
        self,
        cfg: TrainConfig,
        settings: TrainerSettings,
        on_update: Callable[[int, dict], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.settings = settings
        self.on_update = on_update
        self.hub: TrainerHub | None = None
        self.grpc: GrpcServer | None = None
        self.port = 0
        self.publisher: PolicyPublisher | None = None

    async def start(self) -> TrainerProcess:
        from racon.distributed.service import TrainerService

        s = self.settings
        if s.redis_url:
            self.publisher = await asyncio.to_thread(
                PolicyPublisher, s.redis_url, self.cfg.name, s.policy_prefix, s.keep_versions
            )
        learner = await asyncio.to_thread(Learner, self.cfg, s.run_dir, s.resume)
        if learner.resumed_from is not None:
            log.info("resumed from %s at v%d", learner.resumed_from, learner.iteration)
        self.hub = TrainerHub(self.cfg, s, learner, self.publisher, on_update=self.on_update)
        if s.metrics_port is not None:
            from prometheus_client import start_http_server

            start_http_server(s.metrics_port, addr=s.host, registry=self.hub.metrics.registry)
        self.grpc = await start_grpc_server(
            [(trainer_pb2_grpc.add_TrainerServiceServicer_to_server, TrainerService(self.hub))],
            [SERVICE_NAME],
            s.host,
            s.port,
        )
        self.port = self.grpc.port
        await self.grpc.set_serving(True)
        if s.port_file is not None:
            tmp = Path(f"{s.port_file}.tmp")
            tmp.write_text(f"{self.port}\n")
            tmp.replace(s.port_file)
        log.info("trainer %s serving on %s:%d (run folder %s)", self.cfg.name, s.host, self.port,
                 learner.run_dir)  # fmt: skip
        return self

    async def stop(self) -> None:
        if self.grpc is not None:
            await self.grpc.stop()
        if self.publisher is not None:
            self.publisher.close()

    async def serve_forever(self) -> None:
        """Until training is finished (and lingered) or SIGINT/SIGTERM; a signal lets the
        update in progress finish and saves a checkpoint before the process ends."""
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await self.start()
        training = asyncio.create_task(self.hub.run())
        stopper = asyncio.create_task(stop.wait())
        try:
            await asyncio.wait({training, stopper}, return_when=asyncio.FIRST_COMPLETED)
            if training.done():
                training.result()  # raises what stopped training
            else:
                log.info("stopping after the update in progress (v%d)", self.hub.coord.version)
                self.hub.stop_requested = True
                self.hub.notify()
                await training
        finally:
            stopper.cancel()
            await self.stop()
