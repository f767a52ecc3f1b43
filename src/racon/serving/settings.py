"""The controller's settings from environment variables (prefix ``RACON_CONTROLLER_``).

Command-line options override them; a bad value stops the process before it listens,
with a message naming the variable.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from racon.database import registry
from racon.distributed.publish import DEFAULT_PREFIX


class ControllerSettings(BaseSettings):
    """The controller service (``racon controller serve``)."""

    model_config = SettingsConfigDict(env_prefix="RACON_CONTROLLER_", extra="forbid")

    host: str = Field("127.0.0.1", description="address the gRPC server binds")
    port: int = Field(50052, ge=0, le=65535, description="gRPC port (0: any free port)")
    metrics_port: int | None = Field(
        9102, ge=0, le=65535, description="Prometheus /metrics port (unset: no metrics server)"
    )
    slots: int = Field(128, ge=1, le=4096, description="sessions served at once")
    threads: int = Field(2, ge=1, le=64, description="MuJoCo rollout threads")
    torch_threads: int = Field(1, ge=1, le=64, description="threads for policy inference")
    databases: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: list(registry.SERVED_DATABASES),
        description="databases to serve (names on the search path, comma-separated)",
    )
    retriever_address: str | None = Field(
        None, description="host:port of a retriever service; unset: an in-process retriever"
    )
    retriever_timeout_s: float = Field(0.5, gt=0, le=30, description="deadline of a retrieval")
    checkpoint: Path | None = Field(
        None, description="policy checkpoint (safetensors); unset or missing: kinematic mode"
    )
    checkpoint_poll_s: float = Field(
        5.0, ge=0, le=3600, description="re-check the checkpoint file this often (0: never)"
    )
    redis_url: str | None = Field(
        None,
        validation_alias=AliasChoices("redis_url", "RACON_CONTROLLER_REDIS_URL", "RACON_REDIS_URL"),
        description="Redis URL: follow the retriever's database store there, and with "
        "policy_run the trainer's policy versions",
    )
    redis_prefix: str = Field(
        "racon:", description="key prefix of the retriever's store (its REDIS_PREFIX)"
    )
    store_dir: Path | None = Field(
        None, description="the retriever's folder store to follow when there is no Redis"
    )
    policy_run: str | None = Field(
        None, description="serve the newest policy version this training run publishes"
    )
    policy_prefix: str = Field(DEFAULT_PREFIX, description="prefix of the policy keys in Redis")
    registry_poll_s: float = Field(
        1.0, gt=0, le=60, description="re-check the store and the policy registry this often"
    )
    max_speed_mps: float = Field(5.0, gt=0, le=20, description="fastest goal speed accepted")
    max_impulse_mps: float = Field(3.0, ge=0, le=20, description="longest push, m/s")
    first_goal_timeout_s: float = Field(10.0, gt=0, description="wait for a stream's first goal")
    step_lead: bool = Field(True, description="start each step early, so frames are ready when due")
    # The default since 2026-12-22: the shorter mean step in 18 of 21 comparisons with 100
    # physics streams, more frames on time in 5 of 8 pairs (docs/controller.md).
    sim_process: bool = Field(
        True, description="step the characters in a process of their own (no shared GIL)"
    )
    gc_freeze: bool = Field(
        True,
        description="freeze what start-up left alive, so that the garbage collector's full "
        "collections no longer walk it (they held the GIL for about 150 ms without it)",
    )
    seed: int = 0
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")

    @field_validator("redis_url", "store_dir", "policy_run", mode="before")
    @classmethod
    def _blank_is_unset(cls, value):
        # An empty variable (``RACON_CONTROLLER_POLICY_RUN=`` in a deployment file) means
        # unset; an empty STORE_DIR would otherwise follow the working directory.
        if isinstance(value, str) and not value.strip():
            return None
        return value

    @field_validator("databases", mode="before")
    @classmethod
    def _split(cls, value):
        if isinstance(value, str):
            return [v.strip() for v in value.split(",") if v.strip()]
        return value

    @field_validator("databases")
    @classmethod
    def _some(cls, value):
        if not value:
            raise ValueError("name at least one database")
        return value

    @model_validator(mode="after")
    def _policy_run_needs_redis(self):
        if self.policy_run and not self.redis_url:
            raise ValueError("policy_run is read from Redis: set redis_url too")
        return self
