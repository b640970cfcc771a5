"""`mavcal calibrate --fc ...` with no rig option, as a new user types it: the rig is found on the serial
ports (the bench's pty, reachable where the user pointed $MAVCAL_RIG_PORTS) and the run goes through."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from mavcal.service.simproc import run_bench


def test_calibrate_with_no_rig_option_finds_the_benchs_rig_and_runs_through(tmp_path):
    ports = tmp_path / "ports"
    ports.mkdir()
    out = tmp_path / "session"
    env = {**os.environ, "MAVCAL_RIG_PORTS": str(ports / "*")}
    with run_bench(workdir=tmp_path, serial_link=ports / "rig", speedup=5.0, seed=3) as bench:
        proc = subprocess.run(
            [sys.executable, "-m", "mavcal", "calibrate", "--fc", bench.fc, "--out", str(out), "--json"],
            capture_output=True,
            text=True,
            timeout=600,
            env=env,
        )
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.splitlines()[0] == f"rig: found on {ports / 'rig'} at 57600 baud (three XL330, IDs 1-3)"
    result = json.loads(proc.stdout)
    assert proc.returncode == result["exit_code"] == 0, result["error"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["rig_config"]["bus"] == {"port": str(ports / "rig"), "baud": 57600}
