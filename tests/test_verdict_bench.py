"""The verdict's cases on the virtual bench with datasheet-corner truths of our own (MPU-6050 class,
PS-MPU-6000A: bias 50/80 mg and 20 deg/s, scale 3 %, cross-axis 2 %): what `mavcal calibrate` exits
with, what stays on the vehicle and what the bundle says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavcal.mavlink_bridge import connect
from mavcal.params import files
from mavcal.service import journal
from mavcal.sim.truth import Truth
from tests.simbench import run_bench
from tests.vehicle_params import changed_parameters

G = 9.80665
BOARD = Rotation.from_euler("ZYX", [0.8, -1.2, 1.5], degrees=True).as_matrix()  #: body <- sensor, shared
CORNER_OFFSET = np.array([0.05, -0.05, 0.08]) * G  #: zero-g offset corners, m/s²
CORNER_GYRO_OFFSET = np.radians([20.0, -20.0, 20.0])  #: zero-rate offset corners, rad/s
CORNER_SCALE = np.array([1.03, 0.97, 1.03])
CROSS = 0.02
pytestmark = pytest.mark.timeout(900)  #: a whole calibration each, at a modest speed-up
SPEEDUP = 2  #: modest: at 3-5 a 2-core machine under load 9 starved the bench (heartbeats, parameter echoes)


def _sym(a: float) -> np.ndarray:
    return np.array([[0, a, -a], [a, 0, a], [-a, a, 0]])


def corner_truth(path: Path, *, holdable: bool, chain_fault: str = "") -> Path:
    """The seed-7 bench with its sensors replaced by datasheet corners. raw = M @ x + o, so a fit
    K = M^-1: holdable means K = R D for the accels, R for the gyros, S R for the internal compass."""
    truth = Truth.default(7).to_dict()
    for i, imu in enumerate(truth["imu"]):
        scale = CORNER_SCALE if i == 0 else 2 - CORNER_SCALE
        accel = np.diag(scale) @ BOARD.T
        gyro = BOARD.T
        if not holdable:
            accel = (np.eye(3) + _sym(CROSS)) @ accel
            gyro = (np.eye(3) + _sym(CROSS)) @ np.diag(scale) @ BOARD.T
        imu |= {
            "accel_M": accel.tolist(),
            "accel_o": ((-1) ** i * CORNER_OFFSET).tolist(),
            "gyro_M": gyro.tolist(),
            "gyro_o": ((-1) ** i * CORNER_GYRO_OFFSET).tolist(),
        }
    soft = np.eye(3) + np.diag([0.05, -0.05, 0.0]) + _sym(0.02)
    truth["compass"][1] |= {"M": (BOARD.T @ np.linalg.inv(soft)).tolist()}  # internal: K = S @ R_board
    truth["rig"] = {}  # an ideal rig: the level measured is the firmware's, not the rig's zero error
    truth["fc"]["chain_fault"] = chain_fault
    path.write_text(Truth.from_dict(truth).dumps())
    return path


def _calibrate(tmp_path: Path, truth: Path) -> tuple[int, Path, dict[str, float]]:
    """Run `mavcal calibrate` on the bench; the exit code, the bundle and every parameter left on the vehicle."""
    out = tmp_path / "session"
    with run_bench(truth=truth, speedup=SPEEDUP) as bench:
        proc = subprocess.run(
            [sys.executable, "-m", "mavcal", "calibrate", "--fc", bench.fc, "--rig", bench.serial]
            + ["--out", str(out), "--quiet"],
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert "Traceback" not in proc.stderr, proc.stderr
        with connect(bench.fc, timeout=60) as vehicle:
            now = vehicle.params.fetch_all()
    return proc.returncode, out, now


def _differ(a: dict[str, float], b: dict[str, float]) -> dict[str, tuple[str, str]]:
    """The names of ``a`` whose value on ``b`` is another, as the parameter files write them: (a's, b's)."""
    out = {n: (files.format_value(v), files.format_value(b[n]) if n in b else "missing") for n, v in a.items()}
    return {n: pair for n, pair in out.items() if pair[0] != pair[1]}


def _bundle(out: Path) -> tuple[dict, dict, dict]:
    return tuple(json.loads((out / f"{name}.json").read_text()) for name in ("result", "verification", "calibration"))


def test_good_and_holdable_board_is_kept_within_the_prediction(tmp_path):
    code, out, now = _calibrate(tmp_path, corner_truth(tmp_path / "truth.toml", holdable=True))
    result, verification, calibration = _bundle(out)
    assert code == 0, result["error"]
    uploaded = files.read(out / "params" / "params.json").values
    assert not _differ(uploaded, now) and not result["restored"]
    verdict = verification["verdict"]
    assert verdict["outcome"] == "kept" and verdict["passed"] and not verdict["mismatches"]
    assert verification["level"]["autopilot_after"]["tilt_deg"] <= 0.05  # the level trim holds level
    assert calibration["outcome"]["exit_code"] == 0 and "projection" in calibration
    # the bound: the autopilot within the predicted residual + 0.3 deg on every maneuver. It holds
    # because the verify phase starts once the estimator has converged after the upload's reboot (ArduPilot's
    # estimator_boot_s): started 8-11 FC s after boot, roll +30 #1 read 0.35-0.40 deg above the prediction
    # (a phase whose rig log starved can show an extra, split excursion: it has no counterpart to compare)
    excess = {
        row["name"]: row["autopilot_after"]["rms_deg"] - row["ekf_predicted"]["rms_deg"]
        for row in verification["maneuvers"]
        if "autopilot_after" in row and "ekf_predicted" in row
    }
    assert len(excess) == 18 and max(excess.values()) <= 0.3, excess  # every maneuver of the plan compared
    waits = verification["convergence"]
    assert all(w["converged"] and w["boot_s"] >= 40.0 for w in waits.values()), waits


def test_good_but_not_fully_holdable_board_passes_saying_what_remains(tmp_path):
    code, out, now = _calibrate(tmp_path, corner_truth(tmp_path / "truth.toml", holdable=False))
    result, verification, _ = _bundle(out)
    assert code == 0, result["error"]
    assert not _differ(files.read(out / "params" / "params.json").values, now) and not result["restored"]
    verdict = verification["verdict"]
    assert verdict["outcome"] == "kept" and verdict["remains"]
    assert any("cannot hold gyro 1's" in r and "scale" in r for r in verdict["remains"])
    assert "what remains: " in verdict["message"]
    assert verdict["autopilot_after_rms_deg"] < verdict["autopilot_before_rms_deg"]


def test_a_wrong_offset_sign_in_the_firmware_chain_is_caught_as_a_mapping_mismatch_and_restored(tmp_path):
    code, out, now = _calibrate(
        tmp_path, corner_truth(tmp_path / "truth.toml", holdable=True, chain_fault="accel_offset_sign")
    )
    result, verification, calibration = _bundle(out)
    assert code == 8, result["error"]
    assert result["restored"] and "restored from the backup" in result["error"]
    assert journal.read(out)["state"] == journal.RESTORED and journal.unfinished(out) is None
    backup = files.read(next((out / "params").glob("backup-*.params"))).values
    assert backup["INS_GYR_CAL"] == 1  # so the restore's reboot relearns the gyro offsets, as every boot does
    assert not changed_parameters(backup, now)
    verdict = verification["verdict"]
    assert verdict["outcome"] == "mapping mismatch" and verdict["mismatches"]
    assert "mapping does not match this firmware" in result["error"]
    assert calibration["outcome"]["exit_code"] == 8


def test_an_autopilot_worse_than_before_is_restored(tmp_path):
    # the firmware's estimator adds IMU 1's accel offset where its streams subtract it: what the FC sends
    # matches the prediction, only the autopilot's own attitude shows the upload made things worse
    truth = corner_truth(tmp_path / "truth.toml", holdable=True, chain_fault="estimator_accel_offset_sign")
    code, out, now = _calibrate(tmp_path, truth)
    result, verification, calibration = _bundle(out)
    assert code == 6, result["error"]
    assert result["restored"] and "restored from the backup" in result["error"]
    backup = files.read(next((out / "params").glob("backup-*.params"))).values
    assert not changed_parameters(backup, now)
    verdict = verification["verdict"]
    assert verdict["outcome"] == "worse than before" and not verdict["mismatches"] and verdict["calibration_ok"]
    assert result["verification"]["verdict"]["outcome"] == "worse than before" and not result["ok"]
    assert verdict["autopilot_after_rms_deg"] > verdict["autopilot_before_rms_deg"] + verdict["tolerance_deg"]
    assert "worse than before by more than 0.3 deg" in result["error"]
    assert calibration["outcome"]["exit_code"] == 6
