"""Pydantic model of the ``[hmi]`` section: the bench's web HMI (docs/hmi.md)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class HmiConfig(_Model):
    """HTTP and WebSocket server of the HMI pages, on the endpoints' event loop."""

    enabled: bool = Field(True, description="serve the web HMI")
    host: str = Field("127.0.0.1", description="bind address (loopback)")
    port: int = Field(8080, ge=0, le=65535, description="HTTP port; 0 = any free port")
    token: str | None = Field(
        None,
        min_length=16,
        max_length=128,
        pattern=r"^[A-Za-z0-9_-]+$",
        description="token every control action must carry (X-Bench-Token header); null = a "
        "new random one per run, printed in the start-up report",
    )
    rate_hz: float = Field(
        50.0, gt=0.0, le=200.0, description="chart samples per second sent to each browser"
    )
    queue_messages: int = Field(
        100,
        ge=1,
        le=10_000,
        description="messages waiting for one slow browser; the oldest are dropped beyond",
    )
    max_clients: int = Field(16, ge=1, le=256, description="WebSocket clients served at once")
