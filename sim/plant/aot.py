"""The plant kernel compiled ahead of time: a Python extension that loads without numba.

``sim.plant.kernel`` is compiled by numba either just in time (``numba.njit``, cached) or
ahead of time (``numba.pycc``) into an extension module in the numba cache directory,
for the host CPU as numba's JIT does. A warm just-in-time cache still costs a process
~0.4 s of CPU before its first tick (importing numba, building its CPU target, loading
each cached function), which is most of a 200-point ``random-points`` run; the
extension imports in milliseconds and needs only numpy. Both compile the same Python
functions of ``kernel``.

The extension's name carries a digest of everything its code depends on (the kernel and
control-law sources, numba, numpy and Python versions, the CPU), so a stale one is never loaded.
When it is missing, ``load`` builds it once in a subprocess (``python -m sim.plant.aot``,
about as long as numba's first compile) and returns None if that fails: no C compiler, no
writable directory (a failed build is remembered per digest), ``MICROSTAGE_KERNEL=jit``;
the kernel then uses numba's JIT.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

_log = logging.getLogger(__name__)

_HERE = Path(__file__).resolve().parent
_SOURCES = (_HERE / "kernel.py", _HERE.parent / "control_law.py")
MODE_ENV = "MICROSTAGE_KERNEL"  # "jit": never build or load the extension


def cache_dir() -> Path:
    """Where numba caches too: $NUMBA_CACHE_DIR, else the package's __pycache__."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else _HERE / "__pycache__"


def _numba_stamp() -> bytes:
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        return b"no numba"
    return (Path(spec.origin).parent / "_version.py").read_bytes()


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
        h.update(path.read_bytes())
    h.update(_numba_stamp())
    h.update(_cpu_stamp())
    h.update(f"{numpy.__version__} {sys.version} {sysconfig.get_platform()}".encode())
    return "plant_kernel_" + h.hexdigest()[:16]


def _path(name: str) -> Path:
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return cache_dir() / f"{name}{suffix}"


def load() -> ModuleType | None:
    """The compiled extension for the present sources, built first if missing; None when
    it cannot be had (the caller falls back to numba's JIT)."""
    if os.environ.get(MODE_ENV) == "jit":
        return None
    name = module_name()
    path = _path(name)
    if not path.is_file() and not _build(path.parent, path.with_suffix(".failed")):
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


def _build(out_dir: Path, failed: Path) -> bool:
    """Build in a subprocess; a failure is remembered (``failed``) so that later processes
    go straight to the JIT instead of compiling for nothing again."""
    if failed.exists():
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
        with contextlib.suppress(OSError):  # unwritable: every process retries, still correct
            failed.write_text("\n".join(tail))
        return False
    return True


def build(out_dir: Path) -> Path:
    """Compile the kernel's entry points with ``numba.pycc`` into out_dir; returns the file.

    Written under a temporary name and renamed, so a concurrent build or load never sees
    half a file."""
    from sim.plant import kernel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc is pending deprecation
        from numba.pycc import CC  # type: ignore[attr-defined]

    name = module_name()
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cc = CC(name)  # type: ignore[no-untyped-call]
        cc.output_dir = tmp
        cc.verbose = False
        cc.target_cpu = "host"  # as numba's JIT: 20 % faster than a generic x86-64 build
        for fn_name, signature in kernel.SIGNATURES.items():
            fn = getattr(kernel, fn_name)
            export = cc.export(fn_name, signature)  # type: ignore[no-untyped-call]
            export(getattr(fn, "py_func", fn))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cc.compile()
        built = next(Path(tmp).glob(f"{name}*"))
        final = out_dir / _path(name).name
        os.replace(built, final)
    return final


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    _log.info("built %s", build(Path(sys.argv[1]) if len(sys.argv) > 1 else cache_dir()))
