"""Stage backends as plug-ins: a module declares its name, its own settings and flags, and
how to build its Stage; nothing else in the console knows the backends by name.

A backend module provides ``NAME``, ``HELP``, ``Options`` (a ``BackendOptions``: its settings,
read from ``MICROSTAGE_<NAME>_<FIELD>`` and given on the command line as ``--<name>-<field>``)
and ``create(settings, options) -> Stage`` (no I/O: ``Stage.connect`` is separate). Found, in
this order: the modules of ``server.stage_process.backends``, the ``microstage.stages`` entry
points of installed packages, and modules given to ``register`` (a test's, a lab's script).
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import pkgutil
import types
from importlib import metadata
from typing import Any, Protocol, cast, get_args, get_origin

from pydantic import ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from server.common.settings import ENV_PREFIX, Settings
from server.stage_process import backends
from server.stage_process.backends import Stage

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "microstage.stages"
_NOT_BACKENDS = frozenset({"registry"})


class BackendOptions(BaseSettings):
    """A backend's settings; a subclass names its environment prefix (``env_prefix``)."""

    model_config = SettingsConfigDict(frozen=True, extra="forbid")


class Backend(Protocol):
    NAME: str
    HELP: str
    Options: type[BackendOptions]

    def create(self, settings: Settings, options: Any) -> Stage: ...


_registered: dict[str, Backend] = {}


def register(module: types.ModuleType | Backend) -> None:
    """Make a backend module available by its ``NAME`` (after the built-in ones)."""
    backend = _checked(module)
    _registered[backend.NAME] = backend


def unregister(name: str) -> None:
    """Forget a backend ``register`` made available (the built-in ones stay)."""
    _registered.pop(name, None)


def _checked(module: object) -> Backend:
    missing = [a for a in ("NAME", "HELP", "Options", "create") if not hasattr(module, a)]
    if missing:
        raise TypeError(f"{module!r} is not a stage backend: it lacks {', '.join(missing)}")
    return cast(Backend, module)


def _builtin() -> dict[str, str]:
    found = pkgutil.iter_modules(backends.__path__)
    return {m.name: f"{backends.__name__}.{m.name}" for m in found
            if not m.ispkg and m.name not in _NOT_BACKENDS}  # fmt: skip


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def names() -> tuple[str, ...]:
    """Every backend's name: what ``--stage`` accepts."""
    return tuple(sorted({*_builtin(), *_entry_points(), *_registered}))


def get(name: str) -> Backend:
    """The backend called ``name``; ValueError naming the ones there are."""
    if name in _registered:
        return _registered[name]
    builtin = _builtin()
    if name in builtin:
        return _checked(importlib.import_module(builtin[name]))
    points = _entry_points()
    if name in points:
        return _checked(points[name].load())
    raise ValueError(f"unknown stage {name!r}; available: {', '.join(names())}")


def options(settings: Settings) -> BackendOptions:
    """The backend's options: ``settings.stage_options`` over its environment variables.

    ValueError in the backend's own words (the flag and the variable) for a missing or
    invalid option."""
    backend = get(settings.stage)
    try:
        return backend.Options(**settings.stage_options)
    except ValidationError as exc:
        raise ValueError(_explain(backend, exc)) from None


def make_stage(settings: Settings) -> Stage:
    """The Stage ``settings.stage`` names, built from its options (no I/O yet)."""
    backend = get(settings.stage)
    return backend.create(settings, options(settings))


def _env_prefix(backend: Backend) -> str:
    return str(backend.Options.model_config.get("env_prefix", f"{ENV_PREFIX}{backend.NAME}_"))


def _explain(backend: Backend, exc: ValidationError) -> str:
    prefix = _env_prefix(backend)
    reasons = []
    for error in exc.errors():
        field = str(error["loc"][0]) if error["loc"] else "?"
        flag = f"--{backend.NAME}-{field.replace('_', '-')}"
        reasons.append(f"{flag} ({prefix}{field.upper()}): {error['msg']}")
    return f"the {backend.NAME} stage: " + "; ".join(reasons)


# --- the command line and the child processes' environment -------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--stage`` and every backend's own flags, one group per backend."""
    parser.add_argument("--stage", choices=names(), help="stage backend (default sim)")
    for name in names():
        backend = get(name)
        fields = backend.Options.model_fields
        if not fields:
            continue
        group = parser.add_argument_group(f"the {name} stage", backend.HELP)
        for field_name, field in fields.items():
            flag = f"--{name}-{field_name.replace('_', '-')}"
            kwargs: dict[str, Any] = {"dest": f"{name}__{field_name}", "default": None,
                                      "help": field.description}  # fmt: skip
            annotation = field.annotation
            if get_origin(annotation) is tuple:
                kinds = get_args(annotation)
                kwargs.update(nargs=len(kinds), type=kinds[0], metavar=field_name.upper())
            elif annotation is bool:  # --gcs-servo-on-connect / --no-gcs-servo-on-connect
                kwargs["action"] = argparse.BooleanOptionalAction
            elif annotation in (int, float):
                kwargs.update(type=annotation, metavar=field_name.upper())
            else:
                kwargs["metavar"] = field_name.upper()
            group.add_argument(flag, **kwargs)


def options_from_args(args: argparse.Namespace, stage: str) -> dict[str, Any]:
    """The flags given for ``stage``'s options; a flag of another backend is an error."""
    given: dict[str, Any] = {}
    for key, value in vars(args).items():
        name, sep, field = key.partition("__")
        if not sep or value is None:
            continue
        if name != stage:
            flag = f"--{name}-{field.replace('_', '-')}"
            raise ValueError(f"{flag} is an option of the {name} stage, not of {stage}")
        given[field] = tuple(value) if isinstance(value, list) else value
    return given


def environment(settings: Settings) -> dict[str, str]:
    """``settings.stage_options`` as the variables a child's ``options`` reads back."""
    prefix = _env_prefix(get(settings.stage))
    return {f"{prefix}{k.upper()}": json.dumps(list(v)) if isinstance(v, tuple | list) else str(v)
            for k, v in settings.stage_options.items()}  # fmt: skip


def known_variables() -> frozenset[str]:
    """Every backend option's environment variable (for the typo check of the settings)."""
    out: set[str] = set()
    for name in names():
        try:
            backend = get(name)
        except (ImportError, TypeError) as exc:  # a broken plug-in must not stop the console
            log.error("stage backend %s cannot be loaded: %s", name, exc)
            continue
        prefix = _env_prefix(backend)
        out |= {prefix + f.upper() for f in backend.Options.model_fields}
    return frozenset(out)
