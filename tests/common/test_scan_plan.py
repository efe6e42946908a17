"""How a stage follows a scan: the wave generator's servo model held to the plant it comes
from, the stream's feed-forward moved between rates as the hold's series says, the plan
each stage gets, and the request model's refusals."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from server.common.scan_plan import WAVE_SERVO, at_rate, plan_scan
from server.common.scan_specs import ScanIn
from server.common.stage_info import StageInfo
from sim.plant import PlantParams
from sim.scan import ServoModel
from sim.scan.plant_model import servo_model
from sim.workspace import DEFAULT_STROKE

# Without a hold: the generator interpolates its table at every servo cycle.
NO_HOLD_HZ = 1e9


@pytest.fixture(scope="module")
def wave_model() -> ServoModel:
    return servo_model(PlantParams(servo_rate_hz=20_000.0), loop_rate_hz=NO_HOLD_HZ)


@pytest.mark.parametrize("name", ["lag_s", "lag2_s2", "follow_band_hz", "plain_band_hz"])
def test_the_wave_servo_is_the_20_khz_plant_without_a_hold(
    wave_model: ServoModel, name: str
) -> None:
    assert getattr(WAVE_SERVO, name) == pytest.approx(getattr(wave_model, name), rel=2e-4)


def test_at_rate_moves_the_feed_forward_as_the_plant_at_that_rate() -> None:
    """The 1 kHz model moved to 500 Hz agrees with the model derived at 500 Hz."""
    moved = at_rate(ServoModel(), 500.0)
    derived = servo_model(loop_rate_hz=500.0)
    assert moved.loop_rate_hz == 500.0
    assert moved.lag_s == pytest.approx(derived.lag_s, rel=1e-3)
    assert moved.lag2_s2 == pytest.approx(derived.lag2_s2, rel=1e-3)
    assert at_rate(ServoModel(), 1000.0) == ServoModel()
    with pytest.raises(ValueError, match="rate_hz must be finite and > 0"):
        at_rate(ServoModel(), 0.0)


def _info(kind: str, servo_rate_hz: float) -> StageInfo:
    return StageInfo(kind, DEFAULT_STROKE, servo_rate_hz, 1000.0, (), kind == "sim")


def test_the_simulated_stage_streams_and_a_gcs_controller_plays_its_wave_generator() -> None:
    sim = plan_scan(_info("sim", 10_000.0), 1000.0)
    assert (sim.method, sim.rate_hz, sim.rate_cycles) == ("stream", 1000.0, 0)
    assert sim.servo == ServoModel()
    gcs = plan_scan(_info("gcs", 20_000.0), 250.0)
    assert (gcs.method, gcs.rate_hz, gcs.rate_cycles) == ("wave", 1000.0, 20)
    assert gcs.servo == WAVE_SERVO
    odd = plan_scan(_info("gcs", 15_000.0), 250.0)
    assert odd.rate_cycles == 15
    assert odd.rate_hz == pytest.approx(1000.0)


def test_a_scan_request_becomes_the_spec_and_refuses_what_the_spec_refuses() -> None:
    spec = ScanIn(line_rate_hz=10.0, lines=4, size_um=[5.0, 2.0]).to_spec()
    assert (spec.pattern, spec.lines, spec.size_um, spec.line_rate_hz) == (
        "raster",
        4,
        (5.0, 2.0),
        10.0,
    )
    with pytest.raises(ValidationError, match="give exactly one of line_rate_hz and pixel_time_s"):
        ScanIn()
    with pytest.raises(ValidationError, match="Lissajous figure needs an even number"):
        ScanIn(pattern="lissajous", lines=5, line_rate_hz=10.0)
    with pytest.raises(ValidationError, match="greater than or equal to 0\\.001"):
        ScanIn(line_rate_hz=0.0)
    with pytest.raises(ValidationError, match="greater than or equal to 0\\.000001"):
        ScanIn(pixel_time_s=5e-324)  # a duration that underflows
    with pytest.raises(ValidationError):
        ScanIn.model_validate({"line_rate_hz": "10"})  # strict: a string is no number


def test_a_table_of_points_comes_as_objects_or_as_text() -> None:
    as_objects = ScanIn(pattern="points", pixel_time_s=0.01,
                        points=[{"x_um": 1.0, "y_um": 2.0}, {"x_um": -1.0, "y_um": 0.5}])  # type: ignore[list-item]  # fmt: skip
    as_text = ScanIn(pattern="points", pixel_time_s=0.01, points_text="x_um,y_um\n1,2\n-1,0.5\n")
    assert as_objects.to_spec().points == as_text.to_spec().points
    with pytest.raises(ValidationError, match="row 3, y_um: not a number"):
        ScanIn(pattern="points", pixel_time_s=0.01, points_text="x_um,y_um\n1,2\n-1,zz\n")
