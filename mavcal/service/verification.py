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

import numpy as np

from mavcal.calib.attitude import AttitudeCheck, AttitudeSettings, check_attitude, score
from mavcal.calib.ekf import FilterSettings
from mavcal.conventions.frames import G0
from mavcal.errors import InputError
from mavcal.params.autopilot import autopilot
from mavcal.service.fitting import to_raw
from mavcal.service.phase import Phase


def ekf_check(
    phase: Phase, fit, flavour: str, params: dict[str, float], noise: dict | None, label: str, gravity: float = G0
) -> AttitudeCheck:
    """mavcal's EKF over the phase's primary IMU and compass, scored per maneuver.

    The sensors are first taken back to raw through the exact inverse of each stream's chain, then
    calibrated: with ``fit`` None by the chain ``params`` describe (the sensors as the autopilot holds them:
    what the FC sent, except where a stream carries raw data, as PX4's SCALED_IMU mag), else by the full fit.
    """
    series = {k: phase.series.get((k, 0)) for k in ("acc", "gyro", "mag")}
    if any(s is None for s in series.values()):
        raise InputError(f"{phase.name}: the EKF check needs the primary accelerometer, gyroscope and compass")
    series = {k: to_raw(s, flavour, params, phase.param_values) for k, s in series.items()}
    if fit is None:
        ap = autopilot(flavour)
        calibration = {k: ap.chain(params, k, ap.storage_instance(params, k, 0)) for k in series}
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


def autopilot_check(phase: Phase, label: str) -> AttitudeCheck | None:
    """The autopilot's own ATTITUDE scored the same way (None when none arrived)."""
    t_fc, _, euler = phase.attitude
    if len(t_fc) < 2:
        return None
    return score(np.asarray(t_fc, float), np.asarray(euler, float), phase.rig, label=label, heading_per_maneuver=True)


def verify(
    fit, before: Phase, after: Phase, flavour: str, backup: dict, held: dict | None, noise: dict, gravity: float = G0
):
    """verification.json (per source and maneuver the error statistics; ``after_worst``, the worse of the
    autopilot's ATTITUDE after the upload and mavcal's EKF with the full fit, decides pass/fail)
    and the checks behind it (for the report's plots). ``backup`` are the parameters during the
    before phase, ``held`` those during the after phase (None when nothing was uploaded: then the vehicle
    is unchanged and only the EKF with the full fit is judged)."""
    uploaded = held is not None
    held = held if uploaded else backup
    if fit.rig is not None:  # the rig calibrated itself: its encoders' attitude through its own errors
        before, after = (_true_attitude(p, fit.rig) for p in (before, after))
    checks = {
        "ekf_before": ekf_check(before, None, flavour, backup, noise, "ekf_before", gravity),
        "ekf_after": ekf_check(after, None, flavour, held, noise, "ekf_after", gravity),
        "ekf_full_fit": ekf_check(after, fit, flavour, held, noise, "ekf_full_fit", gravity),
    }
    sources = {
        label: check.to_dict() if check is not None else _none(label)
        for label, check in {
            "autopilot_before": autopilot_check(before, "autopilot_before"),
            "autopilot_after": autopilot_check(after, "autopilot_after"),
            **checks,
        }.items()
    }
    names = [m["name"] for m in sources["ekf_after"]["maneuvers"]]
    table = []
    for k, name in enumerate(names):
        row = {"name": name}
        for label, s in sources.items():
            if k < len(s["maneuvers"]):
                row[label] = s["maneuvers"][k]
        table.append(row)
    # pass/fail: the vehicle's own attitude with what it now holds, and mavcal's EKF with the full fit
    judged = [sources["ekf_full_fit"]] + ([sources["autopilot_after"]] if uploaded else [])
    worst = {k: float(np.nanmax([np.nan if s[k] is None else s[k] for s in judged])) for k in ("rms_deg", "max_deg")}
    verification = {
        "passed": None,  #: set by the session against its acceptance thresholds
        "maneuvers": table,
        "summary": {label: {"rms_deg": s["rms_deg"], "max_deg": s["max_deg"]} for label, s in sources.items()},
        "after_worst": {"rms_deg": worst["rms_deg"], "max_deg": worst["max_deg"]},
    }
    return verification, checks


def _true_attitude(phase: Phase, geometry) -> Phase:
    return replace(phase, rig=replace(phase.rig, joints=geometry.attitude(phase.rig.joints)))


def _none(label: str) -> dict:
    return {"label": label, "maneuvers": [], "rms_deg": None, "max_deg": None, "note": "no ATTITUDE received"}
