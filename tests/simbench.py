"""The tests start the virtual bench exactly as the demo does: `mavcal sim` as a separate process on free
ports, known only by its command line and the lines it prints (see mavcal.service.simproc)."""

from pathlib import Path

from mavcal.service.simproc import Bench, free_udp_port, run_bench

__all__ = ["Bench", "bias_walk_sigma", "default_truth", "free_udp_port", "run_bench"]


def default_truth(seed: int) -> str:
    """The bench's default truth for ``seed`` as `mavcal sim --write-default-truth` writes it (TOML text)."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "mavcal", "sim", "--write-default-truth", "--seed", str(seed)]
    return subprocess.run(command, check=True, capture_output=True, text=True).stdout


def bias_walk_sigma(imu: dict, bundle: Path) -> dict[str, float]:
    """How far the bench IMU's biases may have wandered from the truth file's (their value at boot) by the end of
    the calibration phase: a random walk of ``accel_bias_walk`` / ``gyro_bias_walk`` per sqrt(s) over the FC's
    time since boot (from calibration.tlog). A fit of the phase lands within its own sigma of the walked bias."""
    from mavcal.mavlink_bridge import replay

    rep = replay(Path(bundle) / "calibration.tlog")
    elapsed = float(max(rep.series(sensor, 0).t_fc[-1] for sensor in ("acc", "gyro")))
    return {
        "acc0": float(imu.get("accel_bias_walk", 0.0)) * elapsed**0.5,
        "gyro0": float(imu.get("gyro_bias_walk", 0.0)) * elapsed**0.5,
    }
