"""Test helpers for fleet batches on the virtual bench: truths per vehicle, a board-swapping operator, and
the 3-sigma check of a calibration against the truth file the test wrote (tests may read it; the client
never does)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import numpy as np

from mavcal.service.simproc import run_bench
from tests.simbench import bias_walk_sigma

#: bench clock speed-up; the sim must keep up with it (lower it on a loaded machine)
SPEEDUP = float(os.environ.get("MAVCAL_TEST_SPEEDUP", "8"))


def write_truth(folder: Path, seed: int) -> tuple[Path, dict]:
    """The bench's default truth for ``seed`` (its own sensor errors and uid), as a file and a dict."""
    text = subprocess.run(
        [sys.executable, "-m", "mavcal", "sim", "--write-default-truth", "--seed", str(seed)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    path = folder / f"truth-{seed}.toml"
    path.write_text(text)
    return path, tomllib.loads(text)


def truth_uid(truth: dict) -> int:
    return int(truth["fc"]["uid"], 16)


def local_field(truth: dict) -> float:
    """The station's field intensity in gauss (a real station takes it from a world magnetic model)."""
    return float(truth.get("earth", {}).get("field_intensity", 0.4595))


class BoardSwapper:
    """The operator at the bench: mounting vehicle V on rig R = restarting that rig's bench with V's truth,
    on the same UDP port and the same serial link path (V's own --state-dir keeps its parameters)."""

    def __init__(
        self,
        workdir: Path,
        rigs: dict[str, tuple[int, Path]],
        truths: dict[str, Path],
        speedup: float = SPEEDUP,
        flavours: dict[str, str] | None = None,
    ) -> None:
        self.workdir, self.rigs, self.truths, self.speedup = workdir, rigs, truths, speedup
        self.flavours = flavours or {}  #: vehicle -> firmware (ArduPilot unless named)
        self.mounted: dict[str, str] = {}  #: rig -> vehicle
        self._benches: dict[str, contextlib.ExitStack] = {}
        self._lock = threading.Lock()

    def mount(self, rig: str, vehicle: str) -> None:
        with self._lock:
            if self.mounted.get(rig) == vehicle:
                return
            if rig in self._benches:
                self._benches.pop(rig).close()
            port, link = self.rigs[rig]
            stack = contextlib.ExitStack()
            stack.enter_context(
                run_bench(
                    truth=self.truths[vehicle],
                    speedup=self.speedup,
                    flavour=self.flavours.get(vehicle, "ardupilot"),
                    port=port,
                    serial_link=link,
                    workdir=self.workdir / "state" / vehicle,
                )
            )
            self._benches[rig], self.mounted[rig] = stack, vehicle

    def __call__(self, rig, vehicle) -> None:  # the BatchRunner's operator hook
        self.mount(rig.name, vehicle.name)

    def close(self) -> None:
        with self._lock:
            for stack in self._benches.values():
                stack.close()
            self._benches.clear()


def expected_fit(truth: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """K and b a perfect fit finds: y_raw = M x + o  =>  K = M^-1, b = -M^-1 o (DESIGN.md §3)."""
    imu, compass = truth["imu"][0], truth["compass"][0]
    out = {}
    for sensor, m, o in (
        ("acc0", imu["accel_M"], imu["accel_o"]),
        ("gyro0", imu["gyro_M"], imu["gyro_o"]),
        ("mag0", compass["M"], compass["o"]),
    ):
        k = np.linalg.inv(np.asarray(m, float))
        out[sensor] = (k, -k @ np.asarray(o, float))
    return out


def outside_3_sigma(calibration: dict, truth: dict, bundle: Path) -> list[str]:
    """Every fitted element of K and b farther than 3 sigma from the truth (empty: all inside); a bias's sigma
    with the bench IMU's random walk since boot added (tests.simbench.bias_walk_sigma)."""
    misses = []
    expected = expected_fit(truth)
    walk = bias_walk_sigma(truth["imu"][0], bundle)
    sensors = calibration["sensors"]
    assert set(expected) & set(sensors), f"no fitted sensor to check: {sorted(sensors)}"
    for sensor, fit in sensors.items():
        if sensor not in expected:
            continue
        k_true, b_true = expected[sensor]
        for name, value, sigma, true in (
            ("K", fit["K"], fit["sigma_K"], k_true),
            ("b", fit["b"], np.hypot(fit["sigma_b"], walk.get(sensor, 0.0)), b_true),
        ):
            value, sigma = np.asarray(value, float), np.asarray(sigma, float)
            z = np.abs(value - true) / sigma
            for index in zip(*np.nonzero(~(z <= 3.0)), strict=True):
                misses.append(
                    f"{sensor}.{name}{list(index)}: fit {value[index]:.6g}, truth {true[index]:.6g}, "
                    f"sigma {sigma[index]:.3g} ({z[index]:.1f} sigma)"
                )
    return misses
