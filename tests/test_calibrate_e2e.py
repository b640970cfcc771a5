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
        [
            sys.executable,
            "-m",
            "mavcal",
            "demo",
            "--truth",
            str(truth),
            "--speedup",
            "5",
            "--out",
            str(out),
            "--json",
            "--field-intensity",
            str(tomllib.loads(truth.read_text())["earth"]["field_intensity"]),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return out, tomllib.loads(truth.read_text()), proc.returncode


def test_demo_passes_with_a_complete_bundle(demo):
    out, _, code = demo
    result = json.loads((out / "result.json").read_text())
    assert code == result["exit_code"]
    assert code == 0, result["error"]
    assert result["verification"]["passed"]
    for name in ("manifest.json", "verify_before.tlog", "calibration.tlog", "rig_calibration.npz"):
        assert (out / name).exists(), name
    assert list((out / "params").glob("backup-*.params"))


def _truth_of(truth: dict, sensor: str, instance: int) -> Affine3:
    if sensor == "mag":
        c = truth["compass"][instance]
        return Affine3(np.array(c["M"]), np.array(c["o"]))
    imu = truth["imu"][instance]
    key = "accel" if sensor == "acc" else "gyro"
    return Affine3(np.array(imu[f"{key}_M"]), np.array(imu[f"{key}_o"]))


@pytest.mark.parametrize("sensor", ["acc", "gyro", "mag"])
def test_primary_sensor_fits_within_three_sigma_of_the_truth(demo, sensor):
    out, truth, code = demo
    if code == 5:
        pytest.fail(f"fit failed: {json.loads((out / 'result.json').read_text())['error']}")
    fit = json.loads((out / "calibration.json").read_text())["sensors"][f"{sensor}0"]
    expected = _truth_of(truth, sensor, 0).inverse()  # a perfect fit inverts the forward model
    k_err = (np.array(fit["K"]) - expected.A) / np.array(fit["sigma_K"])
    b_err = (np.array(fit["b"]) - expected.c) / np.array(fit["sigma_b"])
    assert np.max(np.abs(k_err)) < 3 and np.max(np.abs(b_err)) < 3, (k_err.round(1), b_err.round(1))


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
