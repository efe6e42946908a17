"""Binding the compiled kernel: never at import, once per process, and without numba only
an extension it can trust; otherwise a clear error, never interpreted Python."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sim.plant import KernelUnavailableError, aot, bind, binding

# Run in a fresh interpreter: what importing sim.plant opens, loads and changes.
_IMPORT_PROBE = """
import json, sys
opened, spawned = [], []

def audit(event, args):
    if event == "open" and isinstance(args[0], str) and not args[0].endswith((".py", ".pyc")):
        opened.append(args[0])
    elif event in ("subprocess.Popen", "os.system", "os.posix_spawn", "ctypes.dlopen"):
        spawned.append(event)

import sim.control_law, sim.controller, sim.probes
watched = (sim.control_law, sim.controller, sim.probes)
before = [dict(vars(m)) for m in watched]
sys.addaudithook(audit)
import sim.plant
opened_by_import = list(opened)
changed = [m.__name__ for m, old in zip(watched, before)
           if vars(m).keys() != old.keys() or any(vars(m)[k] is not v for k, v in old.items())]
with open("/proc/self/maps") as f:
    mapped = [line.split()[-1] for line in f if "plant_kernel_" in line]
print(json.dumps({
    "opened": opened_by_import, "spawned": spawned, "changed": changed, "mapped": mapped,
    "modules": [m for m in sys.modules if m.startswith(("numba", "llvmlite", "plant_kernel_"))],
    "registered": [sim.control_law.compiled_step is not None, sim.probes.compiled_pose
                   is not None, sim.controller._compiled_tick is not None],
}))
"""


def test_importing_sim_plant_compiles_loads_and_changes_nothing() -> None:
    bind()  # an extension exists: importing must not load it even so
    done = subprocess.run(
        [sys.executable, "-c", _IMPORT_PROBE], capture_output=True, text=True, check=True
    )
    seen = json.loads(done.stdout)
    assert seen == {
        "opened": [],
        "spawned": [],
        "changed": [],
        "mapped": [],
        "modules": [],
        "registered": [False, False, False],
    }


def test_bind_is_idempotent_and_registers_the_compiled_paths() -> None:
    from sim import control_law, controller, probes

    kernel = bind()
    assert bind() is kernel
    assert kernel.backend == "aot"
    assert control_law.compiled_step is kernel.law_update
    assert probes.compiled_pose is kernel.probe_pose
    assert controller._compiled_tick is kernel.law_tick


@pytest.fixture
def built() -> tuple[Path, Path]:
    """The extension this process's sources compiled to, and its manifest."""
    bind()
    path = Path(aot.extension_path(aot.module_name()))
    return path, path.with_name(aot.module_name() + ".json")


@pytest.fixture
def no_numba(built: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """A runtime without numba (an image's), its extensions in an empty directory."""
    monkeypatch.setitem(sys.modules, "numba", None)  # find_spec: None; import: ImportError
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(aot.MODE_ENV, raising=False)
    assert not aot.numba_installed()
    return tmp_path


def test_the_name_does_not_depend_on_numba_so_another_stage_finds_it(
    built: tuple[Path, Path], no_numba: Path
) -> None:
    """The build stage (numba) and the runtime (none) name the same file, and the runtime
    loads the build stage's extension."""
    ext, manifest = built
    for f in (ext, manifest):
        shutil.copy(f, no_numba)
    assert aot.extension_path(aot.module_name()) == str(no_numba / ext.name)
    module = aot.load()
    assert module.__file__ == str(no_numba / ext.name)
    assert binding._load().backend == "aot"


def test_without_numba_a_missing_extension_is_an_error_naming_it(no_numba: Path) -> None:
    stale = Path(aot.extension_path("plant_kernel_0123456789abcdef"))
    stale.touch()  # another build's: named in the message with what it was built for
    (no_numba / "plant_kernel_0123456789abcdef.json").write_text(
        json.dumps({"numpy": "1.26.4", "python": "3.11.2", "target_cpu": "x86-64-v3"})
    )
    with pytest.raises(KernelUnavailableError) as info:
        binding._load()
    message = str(info.value)
    assert aot.extension_path(aot.module_name()) in message
    assert "numba, which would compile the plant kernel, is not installed" in message
    assert f"{stale.name} (numpy 1.26.4, python 3.11.2, target_cpu x86-64-v3)" in message


def test_without_numba_an_extension_without_its_manifest_is_not_trusted(
    built: tuple[Path, Path], no_numba: Path
) -> None:
    ext, _ = built
    shutil.copy(ext, no_numba)
    with pytest.raises(KernelUnavailableError, match="manifest"):
        binding._load()


def test_code_for_features_this_cpu_lacks_is_refused_by_name(
    built: tuple[Path, Path], no_numba: Path
) -> None:
    ext, manifest = built
    shutil.copy(ext, no_numba)
    data = json.loads(manifest.read_text())
    data["requires"] = [*data["requires"], "avx9000"]
    (no_numba / manifest.name).write_text(json.dumps(data))
    with pytest.raises(KernelUnavailableError, match=r"this CPU lacks avx9000"):
        binding._load()


def test_the_x86_64_target_is_portable_and_this_cpu_runs_it() -> None:
    if aot.target_cpu() != "x86-64-v3":
        pytest.skip("x86-64 only")
    flags = aot.cpu_flags()
    assert flags is not None
    assert aot.required_features("x86-64-v3") <= flags
    assert "avx2" in aot.required_features("x86-64-v3")
    assert "avx512f" not in aot.required_features("x86-64-v3")
    assert aot.required_features("") == frozenset()


def test_another_numba_rebuilds_the_extension(
    built: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """With numba installed, an extension whose manifest names another numba is stale."""
    ext, manifest = built
    data = json.loads(manifest.read_text())
    monkeypatch.setattr(aot, "_numba_stamp", lambda: data["numba_stamp"] + "-other")
    calls: list[str] = []

    def build(out_dir: str, failed: str) -> None:
        calls.append(out_dir)
        raise aot.ExtensionUnavailable("not built in this test")

    monkeypatch.setattr(aot, "_build", build)
    with pytest.raises(aot.ExtensionUnavailable, match="not built"):
        aot.load()
    assert calls == [str(ext.parent)]


@pytest.mark.parametrize("value", ["JIT", "python", "off"])
def test_an_unknown_kernel_mode_is_refused(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(aot.MODE_ENV, value)
    with pytest.raises(ValueError, match="expected 'aot' or 'jit'"):
        binding._load()


def test_jit_mode_without_numba_is_an_error(
    no_numba: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(aot.MODE_ENV, "jit")
    with pytest.raises(KernelUnavailableError, match="MICROSTAGE_KERNEL=jit; and numba"):
        binding._load()
