"""`mavcal demo` end to end against the virtual bench (started by the command itself), checked against
the bench's truth file (tests may read it; the client never does)."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from mavcal.conventions.sensor_model import Affine3


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> tuple[Path, dict, int]:
    tmp = tmp_path_factory.mktemp("demo")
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
    proc = subprocess.run(
        [sys.executable, "-m", "mavcal", "demo", "--truth", str(truth), "--speedup", "5", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return out, tomllib.loads(truth.read_text()), proc.returncode


def test_demo_ends_with_a_verdict_and_a_complete_bundle(demo):
    out, _, code = demo
    result = json.loads((out / "result.json").read_text())
    assert code == result["exit_code"]
    assert code in (0, 5, 6), result["error"]  # success, fit quality or verification: never a crash
    for name in ("manifest.json", "verify_before.tlog", "calibration.tlog", "rig_calibration.npz"):
        assert (out / name).exists(), name
    assert list((out / "params").glob("backup-*.params"))


def test_accelerometer_fit_against_the_truth(demo):
    out, truth, code = demo
    if code == 5:
        pytest.fail(f"fit failed: {json.loads((out / 'result.json').read_text())['error']}")
    cal = json.loads((out / "calibration.json").read_text())
    imu = truth["imu"][0]
    expected = Affine3(np.array(imu["accel_M"]), np.array(imu["accel_o"])).inverse()
    fit = cal["sensors"]["acc0"]
    # measured: 0.5 % on K and 5 mm/s² on b with the bench's unmodelled rig errors (see the issue note)
    assert np.max(np.abs(np.array(fit["K"]) - expected.A)) < 0.01
    assert np.max(np.abs(np.array(fit["b"]) - expected.c)) < 0.02


def test_refit_reproduces_calibration_json(demo):
    out, _, code = demo
    if code == 5:
        pytest.fail("no calibration to refit")
    before = json.loads((out / "calibration.json").read_text())["sensors"]
    subprocess.run([sys.executable, "-m", "mavcal", "fit", str(out)], check=True, capture_output=True, timeout=300)
    after = json.loads((out / "calibration.json").read_text())["sensors"]
    for name, fit in before.items():
        np.testing.assert_allclose(after[name]["K"], fit["K"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(after[name]["b"], fit["b"], rtol=0, atol=1e-12)


class _Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.images: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.images.append(dict(attrs).get("src", ""))


def test_report_is_html_with_embedded_plots(demo):
    out, _, code = demo
    if code == 5:
        pytest.fail("no calibration to report")
    page = (out / "report.html").read_text()
    parser = _Tags()
    parser.feed(page)
    assert page.startswith("<!DOCTYPE html>") and "html" in parser.tags and "table" in parser.tags
    assert all(src.startswith("data:image/png;base64,") for src in parser.images)
