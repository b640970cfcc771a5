"""Cut a plan run into what the fits need: static poses and the motions between them.

A pose counts as static where the rig says so (no servo moving, no joint rate) AND the IMU agrees
(imu_tk-style: windowed variance below k times the typical static variance). Everything is timed on the
FC's clock: the rig log's ``t_fc`` (mavcal.calib.timebase puts the servos' samples there). Transients are
trimmed at both ends (the firmware's 20 Hz low-pass settles in about 50 ms). Means of int16 streams
are corrected for the firmware's truncation toward zero.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize
from scipy.stats import norm

from mavcal.conventions.frames import body_rates
from mavcal.errors import InputError
from mavcal.samples import RigLog, Series

#: A joint that ends within this of where it started (a few encoder steps of settling) did not move.
SINGLE_JOINT_TOL = np.deg2rad(0.5)


@dataclass(frozen=True)
class StaticPose:
    """The mean reading of one sensor over one still interval, and where the rig held the plate."""

    sensor: str
    instance: int
    index: int  #: the rig plan segment
    euler: np.ndarray  #: (3,) reference attitude from the joint angles, (roll, pitch, yaw) rad
    mean: np.ndarray  #: (3,) SI, truncation-corrected
    cov: np.ndarray  #: (3, 3) covariance of the mean (sample correlation accounted for)
    std: np.ndarray  #: (3,) per-sample standard deviation
    n: int
    t_fc: tuple[float, float]  #: first and last FC time used
    undithered: bool = False  #: int16 data whose noise is below the step: mean known to about q/2
    approach: np.ndarray | None = None  #: (3,) sign of each joint's last move into the pose (0: none seen)


@dataclass(frozen=True)
class Motion:
    """A rotation between two static poses: the gyro integrated over it and the rig's own rotation.

    ``rotation`` is the body-frame integral of the body rate from the joint angles (3-2-1 kinematics);
    for a single-joint move it is exact whatever the time base. ``integral`` is the FC's gyro
    integrated over FC time across the same window.
    """

    instance: int
    index: int  #: the rig plan segment of the move
    euler_start: np.ndarray
    euler_end: np.ndarray
    joint_delta: np.ndarray  #: (3,) rad travelled per joint (unwrapped)
    rotation: np.ndarray  #: (3,) rad, body frame
    integral: np.ndarray  #: (3,) rad, of the raw gyro
    duration: float  #: s of FC time
    n: int
    cov: np.ndarray  #: (3, 3) covariance of the mean rate integral/duration from sensor noise
    approach_start: np.ndarray | None = None  #: (3,) the start pose's approach (StaticPose.approach)
    approach_end: np.ndarray | None = None
    #: (3,) rad, each joint's largest distance from its start on the way (None: the net ``joint_delta``)
    excursion: np.ndarray | None = None

    @property
    def single_joint(self) -> bool:
        """One joint moved (the others within SINGLE_JOINT_TOL all the way, not only at the end: a pose the
        gyro's stream missed joins two moves, and a yaw turn out and back beside a roll move nets to zero):
        its body axis was fixed, ``rotation`` exact."""
        moved = self.joint_delta if self.excursion is None else self.excursion
        return int(np.sum(np.abs(moved) > SINGLE_JOINT_TOL)) == 1

    @property
    def mean_rate(self) -> np.ndarray:
        return self.integral / self.duration

    @property
    def reference_rate(self) -> np.ndarray:
        return self.rotation / self.duration


def truncation_corrected(xyz: np.ndarray, quantum: float) -> np.ndarray:
    """Undo the firmware's float->int truncation toward zero, sample by sample.

    A reading k*q (k != 0) stands for a true value in the step beyond it, so its midpoint is
    k*q + sign(k)*q/2; a zero stands for (-q, q), midpoint 0. With noise dithering the steps this
    removes the half-step bias toward zero that would otherwise land in the fitted bias.
    """
    xyz = np.asarray(xyz, float)
    if quantum <= 0:
        return xyz
    return xyz + np.sign(xyz) * (quantum / 2)


def truncated_gaussian_mean(values: np.ndarray, quantum: float) -> float:
    """Maximum-likelihood mean of Gaussian samples the firmware truncated toward zero to ``quantum``.

    Each reading k*q says the value lay in [k q, (k+1) q) for k > 0, ((k-1) q, k q] for k < 0 and
    (-q, q) for k = 0; fitting mean and spread to those interval counts removes the bias the
    midpoint rule leaves near zero, where the zero step is twice as wide.
    """
    v = np.asarray(values, float) / quantum  # raw steps, or their midpoints (k + sign(k)/2)
    k = (np.sign(v) * np.floor(np.abs(v) + 1e-9)).astype(int)
    ks, counts = np.unique(k, return_counts=True)
    lo = np.where(ks > 0, ks, np.where(ks < 0, ks - 1, -1)) * quantum
    hi = np.where(ks > 0, ks + 1, np.where(ks < 0, ks, 1)) * quantum
    mid = truncation_corrected(k * quantum, quantum)
    start = np.array([mid.mean(), np.log(max(mid.std(), quantum / 4))])

    def nll(p: np.ndarray) -> float:
        mu, sd = p[0], np.exp(p[1])
        prob = norm.cdf((hi - mu) / sd) - norm.cdf((lo - mu) / sd)
        return -float(np.sum(counts * np.log(np.maximum(prob, 1e-300))))

    return float(minimize(nll, start, method="Nelder-Mead", options={"xatol": quantum * 1e-6, "fatol": 1e-9}).x[0])


def correlation_factor(x: np.ndarray, max_lag: int = 50) -> float:
    """Integrated autocorrelation time (in samples): how many samples make one independent one."""
    x = np.asarray(x, float)
    x = x - x.mean(axis=0)
    var = np.sum(x * x, axis=0)
    if x.shape[0] < 4 or np.all(var == 0):
        return 1.0
    taus = []
    for a in range(x.shape[1]):
        if var[a] == 0:
            continue
        tau = 1.0
        for lag in range(1, min(max_lag, x.shape[0] // 4)):
            rho = float(np.dot(x[:-lag, a], x[lag:, a]) / var[a])
            if rho <= 0.05:
                break
            tau += 2 * rho
        taus.append(tau)
    return float(np.mean(taus)) if taus else 1.0


def _rig_still(rig: RigLog, rate_tol: float) -> np.ndarray:
    return (~np.asarray(rig.moving, bool)) & np.all(np.abs(rig.joint_rates) < rate_tol, axis=1)


def _runs(mask: np.ndarray, segment: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where mask holds and the segment stays the same."""
    runs, start = [], None
    for i, m in enumerate(mask):
        if m and start is not None and segment[i] != segment[start]:
            runs.append((start, i))
            start = i
        elif m and start is None:
            start = i
        elif not m and start is not None:
            runs.append((start, i))
            start = None
    if start is not None:
        runs.append((start, len(mask)))
    return runs


def _windowed_variance(x: np.ndarray, window: int) -> np.ndarray:
    """Sum over axes of the centred moving variance (imu_tk's static detector), edges replicated."""
    window = max(2, min(window, len(x)))
    var = np.lib.stride_tricks.sliding_window_view(x, window, axis=0).var(axis=-1).sum(axis=1)
    before = (window - 1) // 2
    return np.pad(var, (before, len(x) - len(var) - before), mode="edge")


def _longest_true(mask: np.ndarray) -> slice:
    best, start, best_len = slice(0, 0), None, 0
    for i, m in enumerate(np.append(mask, False)):
        if m and start is None:
            start = i
        elif not m and start is not None:
            if i - start > best_len:
                best, best_len = slice(start, i), i - start
            start = None
    return best


def rig_time(rig: RigLog) -> np.ndarray:
    """The rig log's sample times on the FC clock; an InputError if it was never aligned to it."""
    if rig.t_fc is None or len(rig.t_fc) != len(rig) or not np.all(np.isfinite(rig.t_fc)):
        raise InputError("the rig log is not on the FC's clock (align it first: mavcal.calib.timebase.align_rig)")
    return np.asarray(rig.t_fc, float)


def _check(rig: RigLog, series: Series) -> None:
    if len(rig) < 2:
        raise InputError("rig log has fewer than 2 samples: nothing to segment")
    rig_time(rig)
    if len(series) < 2:
        raise InputError(f"{series.sensor} series from {series.source} has fewer than 2 samples")
    if np.any(np.diff(series.t_fc) < 0):
        raise InputError(f"{series.sensor} series from {series.source}: FC timestamps go backwards")


def find_statics(
    rig: RigLog,
    series: Series,
    *,
    trim: float = 0.05,
    settle: float = 0.1,
    min_samples: int = 10,
    rate_tol: float = 0.03,
    variance_factor: float = 6.0,
    window: int = 10,
) -> list[StaticPose]:
    """The still intervals of one sensor: rig still for the whole interval and the IMU agreeing.

    ``trim`` (s) is cut at both ends for the low-pass transient, ``settle`` (s) more at the start for
    the servos' ring-down. Intervals with fewer than ``min_samples`` still samples are dropped.
    """
    _check(rig, series)
    joints = np.unwrap(np.asarray(rig.joints, float), axis=0)
    still = _rig_still(rig, rate_tol)
    seg = np.asarray(rig.segment)
    t_rig = rig_time(rig)
    xyz = truncation_corrected(series.xyz, series.quantum)
    candidates = []
    t_fc = np.asarray(series.t_fc, float)
    for i0, i1 in _runs(still, seg):
        f0, f1 = t_rig[i0], t_rig[i1 - 1]
        h0, h1 = f0 + settle + trim, f1 - trim
        sel = np.flatnonzero((t_fc >= h0) & (t_fc <= h1))
        if sel.size >= min_samples:
            rig_sel = np.arange(i0, i1)
            inside = rig_sel[(t_rig[rig_sel] >= h0) & (t_rig[rig_sel] <= h1)]
            candidates.append((int(seg[i0]), sel, inside if inside.size else rig_sel))
    if not candidates:
        return []
    variances = [_windowed_variance(xyz[sel], window) for _, sel, _ in candidates]
    baseline = float(np.median([np.median(v) for v in variances]))
    # noise-free or int16-flat data: allow rounding-level variance and a quantisation step's worth
    step = max(series.quantum, series.resolution)  # a raw series keeps its step as resolution
    floor = 3 * (step**2 / 12) + 1e-12 * float(np.median(np.sum(xyz**2, axis=1)))
    poses = []
    approach = last_move_signs(joints)
    for (index, sel, rig_sel), var in zip(candidates, variances, strict=True):
        keep = sel[_longest_true(var <= variance_factor * baseline + floor)]
        if keep.size < min_samples:
            continue
        pose = _pose(series, index, xyz[keep], series.t_fc[keep], joints[rig_sel].mean(axis=0))
        poses.append(replace(pose, approach=approach[rig_sel[0]]))
    return poses


#: A joint step larger than this is a move (smaller ones are the servos settling on their goal), rad.
MOVE_STEP = np.deg2rad(0.5)


def last_move_signs(joints: np.ndarray) -> np.ndarray:
    """(N, 3) the sign of each joint's last move up to each rig sample (0 before any): which side of its gear
    play the horn rests on (RigGeometry.true_joints' ``approach``)."""
    step = np.diff(joints, axis=0, prepend=joints[:1])
    sign = np.where(np.abs(step) > MOVE_STEP, np.sign(step), np.nan)
    out = np.zeros_like(sign)
    for j in range(3):
        filled = sign[:, j].copy()
        idx = np.where(np.isfinite(filled), np.arange(len(filled)), 0)
        np.maximum.accumulate(idx, out=idx)
        out[:, j] = np.nan_to_num(filled[idx])
    return out


def _pose(series: Series, index: int, x: np.ndarray, t: np.ndarray, euler: np.ndarray) -> StaticPose:
    n = len(x)
    cov = np.cov(x.T, ddof=1) if n > 1 else np.zeros((3, 3))
    std = np.sqrt(np.diag(cov))
    cov_mean = cov * correlation_factor(x) / n
    step = max(series.quantum, series.resolution)
    undithered = bool(step > 0 and np.any(np.ptp(x, axis=0) == 0))  # one step only: mean within q
    # noise below the step does not dither it: the mean keeps a quantisation error of about step/sqrt(12)
    cov_mean = cov_mean + np.diag(np.where(std < step, step**2 / 12, 0.0))
    mean = x.mean(axis=0)
    if series.quantum > 0:  # x holds midpoints; refine each axis by the interval likelihood
        mean = np.array([truncated_gaussian_mean(x[:, a], series.quantum) for a in range(3)])
    return StaticPose(
        sensor=series.sensor,
        instance=series.instance,
        index=index,
        euler=euler,
        mean=mean,
        cov=cov_mean,
        std=std,
        n=n,
        t_fc=(float(t[0]), float(t[-1])),
        undithered=undithered,
    )


def rotation_from_joints(joints: np.ndarray) -> np.ndarray:
    """Body-frame integral of the body rate along a joint-angle path (rad), by 3-2-1 kinematics.

    Body rates are linear in the joint rates, so the integral is a sum over joint steps with no time
    base. For a single-joint move the kinematic column is constant and the sum is exact.
    """
    j = np.asarray(joints, float)
    mid = 0.5 * (j[1:] + j[:-1])
    return body_rates(mid, np.diff(j, axis=0)).sum(axis=0)


def find_motions(
    rig: RigLog, gyro: Series, statics: list[StaticPose], *, min_angle: float = 0.05
) -> list[Motion]:
    """The rotations between consecutive static poses of the gyro: gyro integral vs rig rotation.

    ``statics`` are the gyro's own static poses (from find_statics on the same series). Moves of
    less than ``min_angle`` rad are skipped (they carry no scale information).
    """
    _check(rig, gyro)
    joints = np.unwrap(np.asarray(rig.joints, float), axis=0)
    t_rig = rig_time(rig)
    t_fc = np.asarray(gyro.t_fc, float)
    y = truncation_corrected(gyro.xyz, gyro.quantum)
    motions = []
    for a, b in zip(statics, statics[1:], strict=False):
        a_end, b_start = a.t_fc[1], b.t_fc[0]
        sel = np.flatnonzero((t_fc >= a_end) & (t_fc <= b_start))
        if sel.size < 3:
            continue
        between = np.flatnonzero((t_rig > a_end) & (t_rig < b_start))
        path = np.vstack([a.euler, joints[between], b.euler])
        delta = b.euler - a.euler
        if np.max(np.abs(path - a.euler)) < min_angle:
            continue
        integral = np.trapezoid(y[sel], t_fc[sel], axis=0)
        duration = float(t_fc[sel[-1]] - t_fc[sel[0]])
        seg_ids = np.asarray(rig.segment)[between]
        motions.append(
            Motion(
                instance=gyro.instance,
                index=int(np.bincount(seg_ids[seg_ids >= 0]).argmax()) if np.any(seg_ids >= 0) else -1,
                euler_start=a.euler,
                euler_end=b.euler,
                joint_delta=delta,
                rotation=rotation_from_joints(path),
                integral=integral,
                duration=duration,
                n=int(sel.size),
                cov=a.cov * a.n / sel.size,  # per-sample noise (with its correlation) of the pose before
                approach_start=a.approach,
                approach_end=b.approach,
                excursion=np.max(np.abs(path - a.euler), axis=0),
            )
        )
    return motions


def sweep_samples(rig: RigLog, series: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every sample of a sensor with the rig's attitude at its time (for continuous magnetometer sweeps).

    Returns (xyz (N, 3) truncation-corrected, euler (N, 3) interpolated joint angles, segment (N,));
    samples outside the rig log's time span are dropped.
    """
    _check(rig, series)
    joints = np.unwrap(np.asarray(rig.joints, float), axis=0)
    t_rig = rig_time(rig)
    t = np.asarray(series.t_fc, float)
    inside = (t >= t_rig[0]) & (t <= t_rig[-1])
    t = t[inside]
    euler = np.stack([np.interp(t, t_rig, joints[:, a]) for a in range(3)], axis=1)
    idx = np.clip(np.searchsorted(t_rig, t), 0, len(rig) - 1)
    return truncation_corrected(series.xyz, series.quantum)[inside], euler, np.asarray(rig.segment)[idx]
