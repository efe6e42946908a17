"""The plant kernel compiled ahead of time: a Python extension that loads without numba.

``sim.plant.kernel`` is compiled by numba either just in time (``numba.njit``, cached) or
ahead of time (``numba.pycc``) into an extension module. A warm just-in-time cache still
costs a process ~0.4 s of CPU before its first tick (importing numba, building its CPU
target, loading each cached function); the extension imports in milliseconds and needs
only numpy, so a runtime (the container image) ships it and no numba, llvmlite or C
compiler. Both compile the same Python functions of ``kernel``.

**Finding it.** The file's name carries a digest of what its code was made from and
runs against, all of it known to a process without numba: the kernel, control-law and
builder sources, the target CPU, numpy's version and the interpreter's ABI. A build stage
and a runtime stage with the same sources, numpy and Python therefore name the same file,
and a stale one is never found. It lives in ``cache_dir()``.

**Trusting it.** Beside it, ``NAME.json`` (the manifest) records the toolchain (numba's
and llvmlite's versions, a digest of numba's version file) and the CPU features its code
executes. Loading checks that this CPU has them (code for another CPU would die of an
illegal instruction, far from any message), and where numba is installed that it is the
numba that built it (after an upgrade the extension is rebuilt). A build writes the
manifest, then the extension, each under a temporary name and renamed, so a concurrent
load sees both or neither.

**The target** is a named x86-64 level, not the build host: ``x86-64-v3`` (AVX, AVX2,
FMA, BMI1/2, F16C, LZCNT, MOVBE; Intel since Haswell, AMD since Excavator), so an image
built on one machine runs on another. On the project's machines (AMD EPYC, znver3) it
gives the numbers of a ``host`` build bit for bit and its speed, and is ~20 % faster than
``x86-64-v2`` (no FMA). Other architectures get their generic CPU (portable, slower).

**When it cannot be had** (``load`` raises ``ExtensionUnavailable``, naming the file and
why): with numba installed the kernel runs on numba's JIT instead, with a warning; without
numba ``sim.plant.binding.bind`` raises, never falling back to interpreted Python. A
missing extension is built once, in a subprocess (``python -m sim.plant.aot``), when numba
and a C compiler are there; a failed build is remembered per digest and toolchain.
``MICROSTAGE_KERNEL=jit`` skips the extension.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import logging
import os
import sys
from collections.abc import Callable
from types import ModuleType
from typing import Any, Literal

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
MODE_ENV = "MICROSTAGE_KERNEL"  # "aot" (the default) or "jit": never build or load it
Mode = Literal["aot", "jit"]
# x86-64-v3 as /proc/cpuinfo names its features (lzcnt is "abm"; sse3 is "pni").
_X86_64_V3 = "x86-64-v3"
_X86_64_V2_FLAGS = frozenset({"cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3"})
_X86_64_V3_FLAGS = _X86_64_V2_FLAGS | {
    "avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"
}  # fmt: skip


class ExtensionUnavailable(RuntimeError):  # noqa: N818 - a state, not a programming error
    """The compiled extension cannot be had here; the message names the file and why."""


def mode() -> Mode:
    """``MICROSTAGE_KERNEL``: "aot" (unset or empty) or "jit"; anything else is refused."""
    value = os.environ.get(MODE_ENV, "") or "aot"
    if value not in ("aot", "jit"):
        raise ValueError(f"{MODE_ENV}={value!r}: expected 'aot' or 'jit'")
    return "aot" if value == "aot" else "jit"


def numba_installed() -> bool:
    """Whether numba can be imported (looked up, not imported: that costs ~0.3 s)."""
    return importlib.util.find_spec("numba") is not None


def cache_dir() -> str:
    """Where numba caches too: $NUMBA_CACHE_DIR, else the package's __pycache__."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return env if env else os.path.join(_HERE, "__pycache__")


def target_cpu() -> str:
    """The CPU the extension is compiled for: ``x86-64-v3`` on x86-64, else "" (LLVM's
    generic CPU of the architecture)."""
    return _X86_64_V3 if os.uname().machine in ("x86_64", "AMD64") else ""


def required_features(target: str) -> frozenset[str]:
    """The /proc/cpuinfo flags the code compiled for ``target`` executes."""
    return _X86_64_V3_FLAGS if target == _X86_64_V3 else frozenset()


def cpu_flags() -> frozenset[str] | None:
    """This CPU's feature flags (/proc/cpuinfo), None where they cannot be read."""
    try:
        with open("/proc/cpuinfo", "rb") as f:
            info = f.read(1 << 16)
    except OSError:
        return None
    for line in info.splitlines():
        key, _, value = line.partition(b":")
        if key.strip() == b"flags":
            return frozenset(value.decode("ascii", "replace").split())
    return None


def module_name() -> str:
    """The extension's module name for the present sources, target, numpy and Python."""
    import numpy

    h = hashlib.sha256()
    for path in _SOURCES:
        h.update(_read(path))
    # The extension suffix names the interpreter's ABI and platform (as sysconfig's
    # platform tag would, without importing sysconfig).
    abi = importlib.machinery.EXTENSION_SUFFIXES[0]
    h.update(f"{target_cpu()} {numpy.__version__} {sys.version} {abi}".encode())
    return "plant_kernel_" + h.hexdigest()[:16]


