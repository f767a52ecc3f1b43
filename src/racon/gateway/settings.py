"""The gateway's settings from environment variables (prefix ``RACON_GATEWAY_``).

Command-line options of ``racon view`` / ``racon replay`` override them; a bad value stops
the process before it listens.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

REPO = Path(__file__).resolve().parents[3]
DEFAULT_WEB_DIR = REPO / "clients" / "web" / "dist"


class GatewaySettings(BaseSettings):
    """The web gateway (``racon view``): the viewer page and its WebSocket bridge."""

    model_config = SettingsConfigDict(env_prefix="RACON_GATEWAY_", extra="forbid")

    host: str = Field("127.0.0.1", description="address the HTTP server binds")
    port: int = Field(8090, ge=0, le=65535, description="HTTP port (0: any free port)")
    controller_address: str = Field(
        "127.0.0.1:50052", description="host:port of the controller's gRPC server"
    )
    retriever_url: str | None = Field(
        "http://127.0.0.1:8080",
        description="the retriever's REST API, for databases registered at run time; "
        "unset: the picker lists the controller's databases only",
    )
    web_dir: Path = Field(DEFAULT_WEB_DIR, description="the built viewer (make web)")
    record: Path | None = Field(None, description="write every session's frames to this file")
    replay: Path | None = Field(None, description="serve this recording instead of live frames")
    replay_session: str | None = Field(None, description="which session of the recording")
    replay_speed: float = Field(1.0, gt=0, le=16, description="replay pace, 1 = as recorded")
    max_sessions: int = Field(64, ge=1, le=4096, description="WebSocket drive sessions at once")
    allowed_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="extra browser origins allowed to open sessions (the page's own always is)",
    )
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")

    @field_validator("allowed_origins", mode="before")
    @classmethod
    def _split(cls, value):
        if isinstance(value, str):
            return [v.strip().rstrip("/") for v in value.split(",") if v.strip()]
        return value
