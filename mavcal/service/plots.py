"""What report.html plots, taken from a session's phases and fits: per-pose residuals, the compass data
against the sphere, Allan deviation, and per maneuver the attitude (reference, before, after)."""

from __future__ import annotations

import numpy as np

from mavcal.calib.attitude import AttitudeCheck
from mavcal.calib.noise import NoiseReport, allan_noise
from mavcal.calib.pipeline import Recording
from mavcal.conventions.frames import specific_force

MAX_POINTS = 3000


def noise_reports(data: Recording) -> dict[str, NoiseReport]:
    """Allan deviation of the primary sensors over the longest still pose of the phase (raw data)."""
    out = {}
    for sensor in ("acc", "gyro", "mag"):
        if (sensor, 0) not in data.series or not data.statics((sensor, 0)):
            continue
        raw = data.series[(sensor, 0)]
        longest = max(data.statics((sensor, 0)), key=lambda p: p.n)
        sel = (raw.t_fc >= longest.t_fc[0]) & (raw.t_fc <= longest.t_fc[1])
        rate = 1.0 / float(np.median(np.diff(raw.t_fc[sel])))
        out[sensor] = allan_noise(raw.xyz[sel], rate, sensor=sensor, instance=0)
    return out


def _decimate(x: np.ndarray) -> np.ndarray:
    step = max(1, len(x) // MAX_POINTS)
    return x[::step]


def fit_plot_data(fit_input: Recording, fit, noise: dict[str, NoiseReport]) -> dict:
    data: dict[str, np.ndarray] = {}
    for (sensor, inst), f in fit.fits.items():
        raw = fit_input.series[(sensor, inst)]
        statics = fit_input.statics((sensor, inst))
        if not statics:
            continue
        cal = f.affine.apply(np.array([p.mean for p in statics]))
        euler = np.array([p.euler for p in statics])
        if sensor == "acc":
            resid = np.linalg.norm(cal - np.array([specific_force(e) for e in euler]), axis=1)
        elif sensor == "gyro":
            resid = np.linalg.norm(cal, axis=1)
        else:
            resid = np.abs(np.linalg.norm(cal, axis=1) - np.median(np.linalg.norm(cal, axis=1)))
        data[f"resid_{sensor}{inst}"] = resid
        if sensor == "mag":
            data[f"mag_raw_{inst}"] = _decimate(raw.xyz)
            data[f"mag_cal_{inst}"] = _decimate(f.affine.apply(raw.xyz))
    for sensor, report in noise.items():
        data[f"allan_tau_{sensor}0"] = report.taus
        data[f"allan_adev_{sensor}0"] = report.adev
    return data


def maneuver_plot_data(before: AttitudeCheck, after: AttitudeCheck) -> dict:
    """Per row of verification.json's maneuvers (paired as service.verification.pair_maneuvers): time from its
    start, encoder reference, EKF before and after (deg; NaN for a phase without that maneuver)."""
    from mavcal.service.verification import pair_maneuvers

    data: dict[str, np.ndarray] = {}
    pairs = pair_maneuvers([m.to_dict() for m in before.maneuvers], [m.to_dict() for m in after.maneuvers])
    for k, (i, j) in enumerate(pairs):
        main, m = (after, after.maneuvers[j]) if j is not None else (before, before.maneuvers[i])
        span = slice(*m.span)
        rel = main.t[span] - main.t[span][0]
        data[f"man_{k}_t"] = rel
        data[f"man_{k}_ref"] = np.rad2deg(main.reference[span])
        for label, check, n in (("after", after, j), ("before", before, i)):
            if n is None:
                data[f"man_{k}_{label}"] = np.full((len(rel), 3), np.nan)
                continue
            own = slice(*check.maneuvers[n].span)
            t, est = check.t[own] - check.t[own][0], np.rad2deg(check.estimate[own])
            data[f"man_{k}_{label}"] = np.column_stack([np.interp(rel, t, c) for c in est.T])
    return data
