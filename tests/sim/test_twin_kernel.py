"""The compiled kernel equals its references: ``TwinModel.step`` (numpy) for the
residuals, and, written out here in numpy, the sliding NIS, the CUSUMs and the gain sums;
and it gives the same rows however a stream is cut into batches."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.kinematics import StageKinematics
from sim.models import QuadraticModel
from sim.twin import hypotheses as hyp
from sim.twin import kernel as kn
from sim.twin.calibrate import Calibration, calibrate
from sim.twin.detect import Detector, DetectorConfig
from sim.twin.fast import COMPILED, CompiledTwin
from sim.twin.model import TwinModel
from sim.twin.scenario import ProbeGain, Recording, Scenario, run_scenario
from sim.workspace import DEFAULT_STROKE

KIN = StageKinematics.default()


@pytest.fixture(scope="module")
def recording() -> Recording:
    # a probe gain fault at 33 s, so the CUSUMs and the NIS leave zero
    return run_scenario(Scenario(36.0, seed=91, mode="closed", faults=(ProbeGain(1, 1.02, 33.0),)))


@pytest.fixture(scope="module")
def calibration(recording: Recording) -> Calibration:
    w = recording.slice(0, 30_000)
    return calibrate(KIN, w.t_s, w.targets_um, w.gauges_um, w.probes_um)


def run(twin: CompiledTwin, rec: Recording) -> np.ndarray:
    return twin.step(rec.t_s, rec.targets_um, rec.gauges_um, rec.probes_um)[1]


def test_the_plant_loaded_numba() -> None:
    assert COMPILED


def late_ticks(t_s: np.ndarray, seed: int = 5) -> np.ndarray:
    """``t_s`` with a tick in 40 late by 0.5-3 periods and the next one short (the loop
    regaining its grid), as a loaded machine's wall clock records them."""
    rng = np.random.default_rng(seed)
    period = float(np.median(np.diff(t_s)))
    dt = np.full(t_s.size - 1, period)
    late = np.flatnonzero(rng.random(dt.size - 1) < 1 / 40)
    dt[late] += rng.uniform(0.5, 3.0, late.size) * period
    dt[late + 1] = rng.uniform(0.2, 0.9, late.size) * period
    return np.concatenate([[t_s[0]], t_s[0] + np.cumsum(dt)])


@pytest.mark.parametrize(("quadratic", "times"), [(False, "grid"), (True, "grid"),
                                                  (False, "late ticks")])  # fmt: skip
