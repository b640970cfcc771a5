"""Accuracy of the shipped pipeline end to end through the virtual bench (real protocols), over truths of our own.

Each truth starts from the bench's default MPU-6050 / HMC5883L-class draw and is pushed to the corners the
issue asks for: scale errors at +-3 %, cross-axis at +-2 %, the board 3 deg off the plate, 4x the noise; a
sloppy rig with joint zeros up to 0.5 deg off, 0.25 deg of backlash per joint and ring axis errors up to
0.3 deg. Every truth runs `mavcal demo` (the session: bench, plan, fit, upload, verification) at ``--speedup``;
its bundle is then scored against the truth file (which only this script and the tests read):

  per sensor   intrinsic error (ppm: the symmetric part S of K M = R S, minus I: scale and non-orthogonality,
               the mounting rotation aside; the compass after the field intensity), bias error |K o + b|
               (an IMU's o as in force during the calibration phase: the truth's plus the mean of the
               bias walk the bench drew, which it writes to fc.truth_log), median and max |error| / sigma
               over the 12 parameters of K and b;
  rig          the self-calibrated errors (calibration.json "rig") against the truth's, mapped onto the same
               five parameters by fitting the rig model to the bench's plate kinematics;
  attitude     worst-maneuver RMS / max of mavcal's EKF with the full fit and on the data as sent (before).

Usage: python bench/accuracy.py [--truths 10] [--seed 100] [--speedup 5] [--plan fast] [--load] [--out DIR]
``--load`` runs two busy loops beside the bench for the whole run (this machine has 2 cores).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.linalg import polar
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from mavcal.calib.rig_model import NAMES, RigGeometry
from mavcal.conventions.frames import G0
from mavcal.conventions.sensor_model import Affine3
from mavcal.sim.plate import joint_axis
from mavcal.sim.truth import Truth

STEP_DEG = 360.0 / 4096
BIAS_UNITS = {"acc": (G0 * 1e-3, "mg"), "gyro": (np.radians(1.0), "deg/s"), "mag": (1e-3, "mG")}


def _corner(rng: np.random.Generator) -> np.ndarray:
    """A datasheet corner: every scale error +-3 %, every cross-axis term +-2 %."""
    s = np.diag(1 + 0.03 * rng.choice([-1, 1], 3))
    c = 0.02 * rng.choice([-1, 1], (3, 3))
    np.fill_diagonal(c, 0.0)
    return s + c


def _mount(rng: np.random.Generator, deg: float = 3.0) -> np.ndarray:
    axis = rng.normal(size=3)
    return Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).inv().as_matrix()


def make_truth(seed: int) -> Truth:
    """The bench's default draw for ``seed``, pushed to the corners of the issue's test matrix: the board (both
    IMUs and the internal compass) 3 deg off the plate, the external compass 3 deg off on its own."""
    truth = Truth.default(seed)
    rng = np.random.default_rng(seed + 10_000)
    board = _mount(rng)
    for imu in truth.imu:
        imu.accel_M = (_corner(rng) @ board).tolist()
        imu.gyro_M = (_corner(rng) @ board).tolist()
        imu.accel_noise_density *= 4
        imu.gyro_noise_density *= 4
    for compass in truth.compass:
        mount = _mount(rng) if compass.external else board
        compass.M = ((np.eye(3) + rng.uniform(-0.04, 0.04, (3, 3))) @ mount).tolist()
        compass.noise *= 4
    for name in ("roll", "pitch", "yaw"):
        joint = truth.rig[name]
        joint["offset_steps"] = round(float(rng.uniform(-0.5, 0.5) / STEP_DEG), 3)
        joint["backlash_deg"] = 0.25
        joint["axis_error_rad"] = [round(float(e), 7) for e in np.radians(rng.uniform(-0.3, 0.3, 2))]
    return truth


def true_rig(truth: Truth) -> np.ndarray:
    """The truth's rig on the model's parameters: the five geometric ones by fitting the rig model to the bench's
    own kinematics (plus the unobservable mounting and heading rotations) over joint readings all around, then
    each joint's backlash as the truth file states it."""
    joints = [truth.rig[n] for n in ("roll", "pitch", "yaw")]
    axes = [joint_axis(i, j["axis_error_rad"]) for i, j in enumerate(joints)]
    offsets = np.radians([j["offset_steps"] * STEP_DEG * j["direction"] for j in joints])
    grid = np.radians(
        np.stack(np.meshgrid([-150, -60, 0, 45, 170], [-80, -30, 0, 40, 85], [-170, -90, 0, 100]), axis=-1).reshape(
            -1, 3
        )
    )
    true_angles = grid - offsets  # the client reads horn - 2048: the true joint angle is reading - offset
    r_true = [
        Rotation.from_rotvec(a[2] * axes[2])
        * Rotation.from_rotvec(a[1] * axes[1])
        * Rotation.from_rotvec(a[0] * axes[0])
        for a in true_angles
    ]

    def residuals(x: np.ndarray) -> np.ndarray:
        model = RigGeometry(np.concatenate([x[:5], [0.0, 0.0]])).r_eb(grid)
        heading, mount = Rotation.from_rotvec([0, 0, x[5]]), Rotation.from_rotvec(x[6:9])
        return np.concatenate(
            [((heading * m * mount).inv() * r).as_rotvec() for m, r in zip(model, r_true, strict=True)]
        )

    geometry = least_squares(residuals, np.zeros(9), xtol=1e-14, ftol=1e-14).x[:5]
    return np.concatenate([geometry, np.radians([j["backlash_deg"] for j in joints])])


