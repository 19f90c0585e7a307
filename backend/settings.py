"""Server settings, read from ``MYOSEEK_*`` environment variables (pydantic-settings).

Every field can be set as ``MYOSEEK_<FIELD_NAME>`` (e.g. ``MYOSEEK_DATABASE_URL``,
``MYOSEEK_WS_RATE_HZ``). Units are in the field names.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: Rig strings that denote a simulated rig (time scaling is allowed only there).
SIMULATED_RIG_PREFIXES: tuple[str, ...] = ("sim", "wam-sim")


def rig_is_simulated(rig: str) -> bool:
    """True for the simulated rigs (``sim``, ``sim:...``, ``wam-sim``...)."""
    name = rig.split(":", 1)[0].strip()
    return name in SIMULATED_RIG_PREFIXES


def default_data_dir(database_url: str) -> Path:
    """Where the server keeps its own files when ``data_dir`` is unset: beside the SQLite
    database file (absolute), else the per-user ``$XDG_DATA_HOME/myoseek``."""
    prefix = "sqlite:///"
    if database_url.startswith(prefix):
        path = database_url[len(prefix):].split("?", 1)[0]
        if path and path != ":memory:":
            return Path(path).expanduser().resolve().parent
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "myoseek"


class Settings(BaseSettings):
    """Configuration of the control server (one process, one uvicorn worker)."""

    model_config = SettingsConfigDict(env_prefix="MYOSEEK_", extra="ignore")

    # storage
    database_url: str = Field(
        default="sqlite:///./myoseek.db",
        description="SQLAlchemy URL; SQLite (WAL) by default, e.g. postgresql+psycopg://user@host/db",
    )

    # authentication
    secret_key: SecretStr | None = Field(
        default=None,
        description="HMAC key for login tokens (>= 16 characters); when unset a random key is "
        "generated once and kept in data_dir/secret_key (mode 0600), so tokens survive restarts",
    )
    data_dir: Path = Field(
        default=Path("."),
        description="directory of the server's own files (the token signing key file secret_key); "
        "unset: the directory of the SQLite database file, or ~/.local/share/myoseek for another "
        "database, never the working directory (a start from elsewhere would make a new key and "
        "sign everyone out)",
    )
    admin_password: SecretStr | None = Field(
        default=None,
        description="password of the 'admin' user created on first start; random (printed once) when unset",
    )
    token_ttl_s: int = Field(default=8 * 3600, ge=60, le=30 * 24 * 3600, description="login token lifetime, s")
    login_max_failures: int = Field(default=5, ge=1, le=1000, description="failed logins per client address within login_window_s before exponential back-off (1 s, 2 s, 4 s ... at most 300 s; 429 with Retry-After)")
    login_account_max_failures: int = Field(default=10, ge=1, le=10000, description="failed logins on one account (from anywhere) before addresses that never signed in to it back off; known addresses and loopback never do")
    login_window_s: float = Field(default=300.0, gt=0, le=86400, description="login failure memory, s")
    login_attempts_per_min: int = Field(default=30, ge=1, le=10000, description="login attempts allowed per client address per minute")
    argon2_max_concurrent: int = Field(default=2, ge=1, le=64, description="password hashes computed at once (each ~argon2_memory_kib and one core); beyond, login waits up to 5 s, then 503")
    argon2_time_cost: int = Field(default=3, ge=1, le=20, description="argon2id passes")
    argon2_memory_kib: int = Field(default=65536, ge=1024, le=4 * 1024 * 1024, description="argon2id memory, KiB")

    # real-time process
    rig: str = Field(default="sim", min_length=1, description="rig string (sim, sim:subject=NAME,seed=N, wam-sim, wam:...)")
    time_scale: float = Field(default=1.0, gt=0, le=100, description="simulated seconds per wall second (> 1 only on sim)")
    ring_seconds: float = Field(default=30.0, ge=2, le=600, description="telemetry ring length, simulated s")
    lsl_outlet: bool = Field(
        default=False,
        description="publish activations, J, θ, θ̂, P and P_des as a Lab Streaming Layer stream "
        "'MyoSeek' so LabRecorder can record them beside the raw EMG streams",
    )
    rt_block: Literal[1, 4] = Field(
        default=4,
        description="EMG samples per RT loop pass: 4 = one robot period (2 ms) per pass, paced at "
        "500 Hz, every EMG sample still processed at 2 kHz; 1 = one pass per EMG sample",
    )

    # web
    host: str = Field(default="127.0.0.1", description="address uvicorn (and viser) bind to")
    port: int = Field(default=8000, ge=1, le=65535, description="HTTP port")
    ws_rate_hz: float = Field(default=30.0, gt=0, le=60, description="websocket telemetry frame rate, Hz (<= 60)")
    max_body_bytes: int = Field(default=1_048_576, ge=1024, le=64 * 1_048_576, description="largest request body, bytes")
    max_concurrent_exports: int = Field(default=2, ge=1, le=64, description="trial exports and session reports served at once; beyond, 429 with Retry-After")
    frontend_dir: Path | None = Field(default=None, description="static console served at / (default: ./frontend)")

    # subject display (viser)
    viser_port: int = Field(default=8080, ge=0, le=65535, description="viser port; 0 disables the subject display")
    viser_host: str | None = Field(
        default="127.0.0.1",
        description="viser bind address; loopback by default whatever `host` is, because the "
        "subject display has no authentication (see docs/SAFETY.md on exposing it safely)",
    )
    viser_rate_hz: float = Field(default=30.0, ge=30, le=60, description="subject display update rate, Hz")

    # recorder
    recorder_interval_s: float = Field(default=0.1, gt=0, le=0.25, description="ring read period, s (<= 0.25)")
    commit_interval_s: float = Field(default=0.5, gt=0, le=1.0, description="chunk commit period, s (<= 1)")
    status_interval_s: float = Field(default=0.25, gt=0, le=5.0, description="RT status poll period, s")

    @field_validator("secret_key", "admin_password", "viser_host", "frontend_dir", mode="before")
    @classmethod
    def _empty_is_unset(cls, v: object) -> object:
        # docker-compose passes unset variables as empty strings: an empty password is no password
        return None if isinstance(v, str) and not v.strip() else v

    @field_validator("rt_block", mode="before")
    @classmethod
    def _block_from_env(cls, v: object) -> object:
        # MYOSEEK_RT_BLOCK=4 arrives as the string "4", which a Literal of ints does not take
        return int(v) if isinstance(v, str) and v.strip().isdigit() else v

    @model_validator(mode="after")
    def _default_data_dir(self) -> Settings:
        if "data_dir" not in self.model_fields_set:
            self.__dict__["data_dir"] = default_data_dir(self.database_url)
        return self

    @model_validator(mode="after")
    def _time_scale_only_on_sim(self) -> Settings:
        if self.time_scale != 1.0 and not rig_is_simulated(self.rig):
            raise ValueError(
                f"time_scale={self.time_scale} is allowed only on a simulated rig "
                f"(rig {self.rig!r}); use 1.0 on real hardware"
            )
        return self

    @property
    def simulated(self) -> bool:
        return rig_is_simulated(self.rig)

    def resolved_frontend_dir(self) -> Path | None:
        """The static console directory if it holds an ``index.html``, else None."""
        candidates: list[Path] = []
        if self.frontend_dir is not None:
            candidates.append(Path(self.frontend_dir))
        else:
            candidates.append(Path(__file__).resolve().parent.parent / "frontend")
            candidates.append(Path.cwd() / "frontend")
        for c in candidates:
            if (c / "index.html").is_file():
                return c
        return None
