"""`mavcal calibrate` against real autopilot firmware behind its rig twin, one row per firmware and truth.

Each row starts the firmware fresh, runs the real console command and prints: exit code, wall and rig
seconds, the worst |fit - truth| / sigma over every acc0/gyro0/mag0 K and b entry, mavcal's full-fit EKF
and the autopilot's own ATTITUDE before and after the upload (deg RMS / max over the 18 verify maneuvers).
A firmware adds itself with a ``RUNNERS`` entry (a context manager that yields the --fc and --rig of a
running twin) and its ``ROWS``.

    python bench/sitl.py [--firmware px4] [--speedup 2] [--row "small errors"] [--repeat 4]

``--repeat`` runs each chosen row that many times and ends with its count of exit 0: the PX4 estimator's
events come and go between runs of one truth.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HERE = Path(__file__).resolve().parents[1]
PX4_FIELD_NED = (0.21, 0.01, 0.42)  #: gauss, what px4_twin sends (TWIN.md)

#: (firmware, row name, sensor truth, rig truth or None)
ROWS: list[tuple[str, str, Path, Path | None]] = [
    ("px4", "example_truth", SHARED / "px4" / "example_truth.json", None),
    ("px4", "big errors", HERE / "tests/sitl/truths/px4_big_errors.json", None),
    (
        "px4",
        "small errors, rig truth",
        HERE / "tests/sitl/truths/px4_small_errors.json",
        SHARED / "sitl" / "example_rig_truth.toml",
    ),
]


@contextlib.contextmanager
def px4_twin(run: Path, truth: Path, rig_truth: Path | None, speedup: float) -> Iterator[tuple[str, str, list[str]]]:
    ctl = [sys.executable, str(SHARED / "px4" / "px4twin_ctl.py")]
    link = run / "rig.pty"
    args = ["start", "--rundir", str(run), "--wipe", "--serial-link", str(link), "--speedup", str(speedup)]
    args += ["--truth", str(truth)] + (["--rig-truth", str(rig_truth)] if rig_truth else [])
    subprocess.run(ctl + args, check=True, capture_output=True, timeout=120)
    try:
        yield "udpin:0.0.0.0:14550", str(link), ["--field-intensity", str(float(np.linalg.norm(PX4_FIELD_NED)))]
    finally:
        subprocess.run(ctl + ["stop", "--rundir", str(run)], capture_output=True, timeout=60)


def px4_expected(truth: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    t = json.loads(truth.read_text())
    out = {}
    for sensor, key in (("acc0", "accel"), ("gyro0", "gyro"), ("mag0", "mag")):
        k = np.linalg.inv(np.asarray(t[key]["M"], float))
        out[sensor] = (k, -k @ np.asarray(t[key]["o"], float))
    return out


RUNNERS: dict[str, tuple[Callable, Callable]] = {"px4": (px4_twin, px4_expected)}


def worst_z(calibration: dict, expected: dict) -> float:
    worst = 0.0
    for sensor, (k, b) in expected.items():
        fit = calibration["sensors"][sensor]
        for name, true in (("K", k), ("b", b)):
            z = np.abs(np.asarray(fit[name]) - true) / np.asarray(fit[f"sigma_{name}"])
            worst = max(worst, float(z.max()))
    return worst


def run_row(firmware: str, truth: Path, rig_truth: Path | None, speedup: float, tmp: Path) -> dict:
    twin, expected = RUNNERS[firmware]
    out = tmp / "session"
    with twin(tmp / "run", truth, rig_truth, speedup) as (fc, rig, extra):
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "mavcal", "calibrate", "--fc", fc, "--rig", rig, "--out", str(out), "--quiet"]
        proc = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=3600)
        wall = time.monotonic() - t0
    result = json.loads((out / "result.json").read_text())
    row = {"exit": proc.returncode, "error": result.get("error"), "wall_s": wall}
    if (out / "rig_calibration.npz").exists():
        with np.load(out / "rig_calibration.npz") as z:
            row["rig_s"] = float(z["t_servo"][-1] - z["t_servo"][0])
    calibration = json.loads((out / "calibration.json").read_text())
    if calibration.get("sensors"):
        row["worst_z"] = worst_z(calibration, expected(truth))
    if (out / "verification.json").exists():
        row["summary"] = json.loads((out / "verification.json").read_text())["summary"]
    return row


def _cell(summary: dict, source: str) -> str:
    s = summary.get(source, {})
    return f"{s.get('rms_deg', float('nan')):.3f} / {s.get('max_deg', float('nan')):.2f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--firmware", choices=sorted(RUNNERS), action="append")
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--row", default="", help="only the rows whose truth name holds this")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each row")
    args = ap.parse_args()
    chosen = args.firmware or sorted(RUNNERS)
    print(
        f"{'firmware':<9} {'truth':<24} {'exit':>4} {'wall s':>7} {'rig s':>6} {'worst z':>7}  "
        f"{'full-fit EKF':>14}  {'ATTITUDE before':>16}  {'ATTITUDE after':>15}"
    )
    passed: dict[str, list[bool]] = {}
    for firmware, name, truth, rig_truth in [r for r in ROWS for _ in range(args.repeat)]:
        if firmware not in chosen or args.row not in name:
            continue
        with tempfile.TemporaryDirectory(prefix=f"mavcal-sitl-{firmware}-") as tmp:
            r = run_row(firmware, truth, rig_truth, args.speedup, Path(tmp))
        passed.setdefault(f"{firmware} {name}", []).append(r["exit"] == 0)
        s = r.get("summary", {})
        error = f"  {r['error']}" if r["error"] else ""
        print(
            f"{firmware:<9} {name:<24} {r['exit']:>4} {r['wall_s']:>7.0f} {r.get('rig_s', float('nan')):>6.0f} "
            f"{r.get('worst_z', float('nan')):>7.2f}  {_cell(s, 'ekf_full_fit'):>14}  "
            f"{_cell(s, 'autopilot_before'):>16}  {_cell(s, 'autopilot_after'):>15}{error}"
        )
    for row, ok in passed.items():
        print(f"{row}: exit 0 in {sum(ok)} of {len(ok)} runs")


if __name__ == "__main__":
    main()
