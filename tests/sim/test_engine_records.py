"""Table II's records in plain floats: the values numpy gave, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.engine import Reading, point_record, pose_dict
from sim.experiments.random_points import PointResult
from sim.types import Pose

_FLOATS = st.floats(allow_nan=False, allow_infinity=False, width=64)
_POSES = st.builds(Pose, _FLOATS, _FLOATS, _FLOATS)


@given(desired=_POSES, measured=_POSES, true=_POSES)
def test_abs_errors_are_numpys(desired: Pose, measured: Pose, true: Pose) -> None:
    r = Reading(0.1, measured, true, (1.0, 2.0, 3.0), True)
    rec = point_record(desired, r, True)
    want = np.abs(np.subtract(measured, desired))
    want_true = np.abs(np.subtract(true, desired))
    assert list(rec["abs_error"].values()) == want.tolist()
    assert list(rec["true_abs_error"].values()) == want_true.tolist()
    p = PointResult(desired, measured, true)
    assert list(p.abs_error) == want.tolist()
    assert p.true_abs_error is not None
    assert list(p.true_abs_error) == want_true.tolist()


def test_pose_dict_takes_arrays_and_refuses_other_lengths() -> None:
    assert pose_dict(np.array([1.0, 2.0, 3.0])) == {"x_um": 1.0, "y_um": 2.0, "gamma_urad": 3.0}
    assert pose_dict(None) is None
    with pytest.raises(ValueError, match="3 values"):
        pose_dict([1.0, 2.0])


def test_no_probes_no_errors() -> None:
    rec = point_record(Pose(1.0, 2.0, 3.0), Reading(0.0, None, None, (0.0, 0.0, 0.0), False), False)
    assert rec["abs_error"] is None
    assert rec["true_abs_error"] is None
