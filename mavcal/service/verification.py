"""The attitude check of the paper's section IV, before and after, against the rig's encoders.

Each maneuver of the `verify` plan (level -> roll/pitch/yaw of 15, 30, -30 deg -> level, twice) is
scored for several attitude sources by mavcal.calib.attitude: the autopilot's own ATTITUDE and mavcal's EKF
on the sensors as the FC sent them (before; after, i.e. what the autopilot now holds) and with the full fit
applied. Every source starts, and has its heading aligned, on the phase's first still pose; the autopilot's
own heading reference moves (EKF3 keeps learning for minutes), so its ATTITUDE is aligned again on each
maneuver's opening still time.
"""

from __future__ import annotations

from dataclasses import replace
from difflib import SequenceMatcher

import numpy as np

from mavcal.calib.attitude import AttitudeCheck, AttitudeSettings, check_attitude, score
from mavcal.calib.ekf import FilterSettings, wrap
from mavcal.conventions.frames import G0
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.params.autopilot import autopilot
from mavcal.service.fitting import to_raw
from mavcal.service.phase import Phase

#: The encoders read the opening level pose within this (rad): the held level poses, not a move passing
#: through level (under an encoder step, 0.088 deg).
LEVEL_RAD = np.deg2rad(0.05)
#: the sources scored on the before phase (the others on the after phase)
BEFORE_SOURCES = ("autopilot_before", "ekf_before", "ekf_predicted")
#: the verify plan's amplitudes are multiples of this (deg): a maneuver's class for pairing the two phases
AMPLITUDE_STEP_DEG = 15.0


def ekf_check(
    phase: Phase,
    fit,
    flavour: str,
    params: dict[str, float],
    noise: dict | None,
    label: str,
    gravity: float = G0,
    *,
    as_held: dict[str, float] | None = None,
) -> AttitudeCheck:
    """mavcal's EKF over the phase's primary IMU and compass, scored per maneuver.

    The sensors are first taken back to raw through the exact inverse of each stream's chain, then
    calibrated: with ``fit`` None by the chain ``params`` describe (the sensors as the autopilot holds them:
    what the FC sent, except where a stream carries raw data, as PX4's SCALED_IMU mag), or with ``as_held``
    by the chain those parameters describe (what the FC would hold after an upload: the prediction), and
    then the autopilot's attitude trim (ArduPilot AHRS_TRIM, in no stream, applied to its ATTITUDE); else
    by the full fit.
    """
    series = {k: phase.series.get((k, 0)) for k in ("acc", "gyro", "mag")}
    if any(s is None for s in series.values()):
        raise InputError(f"{phase.name}: the EKF check needs the primary accelerometer, gyroscope and compass")
    series = {k: to_raw(s, flavour, params, phase.param_values) for k, s in series.items()}
    if fit is None:
        ap = autopilot(flavour)
        held = as_held if as_held is not None else params
        trim = Affine3(ap.attitude_trim(held), np.zeros(3))  # vehicle-body vectors: trim @ autopilot-body ones
        calibration = {k: ap.chain(held, k, ap.storage_instance(held, k, 0)).then(trim) for k in series}
    else:
        calibration = {k: f.affine for k in series if (f := fit.get(k, 0)) is not None}
    settings = AttitudeSettings(filter=FilterSettings(gravity=gravity))
    return check_attitude(
        series["acc"],
        series["gyro"],
        series["mag"],
        phase.rig,
        calibration,
        noise=noise,
        settings=settings,
        label=label,
    )


def level_tilt(check: AttitudeCheck | None) -> dict:
    """The tilt error on the level poses, where it matters most in flight: the median roll and pitch error
    over every instant the encoders read the opening level pose (within LEVEL_RAD), and their combined
    tilt, in deg."""
    nan = {"roll_deg": float("nan"), "pitch_deg": float("nan"), "tilt_deg": float("nan")}
    if check is None:
        return nan
    # the plan opens level: the level poses are where the encoders read what they read first (a rig that
    # calibrated itself has its own errors in the reference, so "level" is not exactly zero)
    level = np.max(np.abs(wrap(check.reference - check.reference[0])), axis=1) < LEVEL_RAD
    if not level.any():
        return nan
    err = np.rad2deg(wrap(check.estimate[level, :2] - check.reference[level, :2]))
    roll, pitch = np.median(err, axis=0)
    return {"roll_deg": float(roll), "pitch_deg": float(pitch), "tilt_deg": float(np.hypot(roll, pitch))}


