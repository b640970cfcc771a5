"""`mavcal calibrate` on a vehicle that signs (MAVLink 2 signing, a key set on the bench's FC): without the key a
clear link error that says why, with the vehicle and the rig as they were; with `--signing-key-file` the whole
calibration runs signed and the key is written nowhere in the session."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mavcal.mavlink_bridge import connect
from mavcal.params import files
from mavcal.service.options import CalibrateOptions
from mavcal.service.session import _recorded_options
from tests.simbench import default_truth, run_bench

KEY = "5e" * 32  #: 64 hex digits: the key itself (not a passphrase)


@pytest.fixture
def signed_truth(tmp_path):
    default = default_truth(3)
    assert 'signing_key = ""' in default
    truth = tmp_path / "truth.toml"
    truth.write_text(default.replace('signing_key = ""', f'signing_key = "{KEY}"'))
    return truth


def calibrate(bench, out, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mavcal", "calibrate", "--fc", bench.fc, "--rig", bench.serial]
        + ["--out", str(out), "--quiet", *extra],
        capture_output=True,
        text=True,
        timeout=900,
    )


def one_line(proc: subprocess.CompletedProcess) -> str:
    """What the command printed, its lines joined (the console wraps long messages)."""
    return " ".join((proc.stdout + proc.stderr).split())


def test_a_signing_vehicle_without_the_key_is_a_clear_link_error(signed_truth, tmp_path):
    with run_bench(truth=signed_truth, speedup=5) as bench:
        with connect(bench.fc, timeout=30, signing_key=bytes.fromhex(KEY)) as vehicle:
            vehicle.wait_started(("INS_ACC_ID", "INS_GYR_ID"), timeout=30.0)  # the ids are 0 until then
            before = vehicle.params.fetch_all()
        proc = calibrate(bench, tmp_path / "session")
        assert proc.returncode == 3, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr
        assert "signs its messages and ours are unsigned: give --signing-key" in one_line(proc)
        with connect(bench.fc, timeout=30, signing_key=bytes.fromhex(KEY)) as vehicle:
            assert vehicle.params.fetch_all() == before


def test_calibrate_runs_signed_with_the_key_file(signed_truth, tmp_path):
    key_file = tmp_path / "fc.key"
    key_file.write_text(KEY + "\n")
    out = tmp_path / "session"
    with run_bench(truth=signed_truth, speedup=5) as bench:
        proc = calibrate(bench, out, "--signing-key-file", str(key_file))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        uploaded = json.loads((out / "calibration.json").read_text())["projection"]["values"]
        with connect(bench.fc, timeout=30, signing_key=key_file) as vehicle:
            held = vehicle.params.get_many(sorted(uploaded))
    assert {n: files.format_value(v) for n, v in held.items()} == {
        n: files.format_value(v) for n, v in uploaded.items()
    }
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["options"]["signing_key_file"] == str(key_file)
    for path in out.rglob("*"):
        if path.is_file() and path.suffix in (".json", ".params", ".html", ".txt", ".log"):
            assert KEY not in path.read_text(errors="replace"), path


def test_the_key_as_text_is_recorded_only_as_given():
    """A passphrase on the command line never reaches manifest.json: only that one was given."""
    opts = CalibrateOptions(fc="udp:14550", signing_key="correct horse")
    assert _recorded_options(opts)["signing_key"] == "(given)"
    assert _recorded_options(CalibrateOptions(fc="udp:14550"))["signing_key"] is None
