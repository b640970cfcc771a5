"""Accuracy of the calibration math over many simulated truths (in-process, pose-level data).

For each truth drawn like the bench's default (MPU-6050 / HMC5883L class) and each plan (``paper``,
``fast`` from mavcal.rig.plans), on an exact rig and on a rig with encoder errors (zero offsets of up
to 3 steps, 0.05 deg once-per-turn nonlinearity, 4096-step quantisation):
  1. parameter errors against the noise-only Cramér-Rao bound (|error| / bound, RMS and max over
     the 12 parameters of K, b), per sensor and method;
  2. attitude error of the nine verify maneuvers (twice) through the EKF for
     (i) uncalibrated (gyro bias removed, as the FC does at boot), (ii) ArduPilot-style offset and
     diagonal accel, gyro bias, compass ellipsoid, (iii) the paper's regressions and magnitude fit,
     (iv) our best fit (hybrid accel, full gyro, compass with the rig).
Usage: python bench/accuracy.py [--truths 50] [--ekf-truths 8] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mavcal.calib import synthetic as sy
from mavcal.calib.accel import fit_accel_hybrid, fit_accel_offset_scale, fit_accel_regression
from mavcal.calib.attitude import check_attitude
from mavcal.calib.gyro import fit_gyro, fit_gyro_bias
from mavcal.calib.mag import fit_mag, fit_mag_ellipsoid
from mavcal.calib.noise import allan_noise
from mavcal.conventions.sensor_model import Affine3
from mavcal.rig import plans

SIGMA = {"acc": 0.0216, "gyro": 4.9e-4, "mag": 2e-3}  # per sample at 100 Hz behind the 20 Hz LPF
RATE_HZ = 100.0
INTENSITY = float(np.linalg.norm(sy.DEFAULT_FIELD))


def plan_data(plan: plans.Plan):
    """(static poses (N, 3), samples per pose, gyro moves [(start, joint, rate, angle)], sweep path)."""
    statics, samples, moves, sweep_path = [], [], [], []
    current = np.zeros(3)
    for seg in plan.segments:
        if isinstance(seg, plans.StaticPose):
            current = np.array(seg.euler)
            statics.append(current)
            samples.append(seg.samples)
        elif isinstance(seg, plans.Rotation):
            joint = plans.AXES.index(seg.axis)
            moves.append((current.copy(), joint, np.radians(seg.rate_dps), np.radians(seg.angle_deg)))
            current = current.copy()
            current[joint] += np.radians(seg.angle_deg)
        else:
            pts = [current] + [np.array(p) for p in seg.poses]
            for a, b in zip(pts, pts[1:], strict=False):
                steps = max(2, int(np.abs(b - a).max() / np.radians(seg.rate_dps) * RATE_HZ))
                sweep_path.append(a + np.outer(np.linspace(0, 1, steps, endpoint=False), b - a))
            current = pts[-1]
    return np.array(statics), np.array(samples), moves, (np.vstack(sweep_path) if sweep_path else None)


def simulate(truths, data, rng, encoder):
    statics, samples, moves, sweep_path = data
    n = int(np.median(samples))
    acc = sy.static_poses(truths["acc"], statics, "acc", SIGMA["acc"], n, rng, encoder)
    gyro_static = sy.static_poses(truths["gyro"], statics, "gyro", SIGMA["gyro"], n, rng, encoder)
    motions = []
    for start, joint, rate, angle in moves:
        motions += sy.motions(truths["gyro"], [(joint, rate, angle)], start, SIGMA["gyro"], RATE_HZ, rng, encoder)
    if sweep_path is not None:
        y, euler = sy.sweep_readings(truths["mag"], sweep_path, sy.DEFAULT_FIELD, SIGMA["mag"], rng, encoder)
        mag = (y, np.eye(3) * SIGMA["mag"] ** 2, euler)
    else:
        poses = sy.static_poses(truths["mag"], statics, "mag", SIGMA["mag"], n, rng, encoder, field=sy.DEFAULT_FIELD)
        mag = (np.array([p.mean for p in poses]), np.array([p.cov for p in poses]), np.array([p.euler for p in poses]))
    return acc, gyro_static, motions, mag


def faces(poses):
    """The poses closest to the six axis-aligned ones (ArduPilot's six-position cal)."""
    from mavcal.conventions.frames import specific_force

    f = specific_force(np.array([p.euler for p in poses])) / sy.G0
    picks = {int(np.argmax(f @ d)) for d in np.vstack([np.eye(3), -np.eye(3)])}
    return [poses[i] for i in sorted(picks)]


def fit_methods(acc, gyro_static, motions, mag):
    y, cov, euler = mag
    hybrid = fit_accel_hybrid(acc)
    best_acc = fit_accel_regression(acc) if hybrid.warnings else hybrid
    return {
        "ardupilot": {
            "acc": fit_accel_offset_scale(faces(acc)),
            "gyro": fit_gyro_bias(gyro_static),
            "mag": fit_mag_ellipsoid(y, cov, intensity=INTENSITY),
        },
        "paper": {
            "acc": fit_accel_regression(acc),
            "gyro": fit_gyro(gyro_static, motions),
            "mag": fit_mag_ellipsoid(y, cov, intensity=INTENSITY),
        },
        "ours": {
            "acc": best_acc,
            "gyro": fit_gyro(gyro_static, motions, accel=best_acc),
            "mag": fit_mag(y, cov, euler, intensity=INTENSITY),
        },
        "hybrid": {"acc": hybrid},
    }


def crb_z(fit, truth: Affine3) -> np.ndarray:
    k = np.linalg.inv(truth.A)
    err = np.concatenate([fit.K.ravel(), fit.b]) - np.concatenate([k.ravel(), -k @ truth.c])
    with np.errstate(divide="ignore", invalid="ignore"):  # a bias-only fit has no bound on K
        return np.abs(err) / np.sqrt(np.diag(fit.crb))


def attitude(truths, fits, rng, encoder, maneuvers):
    t, e, r, seg = maneuvers
    acc, gyro, mag, rig = sy.imu_recording(truths, t, e, r, seg, SIGMA, rng, encoder)
    still = t < 2.0
    noise = {
        name: allan_noise(truths[name].inverse().apply(s.xyz[still]), RATE_HZ, sensor=name)
        for name, s in (("acc", acc), ("gyro", gyro), ("mag", mag))
    }
    labels = {
        "(i) uncalibrated": {"gyro": Affine3(np.eye(3), -truths["gyro"].c)},
        "(ii) ArduPilot-style": {k: f.affine for k, f in fits["ardupilot"].items()},
        "(iii) paper": {k: f.affine for k, f in fits["paper"].items()},
        "(iv) ours": {k: f.affine for k, f in fits["ours"].items()},
        "truth": {k: v.inverse() for k, v in truths.items()},
    }
    out = {}
    for label, cal in labels.items():
        check = check_attitude(acc, gyro, mag, rig, cal, noise=noise, label=label)
        cross = max(m.cross_axis_max_deg for m in check.maneuvers)
        out[label] = (check.rms_deg, check.max_deg, cross)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--truths", type=int, default=50)
    parser.add_argument("--ekf-truths", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    maneuvers = sy.verify_maneuvers(rate_hz=RATE_HZ)
    started = time.process_time()
    for plan_name in ("paper", "fast"):
        data = plan_data(plans.NAMED_PLANS[plan_name]())
        for rig_name in ("exact rig", "encoder errors"):
            z: dict[str, list[np.ndarray]] = {}
            k_err: dict[str, list[float]] = {}
            att: dict[str, list[tuple]] = {}
            for i in range(args.truths):
                rng = np.random.default_rng([args.seed, i])
                truths = {s: sy.draw_truth(rng, s) for s in ("acc", "gyro", "mag")}
                encoder = sy.EncoderErrors.draw(rng) if rig_name == "encoder errors" else None
                fits = fit_methods(*simulate(truths, data, rng, encoder))
                for method, sensors in fits.items():
                    for sensor, fit in sensors.items():
                        key = f"{sensor:4s} {method:9s} {fit.method}"
                        z.setdefault(key, []).append(crb_z(fit, truths[sensor]))
                        km = np.abs(fit.K @ truths[sensor].A - np.eye(3)).max()
                        ko = np.abs(fit.K @ truths[sensor].c + fit.b).max()
                        k_err.setdefault(key, []).append((km, ko))
                if i < args.ekf_truths:
                    for label, v in attitude(truths, fits, rng, encoder, maneuvers).items():
                        att.setdefault(label, []).append(v)
            print(
                f"\n=== plan {plan_name}, {rig_name}: {args.truths} truths "
                f"({len(data[0])} poses, {len(data[2])} rotations)"
            )
            print(
                f"{'sensor method':34s} {'|err|/CRB rms':>14s} {'max':>8s} "
                f"{'max|KM-I| med':>14s} {'max|Ko+b| med':>14s}"
            )
            for key in sorted(z):
                zz = np.array(z[key])
                finite = zz[np.isfinite(zz)]
                e = np.median(np.array(k_err[key]), axis=0)
                print(f"{key:34s} {np.sqrt(np.mean(finite**2)):14.2f} {finite.max():8.1f} {e[0]:14.2e} {e[1]:14.2e}")
            print(
                f"attitude over the nine maneuvers x2 ({min(args.ekf_truths, args.truths)} truths), deg: "
                "worst-axis RMS / max / cross-axis max, median [worst] over truths"
            )
            for label, rows in att.items():
                a = np.array(rows)
                med, worst = np.median(a, axis=0), a.max(axis=0)
                print(
                    f"  {label:22s} rms {med[0]:6.3f} [{worst[0]:6.3f}]  max {med[1]:6.3f} [{worst[1]:6.3f}]"
                    f"  cross {med[2]:6.3f} [{worst[2]:6.3f}]"
                )
    print(f"\nCPU time {time.process_time() - started:.0f} s")


if __name__ == "__main__":
    main()
