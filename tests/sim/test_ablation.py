"""The ablation: each variant switches exactly its term off, and the attribution names the
terms the plant was built with (gauge curve and coupling: open loop; probe noise: closed)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.experiments.ablation import TERMS, ablation, variants
from sim.plant import PlantParams


def _differing(a: PlantParams, b: PlantParams) -> set[str]:
    return {
        f.name
        for f in dataclasses.fields(PlantParams)
        if not np.array_equal(np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name)))
    }


def test_each_variant_changes_only_its_terms() -> None:
    v = variants()
    base = v["baseline"]
    every = {k for t in TERMS for k in t.off}
    for t in TERMS:
        assert _differing(base, v[f"no_{t.name}"]) == set(t.off)
        assert _differing(base, v[f"only_{t.name}"]) == every - set(t.off)
    assert _differing(base, v["all_off"]) == every
    assert v["all_off"].rotation_coupling == 0.0
    assert v["all_off"].sensor_noise == (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def result() -> dict[str, object]:
    return ablation(seeds=(1, 2), n=6).to_dict()


def test_open_loop_comes_from_the_gauge_curve_and_the_coupling(result: dict) -> None:
    att = result["attribution"]["open"]
    assert att["x_um"]["term"] == "gauge_nonlinearity"
    assert att["y_um"]["term"] == "gauge_nonlinearity"
    assert att["gamma_urad"]["term"] == "rotation_coupling"
    assert att["x_um"]["alone"]["gauge_nonlinearity"] > 0.8
    # the servo holds the gauge, so the stack's hysteresis never reaches the pose
    for dof in ("x_um", "y_um", "gamma_urad"):
        assert abs(att[dof]["alone"]["hysteresis"]) < 0.02


def test_closed_loop_is_the_probe_noise(result: dict) -> None:
    att = result["attribution"]["closed"]
    assert all(att[d]["term"] == "probe_noise" for d in ("x_um", "y_um", "gamma_urad"))
    quiet = result["tables"]["all_off"]["closed"]["true"]
    assert max(quiet.values()) < 1e-3  # nothing left to correct, nothing to mislead it
    base = result["tables"]["baseline"]["closed"]
    assert base["measured"]["x_um"] > 3 * base["true"]["x_um"]


def test_ablation_needs_a_seed() -> None:
    with pytest.raises(ValueError, match="at least one seed"):
        ablation(seeds=())
