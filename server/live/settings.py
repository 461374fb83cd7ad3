"""Settings of the live server (pydantic-settings: arguments, then ``MMTELEOP_*`` env vars)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_ORIGINS = [
    f"http://{host}:{port}" for host in ("127.0.0.1", "localhost") for port in range(8080, 8100)
]
"""The server's own page and the per-operator consoles (8081...) on loopback."""


FOXGLOVE_ORIGINS = [
    "http://127.0.0.1:*",
    "http://localhost:*",
    "http://[::1]:*",
    "https://app.foxglove.dev",
]
"""Who may open the Foxglove stream from a browser: loopback pages and Foxglove's web app."""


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
    supervisors: list[str] = Field(
        default_factory=list,
        description="Names of supervisor tokens (read, press and reset any e-stop; no commanding).",
    )
    emulate_delays: bool = Field(default=True, description="Apply the scenario's link delays.")
    lease_s: float | None = Field(
        default=None,
        ge=0.1,
        le=3600.0,
        allow_inf_nan=False,
        description="Permission lease [s], 0.1 to 3600; default: the scenario's.",
    )
    allowed_origins: list[str] = Field(
        default_factory=lambda: list(DEFAULT_ORIGINS),
        description="Browser origins allowed for REST (CORS) and WebSockets.",
    )
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="Host values (host[:port]) the server answers to besides its bind address, "
        "any loopback name and the allowed origins' hosts: its names on a network.",
    )
    rest_rate_per_s: float = Field(
        default=20.0, gt=0, le=1e4, description="REST requests per second of one token."
    )
    rest_burst: int = Field(default=40, ge=1, le=10**5, description="REST burst of one token.")
    ws_rate_per_s: float = Field(
        default=100.0, gt=0, le=1e4, description="WebSocket frames per second of one token."
    )
    ws_burst: int = Field(default=200, ge=1, le=10**5, description="WebSocket burst of one token.")
    ingress_bytes_per_s: float = Field(
        default=64 * 1024,
        gt=0,
        description="Bytes per second one token may send (frames and bodies together).",
    )
    ingress_bytes_burst: int = Field(
        default=1 << 20, ge=1024, description="Byte burst of one token (at least one frame)."
    )
    auth_fail_per_s: float = Field(
        default=1.0, gt=0, description="Failed authentications per second of one client address."
    )
    auth_fail_burst: int = Field(
        default=20, ge=1, description="Failed authentications one address may make at once."
    )
    anon_rate_per_s: float = Field(
        default=20.0, gt=0, description="Requests per second to public paths per client address."
    )
    anon_burst: int = Field(default=40, ge=1, description="Burst of public-path requests.")
    health_rate_per_s: float = Field(
        default=200.0,
        gt=0,
        description="Token-less GET /health per second per client address (its own bucket: "
        "a flood of other public paths does not use it up).",
    )
    health_burst: int = Field(default=400, ge=1, description="Burst of token-less /health.")
    header_timeout_s: float = Field(
        default=10.0,
        gt=0,
        le=3600,
        description="Time for a request's headers, from the connection's opening or the "
        "request's first byte [s]; then 408 and closed.",
    )
    body_timeout_s: float = Field(
        default=20.0,
        gt=0,
        le=3600,
        description="Time for a request's whole body, from its headers [s]; then 408 and closed.",
    )
    max_connections_per_token: int = Field(
        default=32, ge=1, description="Open HTTP connections presenting one bearer token."
    )
    max_anon_connections: int = Field(
        default=128,
        ge=1,
        description="Open HTTP connections presenting no token, all clients together.",
    )
    read_period_s: float = Field(
        default=0.25,
        ge=0,
        le=60,
        description="GET /session documents are rebuilt at most this often [s] of session "
        "time, however many read them (0: at every read).",
    )
    refusal_hold_s: float = Field(
        default=0.5,
        ge=0,
        le=10,
        description="A 429 for going too fast is answered after this long [s], so a client "
        "that ignores Retry-After cannot make the server spend its time refusing it.",
    )
    max_inflight_per_token: int = Field(
        default=8,
        ge=1,
        description="Requests of one token (or of all token-less clients) being served at once.",
    )
    ws_max_size: int = Field(
        default=1 << 20, ge=1024, description="Hard WebSocket frame limit [bytes] (closes)."
    )
    ws_compression: bool = Field(
        default=False,
        description="permessage-deflate on the sockets: less bandwidth, about 60 us more "
        "per frame (off: latency first).",
    )
    frame_max_bytes: int = Field(
        default=256 * 1024, ge=256, description="Largest message accepted [bytes] (error frame)."
    )
    body_max_bytes: int = Field(default=256 * 1024, ge=256, description="Largest REST body.")
    max_commands: int = Field(
        default=500, ge=1, le=100_000, description="Most setpoints in one command sequence."
    )
    max_horizon_s: float = Field(
        default=120.0,
        gt=0,
        le=86400,
        description="How far ahead of the server's time a setpoint's t_e may be [s].",
    )
    max_queued: int = Field(
        default=20_000, ge=1, description="Most setpoints queued at one arm (all consoles)."
    )
    reject_raw_bytes: int = Field(
        default=8192, ge=0, description="Bytes of a refused input kept in the log (an excerpt)."
    )
    reject_log_bytes: int = Field(
        default=1 << 20,
        ge=0,
        description="Bytes of refused input one token may fill the log with in a run; "
        "past it refusals are counted, not stored.",
    )
    ticket_ttl_s: float = Field(default=30.0, gt=0, description="WebSocket ticket lifetime [s].")
    auth_timeout_s: float = Field(default=5.0, gt=0, description="Time to send the auth frame.")
    lag_warn_s: float = Field(default=0.02, gt=0, description="Report lags above this [s].")
    plant_step_s: float = Field(
        default=0.01, gt=0, description="Plants are stepped to the wall clock at least this often."
    )
    seed: int | None = Field(default=None, ge=0, description="Link seed; default the scenario's.")
    foxglove_port: int | None = Field(
        default=None,
        ge=0,
        le=65535,
        description="Serve the session live to Foxglove (read-only WebSocket) on this port "
        "(0: any free one); default: no stream.",
    )
    foxglove_host: str = Field(
        default="127.0.0.1", description="Bind address of the Foxglove stream (loopback)."
    )

    foxglove_origins: list[str] = Field(
        default_factory=lambda: list(FOXGLOVE_ORIGINS),
        description="Browser origins allowed on the Foxglove stream; 'scheme://host:*' allows "
        "any port (docs/security.md, 'Foxglove stream').",
    )
    foxglove_allow_no_origin: bool = Field(
        default=True,
        description="Accept a Foxglove connection without an Origin header (a native client; "
        "browsers always send one).",
    )
    launch_nonce: str | None = Field(
        default=None,
        min_length=32,
        repr=False,
        description="Secret of the launcher (``mmteleop up`` sets it in the environment): "
        "GET /health?challenge=C then proves this server is its child (mmteleop/ownership.py).",
    )

    def resolved_token_file(self) -> Path:
        """The token file: ``token_file`` or ``<log>.tokens.json``."""
        return self.token_file or self.log_path.with_name(self.log_path.name + ".tokens.json")