def _numba_stamp() -> str:
    """A digest of the installed numba's version file ("" without numba)."""
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        return ""
    version_file = os.path.join(os.path.dirname(spec.origin), "_version.py")
    return hashlib.sha256(_read(version_file)).hexdigest()[:16]


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def extension_path(name: str) -> str:
    """The extension file of module ``name`` in ``cache_dir()``."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return os.path.join(cache_dir(), f"{name}{suffix}")


def _manifest_path(name: str) -> str:
    return os.path.join(cache_dir(), f"{name}.json")


def load() -> ModuleType:
    """The compiled extension for the present sources, built first if it is missing (or
    was built by another numba) and numba is installed; ``ExtensionUnavailable`` when it
    cannot be had, naming the file and why."""
    name = module_name()
    path = extension_path(name)
    stamp = _numba_stamp()
    manifest = _manifest(name)
    if manifest is None or (stamp and manifest.get("numba_stamp") != stamp):
        if not stamp:
            raise ExtensionUnavailable(_missing(name, path))
        _build(os.path.dirname(path), f"{os.path.splitext(path)[0]}-{stamp}.failed")
        manifest = _manifest(name)
        if manifest is None:
            raise ExtensionUnavailable(f"{path}: built, but its manifest is unreadable")
    _check_cpu(path, manifest)
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ExtensionUnavailable(f"{path}: not loadable as an extension module")
    try:
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except ImportError as exc:
        raise ExtensionUnavailable(f"cannot load {path}: {exc}") from exc
    return module


def _manifest(name: str) -> dict[str, Any] | None:
    """The manifest of an extension present beside it; None if either is missing."""
    if not os.path.isfile(extension_path(name)):
        return None
    try:
        with open(_manifest_path(name), encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _check_cpu(path: str, manifest: dict[str, Any]) -> None:
    """Refuse code this CPU cannot execute (unknown flags: trusted, nothing to check)."""
    flags = cpu_flags()
    missing = sorted(set(manifest.get("requires", ())) - flags) if flags is not None else []
    if missing:
        raise ExtensionUnavailable(
            f"{path} is compiled for {manifest.get('target_cpu') or 'a generic CPU'}, and "
            f"this CPU lacks {', '.join(missing)}"
        )


def _missing(name: str, path: str) -> str:
    """Why no extension is found, for a process that cannot build one (no numba): the one
    it looked for, and what the others present were built for."""
    import numpy

    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    others = []
    for file in sorted(_listdir(cache_dir())):
        other = file.removesuffix(suffix)
        if file.startswith("plant_kernel_") and file.endswith(suffix) and other != name:
            built = _manifest(other) or {}
            seen = ", ".join(
                f"{k} {built[k]}" for k in ("numpy", "python", "target_cpu") if k in built
            )
            others.append(f"{file} ({seen or 'no manifest'})")
    instead = f"; present instead: {'; '.join(others)}" if others else ""
    return (
        f"no compiled plant kernel {path} (with its .json manifest) for these sources, "
        f"target {target_cpu() or 'generic'}, numpy {numpy.__version__} and Python "
        f"{_python()}{instead}"
    )


def _python() -> str:
    return sys.version.split()[0]


def _listdir(path: str) -> list[str]:
    try:
        return os.listdir(path)
    except OSError:
        return []


def _build(out_dir: str, failed: str) -> None:
    """Build in a subprocess; a failure is remembered (``failed``) so that later processes
    go straight to the JIT instead of compiling for nothing again."""
    import contextlib
    import shutil
    import subprocess

    if os.path.exists(failed):
        raise ExtensionUnavailable(f"an earlier build failed ({failed})")
    if not (os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")):
        raise ExtensionUnavailable("no C compiler to build the extension")
    _log.info("compiling the plant kernel ahead of time into %s (once per source change)", out_dir)
    env = {**os.environ, MODE_ENV: "jit"}
    cmd = [sys.executable, "-m", "sim.plant.aot", str(out_dir)]
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ExtensionUnavailable(f"the ahead-of-time compile failed: {exc}") from exc
    if done.returncode != 0:
        tail = " | ".join(done.stderr.strip().splitlines()[-3:])
        # unwritable: every process retries, still correct
        with contextlib.suppress(OSError), open(failed, "w") as f:
            f.write(tail)
        raise ExtensionUnavailable(f"the ahead-of-time compile failed: {tail}")


def build(out_dir: str) -> str:
    """Compile the kernel's entry points with ``numba.pycc`` into out_dir, for
    ``target_cpu()``, with the manifest beside them; returns the extension's file."""
    import tempfile
    import warnings

    import llvmlite
    import numba
    import numpy

    from sim.plant import binding, kernel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc is pending deprecation
        from numba.pycc import CC  # type: ignore[attr-defined]

    name, target = module_name(), target_cpu()
    os.makedirs(out_dir, exist_ok=True)
    dispatchers = binding.jit_dispatchers()
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cc = CC(name)  # type: ignore[no-untyped-call]
        cc.output_dir = tmp
        cc.verbose = False
        cc.target_cpu = target
        for fn_name, signature in kernel.SIGNATURES.items():
            export = cc.export(fn_name, signature)  # type: ignore[no-untyped-call]
            export(_trampoline(dispatchers[fn_name]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cc.compile()
        built = next(n for n in os.listdir(tmp) if n.startswith(name))
        manifest = {
            "module": name,
            "numpy": numpy.__version__,
            "python": _python(),
            "target_cpu": target,
            "requires": sorted(required_features(target)),
            "numba": numba.__version__,
            "llvmlite": llvmlite.__version__,
            "numba_stamp": _numba_stamp(),
        }
        with open(os.path.join(tmp, "manifest.json"), "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=1)
        os.replace(os.path.join(tmp, "manifest.json"), os.path.join(out_dir, f"{name}.json"))
        final = os.path.join(out_dir, os.path.basename(extension_path(name)))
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
