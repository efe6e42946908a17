"""Small value types shared across the numerics, with units in every field."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Pose(NamedTuple):
    """End-effector pose relative to its rest pose."""

    x_um: float
    y_um: float
    gamma_urad: float

    def as_array(self) -> FloatArray:
        return np.array(self, dtype=np.float64)


class Actuators(NamedTuple):
    """PZT extensions (Δl1, Δl2, Δl3) from the rest pose."""

    l1_um: float
    l2_um: float
    l3_um: float

    def as_array(self) -> FloatArray:
        return np.array(self, dtype=np.float64)


POSE_FIELDS = Pose._fields
ACTUATOR_FIELDS = Actuators._fields
