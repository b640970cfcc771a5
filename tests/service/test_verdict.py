"""The verdict's decision table on verification.json-shaped input with known answers (service.verdict)."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.calib.results import SensorFit
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import MappingError, VerificationError
from mavcal.params.projection import project
from mavcal.service.verdict import (
    FAILED,
    KEPT,
    MISMATCH,
    NOT_UPLOADED,
    TOLERANCE_DEG,
    WORSE,
    judge,
    significant_losses,
    verdict_lines,
)

LIMITS = (1.0, 3.0)
REMAINS = ["ArduPilot cannot hold gyro 1's 5 % scale: up to 4.5 deg of attitude error per 90 deg turn remains"]


def _verification(full: float, predicted: list[float], before: float, after: list[float], uploaded: bool = True):
    names = [f"roll +{15 * (k + 1)} deg #1" for k in range(len(predicted))]
    stats = {
        "ekf_full_fit": [full] * len(names),
        "ekf_predicted": predicted,
        "autopilot_before": [before] * len(names),
        "autopilot_after": after,
        "ekf_after": after,  # the FC's data as sent, as mavcal's EKF sees them
    }
    rows = [
        {"name": n, **{s: {"rms_deg": v[k], "max_deg": 2 * v[k]} for s, v in stats.items()}}
        for k, n in enumerate(names)
    ]
    summary = {s: {"rms_deg": max(v), "max_deg": 2 * max(v)} for s, v in stats.items()}
    return {"uploaded": uploaded, "maneuvers": rows, "summary": summary}


def test_good_and_holdable_is_kept_and_says_the_firmware_holds_it_all():
    v = judge(_verification(0.15, [0.2, 0.25], 4.0, [0.3, 0.35]), [], LIMITS, "ArduPilot")
    assert v.outcome == KEPT and v.passed and v.error() is None
    assert "ArduPilot holds the whole calibration" in v.message


def test_good_but_not_fully_holdable_passes_above_the_fixed_threshold_with_what_remains():
    """The issue's case: the autopilot after stays above 1 deg RMS because of what it cannot hold."""
    v = judge(_verification(0.2, [1.3, 1.5], 8.5, [1.2, 1.6]), REMAINS, LIMITS, "ArduPilot")
    assert v.outcome == KEPT and v.error() is None
    assert "1.60 deg RMS after, 8.50 before" in v.message and "what remains: " + REMAINS[0] in v.message


def test_a_maneuver_above_the_prediction_plus_tolerance_is_a_mapping_mismatch():
    v = judge(_verification(0.15, [0.2, 0.25], 4.0, [0.3, 0.25 + TOLERANCE_DEG + 0.01]), [], LIMITS, "PX4")
    assert v.outcome == MISMATCH and isinstance(v.error(), MappingError) and v.error().exit_code == 8
    assert v.mismatches == ("roll +30 deg #1: 0.56 deg RMS, predicted 0.25",)
    assert "mapping does not match this firmware" in v.message


def test_worse_than_before_by_more_than_the_tolerance_is_restored_with_exit_6():
    v = judge(_verification(0.15, [0.9, 0.9], 0.5, [0.95, 0.9]), [], LIMITS, "ArduPilot")
    assert v.outcome == WORSE and isinstance(v.error(), VerificationError) and v.error().exit_code == 6
    assert "0.95 deg RMS after, 0.50 before: worse than before" in v.message
    equal = judge(_verification(0.15, [0.5, 0.5], 0.5, [0.5, 0.5 + TOLERANCE_DEG - 0.01]), [], LIMITS, "ArduPilot")
    assert equal.outcome == KEPT  # within the tolerance of before: the vehicle keeps the better-founded set


def test_a_calibration_above_the_thresholds_fails_whatever_the_autopilot_shows():
    v = judge(_verification(1.2, [0.2], 4.0, [0.3]), [], LIMITS, "ArduPilot")
    assert v.outcome == FAILED and v.error().exit_code == 6 and "above the thresholds" in v.message


def test_without_upload_only_the_calibration_is_judged():
    v = judge(_verification(0.2, [0.3], 4.0, [9.0], uploaded=False), REMAINS, LIMITS, "ArduPilot")
    assert v.outcome == NOT_UPLOADED and v.passed and not v.mismatches
    lines = verdict_lines(v.to_dict())
    assert lines[0].startswith("(a) calibration: 0.20 deg RMS") and not any(s.startswith("(c)") for s in lines)


@pytest.mark.parametrize("after", [[0.3, 0.35], [0.3, 2.0]])
def test_verdict_lines_name_all_three_parts(after):
    lines = verdict_lines(judge(_verification(0.15, [0.2, 0.25], 4.0, after), REMAINS, LIMITS, "ArduPilot").to_dict())
    assert [s[:3] for s in lines[:3]] == ["(a)", "(b)", "(c)"] and lines[-1].startswith("verdict: ")
    assert REMAINS[0] in lines[1]


def _fit(k: np.ndarray, sigma: float) -> SensorFit:
    cov = np.diag(np.full(12, sigma**2))
    return SensorFit("acc", 0, "test", k, np.zeros(3), cov, cov, 0.0, 1.0, 100, 1.0)


def test_a_loss_counts_only_above_three_sigma_of_the_fit():
    from tests.params.conftest import ardupilot_defaults

    ap_params = ardupilot_defaults()
    k = np.eye(3) + 0.02 * np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])  # 2 % cross-axis: ArduPilot cannot hold it
    projection = project("ardupilot", {("acc", 0): Affine3(k, [0.1, 0, 0])}, ap_params)
    assert significant_losses(projection, {("acc", 0): _fit(k, 0.001)}) == [projection.losses[0].message]
    assert significant_losses(projection, {("acc", 0): _fit(k, 0.01)}) == []  # 2 % is within 3 sigma of 1 %


def test_the_autopilot_filter_above_the_prediction_is_no_mismatch_when_what_the_fc_sends_matches():
    """The bench's case of a 2 %-cross-axis board: the FC's own filter reacts to what it cannot hold by up to
    0.33 deg RMS more than mavcal's EKF, while the data it sends are what the parameters predict."""
    v = _verification(0.2, [0.35, 0.36], 7.0, [0.32, 0.34])
    v["maneuvers"][0]["autopilot_after"] = {"rms_deg": 0.68, "max_deg": 1.2}
    v["summary"]["autopilot_after"] = {"rms_deg": 0.68, "max_deg": 1.2}
    verdict = judge(v, REMAINS, LIMITS, "ArduPilot")
    assert verdict.outcome == KEPT and verdict.autopilot_excess_deg == pytest.approx(0.33)


def test_a_mapping_mismatch_comes_before_a_calibration_judged_through_that_mapping():
    """The full-fit check of the after phase undoes the chain with mavcal's model of it: with a wrong model
    (the bench's wrong offset sign) it fails too, and the cause to report is the mapping."""
    v = judge(_verification(20.6, [0.06, 0.07], 7.0, [20.6, 14.7]), [], LIMITS, "ArduPilot")
    assert v.outcome == MISMATCH and v.error().exit_code == 8 and not v.calibration_ok
