"""The attitude check of the paper's section IV: an attitude estimate scored per maneuver against the encoders.

:func:`check_attitude` runs mavcal's EKF (mavcal.calib.ekf) over a recording with any calibration applied;
:func:`score` scores any estimate (the EKF's, or the autopilot's own ATTITUDE) the same way. Both start from
the first still pose of the recording: the filter's initial attitude comes from the accelerometer and
compass there, and the field's direction is taken in the rig's frame there (the rig's yaw zero is not
magnetic north). A maneuver is one excursion of the rig away from that pose and back, with the still time
between excursions split half and half; it is named after the joint that moved most and its amplitude.
verification.json, the report and bench/accuracy.py all read the typed :class:`AttitudeCheck`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import CubicHermiteSpline
from scipy.spatial.transform import Rotation

from mavcal.calib.ekf import FilterSettings, Measurements, run_ekf, wrap
from mavcal.calib.noise import NoiseReport
from mavcal.calib.results import jsonable
from mavcal.calib.segments import rig_time, truncation_corrected
from mavcal.conventions.frames import rotation_be
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.samples import RigLog, Series

AXES = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class AttitudeSettings:
    """How the check samples, starts and scores (the filter's own tuning is in ``filter``)."""

    #: the filter's step: samples are block-averaged to it (a minute of data then takes about a second)
    rate_hz: float = 50.0
    #: the still pose the check starts on must last this long, s
    min_still_s: float = 0.5
    #: a joint rate below this counts as still, rad/s
    still_rate: float = 0.03
    #: an excursion from the start pose smaller than this is no maneuver, rad
    min_excursion: float = np.deg2rad(2.0)
    #: an excursion whose peak stays below this is no maneuver either (the verify plan's smallest is 15 deg):
    #: its samples are scored with the neighbouring maneuvers (SITL: a 2 deg dip split pitch +30 in two), rad
    min_amplitude: float = np.deg2rad(5.0)
    #: a gap in the rig log longer than this (FC s) while the plate moved leaves the reference unknown there
    max_reference_gap: float = 0.25
    filter: FilterSettings = field(default_factory=FilterSettings)


@dataclass(frozen=True)
class ManeuverError:
    """Attitude error (estimate - encoders) over one maneuver, degrees."""

    name: str  #: e.g. "roll +15 deg #1"
    axis: str  #: the joint that moved most
    amplitude_deg: float  #: its signed peak excursion
    rms_deg: float  #: over the three axes together
    max_deg: float
    rms_axis_deg: np.ndarray  #: (3,) roll, pitch, yaw
    max_axis_deg: np.ndarray  #: (3,)
    cross_axis_max_deg: float  #: largest error of the two axes that were not commanded
    span: tuple[int, int]  #: [start, stop) of the check's time grid

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "name": self.name,
                "axis": self.axis,
                "amplitude_deg": self.amplitude_deg,
                "rms_deg": self.rms_deg,
                "max_deg": self.max_deg,
                "rms_axis_deg": self.rms_axis_deg,
                "max_axis_deg": self.max_axis_deg,
                "cross_axis_max_deg": self.cross_axis_max_deg,
            }
        )


@dataclass(frozen=True)
class AttitudeCheck:
    """One attitude source scored on every maneuver; ``rms_deg``/``max_deg`` are the worst maneuver's."""

    label: str
    maneuvers: tuple[ManeuverError, ...]
    t: np.ndarray  #: (N,) the grid, on the FC's clock
    estimate: np.ndarray  #: (N, 3) rad, heading aligned on the start pose
    reference: np.ndarray  #: (N, 3) rad, the encoders
    field_ned: np.ndarray | None = None  #: the compass's field in the rig's earth frame (EKF only)
    gated: dict[str, int] = field(default_factory=dict)  #: fusions that hit the innovation gate (EKF only)
    known: np.ndarray | None = None  #: (N,) the encoders say where the plate was: the instants scored

    @property
    def rms_deg(self) -> float:
        return max((m.rms_deg for m in self.maneuvers), default=float("nan"))

    @property
    def max_deg(self) -> float:
        return max((m.max_deg for m in self.maneuvers), default=float("nan"))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "label": self.label,
            "maneuvers": [m.to_dict() for m in self.maneuvers],
            "rms_deg": self.rms_deg,
            "max_deg": self.max_deg,
        }
        if self.field_ned is not None:
            out["field_ned_gauss"] = self.field_ned
        if self.gated:
            out["gated_fusions"] = self.gated
        return jsonable(out)


