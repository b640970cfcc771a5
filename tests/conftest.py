"""Every test runs as on a fresh station: no station rig config, no virtual ports listed for the rig scan
(a developer's own ~/.config/mavcal/rig.toml must not change what a test sees)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mavcal.mavlink_bridge import connect
from tests.simbench import run_bench

# A shell without job control (`pytest &` in a script) starts its background jobs with SIGINT ignored, and an
# ignored signal stays ignored in every child: the mavcal processes the tests interrupt would never see their
# Ctrl-C (a CI rehearsal started that way: ArduPilot SITL's interrupted run exited 0 with the upload kept).
# A handler, unlike SIG_IGN, is reset to the default in every child.
signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True)
def fresh_station(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MAVCAL_RIG_CONFIG", str(tmp_path_factory.mktemp("station") / "rig.toml"))
    monkeypatch.setenv("MAVCAL_RIG_PORTS", "")


FLAVOURS = ("ardupilot", "px4")
#: the bench's clock speed-up (lower it on a loaded machine: the servo bus falls behind first)
SPEEDUP = float(os.environ.get("MAVCAL_TEST_SPEEDUP", "5"))


@pytest.fixture(scope="session", params=FLAVOURS)
def demo(request, tmp_path_factory) -> tuple[Path, dict, int, dict[str, float]]:
    """What `mavcal demo --flavour F` does (the bench as its own process, then `mavcal calibrate` on it), with
    the bench kept running afterwards to read back what stays on the vehicle: (bundle, truth, exit code, the
    vehicle's parameters). Session-scoped: the e2e tests and the browser test share one run per flavour."""
    flavour = request.param
    tmp = tmp_path_factory.mktemp(f"demo-{flavour}")
    truth = tmp / "truth.toml"
    truth.write_text(
        subprocess.run(
            [sys.executable, "-m", "mavcal", "sim", "--write-default-truth", "--seed", "7"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
    )
    out = tmp / "session"
    field = str(tomllib.loads(truth.read_text())["earth"]["field_intensity"])
    with run_bench(truth=truth, speedup=min(SPEEDUP, 5), flavour=flavour) as bench:
        proc = subprocess.run(
            [sys.executable, "-m", "mavcal", "calibrate", "--fc", bench.fc, "--rig", bench.serial]
            + ["--out", str(out), "--json", "--field-intensity", field],
            capture_output=True,
            text=True,
            timeout=900,
        )
        with connect(bench.fc, timeout=30) as vehicle:
            held = vehicle.params.fetch_all()
    assert "Traceback" not in proc.stderr, proc.stderr
    return out, tomllib.loads(truth.read_text()), proc.returncode, held
