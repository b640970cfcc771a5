"""report.html from a damaged bundle: what can be read is shown, the rest left out, never a traceback (the
bundle's own numbers are checked against the page by tests/test_calibrate_e2e.py and tests/test_pages_browser.py)."""

from __future__ import annotations

import json

from mavcal.service.report import build_report


def test_a_bundle_with_wrong_types_everywhere_still_gives_a_page(tmp_path):
    manifest = {"identity": {"autopilot": "ardupilot", "uid": "x"}, "backup": 7}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    calibration = {
        "format_version": 2,
        "autopilot": "ardupilot",
        "warnings": [1, "a warning"],
        "sensors": {"acc0": {"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "b": [0.5, 0, 0], "residual_rms": "x"}},
        "projection": {"values": "x", "losses": [1, {"message": 2}, {"sensor": "acc", "instance": 0, "message": "m"}]},
        "upload": {"changed": {"A": "x", "B": [1, 2, 3]}, "rebooted": "yes"},
        "rig": {"estimated_deg": {"pitch_zero": "x", "roll_axis": 0.25}, "chi2_red": "x"},
        "noise": {"acc": "x"},
        "outcome": {"exit_code": "x", "error": 5, "phase": []},
    }
    (tmp_path / "calibration.json").write_text(json.dumps(calibration))
    verdict = {"thresholds_deg": "x", "remains": 3, "outcome": 5}
    maneuvers = [{"name": "roll", "ekf_full_fit": {"rms_deg": 1.0, "max_deg": 2.0}}]
    (tmp_path / "verification.json").write_text(json.dumps({"verdict": verdict, "maneuvers": maneuvers}))
    page = build_report(tmp_path).read_text()
    assert "<h2>The run ended without a verdict.</h2>" in page  # a verdict this mavcal cannot read
    assert "+0.5000" in page and "not known (no parameter backup)" in page and "<td>n/a</td>" in page
    assert "<td>roll axis</td><td>+0.250</td>" in page and "pitch zero" not in page
    assert "<p>No parameters.</p>" in page and '<li class="warn">a warning</li>' in page
    assert "roll, mavcal full fit: 1.000" in page  # the one readable maneuver, in the overview chart
    assert "Each maneuver" not in page  # no plot data: no empty section
