"""What report.html plots, taken from a session's phases, fits and attitude checks (plot_data.npz; the keys are
listed in mavcal.service.report).

Every figure shows the numbers the bundle states: the per-pose residuals are the quantity each fit's
``residual_rms`` is the RMS of (so the bars and calibration.json agree), the maneuvers are the spans
verification.json scores, with each estimate's angles wrapped against the encoders and the autopilot's
heading aligned on each maneuver's opening still time as the scoring does.
"""

from __future__ import annotations

import numpy as np

from mavcal.calib.attitude import AttitudeCheck
from mavcal.calib.ekf import wrap
from mavcal.calib.noise import NoiseReport, allan_noise
from mavcal.calib.pipeline import Recording
from mavcal.calib.results import SensorFit
from mavcal.conventions.frames import specific_force

MAX_POINTS = 3000
#: a still hold at least this long (FC s) gives the report an Allan deviation (tau up to a quarter of it):
#: the 1 s poses of a calibration plan end at tau 0.3 s, before any bias instability shows
ALLAN_MIN_HOLD_S = 60.0
#: the attitude sources the report draws per maneuver (paper Fig. 3), from verification.verify's checks
MANEUVER_SOURCES = ("autopilot_before", "autopilot_after", "ekf_full_fit")
#: sources whose heading verification.json aligns on each maneuver's opening still time
HEADING_PER_MANEUVER = ("autopilot_before", "autopilot_after")
#: the reference counts as still at a maneuver's opening while within this of its first value, rad
OPENING_RAD = np.deg2rad(0.1)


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


def residuals(fit_input: Recording, fit, key: tuple[str, int], gravity: float) -> np.ndarray:
    """Per pose (and, for the gyro, per rotation) the residual whose RMS over the poses used is the fit's
    ``residual_rms``: |K y + b| - g or the field intensity for the magnitude fits; for the linear ones the RMS
    over the axes of y - (M x + o) (M = inv(K), o = -M b: the forward model they fit), of y + b for a bias."""
    f: SensorFit = fit.fits[key]
    statics = fit_input.statics(key)
    if fit.rig is not None:
        statics = [fit.rig.pose(p) for p in statics]
    y = np.array([p.mean for p in statics])
    if f.method in ("hybrid", "ellipsoid+rig", "ellipsoid", "offset_scale"):
        radius = gravity if key[0] == "acc" else f.extras["intensity_gauss"]
        return np.linalg.norm(y @ f.K.T + f.b, axis=1) - radius
    if f.method == "bias":
        return np.sqrt(np.mean((y + f.b) ** 2, axis=1))
    x = specific_force(np.array([p.euler for p in statics]), gravity) if key[0] == "acc" else np.zeros_like(y)
    if key[0] == "gyro":
        motions = [m for m in fit_input.motions(key[1]) if m.single_joint]
        if fit.rig is not None:
            motions = [fit.rig.motion(m) for m in motions]
        y = np.concatenate([y, [m.mean_rate for m in motions]]).reshape(-1, 3)
        x = np.concatenate([x, [m.reference_rate for m in motions]]).reshape(-1, 3)
    m = np.linalg.inv(f.K)
    return np.sqrt(np.mean((y - x @ m.T + m @ f.b) ** 2, axis=1))


def fit_plot_data(fit_input: Recording, fit, noise: dict[str, NoiseReport], gravity: float) -> dict:
    data: dict[str, np.ndarray] = {}
    for (sensor, inst), f in fit.fits.items():
        if not fit_input.statics((sensor, inst)):
            continue
        resid = residuals(fit_input, fit, (sensor, inst), gravity)
        used = np.ones(len(resid))
        used[[i for i in f.rejected if i < len(resid)]] = 0.0
        data[f"resid_{sensor}{inst}"] = resid
        data[f"resid_used_{sensor}{inst}"] = used
        if sensor == "mag":
            raw = fit_input.series[(sensor, inst)]
            data[f"mag_raw_{inst}"] = _decimate(raw.xyz)
            data[f"mag_cal_{inst}"] = _decimate(f.affine.apply(raw.xyz))
    for sensor, report in noise.items():
        hold = _longest_hold_s(fit_input, sensor)
        if hold >= ALLAN_MIN_HOLD_S:
            data[f"allan_tau_{sensor}0"] = report.taus
            data[f"allan_adev_{sensor}0"] = report.adev
            data[f"allan_hold_s_{sensor}0"] = np.array(hold)
    return data


def _longest_hold_s(data: Recording, sensor: str) -> float:
    poses = data.statics((sensor, 0))
    return max((p.t_fc[1] - p.t_fc[0] for p in poses), default=0.0)


def maneuver_plot_data(checks: dict[str, AttitudeCheck | None]) -> dict:
    """Per row of verification.json's maneuvers (paired as service.verification.pair_maneuvers, by mavcal's
    EKF on each phase): time from the maneuver's start, the encoders' attitude, and each of MANEUVER_SOURCES
    over the same span of its own phase, wrapped against the encoders (deg; NaN where the source has no such
    maneuver). ``checks``: verification.verify's, by source."""
    from mavcal.service.verification import BEFORE_SOURCES, pair_maneuvers

    data: dict[str, np.ndarray] = {}
    before, after = checks["ekf_before"], checks["ekf_after"]
    pairs = pair_maneuvers([m.to_dict() for m in before.maneuvers], [m.to_dict() for m in after.maneuvers])
    for k, (i, j) in enumerate(pairs):
        main, m = (after, after.maneuvers[j]) if j is not None else (before, before.maneuvers[i])
        span = slice(*m.span)
        rel = main.t[span] - main.t[span][0]
        ref = main.reference[span].copy()
        if main.known is not None:
            ref[~main.known[span]] = np.nan  # a gap in the rig log while the plate moved
        data[f"man_{k}_t"] = rel
        data[f"man_{k}_ref"] = np.rad2deg(ref)
        for label in MANEUVER_SOURCES:
            n = i if label in BEFORE_SOURCES else j
            check = checks.get(label)
            if n is None or check is None or n >= len(check.maneuvers):
                data[f"man_{k}_{label}"] = np.full((len(rel), 3), np.nan)
                continue
            data[f"man_{k}_{label}"] = np.rad2deg(_on_reference(check, n, rel, ref, label in HEADING_PER_MANEUVER))
    return data


def _on_reference(check: AttitudeCheck, n: int, rel: np.ndarray, ref: np.ndarray, align_heading: bool) -> np.ndarray:
    """One source's estimate over its maneuver ``n``, on the time ``rel`` of the plotted span, as the reference
    plus the source's own wrapped error (so no angle sits a turn away from the encoders); NaN where the
    encoders do not say where the plate was (a gap in the rig log while it moved: not scored either)."""
    own = slice(*check.maneuvers[n].span)
    t = check.t[own] - check.t[own][0]
    err = wrap(check.estimate[own] - check.reference[own])
    if check.known is not None:
        err[~check.known[own]] = np.nan
    if align_heading:
        opening = np.max(np.abs(wrap(check.reference[own] - check.reference[own][0])), axis=1) < OPENING_RAD
        opening &= np.cumprod(opening).astype(bool)  # only the still time before the first move
        if opening.any():
            err[:, 2] = wrap(err[:, 2] - np.nanmedian(err[opening, 2]))
    return ref + np.column_stack([np.interp(rel, t, e, left=np.nan, right=np.nan) for e in err.T])
