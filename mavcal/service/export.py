"""`mavcal export SESSION`: the full model of a session, for tools that can use what the autopilot cannot hold.

Two formats, both from the bundle's calibration.json (its ``sensors`` and ``noise``):

``json``: per sensor ``K``, ``b`` (``y_cal = K @ y_raw + b``, SI, raw = what the FC sends with its own
calibration neutral, calibrated = the plate/body frame FRD), their 1-sigma, and per primary sensor the
Allan figures. Nothing is lost; it reads back to the same numbers.

``kalibr``: a Kalibr / OpenVINS ``kalibr_imu_chain.yaml`` for the primary IMU (OpenVINS's "kalibr" model,
ov_msckf VioManagerOptions): the IMU frame is the accelerometer's, ``a_I = Da @ (a_m - b_a)`` with
``Da = inv(Ta)`` lower triangular (``R_IMUtoACC`` identity), ``w_I = R_GYROtoIMU @ Dw @ (w_m - b_w)``
with ``Dw = inv(Tw)`` lower triangular and ``R_GYROtoIMU = R_IMUtoGYRO.T``; ``T_i_b`` turns body (plate)
vectors into that IMU frame. ``Tg`` (g-sensitivity) is zero: mavcal does not fit it. The biases are
written as ``accelerometer_bias`` / ``gyroscope_bias`` (raw frame, subtracted), keys OpenVINS ignores.
Noise densities are the Allan deviation at 1 s; the random walks are an upper bound read at the longest
averaging time of the still pose (``ADEV(tau) * sqrt(3 / tau)``: a rate random walk K gives ADEV =
K * sqrt(tau / 3), and the pose is too short to see its +1/2 slope), conservative for a filter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from mavcal.errors import InputError
from mavcal.service.bundle import read_json, write_json

FORMATS = ("kalibr", "json")
JSON_FORMAT = "mavcal-imu-model"
JSON_VERSION = 1
KALIBR_HEADER = "%YAML:1.0\n"


def _noise(noise: dict) -> dict:
    """The Allan figures of one sensor: densities, the random-walk bound and where it was read."""
    taus, adev = np.asarray(noise["taus"], float), np.asarray(noise["adev"], float)
    return {
        "rate_hz": float(noise["rate_hz"]),
        "noise_density": list(map(float, noise["noise_density"])),
        "bias_instability": list(map(float, noise["bias_instability"])),
        "random_walk_bound": list(map(float, adev[-1] * np.sqrt(3.0 / taus[-1]))),
        "longest_tau_s": float(taus[-1]),
    }


def to_json(calibration: dict) -> dict:
    """The plain JSON export of a calibration.json."""
    sensors = calibration.get("sensors") or {}
    if not sensors:
        raise InputError("calibration.json has no fitted sensors to export")
    return {
        "format": JSON_FORMAT,
        "format_version": JSON_VERSION,
        "autopilot": calibration.get("autopilot"),
        "model": "y_cal = K @ y_raw + b (SI: m/s², rad/s, gauss; y_cal in the body frame FRD)",
        "sensors": {
            name: {k: s[k] for k in ("K", "b", "sigma_K", "sigma_b", "source") if k in s} for name, s in sensors.items()
        },
        "noise": {name: _noise(n) for name, n in (calibration.get("noise") or {}).items()},
    }


def _rotation_times_lower(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """m = q @ lower with q a rotation and lower lower-triangular with a positive diagonal."""
    upper, q_t = _rq(m.T)
    return q_t.T, upper.T


def _rq(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a = r @ q, r upper triangular with a positive diagonal, q a rotation (a with det > 0)."""
    import scipy.linalg

    r, q = scipy.linalg.rq(a)
    signs = np.sign(np.diag(r))
    r, q = r * signs, (q.T * signs).T  # r @ diag(s) @ diag(s) @ q
    if np.linalg.det(q) < 0:
        raise InputError("the model is a reflection (det K < 0): no rotation frame can describe it")
    return r, q


