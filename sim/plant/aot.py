"""The plant kernel compiled ahead of time: a Python extension that loads without numba.

``sim.plant.kernel`` is compiled by numba either just in time (``numba.njit``, cached) or
ahead of time (``numba.pycc``) into an extension module in the numba cache directory,
for the host CPU as numba's JIT does. A warm just-in-time cache still costs a process
~0.4 s of CPU before its first tick (importing numba, building its CPU target, loading
each cached function), which is most of a 200-point ``random-points`` run; the
extension imports in milliseconds and needs only numpy. Both compile the same Python
functions of ``kernel``.

The extension's name carries a digest of everything its code depends on (the kernel,
control-law and builder sources, numba, numpy and Python versions, the CPU), so a stale
one is never loaded.
When it is missing, ``load`` builds it once in a subprocess (``python -m sim.plant.aot``,
about as long as numba's first compile) and returns None if that fails: no C compiler, no
writable directory (a failed build is remembered per digest), ``MICROSTAGE_KERNEL=jit``;
the kernel then uses numba's JIT.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
from collections.abc import Callable
from types import ModuleType
from typing import Any

# Paths are os.path strings (no pathlib), and subprocess, shutil, tempfile and warnings are
# imported where a build needs them: every process loads the extension, one in many builds
# it (~15 ms of imports saved per CLI run).

_log = logging.getLogger(__name__)

_HERE = os.path.dirname(os.path.realpath(__file__))
_SOURCES = (  # this file too: how it builds is part of what it built
    os.path.join(_HERE, "aot.py"),
    os.path.join(_HERE, "kernel.py"),
    os.path.join(os.path.dirname(_HERE), "control_law.py"),
)
MODE_ENV = "MICROSTAGE_KERNEL"  # "jit": never build or load the extension


def cache_dir() -> str:
    """Where numba caches too: $NUMBA_CACHE_DIR, else the package's __pycache__."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return env if env else os.path.join(_HERE, "__pycache__")


def _numba_stamp() -> bytes:
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        return b"no numba"
    return _read(os.path.join(os.path.dirname(spec.origin), "_version.py"))


def _cpu_stamp() -> bytes:
    """The host CPU's model and features (the extension is compiled for this CPU)."""
    try:
        with open("/proc/cpuinfo", "rb") as f:
            info = f.read(1 << 16)
    except OSError:
        import platform

        return platform.processor().encode()
    keep = (b"model name", b"flags")
    lines = {line.split(b":")[0].strip(): line for line in info.splitlines() if b":" in line}
    return b"\n".join(lines.get(k, b"") for k in keep)


def module_name() -> str:
    """The extension's module name for the present sources and toolchain."""
    import numpy

    h = hashlib.sha256()
    for path in _SOURCES:
        h.update(_read(path))
    h.update(_numba_stamp())
    h.update(_cpu_stamp())
    # The extension suffix names the interpreter's ABI and platform (as sysconfig's
    # platform tag would, without importing sysconfig).
    abi = importlib.machinery.EXTENSION_SUFFIXES[0]
    h.update(f"{numpy.__version__} {sys.version} {abi}".encode())
    return "plant_kernel_" + h.hexdigest()[:16]


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def _path(name: str) -> str:
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return os.path.join(cache_dir(), f"{name}{suffix}")


def load() -> ModuleType | None:
    """The compiled extension for the present sources, built first if missing; None when
    it cannot be had (the caller falls back to numba's JIT)."""
    if os.environ.get(MODE_ENV) == "jit":
        return None
    name = module_name()
    path = _path(name)
    failed = os.path.splitext(path)[0] + ".failed"
    if not os.path.isfile(path) and not _build(os.path.dirname(path), failed):
        return None
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        return None
    try:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except ImportError as exc:
        _log.warning("cannot load the compiled plant kernel %s: %s", path, exc)
        return None
    return module


def _build(out_dir: str, failed: str) -> bool:
    """Build in a subprocess; a failure is remembered (``failed``) so that later processes
    go straight to the JIT instead of compiling for nothing again."""
    import contextlib
    import shutil
    import subprocess

    if os.path.exists(failed):
        return False
    if not (os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")):
        _log.info("no C compiler: the plant kernel runs on numba's JIT")
        return False
    _log.info("compiling the plant kernel ahead of time into %s (once per source change)", out_dir)
    env = {**os.environ, MODE_ENV: "jit"}
    cmd = [sys.executable, "-m", "sim.plant.aot", str(out_dir)]
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        _log.warning("ahead-of-time compile of the plant kernel failed: %s", exc)
        return False
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-3:]
        _log.warning("ahead-of-time compile of the plant kernel failed: %s", " | ".join(tail))
        # unwritable: every process retries, still correct
        with contextlib.suppress(OSError), open(failed, "w") as f:
            f.write("\n".join(tail))
        return False
    return True


def build(out_dir: str) -> str:
    """Compile the kernel's entry points with ``numba.pycc`` into out_dir; returns the file.

    Written under a temporary name and renamed, so a concurrent build or load never sees
    half a file."""
    import tempfile
    import warnings

    from sim.plant import kernel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc is pending deprecation
        from numba.pycc import CC  # type: ignore[attr-defined]

    name = module_name()
    os.makedirs(out_dir, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cc = CC(name)  # type: ignore[no-untyped-call]
        cc.output_dir = tmp
        cc.verbose = False
        cc.target_cpu = "host"  # as numba's JIT: 20 % faster than a generic x86-64 build
        for fn_name, signature in kernel.SIGNATURES.items():
            export = cc.export(fn_name, signature)  # type: ignore[no-untyped-call]
            export(_trampoline(getattr(kernel, fn_name)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cc.compile()
        built = next(n for n in os.listdir(tmp) if n.startswith(name))
        final = os.path.join(out_dir, os.path.basename(_path(name)))
        os.replace(os.path.join(tmp, built), final)
    return final


def _trampoline(dispatcher: Any) -> Callable[..., Any]:
    """A function of the dispatcher's arity that calls it. ``numba.pycc`` compiles what it
    exports with its own default flags (no fastmath, nothing of the ``njit`` options), and
    the helpers inlined into it with them: exporting this instead keeps each entry point
    compiled as ``kernel`` jitted it (fastmath for the plant, exact for the law), one call
    inside the extension."""
    import inspect

    n_args = len(inspect.signature(dispatcher.py_func).parameters)
    names = ", ".join(f"a{i}" for i in range(n_args))
    scope: dict[str, Any] = {"dispatcher": dispatcher}
    exec(f"def entry({names}):\n    return dispatcher({names})\n", scope)
    entry: Callable[..., Any] = scope["entry"]
    return entry


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    _log.info("built %s", build(sys.argv[1] if len(sys.argv) > 1 else cache_dir()))