def walk_in_force(truth: Truth, bundle: Path) -> list[dict[str, np.ndarray]] | None:
    """Per IMU the bias walk's mean over the calibration phase (the bench's ``fc.truth_log``, lines picked by
    the host's wall clock, which stamps the tlogs too), or None without a log."""
    log = Path(truth.fc.truth_log) if truth.fc.truth_log else None
    if log is None or not log.exists():
        return None
    from mavcal.params.autopilot import autopilot as autopilot_of
    from mavcal.service.phase import load_phase

    manifest = json.loads((bundle / "manifest.json").read_text())
    phase = load_phase(bundle, "calibration", autopilot_of(manifest["identity"]["autopilot"]).imu_sources)
    t_host = phase.series[("acc", 0)].t_host
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    inside = [line["imu"] for line in lines if t_host[0] <= line["host"] <= t_host[-1]]
    if not inside:
        return None
    return [
        {key: np.mean([walks[i][key] for walks in inside], axis=0) for key in ("accel", "gyro")}
        for i in range(len(inside[0]))
    ]


def affine(truth: Truth, sensor: str, instance: int, walk: list | None = None) -> Affine3 | None:
    """The truth's sensor model; an IMU's offset with the bias walk in force (``walk``) when given."""
    if sensor == "mag":
        if instance >= len(truth.compass):
            return None
        c = truth.compass[instance]
        return Affine3(np.array(c.M), np.array(c.o))
    if instance >= len(truth.imu):
        return None
    imu = truth.imu[instance]
    key = "accel" if sensor == "acc" else "gyro"
    drift = walk[instance][key] if walk else np.zeros(3)
    return Affine3(np.array(getattr(imu, f"{key}_M")), np.array(getattr(imu, f"{key}_o")) + drift)


def score_sensor(fit: dict, true: Affine3, sensor: str) -> dict:
    k, b = np.array(fit["K"]), np.array(fit["b"])
    _, s = polar(k @ true.A, side="right")  # the compass's K is in gauss at the given field intensity
    expected = true.inverse()
    z = np.concatenate(
        [((k - expected.A) / np.array(fit["sigma_K"])).ravel(), (b - expected.c) / np.array(fit["sigma_b"])]
    )
    unit, _ = BIAS_UNITS[sensor]
    return {
        "intrinsic_ppm": float(np.abs(s - np.eye(3)).max() * 1e6),
        "bias": float(np.abs(k @ true.c + b).max() / unit),
        "z_median": float(np.median(np.abs(z))),
        "z_max": float(np.max(np.abs(z))),
    }