def autopilot_check(phase: Phase, label: str) -> AttitudeCheck | None:
    """The autopilot's own ATTITUDE scored the same way (None when none arrived)."""
    t_fc, _, euler = phase.attitude
    if len(t_fc) < 2:
        return None
    return score(np.asarray(t_fc, float), np.asarray(euler, float), phase.rig, label=label, heading_per_maneuver=True)


def verify(
    fit,
    before: Phase,
    after: Phase,
    flavour: str,
    before_params: dict,
    projected: dict,
    held: dict | None,
    noise: dict,
    gravity: float = G0,
):
    """verification.json (per source and maneuver the error statistics, the level tilt per source) and the
    checks behind it by source (for the report's plots; None for an autopilot that sent no ATTITUDE).
    ``before_params`` are the parameters in force during the before phase, ``held`` those during the after
    phase (None when nothing was uploaded: the vehicle is unchanged), ``projected`` the parameters the upload
    should leave. ``ekf_predicted`` is the before phase through the projected chain: what the FC should send
    after the upload, the prediction of service.verdict."""
    uploaded = held is not None
    held = held if uploaded else before_params
    if fit.rig is not None:  # the rig calibrated itself: its encoders' attitude through its own errors
        before, after = (replace(p, rig=fit.rig.plate_attitude(p.rig)) for p in (before, after))
    checks = {
        "ekf_before": ekf_check(before, None, flavour, before_params, noise, "ekf_before", gravity),
        "ekf_predicted": ekf_check(
            before, None, flavour, before_params, noise, "ekf_predicted", gravity, as_held=projected
        ),
        "ekf_after": ekf_check(after, None, flavour, held, noise, "ekf_after", gravity),
        "ekf_full_fit": ekf_check(after, fit, flavour, held, noise, "ekf_full_fit", gravity),
    }
    every = {
        "autopilot_before": autopilot_check(before, "autopilot_before"),
        "autopilot_after": autopilot_check(after, "autopilot_after"),
        **checks,
    }
    sources = {label: check.to_dict() if check is not None else _none(label) for label, check in every.items()}
    table = []
    for i, j in pair_maneuvers(sources["ekf_before"]["maneuvers"], sources["ekf_after"]["maneuvers"]):
        row = {}
        for label, s in sources.items():
            k = i if label in BEFORE_SOURCES else j
            if k is not None and k < len(s["maneuvers"]):
                row[label] = s["maneuvers"][k]
        ref = sources["ekf_after"]["maneuvers"][j] if j is not None else sources["ekf_before"]["maneuvers"][i]
        table.append({"name": ref["name"], **row})
    verification = {
        "passed": None,  #: set by the session from the verdict
        "uploaded": uploaded,
        "level": {label: level_tilt(check) for label, check in every.items()},
        "maneuvers": table,
        "summary": {label: {"rms_deg": s["rms_deg"], "max_deg": s["max_deg"]} for label, s in sources.items()},
    }
    return verification, every


def pair_maneuvers(before: list[dict], after: list[dict]) -> list[tuple[int | None, int | None]]:
    """(before index, after index) of the same plan maneuver, in plan order; None where one phase has no
    counterpart. Paired by order and class (axis, amplitude to AMPLITUDE_STEP_DEG), not by index: a rig log
    that lost samples under load split one excursion of an after phase in two (19 maneuvers, "pitch -12" then
    "pitch -30"), and by index every later row compared two different maneuvers."""

    def key(m: dict) -> tuple[str, int]:
        return m["axis"], round(m["amplitude_deg"] / AMPLITUDE_STEP_DEG)

    matcher = SequenceMatcher(None, [key(m) for m in before], [key(m) for m in after], autojunk=False)
    pairs: list[tuple[int | None, int | None]] = []
    for tag, i0, i1, j0, j1 in matcher.get_opcodes():
        if tag == "equal":
            pairs += zip(range(i0, i1), range(j0, j1), strict=True)
        else:  # no counterpart of the same class: reported, never compared
            pairs += [(i, None) for i in range(i0, i1)] + [(None, j) for j in range(j0, j1)]
    return pairs


def _none(label: str) -> dict:
    return {"label": label, "maneuvers": [], "rms_deg": None, "max_deg": None, "note": "no ATTITUDE received"}