def to_kalibr(calibration: dict, rostopic: str = "/imu0") -> str:
    """kalibr_imu_chain.yaml (OpenVINS "kalibr" model) for the primary IMU of a calibration.json."""
    sensors = calibration.get("sensors") or {}
    if "acc0" not in sensors or "gyro0" not in sensors:
        raise InputError("calibration.json has no fit of the primary IMU (acc0 and gyro0) to export")
    k_a, b_a = np.array(sensors["acc0"]["K"]), np.array(sensors["acc0"]["b"])
    k_g, b_g = np.array(sensors["gyro0"]["K"]), np.array(sensors["gyro0"]["b"])
    r_a, d_a = _rotation_times_lower(k_a)  # body <- accel frame (= the IMU frame), accel frame <- raw
    r_g, d_w = _rotation_times_lower(r_a.T @ k_g)  # IMU <- gyro frame, gyro frame <- raw
    noise = {name: _noise(n) for name, n in (calibration.get("noise") or {}).items()}
    acc, gyro = noise.get("acc"), noise.get("gyro")
    if acc is None or gyro is None:
        raise InputError("calibration.json has no Allan figures for the accelerometer and gyro (noise)")
    t_i_b = np.eye(4)
    t_i_b[:3, :3] = r_a.T
    imu = {
        "T_i_b": t_i_b.tolist(),
        "accelerometer_noise_density": max(acc["noise_density"]),
        "accelerometer_random_walk": max(acc["random_walk_bound"]),
        "gyroscope_noise_density": max(gyro["noise_density"]),
        "gyroscope_random_walk": max(gyro["random_walk_bound"]),
        "rostopic": rostopic,
        "time_offset": 0.0,
        "update_rate": acc["rate_hz"],
        "model": "kalibr",
        "Tw": np.linalg.inv(d_w).tolist(),
        "R_IMUtoGYRO": r_g.T.tolist(),
        "Ta": np.linalg.inv(d_a).tolist(),
        "R_IMUtoACC": np.eye(3).tolist(),
        "Tg": np.zeros((3, 3)).tolist(),
        "accelerometer_bias": (-np.linalg.solve(k_a, b_a)).tolist(),
        "gyroscope_bias": (-np.linalg.solve(k_g, b_g)).tolist(),
    }
    return KALIBR_HEADER + yaml.safe_dump({"imu0": imu}, sort_keys=False, default_flow_style=None)


def from_kalibr(text: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(K, b) of acc0 and gyro0 back from to_kalibr's text (the round trip the tests check)."""
    imu = yaml.safe_load(text.removeprefix(KALIBR_HEADER))["imu0"]
    body = np.array(imu["T_i_b"])[:3, :3].T  # body <- IMU
    k_a = body @ np.array(imu["R_IMUtoACC"]).T @ np.linalg.inv(np.array(imu["Ta"]))
    k_g = body @ np.array(imu["R_IMUtoGYRO"]).T @ np.linalg.inv(np.array(imu["Tw"]))
    return {
        "acc0": (k_a, -k_a @ np.array(imu["accelerometer_bias"])),
        "gyro0": (k_g, -k_g @ np.array(imu["gyroscope_bias"])),
    }


def export(session: Path, fmt: str, out: Path | None = None) -> Path:
    """Write the session's model as ``fmt`` (kalibr: kalibr_imu_chain.yaml, json: imu_model.json)."""
    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r} (one of {', '.join(FORMATS)})")
    path = session / "calibration.json"
    if not path.exists():
        raise InputError(f"{session} has no calibration.json: not a session bundle, or it ended before the fit")
    calibration = read_json(path)
    if fmt == "json":
        out = out or session / "imu_model.json"
        write_json(out, to_json(calibration))
    else:
        out = out or session / "kalibr_imu_chain.yaml"
        out.write_text(to_kalibr(calibration))
    return out
