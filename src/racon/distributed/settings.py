"""Settings of the trainer service and its workers, from environment variables.

``RACON_TRAINER_*`` for ``racon trainer serve``, ``RACON_WORKER_*`` for ``racon trainer
worker``; command-line options win. An invalid value stops the process before it listens,
with a message naming the setting.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import AliasChoices, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from racon.distributed.publish import DEFAULT_PREFIX


class TrainerSettings(BaseSettings):
    """The coordinator (``racon trainer serve``)."""

    model_config = SettingsConfigDict(env_prefix="RACON_TRAINER_", extra="forbid")

    host: str = Field("127.0.0.1", description="address the gRPC server binds (0.0.0.0: all)")
    port: int = Field(50061, ge=0, le=65535, description="gRPC port (0: any free port)")
    port_file: Path | None = Field(None, description="write the bound port here once serving")
    run_dir: Path | None = Field(None, description="run folder (default: out_dir/name)")
    resume: bool = Field(False, description="continue from the run folder's last checkpoint")
    redis_url: str | None = Field(
        None,
        validation_alias=AliasChoices("redis_url", "RACON_TRAINER_REDIS_URL", "RACON_REDIS_URL"),
        description="Redis URL: publish every policy version there; unset: files only",
    )
    policy_prefix: str = Field(DEFAULT_PREFIX, description="prefix of the policy keys in Redis")
    keep_versions: int = Field(3, ge=1, description="policy versions kept in Redis")
    rollout_deadline_s: float = Field(
        60.0, gt=0, description="a worker must return its rollout this long after its task"
    )
    idle_timeout_s: float = Field(
        60.0, gt=0, description="a worker that calls nothing this long is dropped"
    )
    max_staleness: int = Field(
        0, ge=0, description="policy versions a rollout may lag and still be used (0: on-policy)"
    )
    min_rollouts: int = Field(1, ge=1, description="rollouts an update needs at least")
    max_workers: int = Field(64, ge=1)
    max_envs_per_worker: int = Field(8192, ge=1)
    max_rollout_bytes: int = Field(
        1 << 30, gt=0, description="largest rollout payload accepted (also bounded by the spec)"
    )
    poll_wait_s: float = Field(
        5.0, gt=0, le=60, description="longest a GetPolicy call is held while nothing is to do"
    )
    tick_s: float = Field(0.2, gt=0, le=5, description="how often deadlines are checked")
    linger_s: float = Field(
        5.0, ge=0, description="after the last iteration, keep answering (STOP) this long"
    )
    metrics_port: int | None = Field(
        None, ge=0, le=65535, description="Prometheus /metrics port (unset: no metrics server)"
    )
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")


class WorkerSettings(BaseSettings):
    """A rollout worker (``racon trainer worker``)."""

    model_config = SettingsConfigDict(env_prefix="RACON_WORKER_", extra="forbid")

    trainer: str = Field("127.0.0.1:50061", description="the trainer's gRPC address")
    name: str | None = Field(None, description="shown in status (default host:pid)")
    num_envs: int = Field(0, ge=0, description="environments to run (0: the config's)")
    retriever: str | None = Field(
        None,
        validation_alias=AliasChoices(
            "retriever", "RACON_WORKER_RETRIEVER", "RACON_RETRIEVER_TARGET"
        ),
        description="gRPC address of a retriever service; unset: retrieve in process",
    )
    torch_threads: int = Field(1, ge=1, description="threads of the policies' inference")
    env_threads: int | None = Field(None, ge=1, description="MuJoCo threads (default: config)")
    connect_timeout_s: float = Field(
        120.0, gt=0, description="how long to wait for the trainer at start and after a loss"
    )
    call_deadline_s: float = Field(10.0, gt=0, description="deadline of short calls")
    submit_deadline_s: float = Field(120.0, gt=0, description="deadline of a rollout upload")
    wait_s: float = Field(5.0, gt=0, description="how long a GetPolicy call may be held")
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")
