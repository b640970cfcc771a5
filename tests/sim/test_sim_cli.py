"""`mavcal sim` as a program: the default truth, bad truth files, a clean exit on SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
from simbench import free_udp_port, run_bench

from mavcal.cli import main
from mavcal.errors import InputError
from mavcal.sim.truth import Truth
from sim.fc_client import mavutil


def sim(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "mavcal", "sim", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_write_default_truth_prints_a_truth_that_loads_back_and_seeds_differ():
    out = sim("--write-default-truth")
    assert out.returncode == 0
    truth = Truth.from_dict(tomllib.loads(out.stdout))
    assert sim("--write-default-truth", "--seed", "7").stdout == Truth.default(7).dumps()
    assert truth.to_dict() == Truth.default().to_dict()
    assert len(truth.imu) == 2 and len(truth.compass) == 2 and truth.rig
    other = Truth.default(7)
    assert other.imu[0].accel_o != truth.imu[0].accel_o and other.fc.uid != truth.fc.uid


def test_default_truth_stays_inside_the_mpu6050_datasheet_ranges():
    for seed in range(20):
        for imu in Truth.default(seed).imu:
            assert max(abs(v) for v in imu.accel_o) <= 0.050 * 9.80665
            assert max(abs(v) for v in imu.gyro_o) <= 20 * 3.14159265 / 180


@pytest.mark.parametrize(
    ("text", "complaint"),
    [
        ("[[imu]]\naccel_M = [[1, 0], [0, 1]]\n", "imu.accel_M"),
        ("[link]\nloss = 1.5\n", "link.loss"),
        ("[fc]\nfirmware = 'four'\n", "fc.firmware"),
        ("[earth]\ngravity = 9.8\ncolour = 'red'\n", "colour"),
        ("[rig.roll]\nid = 'x'\n", "rig"),
        ("this is = not toml = at all\n", "TOML"),
    ],
)
def test_bad_truth_file_is_a_clear_input_error(tmp_path, capsys, text, complaint):
    path = tmp_path / "truth.toml"
    path.write_text(text)
    assert main(["sim", "--truth", str(path)]) == InputError.exit_code
    err = capsys.readouterr().err
    assert complaint in err and len(err.strip().splitlines()) == 1


def test_missing_truth_file_and_bad_endpoint_are_input_errors(tmp_path, capsys):
    assert main(["sim", "--truth", str(tmp_path / "nope.toml")]) == 2
    assert main(["sim", "--mavlink", "tcp:127.0.0.1:5760"]) == 2
    assert "--mavlink" in capsys.readouterr().err


def test_the_program_exits_2_with_one_line_and_no_traceback(tmp_path):
    path = tmp_path / "truth.toml"
    path.write_text("[link]\nloss = -1\n")
    out = sim("--truth", str(path))
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "link.loss" in out.stderr and "Traceback" not in out.stderr


def test_udpin_endpoint_answers_the_peer_it_heard_and_sigterm_stops_cleanly():
    port = free_udp_port()
    with run_bench(speedup=5, extra=["--mavlink", f"udpin:127.0.0.1:{port}"]) as bench:
        assert bench.mavlink == f"udpin:127.0.0.1:{port}"
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        deadline = time.monotonic() + 20
        heartbeat = None
        while heartbeat is None and time.monotonic() < deadline:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS heartbeat: now the sim knows where we are
            heartbeat = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert heartbeat is not None and heartbeat.get_srcSystem() == 1
        bench.process.send_signal(signal.SIGTERM)
        assert bench.process.wait(timeout=10) == 0


def test_the_truth_log_has_the_bias_walk_as_drawn_once_per_simulated_second(tmp_path):
    """Benchmarks score a fit against the bias in force, not the one at boot: the bench writes its walk."""
    log = tmp_path / "walk.jsonl"
    truth = Truth.ideal()
    truth.imu[0].gyro_bias_walk = 1e-3  # rad/s/sqrt(s): about 1e-3 rad/s per simulated second and axis
    truth.fc.truth_log = str(log)
    path = tmp_path / "truth.toml"
    path.write_text(truth.dumps())
    with run_bench(truth=path, speedup=5):
        deadline = time.monotonic() + 30
        while (not log.exists() or len(log.read_text().splitlines()) < 6) and time.monotonic() < deadline:
            time.sleep(0.1)  # waiting for the bench to get there, not deciding what it measured
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(lines) >= 6
    t, host = np.array([line["t"] for line in lines]), np.array([line["host"] for line in lines])
    assert np.allclose(np.diff(t), 1.0, atol=0.05) and np.all(np.diff(host) > 0)  # at the end of a sample batch
    gyro = np.array([line["imu"][0]["gyro"] for line in lines])
    accel = np.array([line["imu"][0]["accel"] for line in lines])
    assert np.all(accel == 0.0)  # no accel walk in this truth
    steps = np.diff(gyro, axis=0)
    assert np.all(np.abs(steps) < 6e-3) and np.count_nonzero(steps) == steps.size
