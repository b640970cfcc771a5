"""`mavcal calibrate` (the console command) against real ArduCopter SITL behind the rig twin (shared/sitl),
as tests/sitl/test_ardupilot.py and bench/sitl.py run it: one SITL instance per run, rundirs in a tmp dir
(shared/ is read-only in CI), everything stopped by its recorded PIDs afterwards.

The truths are SITL's own forward model (shared/sitl/README.md): accel a_s = a / SCAL + BIAS, gyro
g_s = g (1 + SCALE/100) + BIAS, compass m_s = M_sim^-1 B - OFS (mGauss). mavcal fits y = K y_raw + b on
the sensor with ArduPilot's calibration neutral, so the true K, b are diag(SCAL), -SCAL BIAS for the
accelerometer, diag(1 / (1 + SCALE/100)), -K BIAS for the gyro and M_sim, M_sim OFS for the compass.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TRUTHS = HERE / "truths"
#: SITL's field intensity at its default home (-35.36, 149.17): |M_sim (m_s + OFS)| at rest, measured on
#: the twin with example_truth.parm (580.0 mG, 0.1 mG spread): what a user gives from WMM
FIELD_INTENSITY = 0.580
SPEEDUP = 2.0
RIG_TOML = """[bus]
port = "{port}"
baud = 57600

[joints.yaw]
id = 1
zero = 2048
sign = 1

[joints.pitch]
id = 2
zero = 2048
sign = 1

[joints.roll]
id = 3
zero = 2048
sign = 1
"""


@dataclass(frozen=True)
class TruthPair:
    name: str
    sensor: Path  #: SIM_ parameters, loaded as SITL's last defaults file
    rig: Path | None = None  #: rig_twin's rig truth (None: an ideal rig)


def pairs(sitl: Path) -> list[TruthPair]:
    """example_truth.parm on an ideal rig, and our own two sensor truths each on one of our rig truths."""
    return [
        TruthPair("example", sitl / "example_truth.parm"),
        TruthPair("sensor_a+rig_a", TRUTHS / "sensor_a.parm", TRUTHS / "rig_a.toml"),
        TruthPair("sensor_b+rig_b", TRUTHS / "sensor_b.parm", TRUTHS / "rig_b.toml"),
    ]


def mavcal_command() -> list[str]:
    """The installed console script beside this interpreter (the command a user types)."""
    script = Path(sys.executable).with_name("mavcal")
    found = str(script) if script.exists() else shutil.which("mavcal")
    if found is None:
        raise RuntimeError("the mavcal console script is not installed (pip install -e .)")
    return [found]


@dataclass
class Run:
    pair: TruthPair
    instance: int
    workdir: Path
    interrupt_after_upload: bool = False
    proc: subprocess.Popen | None = None
    started: float = 0.0
    wall_s: float = 0.0
    exit_code: int | None = None
    interrupted: bool = False
    twin: dict = field(default_factory=dict)
    after: dict[str, float] = field(default_factory=dict)  #: every parameter once mavcal had exited

    @property
    def bundle(self) -> Path:
        return self.workdir / "session"

    @property
    def fc(self) -> str:
        return f"tcp:127.0.0.1:{5760 + 10 * self.instance}"

    def start(self, sitl: Path) -> None:
        """Start the twin and SITL (the supervisor outlives this process's children), then mavcal."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        link = self.workdir / "rig.link"
        cmd = [sys.executable, str(sitl / "twin.py"), "start", "-w", "-I", str(self.instance)]
        cmd += ["--speedup", str(SPEEDUP), "--truth-parm", str(self.pair.sensor), "--serial-link", str(link)]
        cmd += ["--rundir", str(self.workdir / "sitl")]
        if self.pair.rig is not None:
            cmd += ["--rig-truth", str(self.pair.rig)]
        self.twin = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=60).stdout)
        config = self.workdir / "rig.toml"
        config.write_text(RIG_TOML.format(port=link))
        cmd = mavcal_command() + ["calibrate", "--fc", self.fc, "--rig-config", str(config)]
        cmd += ["--field-intensity", str(FIELD_INTENSITY), "--out", str(self.bundle), "--json"]
        self.started = time.monotonic()
        out, err = (open(self.workdir / n, "w") for n in ("stdout.json", "stderr.txt"))
        self.proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=os.environ.copy())
        if self.interrupt_after_upload:  # its own thread: the wave's loop blocks reading another run's parameters
            threading.Thread(target=self._interrupt_after_upload, daemon=True).start()

    def _interrupt_after_upload(self) -> None:
        """SIGINT (as Ctrl-C) once mavcal has uploaded and begun its after phase."""
        while self.proc.poll() is None:
            if _uploaded(self.bundle):
                self.proc.send_signal(signal.SIGINT)
                self.interrupted = True
                return
            time.sleep(0.2)

    def poll(self) -> bool:
        """True once mavcal has exited."""
        if self.exit_code is not None:
            return True
        code = self.proc.poll()
        if code is None:
            return False
        self.exit_code, self.wall_s = code, time.monotonic() - self.started
        try:
            self.after = read_parameters(self.fc)
        except Exception as exc:  # noqa: BLE001 - reported by the test that needs them
            self.after = {"error": str(exc)}
        summary = {"pair": self.pair.name, "sensor": str(self.pair.sensor), "rig": str(self.pair.rig or "")}
        summary |= {"instance": self.instance, "exit_code": code, "wall_s": self.wall_s}
        summary["interrupted"] = self.interrupted
        (self.workdir / "run.json").write_text(json.dumps(summary, indent=1))
        return True

    def stop(self, sitl: Path) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        cmd = [sys.executable, str(sitl / "twin.py"), "stop", "-I", str(self.instance)]
        subprocess.run(cmd + ["--rundir", str(self.workdir / "sitl")], capture_output=True, timeout=60)

    def json(self, name: str) -> dict:
        path = self.bundle / name
        return json.loads(path.read_text()) if path.exists() else {}


