"""Service settings from environment variables (prefix ``RACON_``), checked at start-up.

Command-line options override them; an invalid value stops the process with a message
naming the variable, before anything listens.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class RetrieverSettings(BaseSettings):
    """The retriever service (``racon retriever serve``)."""

    model_config = SettingsConfigDict(env_prefix="RACON_RETRIEVER_", extra="forbid")

    host: str = Field("127.0.0.1", description="address both servers bind")
    grpc_port: int = Field(50051, ge=0, le=65535, description="gRPC port (0: any free port)")
    http_port: int = Field(8080, ge=0, le=65535, description="REST port (0: any free port)")
    redis_url: str | None = Field(
        None,
        validation_alias=AliasChoices("redis_url", "RACON_RETRIEVER_REDIS_URL", "RACON_REDIS_URL"),
        description="Redis URL: the shared registry of several replicas; unset: a folder",
    )
    redis_prefix: str = Field("racon:", description="prefix of every Redis key")
    store_dir: Path | None = Field(
        None, description="folder of the embedded store (default ~/.cache/racon/retriever)"
    )
    preload: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["locomotion"],
        description="databases (names on the search path) stored at start if not present",
    )
    admin_token: SecretStr | None = Field(
        None, description="bearer token for POST/DELETE /databases; unset: no token needed"
    )
    max_upload_bytes: int = Field(
        256 * 1024 * 1024, gt=0, description="largest POST /databases body; larger gets 413"
    )
    max_unpacked_bytes: int = Field(
        1024 * 1024 * 1024, gt=0, description="largest total size of a zipped database's files"
    )
    poll_s: float = Field(1.0, gt=0, le=60, description="store re-check interval, s")
    hnsw_m: int = Field(16, ge=2, le=128)
    hnsw_ef_construction: int = Field(200, ge=8)
    hnsw_ef: int | None = Field(None, ge=1, description="unset: 128, or 256 above 200k keys")
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")

    @field_validator("preload", mode="before")
    @classmethod
    def _split(cls, value):
        if isinstance(value, str):
            return [v.strip() for v in value.split(",") if v.strip()]
        return value

    def index_settings(self) -> dict:
        return {"M": self.hnsw_m, "ef_construction": self.hnsw_ef_construction, "ef": self.hnsw_ef}
