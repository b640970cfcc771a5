"""`mavcal calibrate`, the console command, against real ArduCopter SITL behind the rig twin (../shared/sitl):
example_truth.parm on an ideal rig and two sensor truths of our own on two rig truths of our own (the FC
1.5-3 deg crooked on the plate, joint zeros 0.2-0.4 deg off, 0.08-0.15 deg of backlash), plus one run
interrupted (SIGINT) after its upload. They run two at a time, one SITL instance each (-I 1..4, speed-up 2):
about twice the wall time of one run. ArduCopter as mavcal configures it cannot hold a crooked mount (no
custom rotation while CUST_ROT_ENABLE is 0): those runs pass saying what remains (issue 13's verdict);
the fit and mavcal's own EKF must be right for every truth. Numbers: bench/sitl_ardupilot.py."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.params import files
from tests.sitl.twin_run import Run, TruthPair, changed_parameters, fit_sigmas, pairs, run_all, sensor_truth

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(2400)]

NAMES = ["example", "sensor_a+rig_a", "sensor_b+rig_b"]


@pytest.fixture(scope="module")
def runs(ardupilot_sitl, tmp_path_factory) -> dict[str, Run]:
    tmp = tmp_path_factory.mktemp("sitl")
    todo = [Run(pair, i + 1, tmp / f"run{i + 1}") for i, pair in enumerate(pairs(ardupilot_sitl))]
    interrupted = TruthPair("interrupted", ardupilot_sitl / "example_truth.parm")
    todo.append(Run(interrupted, 4, tmp / "run4", interrupt_after_upload=True))
    return {run.pair.name: run for run in run_all(ardupilot_sitl, todo)}


def backup(run: Run) -> dict[str, float]:
    return files.read(next((run.bundle / "params").glob("backup-*.params"))).values


def holdable(run: Run) -> bool:
    """Whether the projection says the autopilot can hold the fit: every sensor's loss under a degree.
    (A mount rotation is not: ArduPilot lists CUST_ROTn_* only once CUST_ROT_ENABLE=1 and it rebooted, so
    a vehicle with it off offers no custom rotation, and the 16 fixed ones are 45 deg apart.)"""
    losses = run.json("calibration.json")["projection"]["losses"]
    return max((loss["worst_deg"] for loss in losses), default=0.0) < 1.0


@pytest.mark.parametrize("name", NAMES)
def test_calibrate_passes_and_says_what_arducopter_cannot_hold(runs, name):
    """The verdict of issue 13: a good calibration passes and its upload stays, also where the firmware cannot
    hold all of it (a crooked mount: no custom rotation while CUST_ROT_ENABLE is 0); then the verdict says
    what remains, and the autopilot is still better than before."""
    run = runs[name]
    stderr = (run.workdir / "stderr.txt").read_text()
    assert "Traceback" not in stderr, stderr[-3000:]
    assert run.exit_code == 0, stderr[-2000:]
    result, verdict = run.json("result.json"), run.json("verification.json")["verdict"]
    assert verdict["outcome"] == "kept" and not result["restored"] and not verdict["mismatches"]
    assert verdict["autopilot_after_rms_deg"] < verdict["autopilot_before_rms_deg"]
    if not holdable(run):
        assert any("misalignment" in sentence for sentence in verdict["remains"]), verdict["remains"]


@pytest.mark.parametrize("name", NAMES)
def test_the_full_fit_ekf_holds_on_every_maneuver(runs, name):
    verification = runs[name].json("verification.json")
    full_fit = [row["ekf_full_fit"] for row in verification["maneuvers"]]
    assert len(full_fit) == 18
    worst = max(full_fit, key=lambda m: m["max_deg"])
    assert max(m["rms_deg"] for m in full_fit) <= 0.2, worst
    assert worst["max_deg"] <= 0.5, worst


@pytest.mark.parametrize("name", NAMES)
def test_every_fitted_entry_is_within_three_sigma_of_the_sim_truth(runs, name):
    run = runs[name]
    z = fit_sigmas(run.json("calibration.json"), sensor_truth(run.pair.sensor))
    for sensor, values in z.items():
        assert np.all(values <= 3.0), f"{sensor}: |fit - truth| / sigma = {np.round(values, 2)}"


@pytest.mark.parametrize("name", NAMES)
def test_the_autopilot_was_judged_converged_after_a_reboot(runs, name):
    run = runs[name]
    convergence = run.json("convergence.json")
    assert set(convergence) == {"verify_before", "verify_after"}
    for wait in convergence.values():
        assert wait["converged"] and 0 < wait["waited_s"] <= wait["limit_s"]
        assert wait["ekf_flags"] & 1  # EKF_STATUS_REPORT: attitude good
    assert run.json("calibration.json")["upload"]["rebooted"]
    assert run.json("manifest.json")["identity"]["imus"]  # identified once the IMUs had registered


def test_an_interrupted_run_leaves_no_parameter_changed(runs):
    run = runs["interrupted"]
    assert run.interrupted and run.exit_code == 130
    assert run.json("calibration.json")["upload"]["changed"]  # it had changed the vehicle
    assert changed_parameters(backup(run), run.after) == {}


def test_a_passing_run_keeps_the_upload(runs):
    run = runs["example"]
    uploaded = run.json("calibration.json")["upload"]["changed"]
    kept = {n: run.after[n] for n in uploaded}
    assert kept == pytest.approx({n: v[1] for n, v in uploaded.items()}, rel=1e-6, abs=1e-6)
