"""Settings of the live server (pydantic-settings: arguments, then ``MMTELEOP_*`` env vars)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_ORIGINS = [
    f"http://{host}:{port}" for host in ("127.0.0.1", "localhost") for port in range(8080, 8100)
]
"""The server's own page and the per-operator consoles (8081...) on loopback."""


class Settings(BaseSettings):
    """Everything the live server is configured with.

    Values come from the constructor (the CLI passes its options), else from the
    environment (``MMTELEOP_PORT=8001``), else the defaults below.
    """

    model_config = SettingsConfigDict(env_prefix="MMTELEOP_", extra="forbid", frozen=True)

    scenario: str = Field(default="default", description="Scenario file or shipped name.")
    host: str = Field(default="127.0.0.1", description="Bind address (loopback by default).")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port (0: any free port).")
    log_path: Path = Field(default=Path("session.sqlite"), description="SQLite session log.")
    log_synchronous: str = Field(
        default="NORMAL",
        pattern="^(NORMAL|FULL)$",
        description="SQLite synchronous mode: NORMAL survives a process crash, FULL power loss.",
    )
    token_file: Path | None = Field(
        default=None,
        description="Where the operator tokens are written (default: LOG.tokens.json).",
    )
    tokens: dict[str, str] = Field(
        default_factory=dict,
        description="Fixed tokens per console id; consoles not listed get a generated token.",
    )
    observers: list[str] = Field(
        default_factory=list, description="Names of read-only observer tokens to generate."
    )
    emulate_delays: bool = Field(default=True, description="Apply the scenario's link delays.")
    lease_s: float | None = Field(
        default=None, gt=0, description="Permission lease [s]; default: the scenario's."
    )
    allowed_origins: list[str] = Field(
        default_factory=lambda: list(DEFAULT_ORIGINS),
        description="Browser origins allowed for REST (CORS) and WebSockets.",
    )
    rate_limit_per_s: float = Field(default=400.0, gt=0, description="Messages per second.")
    rate_burst: int = Field(default=800, ge=1, description="Burst size of the rate limit.")
    ws_max_size: int = Field(
        default=1 << 20, ge=1024, description="Hard WebSocket frame limit [bytes] (closes)."
    )
    frame_max_bytes: int = Field(
        default=256 * 1024, ge=256, description="Largest message accepted [bytes] (error frame)."
    )
    body_max_bytes: int = Field(default=256 * 1024, ge=256, description="Largest REST body.")
    ticket_ttl_s: float = Field(default=30.0, gt=0, description="WebSocket ticket lifetime [s].")
    auth_timeout_s: float = Field(default=5.0, gt=0, description="Time to send the auth frame.")
    lag_warn_s: float = Field(default=0.02, gt=0, description="Report lags above this [s].")
    plant_step_s: float = Field(
        default=0.01, gt=0, description="Plants are stepped to the wall clock at least this often."
    )
    seed: int | None = Field(default=None, ge=0, description="Link seed; default the scenario's.")

    def resolved_token_file(self) -> Path:
        """The token file: ``token_file`` or ``<log>.tokens.json``."""
        return self.token_file or self.log_path.with_name(self.log_path.name + ".tokens.json")
