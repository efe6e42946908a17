"""The paper's numbers as named data, with units in every name.

Source: T.-F. Lu, D. C. Handley, Y. K. Yong, C. Eales, "A three-DOF compliant
micromotion stage with flexure hinges", Industrial Robot 31(4), 2004 (``shared/seed``).
Matrices act on the actuator vector (Δl1, Δl2, Δl3) in µm.
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _frozen(rows: list[list[float]]) -> FloatArray:
    a = np.array(rows, dtype=np.float64)
    a.setflags(write=False)
    return a


# Eq. 1: ΔθB = THETA_B_URAD_PER_UM @ Δl (µrad per µm, i.e. rad/m).
THETA_B_URAD_PER_UM: Final = _frozen([[481, 320, -190], [-190, 481, 320], [320, -190, 481]])
# Eq. 2: ΔθC = THETA_C_URAD_PER_UM @ Δl.
THETA_C_URAD_PER_UM: Final = _frozen([[-255, -380, 130], [130, -255, -380], [-380, 130, -255]])
# Eq. 3: theoretical Jacobian; rows x (µm/µm), y (µm/µm), γ (µrad/µm).
JACOBIAN_THEORETICAL: Final = _frozen(
    [[1.905, -3.22, 1.315], [-2.618, -0.341, 2.96], [-59.96, -59.96, -59.96]]
)
# Eq. 5: Jacobian identified from the experiments; rows as eq. 3.
JACOBIAN_EXPERIMENTAL: Final = _frozen(
    [[0.668, -1.298, 0.734], [-1.183, -0.0017, 1.361], [-25.433, -24.975, -26.073]]
)
# Eq. 4: theoretical stiffness in actuator coordinates (N/m per actuator displacement).
STIFFNESS_N_PER_M: Final = _frozen(
    [[30.7e6, 759_063, 759_063], [759_063, 30.7e6, 759_063], [759_063, 759_063, 30.7e6]]
)

# Section 4: Tokin AE0505D16 stacks, PI amplifiers, dSPACE DS1104.
PZT_FREE_STROKE_UM: Final = 15.0
AMPLIFIER_VOLTAGE_RANGE_V: Final = (-20.0, 120.0)
AMPLIFIER_POWER_W: Final = 30.0

# Section 6: quoted reachable workspace, stated for PZT inputs of 0 to 7 µm.
QUOTED_WORKSPACE_STROKE_UM: Final = (0.0, 7.0)
QUOTED_WORKSPACE_X_UM: Final = 14.0  # ± 14 µm
QUOTED_WORKSPACE_Y_UM: Final = 13.0  # ± 13 µm
QUOTED_WORKSPACE_GAMMA_URAD: Final = -765.0  # one-sided: 0 … −765 µrad

# Figure 5: PZT i extended 0 … 10 µm in 1 µm steps, the others at 0.
FIGURE5_STROKE_UM: Final = 10.0
FIGURE5_STEP_UM: Final = 1.0

# Table I: maximum |linear − non-linear| per PZT extended alone: (Δx nm, Δy nm, Δγ µrad).
# The paper prints the Δγ column as "2.20 µm" (a typo for µrad).
TABLE1_MAX_DIFF: Final[dict[int, tuple[float, float, float]]] = {
    1: (23.10, 20.39, 2.20),
    2: (29.21, 9.812, 2.20),
    3: (6.11, 30.2, 2.20),
}
# Table I's percent column for Δγ (the same for every PZT): Δγ relative to |γ| at full
# stroke. Its Δx, Δy percents (1e-8 … 1e-7) fit no ratio of the table's numbers: unused.
TABLE1_DGAMMA_PERCENT: Final = 0.305

# Table II: (desired γ, open-loop actual, open-loop |error|, closed-loop actual, |error|), µrad.
TABLE2_GAMMA_URAD: Final[tuple[tuple[float, float, float, float, float], ...]] = (
    (-515.06, -511.14, 3.92, -515.07, 0.01),
    (-249.75, -240.98, 8.77, -249.57, 0.18),
    (-510.00, -506.47, 3.53, -510.09, 0.09),
    (-320.73, -312.09, 8.64, -320.49, 0.24),
    (-504.08, -489.95, 14.13, -503.75, 0.33),
    (-254.33, -263.43, 9.10, -254.34, 0.01),
    (-509.66, -501.88, 7.78, -509.72, 0.06),
    (-334.83, -332.14, 2.69, -334.86, 0.03),
    (-255.15, -256.64, 1.49, -255.03, 0.12),
    (-429.98, -429.92, 0.06, -429.96, 0.02),
    (-690.00, -689.88, 0.12, -690.09, 0.09),
)

# Table III: mean absolute error over the 11 points, per loop mode.
TABLE3_MEAN_ABS_ERROR: Final[dict[str, dict[str, float]]] = {
    "open": {"x_um": 0.15, "y_um": 0.1, "gamma_urad": 5.48},
    "closed": {"x_um": 0.02, "y_um": 0.01, "gamma_urad": 0.11},
}