def test_residuals_equal_the_numpy_model(calibration: Calibration, recording: Recording,
                                         quadratic: bool, times: str) -> None:  # fmt: skip
    kin = KIN
    if quadratic:
        c = np.random.default_rng(2).normal(0, 2e-3, (3, 6))
        kin = StageKinematics.from_model(
            QuadraticModel(KIN.jacobian, c, DEFAULT_STROKE), KIN.probes
        )
    rec = recording.slice(30_000, 36_000)
    if times == "late ticks":
        rec = dataclasses.replace(rec, t_s=late_ticks(rec.t_s))
    ref = calibration.model(kin).step(rec.t_s, rec.targets_um, rec.gauges_um, rec.probes_um)
    out = run(CompiledTwin(calibration.model(kin)), rec)
    pairs = [("gauge_um", kn.O_RG), ("gauge_var_um2", kn.O_VG), ("predicted_gauge_um", kn.O_PG),
             ("probe_um", kn.O_RP), ("displacement_um", kn.O_DP), ("pose", kn.O_POSE)]  # fmt: skip
    for name, at in pairs:
        np.testing.assert_allclose(out[:, at : at + 3], getattr(ref, name), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(out[:, kn.O_SC], ref.probe_scale, rtol=1e-12)


def _detected(calibration: Calibration, rec: Recording) -> tuple[Detector, np.ndarray]:
    model = calibration.model(KIN)
    det = Detector(calibration, model.probe_map.probe_per_actuator, DetectorConfig())
    return det, run(CompiledTwin(model, det), rec)


def test_nis_is_the_window_sum(calibration: Calibration, recording: Recording) -> None:
    det, out = _detected(calibration, recording.slice(30_000, 36_000))
    w = det.thresholds.step_window
    z2 = np.square(out[:, kn.O_RG : kn.O_RG + 3]) / out[:, kn.O_VG : kn.O_VG + 3]
    white = out[:, kn.O_RP : kn.O_RP + 3] @ det.whiten
    q = np.square(white).sum(1) / out[:, kn.O_SC]
    terms = np.concatenate([z2, q[:, None]], 1)
    want = np.stack([np.convolve(terms[:, c], np.ones(w))[: len(terms)] for c in range(4)], 1)
    np.testing.assert_allclose(out[:, kn.O_NIS : kn.O_NIS + 4] * det.step_limits, want,
                               rtol=1e-9, atol=1e-9)  # fmt: skip
    assert want[:, 3].max() > det.step_limits[3]  # the fault took it over its threshold


def test_cusums_are_page_s_recursion(calibration: Calibration, recording: Recording) -> None:
    det, out = _detected(calibration, recording.slice(30_000, 36_000))
    th, sigma = det.thresholds, calibration.noise.gauge_sigma_um
    w = np.concatenate([sigma**2 / out[:, kn.O_VG : kn.O_VG + 3],
                        np.repeat(1.0 / out[:, kn.O_SC, None], 3, 1)], 1)  # fmt: skip
    z = np.concatenate([out[:, kn.O_RG : kn.O_RG + 3] / sigma,
                        out[:, kn.O_RP : kn.O_RP + 3] @ det.matched], 1)  # fmt: skip
    k, h = np.array(th.drift_allowance), np.array(th.drift)
    s = np.zeros(12)
    levels = np.zeros((len(out), 4))
    for row in range(len(out)):
        x = np.concatenate([w[row] * (z[row] - k), w[row] * (-z[row] - k)])
        s = np.clip(s + x, 0.0, 2 * np.tile(h, 2))
        ratio = np.maximum(s[:6], s[6:]) / h
        levels[row] = [*ratio[:3], ratio[3:].max()]
    np.testing.assert_allclose(out[:, kn.O_CUSUM : kn.O_CUSUM + 4], levels, rtol=1e-9, atol=1e-9)
    assert levels[:, 3].max() == pytest.approx(2.0)  # the fault, capped at 2h


def test_gain_sums_are_the_terms_summed(calibration: Calibration, recording: Recording) -> None:
    det, out = _detected(calibration, recording.slice(30_000, 36_000))
    wg = 1.0 / out[:, kn.O_VG : kn.O_VG + 3]
    x = out[:, kn.O_PG : kn.O_PG + 3] - kn.SIGNATURE_CENTER_UM
    r = out[:, kn.O_RG : kn.O_RG + 3]
    gauge = np.stack([wg, wg * x, wg * r, wg * x * x, wg * x * r, wg * r * r], 2).reshape(-1, 18)
    om, rp = 1.0 / out[:, kn.O_SC], out[:, kn.O_RP : kn.O_RP + 3]
    q = det.inv_cov
    sig = hyp.gain_signatures(out[:, kn.O_DP : kn.O_DP + 3],
                              out[:, kn.O_LG : kn.O_LG + 3] - kn.SIGNATURE_CENTER_UM,
                              calibration.model(KIN).probe_map.probe_per_actuator)  # fmt: skip
    probe = np.concatenate([om[:, None], om[:, None] * rp,
                            (om * np.einsum("ki,ij,kj->k", rp, q, rp))[:, None]], 1)  # fmt: skip
    hyps = np.concatenate([om[:, None, None] * sig,
                           (om[:, None] * np.einsum("khi,ij,kj->kh", sig, q, rp))[:, :, None],
                           (om[:, None] * np.einsum("khi,ij,khj->kh", sig, q, sig))[:, :, None]],
                          2).reshape(-1, 35)  # fmt: skip
    want = np.cumsum(np.concatenate([gauge, probe, hyps], 1), axis=0)
    np.testing.assert_allclose(out[:, kn.O_GAIN :], want, rtol=1e-9, atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(cuts=st.lists(st.integers(1, 2999), max_size=6, unique=True))
def test_batches_give_the_rows_of_one(calibration: Calibration, recording: Recording,
                                      cuts: list[int]) -> None:  # fmt: skip
    rec = recording.slice(31_000, 34_000)
    model = calibration.model(KIN)
    det = Detector(calibration, model.probe_map.probe_per_actuator, DetectorConfig())
    whole = run(CompiledTwin(model, det), rec)
    twin = CompiledTwin(model, det)
    parts = [
        run(twin, rec.slice(a, b)) for a, b in itertools.pairwise([0, *sorted(cuts), len(rec)])
    ]
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_the_plain_python_loop_gives_the_same_rows(calibration: Calibration,
                                                  recording: Recording) -> None:  # fmt: skip
    """What runs without numba: the row loop in Python (here its callees are compiled,
    numba being loaded, so this holds the loop and the packing, not the arithmetic)."""
    rec = recording.slice(31_000, 31_300)
    model = calibration.model(KIN)
    det = Detector(calibration, model.probe_map.probe_per_actuator, DetectorConfig())
    plain = run(CompiledTwin(model, det, compiled=False), rec)
    np.testing.assert_allclose(plain, run(CompiledTwin(model, det), rec), rtol=1e-12, atol=1e-12)


def test_a_reference_twin_model_is_the_kernel_s_start() -> None:
    """A fresh model and a fresh kernel start resting at the first row alike."""
    rows = np.ones((5, 3))
    ref = TwinModel(KIN).step(np.arange(5) * 1e-3, rows, rows, np.full((5, 3), 500.0))
    out = CompiledTwin(TwinModel(KIN)).step(np.arange(5) * 1e-3, rows, rows,
                                             np.full((5, 3), 500.0))[1]  # fmt: skip
    np.testing.assert_allclose(out[:, kn.O_RG : kn.O_RG + 3], ref.gauge_um, atol=1e-15)
