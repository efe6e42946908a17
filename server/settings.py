"""Settings of the console process, from the environment (``MICROSTAGE_*``) and CLI flags.

Bounds are checked when the settings are built, so a typo in a value fails at start-up,
not in the middle of a move.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

try:
    VERSION = metadata.version("microstage-console")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    VERSION = "0+unknown"
ClockKind = Literal["wall", "virtual"]


class Settings(BaseSettings):
    """Everything the app factory needs; passed into ``create_app``, never built at import."""

    model_config = SettingsConfigDict(env_prefix="MICROSTAGE_", frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", min_length=1, description="bind address")
    port: int = Field(8000, ge=1, le=65535)
    stage: str = Field("sim", description="stage backend: a module of server/stages/")
    data_dir: Path = Field(Path("data"), description="directory of the SQLite store")
    loop_hz: float = Field(1000.0, gt=0, le=10_000, description="outer control-loop rate")
    ws_hz: float = Field(30.0, gt=0, le=200, description="websocket snapshot rate")
    token: SecretStr | None = Field(None, description="access token; required off loopback")
    allowed_hosts: tuple[str, ...] = Field(
        (), description="Host names served besides loopback and the bind address"
    )
    clock: ClockKind = Field(
        "wall", description="'wall': a thread paces the loop; 'virtual': stepped on demand"
    )
    seed: int = Field(0, ge=0, description="seed of the simulated stage's noise")
    realtime: bool = Field(True, description="run the loop thread SCHED_FIFO when permitted")
    view3d: bool = Field(True, description="start the viser 3D scene")
    gcs_address: str | None = Field(None, description="HOST:PORT of a PI GCS 2.0 controller")
    gcs_probe_channels: tuple[int, int, int] = Field(
        (4, 5, 6), description="controller input channels of eddy-current probes 1-3"
    )
    gcs_timeout_s: float = Field(2.0, gt=0, le=30, description="GCS answer timeout")
    ipc_dir: Path | None = Field(
        None, description="where the stage process listens; None runs the loop in-process"
    )
    start_halted: bool = Field(False, description="come up halted (a restarted stage process)")

    @model_validator(mode="after")
    def _gcs_needs_an_address(self) -> Settings:
        if self.stage == "gcs" and not self.gcs_address:
            raise ValueError("the gcs stage needs gcs_address (--gcs-address HOST:PORT)")
        return self

    @field_validator("stage")
    @classmethod
    def _known_stage(cls, name: str) -> str:
        from server.stages import available

        if name not in available():
            raise ValueError(f"unknown stage {name!r}; available: {', '.join(available())}")
        return name

    @property
    def loopback(self) -> bool:
        """True when the bind address is only reachable from this machine."""
        return is_loopback(self.host)

    def token_value(self) -> str | None:
        return None if self.token is None else self.token.get_secret_value()


ENV_PREFIX = "MICROSTAGE_"
# Variables of the prefix that are not settings: read by a module of their own.
OTHER_VARIABLES = frozenset({"MICROSTAGE_KERNEL"})  # sim/plant/aot.py: jit or ahead-of-time


def unknown_environment(environ: Mapping[str, str]) -> list[str]:
    """``MICROSTAGE_*`` variables that name no setting: typos, reported rather than ignored."""
    known = {ENV_PREFIX + name.upper() for name in Settings.model_fields} | OTHER_VARIABLES
    return sorted(k for k in environ if k.upper().startswith(ENV_PREFIX) and k.upper() not in known)


def is_loopback(host: str) -> bool:
    """``localhost`` and any loopback address; every other name counts as exposed."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
