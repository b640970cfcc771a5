"""`mavcal calibrate` SIGKILLed during its upload (nothing of it can clean up): the bundle's journal says so, the
next command on the bundle warns and names the restore command, and that command puts the vehicle back."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

from mavcal.mavlink_bridge import connect
from mavcal.params import files
from mavcal.service import journal
from tests.simbench import default_truth, run_bench
from tests.vehicle_params import changed_parameters


def mavcal(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavcal", *args], capture_output=True, text=True, timeout=timeout)


def test_a_run_killed_mid_upload_is_found_by_the_next_command_and_restored(tmp_path):
    truth = tmp_path / "truth.toml"
    truth.write_text(default_truth(3))
    out = tmp_path / "session"
    with run_bench(truth=truth, speedup=5) as bench:
        cmd = [sys.executable, "-m", "mavcal", "calibrate", "--fc", bench.fc, "--rig", bench.serial]
        proc = subprocess.Popen(cmd + ["--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            while proc.poll() is None and journal.read(out).get("state") not in (journal.CHANGING, journal.CHANGED):
                time.sleep(0.02)
            killed_in = journal.read(out).get("state")
            proc.send_signal(signal.SIGKILL)
        finally:
            output = proc.communicate(timeout=30)[0].decode(errors="replace")
        assert proc.returncode == -signal.SIGKILL, output
        assert killed_in in (journal.CHANGING, journal.CHANGED)

        refit = mavcal("fit", str(out))
        assert refit.returncode == 0, refit.stderr
        warning = " ".join(refit.stderr.split())
        assert "mavcal: warning:" in warning and "Put the backup back with: mavcal params restore" in warning
        backup_path = json.loads(journal.path_of(out).read_text())["backup"]

        put_back = mavcal("params", "restore", backup_path, "--fc", bench.fc)
        assert put_back.returncode == 0, put_back.stdout + put_back.stderr
        assert journal.read(out)["state"] == journal.RESTORED
        assert "warning" not in mavcal("report", str(out)).stderr

        backup = files.read(backup_path).values
        with connect(bench.fc, timeout=60) as vehicle:
            vehicle.wait_started(("INS_ACC_ID", "INS_GYR_ID"), timeout=30.0)
            now = vehicle.params.get_many(sorted(backup))
    assert not changed_parameters(backup, now)