def _bin_mean(t: np.ndarray, xyz: np.ndarray, t0: float, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Block means on [t0 + k dt, t0 + (k+1) dt), k < n, and which blocks had samples."""
    k = np.floor((t - t0) / dt).astype(int)
    ok = (k >= 0) & (k < n)
    counts = np.bincount(k[ok], minlength=n)
    sums = np.stack([np.bincount(k[ok], weights=xyz[ok, a], minlength=n) for a in range(3)], axis=1)
    have = counts > 0
    return np.where(have[:, None], sums / np.maximum(counts, 1)[:, None], np.nan), have


def _uniform(t: np.ndarray, xyz: np.ndarray, t0: float, dt: float, n: int) -> np.ndarray:
    """Block means interpolated to the block centres from the blocks' mean times (empty blocks filled)."""
    mean, have = _bin_mean(t, xyz, t0, dt, n)
    if have.sum() < 2:
        raise InputError("attitude check: a sensor has fewer than 2 samples in the recording")
    t_mean, _ = _bin_mean(t, np.column_stack([t, t, t]), t0, dt, n)
    centres = t0 + (np.arange(n) + 0.5) * dt
    return np.stack([np.interp(centres, t_mean[have, 0], mean[have, a]) for a in range(3)], axis=1)


def _reference(rig: RigLog, t: np.ndarray, settings: AttitudeSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Encoder attitude, stillness and whether the encoders say where the plate was, at the given FC times.

    Between two servo samples the joints follow a cubic through both positions and the servos' own present
    velocities (a loaded host may poll them at a few Hz of bench time: a straight line would cut the corners
    of every move). Across a gap in the rig log longer than ``max_reference_gap`` while the plate moved the
    reference is unknown: those instants are not scored.
    """
    t_rig = rig_time(rig)
    joints = np.unwrap(np.asarray(rig.joints, float), axis=0)
    inside = np.clip(t, t_rig[0], t_rig[-1])
    ref = CubicHermiteSpline(t_rig, joints, np.asarray(rig.joint_rates, float), axis=0)(inside)
    still_rig = (~np.asarray(rig.moving, bool)) & np.all(np.abs(rig.joint_rates) < settings.still_rate, axis=1)
    idx = np.clip(np.searchsorted(t_rig, t), 1, len(rig) - 1)
    within = (t >= t_rig[0]) & (t <= t_rig[-1])
    still = still_rig[idx] & still_rig[idx - 1] & within
    held = still & np.all(np.abs(joints[idx] - joints[idx - 1]) < settings.still_rate * 0.1, axis=1)
    known = within & ((t_rig[idx] - t_rig[idx - 1] <= settings.max_reference_gap) | held)
    return ref, still, known


def _start_pose(still: np.ndarray, length: int) -> slice:
    """The first run of at least ``length`` still steps."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]]))).reshape(-1, 2)
    for begin, end in edges:
        if end - begin >= length:
            return slice(int(begin), int(end))
    raise InputError(f"attitude check: the rig never holds still for {length} steps: no pose to start from")


def score(
    t: np.ndarray,
    estimate: np.ndarray,
    rig: RigLog,
    *,
    label: str = "",
    settings: AttitudeSettings | None = None,
    field_ned: np.ndarray | None = None,
    gated: dict[str, int] | None = None,
    heading_per_maneuver: bool = False,
) -> AttitudeCheck:
    """Score an attitude estimate (times on the FC's clock) on every maneuver after the first still pose.

    Its heading is first shifted to the encoders' by one constant, the median difference over every still
    instant of the phase (an autopilot's yaw is magnetic, the rig's yaw zero is not north; a constant taken on
    the first pose alone would leave that pose's heading noise in every maneuver).
    ``heading_per_maneuver``: the heading is aligned again on each maneuver's opening still time, for an
    estimator whose heading reference moves (ArduPilot's EKF3 drifted ~0.05 deg/s on SITL after
    converging, learning its compass and field states for minutes).
    """
    settings = settings or AttitudeSettings()
    t, estimate = np.asarray(t, float), np.unwrap(np.asarray(estimate, float), axis=0)
    if len(t) < 2:
        raise InputError(f"attitude check{' ' + label if label else ''}: fewer than 2 attitude samples")
    ref, still, known = _reference(rig, t, settings)
    dt = float(np.median(np.diff(t)))
    start = _start_pose(still, max(2, int(settings.min_still_s / dt)))
    est = estimate.copy()
    aligned = still & known
    aligned[: start.start] = False
    est[:, 2] -= np.median(wrap(est[aligned, 2] - ref[aligned, 2]))
    err = np.rad2deg(wrap(est - ref))
    excursion = wrap(ref - ref[start].mean(axis=0))
    away = np.max(np.abs(excursion), axis=1) > settings.min_excursion
    away[: start.stop] = False
    runs = np.flatnonzero(np.diff(np.concatenate([[0], away.astype(int), [0]])))
    runs = runs.reshape(-1, 2)  # [begin, end) of each excursion
    runs = runs[[np.abs(excursion[b:e]).max() >= settings.min_amplitude for b, e in runs]].reshape(-1, 2)
    maneuvers, count = [], {}
    for k, (b, e) in enumerate(runs):
        lo = start.stop if k == 0 else (runs[k - 1][1] + b) // 2
        hi = len(t) if k == len(runs) - 1 else (e + runs[k + 1][0]) // 2
        peak = np.abs(excursion[b:e]).max(axis=0)
        axis = int(np.argmax(peak))
        amp = float(np.rad2deg(excursion[b:e][np.argmax(np.abs(excursion[b:e, axis])), axis]))
        base = f"{AXES[axis]} {amp:+.0f} deg"
        count[base] = count.get(base, 0) + 1
        e_m = err[lo:hi][known[lo:hi]]
        first = start.start if k == 0 else lo  # the first maneuver opens on the start pose
        opening = np.arange(first, b)[still[first:b] & known[first:b]]
        if heading_per_maneuver and opening.size:
            e_m = e_m.copy()
            e_m[:, 2] = np.rad2deg(wrap(np.deg2rad(e_m[:, 2] - np.median(err[opening, 2]))))
        if not len(e_m):
            continue
        others = [a for a in range(3) if a != axis]
        maneuvers.append(
            ManeuverError(
                name=f"{base} #{count[base]}",
                axis=AXES[axis],
                amplitude_deg=amp,
                rms_deg=float(np.sqrt(np.mean(e_m**2))),
                max_deg=float(np.max(np.abs(e_m))),
                rms_axis_deg=np.sqrt(np.mean(e_m**2, axis=0)),
                max_axis_deg=np.max(np.abs(e_m), axis=0),
                cross_axis_max_deg=float(np.max(np.abs(e_m[:, others]))),
                span=(int(lo), int(hi)),
            )
        )
    return AttitudeCheck(label, tuple(maneuvers), t, est, ref, field_ned, gated or {}, known)


def check_attitude(
    acc: Series,
    gyro: Series,
    mag: Series,
    rig: RigLog,
    calibration: dict[str, Affine3],
    *,
    noise: dict[str, NoiseReport] | None = None,
    settings: AttitudeSettings | None = None,
    label: str = "",
) -> AttitudeCheck:
    """mavcal's EKF over the recording with ``calibration`` ("acc", "gyro", "mag" -> Affine3; missing: the
    sensor as given) applied, scored per maneuver. ``noise`` (Allan reports per sensor) sets the measurement
    noise, bounded below by the filter's floors."""
    settings = settings or AttitudeSettings()
    series = {"acc": acc, "gyro": gyro, "mag": mag}
    t0 = max(float(s.t_fc[0]) for s in series.values())
    t1 = min(float(s.t_fc[-1]) for s in series.values())
    dt = 1.0 / settings.rate_hz
    n = int((t1 - t0) / dt)
    if n < 10:
        raise InputError(f"attitude check: the three sensors overlap for only {max(t1 - t0, 0):.2f} s")

    def calibrated(name: str, xyz: np.ndarray) -> np.ndarray:
        return calibration.get(name, Affine3()).apply(xyz)

    acc_u = _uniform(acc.t_fc, calibrated("acc", truncation_corrected(acc.xyz, acc.quantum)), t0, dt, n)
    gyro_u = _uniform(gyro.t_fc, calibrated("gyro", truncation_corrected(gyro.xyz, gyro.quantum)), t0, dt, n)
    # every compass sample is a reading (the session's phases keep only the firmware's fresh ones, at the time
    # it measured them: mavcal.calib.compass_timing); a step without one fuses no heading
    mag_xyz = calibrated("mag", truncation_corrected(mag.xyz, mag.quantum))
    mag_b, mag_fresh = _bin_mean(np.asarray(mag.t_fc, float), mag_xyz, t0, dt, n)
    grid = t0 + (np.arange(n) + 0.5) * dt
    ref, still, known = _reference(rig, grid, settings)
    start = _start_pose(still, max(2, int(settings.min_still_s * settings.rate_hz)))
    # the field in the rig's frame from every still compass reading (the first pose's ten or so would leave their
    # noise in every heading after), and the start: the accelerometer's tilt with the encoders' heading
    on_still = mag_fresh & still & known
    on_still[: start.start] = False
    if not on_still[start].any():
        raise InputError("attitude check: no compass reading on the first still pose")
    field_ned = np.mean(rotation_be(ref[on_still]).inv().apply(mag_b[on_still]), axis=0)
    gravity = np.array([0.0, 0.0, -settings.filter.gravity])
    nose = rotation_be(ref[start].mean(axis=0)).inv().apply([1.0, 0.0, 0.0])
    r0, _ = Rotation.align_vectors([gravity, nose], [acc_u[start].mean(axis=0), [1.0, 0.0, 0.0]], weights=[100, 1])
    x, y, z, w = r0.as_quat()
    sigma = {name: _sigma(noise, name, dt) for name in ("acc", "gyro")}
    sigma_mag = float(np.mean(noise["mag"].sample_std)) if noise and "mag" in noise else 1e-3
    k0 = start.start
    data = Measurements(
        dt, acc_u[k0:], gyro_u[k0:], np.nan_to_num(mag_b[k0:]), mag_fresh[k0:], sigma["acc"], sigma["gyro"], sigma_mag
    )
    run = run_ekf(data, field_ned, np.array([w, x, y, z]), settings.filter)
    return score(grid[k0:], run.euler, rig, label=label, settings=settings, field_ned=field_ned, gated=run.gated)


def _sigma(noise: dict[str, NoiseReport] | None, name: str, dt: float) -> np.ndarray:
    if noise and name in noise:
        return np.asarray(noise[name].std_of_average(dt), float)
    return np.zeros(3)
