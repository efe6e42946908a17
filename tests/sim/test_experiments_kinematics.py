"""The paper's comparisons as pure functions: Table I, the workspace and Figure 5's sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sim import paper
from sim.experiments.sweep import (
    Curve,
    CurveSpec,
    default_curves,
    extension_steps_um,
    single_pzt_inputs_um,
    sweep,
)
from sim.experiments.table1 import TABLE1_STROKE_UM, linear_jacobian, table1
from sim.experiments.workspace import stroke_for_quoted_gamma_um, workspace
from sim.geometry import forward_many
from sim.linear import LinearKinematics

PZTS = [1, 2, 3]
TABLE1 = table1()


def _rot(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("pzt", PZTS)
def test_table1_gamma_column(pzt: int) -> None:
    """Δγ 2.20 µrad and 0.305 % (printed to 3 figures: ±0.005 µrad, ±0.0005 %)."""
    row = TABLE1.rows[pzt - 1]
    assert row.pzt == pzt
    assert_allclose(row.dgamma_urad, paper.TABLE1_MAX_DIFF[pzt][2], atol=0.005)
    assert_allclose(row.dgamma_percent, paper.TABLE1_DGAMMA_PERCENT, atol=0.0005)


@pytest.mark.parametrize("pzt", PZTS)
def test_table1_xy_magnitude(pzt: int) -> None:
    """|(Δx, Δy)|: the paper's rows all give 30.8 nm, ours 30.6 nm.

    A second-order effect of a geometry given to 4–5 figures: 1 % is the agreement we
    claim. The per-component split is not reproduced (see docs/kinematics.md).
    """
    dx, dy, _ = paper.TABLE1_MAX_DIFF[pzt]
    assert_allclose(TABLE1.rows[pzt - 1].dxy_nm, math.hypot(dx, dy), rtol=0.01)


def test_papers_table1_rows_are_one_vector_rotated() -> None:
    """Consistency of the paper's own data: equal |(Δx, Δy)| in every row (to 0.1 %)."""
    norms = [math.hypot(dx, dy) for dx, dy, _ in paper.TABLE1_MAX_DIFF.values()]
    assert_allclose(norms, norms[0], rtol=1e-3)


def test_table1_rows_are_equal_by_symmetry() -> None:
    assert_allclose([r.dxy_nm for r in TABLE1.rows], TABLE1.rows[0].dxy_nm, rtol=1e-9)
    assert_allclose([r.dgamma_urad for r in TABLE1.rows], TABLE1.rows[0].dgamma_urad, rtol=1e-9)


def test_only_a_12um_stroke_reproduces_table1_gamma() -> None:
    """Scanning 8…15 µm, only S = 12 µm gives Δγ = 2.20 µrad (Figure 5's 10 µm gives 1.53)."""
    matching = [s for s in range(8, 16) if abs(table1(float(s)).rows[0].dgamma_urad - 2.20) < 0.005]
    assert matching == [TABLE1_STROKE_UM]


def test_exact_linearisation_leaves_a_quadratic_difference() -> None:
    """Against the exact linearisation the difference is second order: ×4 stroke, ×16."""
    ratio = table1(12.0).rows[0].dxy_nm / table1(3.0).rows[0].dxy_nm
    assert_allclose(ratio, 16.0, rtol=0.02)


def test_rounded_eq3_adds_a_linear_error() -> None:
    """With the printed eq. 3 the rounding (up to 0.0027 µm/µm) adds a part linear in Δl:
    PZT2's Δx then grows ≈ ×4, not ×16, from 3 to 12 µm."""
    ratio = (
        table1(12.0, linear_model="eq3").rows[1].dx_nm
        / table1(3.0, linear_model="eq3").rows[1].dx_nm
    )
    assert 3.0 < ratio < 6.0
    assert_allclose(linear_jacobian("eq3"), paper.JACOBIAN_THEORETICAL, rtol=0, atol=0)


def test_table1_to_dict_has_the_issue_shape() -> None:
    d = TABLE1.to_dict()
    assert d["stroke_um"] == TABLE1_STROKE_UM
    assert [r["pzt"] for r in d["rows"]] == PZTS
    assert {"pzt", "dx_nm", "dy_nm", "dgamma_urad"} <= set(d["rows"][0])


@pytest.mark.parametrize(
    ("dof", "quoted"),
    [
        ("x_um", paper.QUOTED_WORKSPACE_X_UM),
        ("y_um", paper.QUOTED_WORKSPACE_Y_UM),
        ("gamma_urad", -paper.QUOTED_WORKSPACE_GAMMA_URAD),
    ],
)
def test_workspace_experiment_reproduces_the_quote_at_10um(dof: str, quoted: float) -> None:
    """Integers in the paper: our largest excursion is within 1 of the quoted figure."""
    lo, hi = workspace(10.0).to_dict()[dof]
    assert abs(max(-lo, hi) - quoted) < 1.0


