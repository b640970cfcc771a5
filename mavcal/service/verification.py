"""The attitude check of the paper's section IV, before and after, against the rig's encoders.

Each maneuver of the `verify` plan (level -> roll/pitch/yaw of 15, 30, -30 deg -> level, twice) is
scored for several attitude sources: the autopilot's own ATTITUDE and mavcal's EKF on the sensors as
the FC sent them (before; after, i.e. what the autopilot now holds) and with the full fit applied.
Heading is aligned first on the opening level pose: the rig's yaw zero is not magnetic north.
"""

from __future__ import annotations

import numpy as np

from mavcal.rig import plans
from mavcal.service.phase import Phase

AXES = ("roll", "pitch", "yaw")


def maneuvers(phase: Phase) -> list[tuple[str, int, np.ndarray]]:
    """(name, moved axis, rig sample indices) per maneuver: a pose segment and the return to level."""
    plan = plans.verify_plan()
    seg = np.asarray(phase.rig.segment)
    out = []
    count: dict[str, int] = {}
    for i, s in enumerate(plan.segments):
        angles = np.rad2deg(np.asarray(s.euler))
        if i == 0 or not np.any(np.abs(angles) > 1e-6):
            continue
        axis = int(np.argmax(np.abs(angles)))
        base = f"{AXES[axis]} {angles[axis]:+.0f} deg"
        count[base] = count.get(base, 0) + 1
        idx = np.flatnonzero((seg == i) | (seg == i + 1))
        if idx.size:
            out.append((f"{base} #{count[base]}", axis, idx))
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def aligned(t_est: np.ndarray, euler_est: np.ndarray, phase: Phase) -> np.ndarray:
    """The estimate at the rig's samples, its heading shifted to the rig's yaw on the opening level pose."""
    rig = phase.rig
    est = np.column_stack([np.interp(rig.t_host, t_est, np.unwrap(euler_est[:, k])) for k in range(3)])
    level = np.asarray(rig.segment) == 0
    if np.any(level):
        est[:, 2] -= np.median(_wrap(est[level, 2] - rig.joints[level, 2]))
    return est


def errors(t_est: np.ndarray, euler_est: np.ndarray, phase: Phase) -> dict:
    """Per maneuver error statistics of an attitude estimate (times on the rig log's clock)."""
    rig = phase.rig
    err = _wrap(aligned(t_est, euler_est, phase) - np.asarray(rig.joints, float))
    inside = (rig.t_host >= t_est[0]) & (rig.t_host <= t_est[-1])
    result = []
    for name, axis, idx in maneuvers(phase):
        idx = idx[inside[idx]]
        if idx.size == 0:
            continue
        e = np.rad2deg(err[idx])
        others = [k for k in range(3) if k != axis]
        result.append(
            {
                "name": name,
                "rms_deg": float(np.sqrt(np.mean(e**2))),
                "max_deg": float(np.max(np.abs(e))),
                "rms_axis_deg": np.sqrt(np.mean(e**2, axis=0)).tolist(),
                "max_axis_deg": np.max(np.abs(e), axis=0).tolist(),
                "cross_axis_max_deg": float(np.max(np.abs(e[:, others]))),
            }
        )
    return {"maneuvers": result, **_worst(result)}


def _worst(per: list[dict]) -> dict:
    if not per:
        return {"rms_deg": float("nan"), "max_deg": float("nan")}
    return {"rms_deg": max(m["rms_deg"] for m in per), "max_deg": max(m["max_deg"] for m in per)}


def autopilot_errors(phase: Phase) -> dict:
    _, t_host, euler = phase.attitude
    if len(t_host) < 2:
        return {"maneuvers": [], "rms_deg": float("nan"), "max_deg": float("nan"), "note": "no ATTITUDE received"}
    return errors(np.asarray(t_host), np.asarray(euler), phase)


def verify(fit, before: Phase, after: Phase, flavour: str, backup: dict, held: dict | None, noise: dict):
    """verification.json (per source and maneuver the error statistics; ``after_worst``, the worse of the
    autopilot's ATTITUDE after the upload and mavcal's EKF with the full fit, decides pass/fail)
    and the EKF estimates behind it (for the report's plots). ``backup`` are the parameters during the
    before phase, ``held`` those during the after phase (None when nothing was uploaded: then the vehicle
    is unchanged and only the EKF with the full fit is judged)."""
    uploaded = held is not None
    held = held if uploaded else backup
    from mavcal.service.attitude_check import ekf_attitude

    estimates = {
        "ekf_before": ekf_attitude(before, None, flavour, backup, noise),
        "ekf_after": ekf_attitude(after, None, flavour, held, noise),
        "ekf_full_fit": ekf_attitude(after, fit, flavour, held, noise),
    }
    sources = {
        "autopilot_before": autopilot_errors(before),
        "autopilot_after": autopilot_errors(after),
        **{label: errors(*est, before if label == "ekf_before" else after) for label, est in estimates.items()},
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
    # (the EKF on the held-only data is reported, not judged: without innovation gating it can diverge
    # on the gyro scale the autopilot cannot hold)
    judged = [sources["ekf_full_fit"]] + ([sources["autopilot_after"]] if uploaded else [])
    worst = {k: float(np.nanmax([s[k] for s in judged])) for k in ("rms_deg", "max_deg")}
    verification = {
        "passed": None,  #: set by the session against its acceptance thresholds
        "maneuvers": table,
        "summary": {label: {"rms_deg": s["rms_deg"], "max_deg": s["max_deg"]} for label, s in sources.items()},
        "after_worst": {"rms_deg": worst["rms_deg"], "max_deg": worst["max_deg"]},
    }
    return verification, estimates
