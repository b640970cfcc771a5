"""`mavcal export`: the full model as Kalibr/OpenVINS IMU YAML and plain JSON, read back to the same numbers."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from mavcal.service.export import KALIBR_HEADER, from_kalibr, to_json, to_kalibr


def _calibration(seed: int) -> dict:
    """calibration.json's shape with a full K per sensor (cross-axis, scale, a few degrees of rotation)."""
    rng = np.random.default_rng(seed)
    sensors = {}
    for name in ("acc0", "gyro0", "mag0"):
        k = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix() @ (np.eye(3) + rng.normal(0, 0.02, (3, 3)))
        sensors[name] = {"K": k.tolist(), "b": rng.normal(0, 0.2, 3).tolist(), "sigma_K": [[1e-4] * 3] * 3,
                         "sigma_b": [1e-3] * 3, "source": "HIGHRES_IMU"}  # fmt: skip
    taus = np.array([0.01, 0.02, 0.04, 0.08, 0.16, 0.32])
    noise = {
        s: {"rate_hz": 100.0, "noise_density": [d, 1.1 * d, 0.9 * d], "bias_instability": [d / 10] * 3,
            "taus": taus.tolist(), "adev": (d / np.sqrt(taus)[:, None] * np.ones(3)).tolist()}
        for s, d in (("acc", 0.004), ("gyro", 9e-5))
    }  # fmt: skip
    return {"autopilot": "ardupilot", "sensors": sensors, "noise": noise}


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_kalibr_yaml_reads_back_to_the_fitted_model(seed):
    calibration = _calibration(seed)
    text = to_kalibr(calibration)
    assert text.startswith(KALIBR_HEADER)
    back = from_kalibr(text)
    for name in ("acc0", "gyro0"):
        k, b = back[name]
        assert np.abs(k - np.array(calibration["sensors"][name]["K"])).max() < 1e-12
        assert np.abs(b - np.array(calibration["sensors"][name]["b"])).max() < 1e-12


def test_kalibr_yaml_is_what_openvins_kalibr_model_reads():
    """OpenVINS keeps only the lower triangle of Da = inv(Ta) and Dw = inv(Tw) in its kalibr model, and
    takes R_IMUtoACC as identity there: nothing may hide outside them."""
    imu = yaml.safe_load(to_kalibr(_calibration(5)).removeprefix(KALIBR_HEADER))["imu0"]
    for key in ("Ta", "Tw"):
        d = np.linalg.inv(np.array(imu[key]))
        assert np.abs(np.triu(d, 1)).max() < 1e-15 and (np.diag(d) > 0).all(), key
    r = np.array(imu["R_IMUtoGYRO"])
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
    assert imu["R_IMUtoACC"] == np.eye(3).tolist() and imu["Tg"] == np.zeros((3, 3)).tolist()
    assert imu["model"] == "kalibr" and imu["update_rate"] == 100.0
    assert imu["accelerometer_noise_density"] == pytest.approx(1.1 * 0.004)
    # white noise only: ADEV(tau) = N / sqrt(tau), so the bound at tau = 0.32 s is N * sqrt(3) / 0.32
    assert imu["gyroscope_random_walk"] == pytest.approx(9e-5 * np.sqrt(3) / 0.32)


def test_json_export_keeps_every_sensor_exactly():
    calibration = _calibration(7)
    exported = json.loads(json.dumps(to_json(calibration)))
    assert exported["format"] == "mavcal-imu-model" and exported["format_version"] == 1
    for name, s in calibration["sensors"].items():
        assert exported["sensors"][name]["K"] == s["K"] and exported["sensors"][name]["b"] == s["b"]
    assert set(exported["noise"]) == {"acc", "gyro"}


def test_the_export_command_writes_both_formats_and_refuses_a_folder_without_a_fit(tmp_path):
    session = tmp_path / "session"
    session.mkdir()
    cmd = [sys.executable, "-m", "mavcal", "export", str(session)]
    missing = subprocess.run(cmd, capture_output=True, text=True)
    assert missing.returncode == 2 and "has no calibration.json" in missing.stdout + missing.stderr
    assert "Traceback" not in missing.stderr
    (session / "calibration.json").write_text(json.dumps(_calibration(1)))
    for fmt, name in (("kalibr", "kalibr_imu_chain.yaml"), ("json", "imu_model.json")):
        done = subprocess.run([*cmd, "--format", fmt], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        assert (session / name).exists()
    k, _ = from_kalibr((session / "kalibr_imu_chain.yaml").read_text())["acc0"]
    assert np.abs(k - np.array(_calibration(1)["sensors"]["acc0"]["K"])).max() < 1e-12