def run_truth(seed: int, out: Path, speedup: float, plan: str) -> dict:
    truth = make_truth(seed)
    truth.fc.truth_log = str(out / f"walk_{seed}.jsonl")
    path = out / f"truth_{seed}.toml"
    path.write_text(truth.dumps())
    bundle = out / f"session_{seed}"
    started = time.monotonic()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mavcal",
            "demo",
            "--truth",
            str(path),
            "--speedup",
            str(speedup),
            "--plan",
            plan,
            "--out",
            str(bundle),
            "--json",
            "--field-intensity",
            str(truth.earth.field_intensity),
        ],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    row: dict = {"seed": seed, "exit": proc.returncode, "seconds": time.monotonic() - started}
    result = json.loads((bundle / "result.json").read_text()) if (bundle / "result.json").exists() else {}
    row["error"] = result.get("error")
    return score_bundle(row, bundle, truth)


def score_bundle(row: dict, bundle: Path, truth: Truth) -> dict:
    """Score a session bundle's calibration.json (and verification.json) against the truth it ran on."""
    calibration = bundle / "calibration.json"
    if not calibration.exists() or not json.loads(calibration.read_text()).get("sensors"):
        return row
    cal = json.loads(calibration.read_text())
    row["sensors"] = {}
    walk = walk_in_force(truth, bundle)
    row["bias_walk_scored"] = walk is not None
    for name, fit in cal.get("sensors", {}).items():
        sensor, instance = name[:-1], int(name[-1])
        true = affine(truth, sensor, instance, walk)
        if true is not None and fit.get("sigma_K") is not None:
            row["sensors"][name] = score_sensor(fit, true, sensor)
    rig = cal.get("rig")
    if rig:
        estimated = np.radians([rig["estimated_deg"][n] for n in NAMES])
        sigma = np.radians([rig["sigma_deg"][n] for n in NAMES])
        row["rig"] = {
            "error_deg": np.degrees(estimated - true_rig(truth)).tolist(),
            "sigma_deg": np.degrees(sigma).tolist(),
        }
    verification = bundle / "verification.json"
    if verification.exists():
        summary = json.loads(verification.read_text())["summary"]
        row["attitude"] = {k: summary[k] for k in ("ekf_full_fit", "ekf_before", "autopilot_after") if k in summary}
    return row


def rescore(bundle: Path, truth_path: Path) -> dict:
    """A recorded session refitted with this mavcal (`mavcal fit`, the shipped path) and, when it got as far
    as the upload, its verification recomputed from its own recordings (service.verification.verify)."""
    from mavcal.params import files
    from mavcal.params.autopilot import autopilot as autopilot_of
    from mavcal.service.bundle import write_json
    from mavcal.service.fitting import raw_recording
    from mavcal.service.phase import load_phase
    from mavcal.service.plots import noise_reports
    from mavcal.service.session import fit_phase, refit
    from mavcal.service.verification import verify

    truth = Truth.load(truth_path)
    row: dict = {"seed": truth.seed, "bundle": str(bundle), "exit": 0, "error": None, "rescored": True}
    try:
        refit(bundle)
    except Exception as exc:  # a bundle the fit refuses is a result to report, not a crash
        row.update(exit=getattr(exc, "exit_code", 1), error=str(exc))
        return row
    manifest = json.loads((bundle / "manifest.json").read_text())
    projection = json.loads((bundle / "calibration.json").read_text()).get("projection") or {}
    if (bundle / "verify_after.tlog").exists() and projection.get("values"):
        from mavcal.rig import config as rig_config
        from mavcal.service.options import CalibrateOptions as Options

        backup = files.read(bundle / manifest["backup"]).values
        flavour = manifest["identity"]["autopilot"]
        sources = autopilot_of(flavour).imu_sources
        data = raw_recording(load_phase(bundle, "calibration", sources), flavour, backup)
        opts = Options(fc=manifest["fc"], gravity=truth.earth.gravity, field_intensity=truth.earth.field_intensity)
        fit = fit_phase(data, opts, rig_config.from_dict(manifest["rig_config"]))
        held = {**backup, **projection["values"]}
        before, after = (load_phase(bundle, name, sources) for name in ("verify_before", "verify_after"))
        noise = noise_reports(data)
        verification, _ = verify(fit, before, after, flavour, backup, held, held, noise, truth.earth.gravity)
        write_json(bundle / "verification.json", verification)
    return score_bundle(row, bundle, truth)


