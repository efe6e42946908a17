"""Binding the plant kernel to compiled code: one explicit call, never an import.

``bind()`` returns the entry points of ``sim.plant.kernel`` (``kernel.SIGNATURES``)
compiled, as a ``Kernel``, and registers the compiled law and probe paths with
``sim.control_law``, ``sim.probes`` and ``sim.controller``. The code that steps the plant
calls it: ``SimulatedStage``'s construction (so the stage process of the simulator, the
emulator, the experiments and their fused ``KernelSession``), the AOT build and ``make
kernels``. Importing ``sim.plant`` compiles, loads and changes nothing, so a process
that never simulates (the web process, a hardware stage process) pays nothing for it.
"""

from __future__ import annotations

import functools
import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from sim import control_law
from sim.plant import kernel as k

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Kernel:
    """The entry points of ``kernel.SIGNATURES`` compiled; ``backend`` is "aot" (the
    extension of ``sim.plant.aot``) or "jit" (numba's JIT)."""

    backend: Literal["aot", "jit"]
    servo_steps: Callable[..., None]
    probe_noise: Callable[..., None]
    readings_packed: Callable[..., None]
    advance_packed: Callable[..., None]
    loop_run: Callable[..., None]
    law_step: Callable[..., None]  # the control law as compiled into ``loop_run``
    law_update: Callable[..., None]
    probe_gaps: Callable[..., None]
    probe_read: Callable[..., None]
    probe_pose: Callable[..., int]
    sim_exchange: Callable[..., int]
    law_tick: Callable[..., float]

    def servo_run(self, *args: object) -> None:
        """``kernel._servo_run_scalar`` on this kernel's ``servo_steps``: the form of
        ``sim.plant.reference.servo_run_reference``, for tests."""
        k._servo_run_scalar(self.servo_steps, *args)  # type: ignore[arg-type]


class KernelUnavailableError(RuntimeError):
    """No compiled plant kernel here: no usable extension, and no numba to compile one."""


# The Kernel field of each entry point: its name without the underscore, but for one.
_FIELDS = {name: name.lstrip("_") for name in k.SIGNATURES} | {"_loop_run_scalar": "loop_run"}


@functools.cache
def bind() -> Kernel:
    """The plant kernel compiled, bound once per process (later calls return the same).

    The first call loads the ahead-of-time extension (``sim.plant.aot``; built first if it
    is missing and numba is installed). With ``MICROSTAGE_KERNEL=jit``, or numba installed
    and an extension that cannot be had (a warning says why), numba's JIT compiles the
    kernel instead. The compiled law and probe paths are then registered with
    ``sim.control_law``, ``sim.probes`` and ``sim.controller``, whose interpreted
    references they equal to the bit.

    Raises
    ------
    KernelUnavailableError
        Without numba and without a usable extension (missing, built from other sources,
        numpy or Python, or for CPU features this CPU lacks); the message names the file
        and why. Interpreted Python would run the plant ~1000x slower: it is never used.
    ValueError
        ``MICROSTAGE_KERNEL`` is neither "aot" nor "jit".
    """
    from sim import controller, probes

    kernel = _load()
    control_law.use_compiled(kernel.law_update)
    probes.use_compiled(kernel.probe_pose)
    controller.use_compiled_tick(kernel.law_tick)
    return kernel


def _load() -> Kernel:
    """The extension's entry points, else numba's JIT; see ``bind``."""
    from sim.plant import aot

    why = f"{aot.MODE_ENV}=jit"
    if aot.mode() == "aot":
        try:
            ext = aot.load()
        except aot.ExtensionUnavailable as exc:
            why = str(exc)
        else:
            return Kernel("aot", **{_FIELDS[n]: getattr(ext, n) for n in k.SIGNATURES})
        if aot.numba_installed():
            _log.warning("%s: the plant kernel runs on numba's JIT", why)
    if not aot.numba_installed():
        raise KernelUnavailableError(
            f"{why}; and numba, which would compile the plant kernel, is not installed "
            "(pip install 'microstage-console[kernel]'; or build the extension where it "
            f"is, python -m sim.plant.aot DIR, and put it into {aot.cache_dir()})"
        )
    jitted = jit_dispatchers()
    return Kernel("jit", **{_FIELDS[n]: jitted[n] for n in k.SIGNATURES})


def jit_dispatchers() -> dict[str, Callable[..., Any]]:
    """The entry points of ``kernel.SIGNATURES`` compiled by numba's JIT (cached).

    Replaces the scalar functions of ``sim.plant.kernel`` by their numba versions, callees
    first, in place: numba resolves a callee through its caller's module globals when it
    compiles the caller. Idempotent."""
    import numba

    g = vars(k)
    if not hasattr(g["_servo_steps"], "py_func"):  # not compiled yet
        with open(control_law.__file__, "rb") as f:  # the law's digest: numba's cache key
            digest = hashlib.sha256(f.read()).hexdigest()
        g["_loop_run_scalar"] = k._make_loop_run(digest)
        g["_law_update"] = k._make_law_update(digest)
        g["_law_tick"] = k._make_law_tick(digest)
        cache = True
        for name in _SCALAR:
            # Helpers are inlined into their callers at numba's IR level: a call between
            # compiled functions marshals every array argument.
            inline: Literal["never", "always"] = "never" if name in _ENTRY_POINTS else "always"
            # The plant's arithmetic may be reassociated (2x faster, differences at 1e-16);
            # the control law must not, so that the compiled law equals the interpreted one.
            fast = name not in _EXACT
            try:
                g[name] = numba.njit(cache=cache, nogil=True, inline=inline, fastmath=fast)(g[name])
            except RuntimeError as exc:  # no writable cache directory: compile every run
                _log.warning("numba cannot cache the plant kernels (%s); set NUMBA_CACHE_DIR", exc)
                cache = False
                g[name] = numba.njit(cache=False, nogil=True, inline=inline, fastmath=fast)(g[name])
    return {name: g[name] for name in k.SIGNATURES}


# Callees first: a caller resolves these globals when it is compiled.
_SCALAR = (
    "_mix",
    "_unit",
    "_normal_from",
    "_normal",
    "_probe_noise",
    "_tip_free",
    "_servo_steps",
    "_true_pose",
    "_readings_packed",
    "_advance_packed",
    "_law_step",
    "_loop_run_scalar",
    "_law_update",
    "_probe_gap",
    "_probe_gaps",
    "_probe_read",
    "_probe_solve",
    "_probe_pose",
    "_sim_exchange",
    "_law_tick",
)
# Called from Python, or the plant's part of the fused loop (which keeps its fastmath
# there as a call of its own): compiled as functions of their own and inlined nowhere.
_ENTRY_POINTS = (
    "_probe_noise",
    "_servo_steps",
    "_true_pose",
    "_readings_packed",
    "_advance_packed",
    "_loop_run_scalar",
    "_law_update",
    "_probe_gaps",
    "_probe_read",
    "_probe_pose",
    "_sim_exchange",
    "_law_tick",
)
_EXACT: tuple[str, ...] = ("_law_step", "_loop_run_scalar", "_law_update")
# The per-tick path: exact, so that it equals its references (``sim.probes``, the law).
_EXACT += ("_probe_gap", "_probe_gaps", "_probe_read", "_probe_solve", "_probe_pose")
_EXACT += ("_sim_exchange", "_law_tick")