def test_stroke_for_the_quoted_gamma_is_10um() -> None:
    """−765 µrad is an integer (±0.5): S = 765/Σ J_γ is known to ±0.5/76.48 ≈ 0.007 µm."""
    assert_allclose(stroke_for_quoted_gamma_um(), 10.0, atol=0.007)
    assert stroke_for_quoted_gamma_um("theoretical") < paper.QUOTED_WORKSPACE_STROKE_UM[1]


def test_workspace_to_dict_has_the_issue_shape() -> None:
    d = workspace(10.0, jacobian="theoretical").to_dict()
    assert set(d) == {"stroke_um", "jacobian", "x_um", "y_um", "gamma_urad"}
    assert d["stroke_um"] == [0.0, 10.0]
    assert d["jacobian"] == "theoretical"
    assert d["gamma_urad"][1] == 0.0


@pytest.mark.parametrize(
    ("stroke_um", "step_um", "expected"),
    [
        (10.0, 1.0, [float(i) for i in range(11)]),
        (2.5, 1.0, [0.0, 1.0, 2.0, 2.5]),
        (0.3, 0.1, [0.0, 0.1, 0.2, 0.3]),
    ],
)
def test_extension_steps(stroke_um: float, step_um: float, expected: list[float]) -> None:
    assert_allclose(extension_steps_um(stroke_um, step_um), expected, atol=1e-12)


@pytest.mark.parametrize(
    ("stroke_um", "step_um"),
    [(math.nan, 1.0), (math.inf, 1.0), (0.0, 1.0), (-1.0, 1.0), (10.0, 0.0), (10.0, 1e-9)],
)
def test_extension_steps_refuse_bad_values(stroke_um: float, step_um: float) -> None:
    with pytest.raises(ValueError, match="require"):
        extension_steps_um(stroke_um, step_um)


@pytest.mark.parametrize("pzt", [0, 4, -1])
def test_sweep_refuses_unknown_pzt(pzt: int) -> None:
    with pytest.raises(ValueError, match="pzt must be 1, 2 or 3"):
        sweep(pzt)


@pytest.mark.parametrize("pzt", PZTS)
def test_sweep_models_agree_to_the_nonlinearity(pzt: int) -> None:
    """Figure 5: the exact and the eq. 3 models are "nearly identical": within 25 nm, 2 µrad."""
    result = sweep(pzt)
    assert [c.name for c in result.curves] == ["nonlinear", "linear_eq3"]
    assert result.l_um == tuple(float(i) for i in range(11))
    diff = np.abs(result.curve("nonlinear").poses() - result.curve("linear_eq3").poses())
    assert diff[:, :2].max() < 0.025
    assert diff[:, 2].max() < 2.0
    assert diff[-1, 2] > 1.0  # the models are not identical: the non-linearity shows


@pytest.mark.parametrize("pzt", [2, 3])
def test_sweeps_of_other_pzts_are_rotations_of_pzt1(pzt: int) -> None:
    ref = sweep(1).curve("nonlinear").poses()
    other = sweep(pzt).curve("nonlinear").poses()
    assert_allclose(other[:, :2], ref[:, :2] @ _rot(-120.0 * (pzt - 1)).T, atol=1e-9)
    assert_allclose(other[:, 2], ref[:, 2], atol=1e-8)


def test_a_new_model_joins_the_sweep_by_appending_a_spec() -> None:
    linearised = LinearKinematics(linear_jacobian("linearised"))
    specs = [*default_curves(), CurveSpec("linearised", "exact linearisation", linearised.forward)]
    result = sweep(1, curves=specs)
    assert [c.name for c in result.curves] == ["nonlinear", "linear_eq3", "linearised"]
    d = result.to_dict()
    assert set(d["curves"][2]) == {"name", "label", "x_um", "y_um", "gamma_urad"}
    assert_allclose(d["curves"][2]["x_um"][10], 10.0 * linearised.jacobian[0, 0])


def test_with_curve_appends_and_checks() -> None:
    result = sweep(3, stroke_um=4.0)
    l_um = single_pzt_inputs_um(3, np.array(result.l_um))
    extra = Curve.from_poses("measured", "simulated stage", 0.42 * forward_many(l_um))
    grown = result.with_curve(extra)
    assert [c.name for c in grown.curves][-1] == "measured"
    assert len(result.curves) == 2  # the original is unchanged
    with pytest.raises(ValueError, match="duplicate"):
        grown.with_curve(extra)
    with pytest.raises(ValueError, match="points"):
        result.with_curve(Curve.from_poses("short", "short", np.zeros((2, 3))))
    with pytest.raises(ValueError, match="finite"):
        Curve.from_poses("bad", "bad", np.full((5, 3), math.nan))