def busy_loops(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def report(rows: list[dict]) -> None:
    print(
        f"\n{len(rows)} truths, {sum(r['exit'] == 0 for r in rows)} passed end to end "
        f"(exit codes {[r['exit'] for r in rows]})"
    )
    for r in rows:
        if r["exit"] != 0:
            print(f"  seed {r['seed']}: exit {r['exit']}: {r['error']}")
    names = sorted({n for r in rows for n in r.get("sensors", {})})
    print(
        f"\n{'sensor':7s} {'intrinsic ppm med [max]':>24s} {'bias med [max]':>22s} {'|err|/sigma med':>16s} {'max':>6s}"
    )
    for name in names:
        vals = [r["sensors"][name] for r in rows if name in r.get("sensors", {})]
        ppm = np.array([v["intrinsic_ppm"] for v in vals])
        bias = np.array([v["bias"] for v in vals])
        zmed = np.median([v["z_median"] for v in vals])
        zmax = np.max([v["z_max"] for v in vals])
        unit = BIAS_UNITS[name[:-1]][1]
        print(
            f"{name:7s} {np.median(ppm):10.0f} [{ppm.max():8.0f}]   {np.median(bias):8.3f} [{bias.max():7.3f}]"
            f" {unit:5s} {zmed:10.2f} {zmax:9.2f}"
        )
    rigs = [r["rig"] for r in rows if "rig" in r]
    if rigs:
        err = np.array([g["error_deg"] for g in rigs])
        sig = np.array([g["sigma_deg"] for g in rigs])
        print("\nrig self-calibration, estimate - truth (deg): median |err| [max], median sigma, median |err|/sigma")
        for k, name in enumerate(NAMES):
            print(
                f"  {name:16s} {np.median(np.abs(err[:, k])):.4f} [{np.abs(err[:, k]).max():.4f}]  "
                f"sigma {np.median(sig[:, k]):.4f}  |err|/sigma {np.median(np.abs(err[:, k]) / sig[:, k]):.2f}"
            )
    atts = [r["attitude"] for r in rows if "attitude" in r]
    print("\nattitude over the 18 maneuvers, worst-maneuver deg: median [max] over truths")
    for label in ("ekf_full_fit", "autopilot_after", "ekf_before"):
        v = np.array([[a[label]["rms_deg"], a[label]["max_deg"]] for a in atts if a.get(label)], float)
        if len(v):
            print(
                f"  {label:16s} RMS {np.median(v[:, 0]):6.3f} [{v[:, 0].max():6.3f}]  "
                f"max {np.median(v[:, 1]):6.3f} [{v[:, 1].max():6.3f}]"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--truths", type=int, default=10)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--load", action="store_true", help="two busy loops beside the bench")
    parser.add_argument("--speedup", type=float, default=5.0, help="bench speed-up (<= 5; less on a busy machine)")
    parser.add_argument("--out", type=Path, default=None, help="keep the truths and bundles here")
    parser.add_argument("--plan", default="fast", help="the calibration plan (precise: 4 s holds for 4x noise)")
    parser.add_argument(
        "--rescore", nargs="+", metavar="BUNDLE=TRUTH", help="refit and score recorded sessions instead of running new"
    )
    args = parser.parse_args()
    if args.rescore:
        rows = []
        for pair in args.rescore:
            bundle, truth = pair.split("=", 1)
            rows.append(rescore(Path(bundle), Path(truth)))
            print(json.dumps(rows[-1]), flush=True)
        report(rows)
        return
    out = args.out or Path(tempfile.mkdtemp(prefix="mavcal-accuracy-"))
    out.mkdir(parents=True, exist_ok=True)
    loops = busy_loops(2) if args.load else []
    rows = []
    try:
        for i in range(args.truths):
            row = run_truth(args.seed + i, out, args.speedup, args.plan)
            rows.append(row)
            print(json.dumps(row), flush=True)
    finally:
        for p in loops:
            p.kill()
            p.wait()
    (out / "accuracy.json").write_text(json.dumps(rows, indent=1))
    report(rows)
    print(f"\nbundles in {out}")


if __name__ == "__main__":
    main()
