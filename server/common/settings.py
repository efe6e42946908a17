"""Settings of the console process, from the environment (``MICROSTAGE_*``) and CLI flags.

Bounds are checked when the settings are built, so a typo in a value fails at start-up,
not in the middle of a move.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

try:
    VERSION = metadata.version("microstage-console")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    VERSION = "0+unknown"
ClockKind = Literal["wall", "virtual"]
# A Channel Access record name's characters; the records add X, Y, GAMMA and their fields.
EPICS_PREFIX_PATTERN = r"^[A-Za-z0-9_:\-]{1,40}$"


class Settings(BaseSettings):
    """Everything the app factory needs; passed into ``create_app``, never built at import."""

    model_config = SettingsConfigDict(env_prefix="MICROSTAGE_", frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", min_length=1, description="bind address")
    port: int = Field(8000, ge=1, le=65535)
    stage: str = Field(
        "sim", description="stage backend, a plug-in (server.stage_process.backends.registry)"
    )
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
    stage_options: dict[str, Any] = Field(
        default_factory=dict,
        description="the backend's own options (its flags, MICROSTAGE_<STAGE>_<OPTION>)",
    )
    ipc_dir: Path | None = Field(
        None, description="where the stage process listens; None runs the loop in-process"
    )
    start_halted: bool = Field(False, description="come up halted (a restarted stage process)")
    restarted_after: str | None = Field(
        None, description="how the process this one replaces ended (set by the supervisor)"
    )
    twin: bool = Field(True, description="run the digital twin beside the stage (its alarms)")
    twin_halt_on_alarm: bool = Field(False, description="halt the stage on a twin alarm")
    twin_calibration_s: float = Field(
        30.0, ge=5.0, le=120.0, description="normal operation the twin learns the stage on"
    )
    epics_prefix: str | None = Field(
        None,
        pattern=EPICS_PREFIX_PATTERN,
        description="serve the stage as EPICS motor records PREFIX:X, PREFIX:Y, PREFIX:GAMMA "
        "(an IOC process beside the console); None: no IOC, nothing listens",
    )
    epics_interfaces: tuple[str, ...] = Field(
        ("127.0.0.1",),
        min_length=1,
        description="addresses the IOC serves Channel Access on (it has no authentication: "
        "loopback unless named)",
    )
    epics_hz: float = Field(
        10.0, ge=1.0, le=100.0, description="rate of the IOC's readback monitors (RBV, poses)"
    )

    @field_validator("epics_interfaces")
    @classmethod
    def _ip_addresses(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for address in value:
            try:
                ipaddress.IPv4Address(address)
            except ValueError:
                raise ValueError(
                    f"epics interface {address!r} is not an IPv4 address (e.g. 127.0.0.1, 0.0.0.0)"
                ) from None
        return value

    @property
    def epics_loopback(self) -> bool:
        """True when the IOC serves only this machine."""
        return all(is_loopback(a) for a in self.epics_interfaces)

    @property
    def loopback(self) -> bool:
        """True when the bind address is only reachable from this machine."""
        return is_loopback(self.host)

    def token_value(self) -> str | None:
        return None if self.token is None else self.token.get_secret_value()


ENV_PREFIX = "MICROSTAGE_"
# Variables of the prefix that are not settings: read by a module of their own.
OTHER_VARIABLES = frozenset({"MICROSTAGE_KERNEL"})  # sim/plant/aot.py: jit or ahead-of-time


def unknown_environment(
    environ: Mapping[str, str], also_known: frozenset[str] = frozenset()
) -> list[str]:
    """``MICROSTAGE_*`` variables that name no setting (nor one of ``also_known``, the
    backends' options): typos, reported rather than ignored."""
    known = {ENV_PREFIX + name.upper() for name in Settings.model_fields} | OTHER_VARIABLES
    known |= also_known
    return sorted(k for k in environ if k.upper().startswith(ENV_PREFIX) and k.upper() not in known)


def is_loopback(host: str) -> bool:
    """``localhost`` and any loopback address; every other name counts as exposed."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
