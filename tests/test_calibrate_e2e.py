"""`mavcal demo` end to end against the virtual bench, for each firmware flavour (the ``demo`` fixture of
tests/conftest.py, shared with the browser test), checked against the bench's truth file (tests may read it;
the client never does) and against what the vehicle holds afterwards."""

from __future__ import annotations

import json
import subprocess
import sys
from html.parser import HTMLParser

import numpy as np
import pytest

from mavcal.conventions.sensor_model import Affine3
from mavcal.params import files
from mavcal.service import journal
from tests.simbench import bias_walk_sigma
from tests.vehicle_params import changed_parameters


def test_demo_passes_with_a_complete_bundle(demo):
    out, _, code, _ = demo
    result = json.loads((out / "result.json").read_text())
    assert code == result["exit_code"]
    assert code == 0, result["error"]
    assert result["verification"]["passed"]
    for name in ("manifest.json", "verify_before.tlog", "calibration.tlog", "rig_calibration.npz"):
        assert (out / name).exists(), name
    assert list((out / "params").glob("backup-*.params"))
    export = "px4.params" if result["identity"]["autopilot"] == "px4" else "ardupilot.param"
    assert files.read(out / "params" / export).values.keys() == result["params"].keys()


def test_the_vehicle_keeps_the_projection_and_nothing_else_changed(demo):
    out, _, code, held = demo
    assert code == 0
    assert journal.read(out)["state"] == journal.KEPT and journal.unfinished(out) is None
    calibration = json.loads((out / "calibration.json").read_text())
    backup = files.read(next((out / "params").glob("backup-*.params"))).values
    expected = {**backup, **calibration["projection"]["values"]}
    assert not changed_parameters(expected, held, calibration["autopilot"])


def _truth_of(truth: dict, sensor: str, instance: int) -> Affine3:
    if sensor == "mag":
        c = truth["compass"][instance]
        return Affine3(np.array(c["M"]), np.array(c["o"]))
    imu = truth["imu"][instance]
    key = "accel" if sensor == "acc" else "gyro"
    return Affine3(np.array(imu[f"{key}_M"]), np.array(imu[f"{key}_o"]))


@pytest.mark.parametrize("sensor", ["acc", "gyro", "mag"])
def test_primary_sensor_fits_within_three_sigma_of_the_truth(demo, sensor):
    out, truth, code, _ = demo
    if code == 5:
        pytest.fail(f"fit failed: {json.loads((out / 'result.json').read_text())['error']}")
    fit = json.loads((out / "calibration.json").read_text())["sensors"][f"{sensor}0"]
    expected = _truth_of(truth, sensor, 0).inverse()  # a perfect fit inverts the forward model
    k_err = (np.array(fit["K"]) - expected.A) / np.array(fit["sigma_K"])
    walk = bias_walk_sigma(truth["imu"][0], out).get(f"{sensor}0", 0.0)  # the bias wandered since boot
    b_err = (np.array(fit["b"]) - expected.c) / np.hypot(fit["sigma_b"], walk)
    assert np.max(np.abs(k_err)) < 3 and np.max(np.abs(b_err)) < 3, (k_err.round(1), b_err.round(1))


def test_refit_reproduces_calibration_json(demo):
    out, _, code, _ = demo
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
    """A page that needs nothing from outside, under 3 MB, with one chart per verified maneuver whose curves
    give verification.json's RMS (within 5 %, the autopilot's within 10 %: its heading is re-aligned on a still
    time found slightly differently) and residual plots whose RMS is each fit's residual_rms."""
    out, _, code, _ = demo
    if code == 5:
        pytest.fail("no calibration to report")
    page = (out / "report.html").read_text()
    parser = _Tags()
    parser.feed(page)
    assert page.startswith("<!DOCTYPE html>") and "html" in parser.tags and "table" in parser.tags
    assert all(src.startswith("data:image/png;base64,") for src in parser.images)
    assert "http" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")  # nothing to fetch
    assert len(page.encode()) < 3e6
    rows = json.loads((out / "verification.json").read_text())["maneuvers"]
    assert page.count('<figure class="maneuver">') == len(rows) >= 18
    sensors = json.loads((out / "calibration.json").read_text())["sensors"]
    with np.load(out / "plot_data.npz") as data:
        for k, row in enumerate(rows):
            for source in ("autopilot_before", "autopilot_after", "ekf_full_fit"):
                error = data[f"man_{k}_{source}"] - data[f"man_{k}_ref"]
                error = error[np.all(np.isfinite(error), axis=1)]
                if source in row and len(error):
                    rms = np.sqrt(np.mean(error**2))
                    # the autopilot's curves are drawn on the EKF's time base with their heading re-aligned on
                    # the plotted span's own opening still time: measured up to 6.4 % off (PX4, CI run 4)
                    rel = 0.05 if source == "ekf_full_fit" else 0.10
                    assert rms == pytest.approx(row[source]["rms_deg"], rel=rel), (row["name"], source)
        for name, fit in sensors.items():
            used = data[f"resid_used_{name}"] > 0
            rms = np.sqrt(np.mean(data[f"resid_{name}"][used] ** 2))
            assert rms == pytest.approx(fit["residual_rms"], rel=1e-9), name
