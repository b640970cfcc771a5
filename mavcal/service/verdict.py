"""The verdict of a calibration in three parts (its console table: mavcal/cli/verdict_table.py).

(a) the calibration itself: mavcal's EKF with the full fit on the after phase, against the thresholds;
(b) what the firmware can hold: the predicted error per maneuver (the before phase sent through the
    projected chain, ``ekf_predicted``) and what the projection says is lost;
(c) the autopilot after the upload against that prediction and against its own before. The mapping is
    checked on what the FC sends: mavcal's EKF on the after phase as sent (``ekf_after``) within
    TOLERANCE_DEG RMS of the prediction on every maneuver. One estimator on both sides, so what is compared
    is the parameters' effect, not how an estimator reacts to what the firmware cannot hold (the bench's
    autopilot filter and mavcal's EKF differ by up to 0.33 deg RMS there on a 2 %-cross-axis board). The
    autopilot's own ATTITUDE is reported against the prediction and decides "worse than before".
The upload is kept when (a) passes and (c) matches and is not worse than before; a mismatch means the
parameter mapping does not do on this firmware what mavcal's model of it says (exit 8), worse than
before or a failed calibration exit 6; both restore the backup. A board whose errors the firmware
cannot hold passes, with a sentence of what remains and why.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mavcal.errors import MappingError, VerificationError

#: How far (deg RMS per maneuver) what the FC sends after the upload may be above the prediction (ekf_after vs
#: ekf_predicted: one estimator on two recordings of one plan), and the autopilot worse than its before.
TOLERANCE_DEG = 0.3
#: outcomes: the first two pass; the others fail and put the backup back if anything was uploaded
#: A lost matrix element counts as lost (not fit noise) above this many of its 1-sigma.
SIGNIFICANT_SIGMA = 3.0
KEPT, NOT_UPLOADED, FAILED, MISMATCH, WORSE = (
    "kept",
    "not uploaded",
    "the calibration failed",
    "mapping mismatch",
    "worse than before",
)


@dataclass(frozen=True)
class Verdict:
    calibration_rms_deg: float  #: (a) worst maneuver of mavcal's EKF with the full fit
    calibration_max_deg: float
    thresholds_deg: tuple[float, float]  #: (RMS, max)
    predicted_rms_deg: float  #: (b) worst maneuver of the prediction
    remains: tuple[str, ...]  #: (b) what the firmware cannot hold, one sentence per sensor
    autopilot_before_rms_deg: float  #: (c) worst maneuvers of the autopilot's ATTITUDE
    autopilot_after_rms_deg: float
    mismatches: tuple[str, ...]  #: (c) maneuvers where what the FC sends exceeds the prediction + tolerance
    autopilot_excess_deg: float  #: (c) the autopilot's ATTITUDE above the prediction, worst maneuver (reported)
    tolerance_deg: float
    uploaded: bool
    outcome: str  #: KEPT, NOT_UPLOADED, FAILED, MISMATCH or WORSE
    message: str

    @property
    def calibration_ok(self) -> bool:
        return self.calibration_rms_deg <= self.thresholds_deg[0] and self.calibration_max_deg <= self.thresholds_deg[1]

    @property
    def passed(self) -> bool:
        return self.outcome in (KEPT, NOT_UPLOADED)

    def error(self) -> VerificationError | MappingError | None:
        """The failure to raise (its exit code), None when the verdict passes."""
        if self.passed:
            return None
        return MappingError(self.message) if self.outcome == MISMATCH else VerificationError(self.message)

    def to_dict(self) -> dict:
        return {**asdict(self), "calibration_ok": self.calibration_ok, "passed": self.passed}


def significant_losses(projection, fits: dict) -> list[str]:
    """The projection's loss messages whose lost part (held matrix - fitted K) is above SIGNIFICANT_SIGMA
    of the fit's 1-sigma in some element: what the firmware really cannot hold, not the fit's noise."""
    out = []
    for loss in projection.losses:
        key = (loss.sensor, loss.instance)
        fit = fits.get(key)
        if loss.exact or fit is None:
            continue
        lost = np.abs(projection.held[key].A - fit.K)
        if np.any(lost > SIGNIFICANT_SIGMA * fit.sigma_K):
            out.append(loss.message)
    return out


def _worst(source: dict, key: str = "rms_deg") -> float:
    return float(source[key]) if source else float("nan")


def judge(
    verification: dict,
    remains: list[str],
    thresholds: tuple[float, float],
    autopilot: str,
    tolerance: float = TOLERANCE_DEG,
) -> Verdict:
    """The verdict from verification.json's sources (service.verification) and the projection's losses."""
    summary = verification["summary"]
    uploaded = bool(verification.get("uploaded"))
    full, predicted = summary["ekf_full_fit"], summary["ekf_predicted"]
    before, after = summary["autopilot_before"], summary["autopilot_after"]
    mismatches, excess = [], []
    for row in verification["maneuvers"]:
        got, want, own = row.get("ekf_after"), row.get("ekf_predicted"), row.get("autopilot_after")
        if uploaded and got and want and not got["rms_deg"] <= want["rms_deg"] + tolerance:
            mismatches.append(f"{row['name']}: {got['rms_deg']:.2f} deg RMS, predicted {want['rms_deg']:.2f}")
        if uploaded and own and want:
            excess.append(own["rms_deg"] - want["rms_deg"])
    parts = dict(
        calibration_rms_deg=_worst(full),
        calibration_max_deg=_worst(full, "max_deg"),
        thresholds_deg=tuple(thresholds),
        predicted_rms_deg=_worst(predicted),
        remains=tuple(remains),
        autopilot_before_rms_deg=_worst(before),
        autopilot_after_rms_deg=_worst(after),
        mismatches=tuple(mismatches),
        autopilot_excess_deg=max(excess, default=float("nan")),
        tolerance_deg=tolerance,
        uploaded=uploaded,
    )
    a = (
        f"the calibration: {parts['calibration_rms_deg']:.2f} deg RMS / {parts['calibration_max_deg']:.2f} deg max "
        f"with the full fit (mavcal's EKF; thresholds {thresholds[0]:g} / {thresholds[1]:g})"
    )
    b = f"{autopilot} can hold it to {parts['predicted_rms_deg']:.2f} deg RMS (predicted)"
    c = (
        f"the autopilot's own attitude: {parts['autopilot_after_rms_deg']:.2f} deg RMS after, "
        f"{parts['autopilot_before_rms_deg']:.2f} before"
    )
    why = (
        "; what remains: " + "; ".join(remains)
        if remains
        else f"; {autopilot} holds the whole calibration (what it cannot hold is within the fit's noise)"
    )
    ok = parts["calibration_rms_deg"] <= thresholds[0] and parts["calibration_max_deg"] <= thresholds[1]
    if uploaded and mismatches:  # first: mavcal's model of the chain is wrong, so (a), computed through it, is too
        outcome = MISMATCH
        message = (
            f"what the FC sends after the upload is not what the uploaded parameters should give (mavcal's EKF, "
            f"predicted + {tolerance:g} deg) on {'; '.join(mismatches)}: the parameter mapping does not match this "
            f"firmware ({c})"
        )
    elif not ok:
        outcome, message = FAILED, f"{a}: above the thresholds"
    elif not uploaded:
        outcome, message = NOT_UPLOADED, f"{a}; {b} (not uploaded){why}"
    elif parts["autopilot_after_rms_deg"] > parts["autopilot_before_rms_deg"] + tolerance:
        outcome, message = WORSE, f"{c}: worse than before by more than {tolerance:g} deg"
    else:
        outcome, message = KEPT, f"{a}; {b}; {c}{why}"
    return Verdict(**parts, outcome=outcome, message=message)


def verdict_lines(v: dict) -> list[str]:
    """The verdict's three parts as lines for the console and the report (from Verdict.to_dict())."""
    rms, mx = v["thresholds_deg"]
    lines = [
        f"(a) calibration: {v['calibration_rms_deg']:.2f} deg RMS / {v['calibration_max_deg']:.2f} deg max with the "
        f"full fit (mavcal's EKF), thresholds {rms:g} / {mx:g}: {'pass' if v['calibration_ok'] else 'FAIL'}",
        f"(b) what the firmware can hold: {v['predicted_rms_deg']:.2f} deg RMS predicted on the worst maneuver"
        + ("".join(f"\n    {r}" for r in v["remains"]) or " (it holds the whole calibration)"),
    ]
    if v["uploaded"]:
        lines.append(
            f"(c) the autopilot after the upload: {v['autopilot_after_rms_deg']:.2f} deg RMS "
            f"(before {v['autopilot_before_rms_deg']:.2f}; at most {v['autopilot_excess_deg']:+.2f} deg from the "
            f"prediction); what the FC sends within the prediction + {v['tolerance_deg']:g} deg on "
            + ("every maneuver" if not v["mismatches"] else "not on: " + "; ".join(v["mismatches"]))
        )
    lines.append(f"verdict: {v['outcome']}")
    return lines