def read_parameters(fc: str) -> dict[str, float]:
    """Every parameter the vehicle holds now, through mavcal's bridge: the list, and by name those ArduPilot
    leaves out of it (CUST_ROTn_* while CUST_ROT_ENABLE=0), as the backup holds them."""
    from mavcal.mavlink_bridge import connect
    from mavcal.params.upload import read_all

    with connect(fc, timeout=30.0) as vehicle:
        return read_all(vehicle)


def load_run(workdir: Path) -> Run:
    """A finished run back from its folder (run.json and the session bundle)."""
    d = json.loads((workdir / "run.json").read_text())
    pair = TruthPair(d["pair"], Path(d["sensor"]), Path(d["rig"]) if d["rig"] else None)
    run = Run(pair, d["instance"], workdir, interrupted=d["interrupted"])
    run.exit_code, run.wall_s = d["exit_code"], d["wall_s"]
    return run


def _uploaded(bundle: Path) -> bool:
    """The upload is done and the after phase has begun (its tlog exists): a Ctrl-C now must restore."""
    return (bundle / "verify_after.tlog").exists()


def run_all(sitl: Path, runs: list[Run], at_once: int = 2, timeout: float = 1200.0) -> list[Run]:
    """Run them ``at_once`` at a time (their SITL instances are independent; a 2-core machine holds two
    at speed-up 2) and wait for all of them."""
    for k in range(0, len(runs), at_once):
        wave = runs[k : k + at_once]
        try:
            for run in wave:
                run.start(sitl)
            deadline = time.monotonic() + timeout
            while not all(run.poll() for run in wave):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"mavcal calibrate against SITL took longer than {timeout:g} s")
                time.sleep(1.0)
        finally:
            for run in wave:
                run.stop(sitl)
    return runs


# -- the truth and the fit ------------------------------------------------------------------------------
def read_parm(path: Path) -> dict[str, float]:
    values = {}
    for line in path.read_text().splitlines():
        parts = line.split("#", 1)[0].split()
        if len(parts) == 2:
            values[parts[0]] = float(parts[1])
    return values


def sensor_truth(parm: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(K, b) per sensor ("acc0", "gyro0", "mag0") in SI from the SIM_ parameters (module docstring)."""
    p = {"SIM_MAG1_DIA_X": 1.0, "SIM_MAG1_DIA_Y": 1.0, "SIM_MAG1_DIA_Z": 1.0, **read_parm(parm)}

    def vec(prefix: str, default: float = 0.0) -> np.ndarray:
        return np.array([p.get(f"{prefix}{a}", default) for a in "XYZ"])

    k_acc = np.diag(vec("SIM_ACC1_SCAL_", 1.0))
    k_gyro = np.diag(1.0 / (1.0 + vec("SIM_GYR1_SCALE_") / 100.0))
    dia, odi = vec("SIM_MAG1_DIA_", 1.0), vec("SIM_MAG1_ODI_")
    m_sim = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    ofs = vec("SIM_MAG1_OFS_", 0.0) if "SIM_MAG1_OFS_X" in p else np.array([5.0, 13.0, -18.0])
    return {
        "acc0": (k_acc, -k_acc @ vec("SIM_ACC1_BIAS_")),
        "gyro0": (k_gyro, -k_gyro @ vec("SIM_GYR1_BIAS_")),
        "mag0": (m_sim, m_sim @ ofs * 1e-3),
    }


def plate_rotation(k_fit: np.ndarray, k_true: np.ndarray) -> np.ndarray:
    """The rotation of the FC on the plate as the accelerometer's fit shows it: the orthogonal factor of
    K_fit K_true^-1 (polar decomposition)."""
    u, _, vt = np.linalg.svd(k_fit @ np.linalg.inv(k_true))
    return u @ vt


def fit_sigmas(calibration: dict, truth: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per sensor, |fit - truth| / sigma for the 9 K and 3 b entries, the fit taken back through the FC's
    rotation on the plate (one rotation, from acc0, for all three sensors)."""
    sensors = calibration.get("sensors", {})
    k_acc = np.asarray(sensors["acc0"]["K"])
    rot = plate_rotation(k_acc, truth["acc0"][0])
    out = {}
    for name, (k_true, b_true) in truth.items():
        s = sensors[name]
        k = rot.T @ np.asarray(s["K"])
        b = rot.T @ np.asarray(s["b"])
        est = np.concatenate([k.ravel(), b])
        sigma = np.concatenate([np.asarray(s["sigma_K"]).ravel(), np.asarray(s["sigma_b"])])
        out[name] = np.abs(est - np.concatenate([k_true.ravel(), b_true])) / sigma
    return out


def plate_rotation_deg(calibration: dict, truth: dict) -> float:
    rot = plate_rotation(np.asarray(calibration["sensors"]["acc0"]["K"]), truth["acc0"][0])
    return float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0))))
