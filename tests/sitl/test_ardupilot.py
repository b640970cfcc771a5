"""`mavcal calibrate`, the console command, against real ArduCopter SITL behind the rig twin (../shared/sitl):
example_truth.parm on an ideal rig and two sensor truths of our own on two rig truths of our own (the FC
2.7-3.7 deg crooked on the plate, joint zeros 0.2-0.4 deg off, 0.08-0.15 deg of backlash), plus one run
interrupted (SIGINT) after its upload. They run two at a time, one SITL instance each (-I 1..4, speed-up 2):
about twice the wall time of one run. ArduCopter holds a crooked mount with a custom board rotation
(CUST_ROT1, AHRS_ORIENTATION=101; mavcal reads CUST_ROTn_* by name: the list leaves them out while
CUST_ROT_ENABLE=0), and its attitude then follows the rig to a fraction of a degree.

One thing SITL does that no hardware does (notes/issue-11.md, difference 12): its first compass, the external
one, turns its raw field with AHRS_ORIENTATION (AP_Compass_SITL rotates it by the board orientation), so after
an upload that sets a custom board rotation that compass is off by the whole mount. mavcal's mapping check
sees it (the FC's after phase differs from the prediction) on a crooked mount, and then restores; and its
full-fit EKF over that after phase is off by as much. Measured: bench/sitl_ardupilot.py."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.params import files
from mavcal.params.hold import angle_deg
from mavcal.params.rotations import euler_deg_matrix
from tests.sitl.twin_run import (
    Run,
    TruthPair,
    fit_sigmas,
    pairs,
    plate_rotation,
    run_all,
    sensor_truth,
)
from tests.vehicle_params import changed_parameters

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


def worst_loss_deg(run: Run, sensors: tuple[str, ...] = ("acc", "gyro", "mag")) -> float:
    """The projection's largest loss over these sensors: what the autopilot cannot hold of the fit (deg)."""
    losses = run.json("calibration.json")["projection"]["losses"]
    return max((loss["worst_deg"] for loss in losses if loss["sensor"] in sensors), default=0.0)


CROOKED = ["sensor_a+rig_a", "sensor_b+rig_b"]
#: SITL's compass artefact (module docstring) on a crooked mount, measured 2026-12-17: sensor_a+rig_a exit 8 on
#: roll +30 (0.45 deg RMS against 0.13 predicted), full-fit EKF 0.39/1.06 deg, 0.11/0.50 with SITL's compass
#: chain modelled (R2 R1); sensor_b+rig_b exit 0, full-fit EKF 0.25/0.59 deg
SITL_COMPASS = "SITL's first compass turns with AHRS_ORIENTATION (difference 12): the after phase's compass is off"


def uploaded(run: Run) -> dict[str, float]:
    return {n: v[1] for n, v in run.json("calibration.json")["upload"]["changed"].items()}


@pytest.mark.parametrize("name", NAMES)
def test_calibrate_passes_or_restores_and_arducopter_holds_the_mount(runs, name):
    """The mount is held (custom rotation: the accelerometers' and compasses' losses under 0.05 deg; the gyro's
    scale, which ArduPilot has no parameter for, stays the one loss: 1.2 % in sensor A, 1.1 deg per 90 deg), and
    the autopilot is better after. On a crooked mount SITL's compass artefact may end the run as a mapping
    mismatch (exit 8), and then every parameter is back as it was."""
    run = runs[name]
    stderr = (run.workdir / "stderr.txt").read_text()
    assert "Traceback" not in stderr, stderr[-3000:]
    result, verdict = run.json("result.json"), run.json("verification.json")["verdict"]
    assert worst_loss_deg(run, ("acc", "mag")) < 0.05
    assert worst_loss_deg(run) < 2.0
    assert uploaded(run)["AHRS_ORIENTATION"] == 101 and uploaded(run)["CUST_ROT_ENABLE"] == 1
    assert verdict["autopilot_after_rms_deg"] < verdict["autopilot_before_rms_deg"]
    if name in CROOKED and run.exit_code == 8:  # SITL_COMPASS
        assert verdict["outcome"] == "mapping mismatch" and result["restored"], stderr[-2000:]
        assert changed_parameters(backup(run), run.after) == {}
        return
    assert run.exit_code == 0, stderr[-2000:]
    assert verdict["outcome"] == "kept" and not result["restored"] and not verdict["mismatches"]


@pytest.mark.parametrize("name", CROOKED)
def test_a_crooked_mount_is_held_by_the_custom_rotation(runs, name):
    """The upload's CUST_ROT1 is the FC's rotation on the plate (as the fit against the SIM_ truth shows it) to
    0.1 deg, and with it on the vehicle the autopilot's own attitude is within half a degree RMS (2.3-3.2 before)."""
    run = runs[name]
    values = uploaded(run)
    board = euler_deg_matrix(*(values[f"CUST_ROT1_{a}"] for a in ("ROLL", "PITCH", "YAW")))
    truth = sensor_truth(run.pair.sensor)
    plate = plate_rotation(np.asarray(run.json("calibration.json")["sensors"]["acc0"]["K"]), truth["acc0"][0])
    assert angle_deg(board, np.eye(3)) > 2.5  # the mounts are 2.7 and 3.7 deg off
    assert angle_deg(board, plate) < 0.1
    verdict = run.json("verification.json")["verdict"]
    assert verdict["autopilot_after_rms_deg"] < 0.5 < 2.0 < verdict["autopilot_before_rms_deg"]


def _full_fit_holds(run: Run) -> None:
    full_fit = [row["ekf_full_fit"] for row in run.json("verification.json")["maneuvers"]]
    assert len(full_fit) == 18
    worst = max(full_fit, key=lambda m: m["max_deg"])
    assert max(m["rms_deg"] for m in full_fit) <= 0.2, worst
    assert worst["max_deg"] <= 0.5, worst


def test_the_full_fit_ekf_holds_on_every_maneuver(runs):
    _full_fit_holds(runs["example"])


@pytest.mark.xfail(reason=SITL_COMPASS, strict=False)
@pytest.mark.parametrize("name", CROOKED)
def test_the_full_fit_ekf_holds_on_every_maneuver_of_a_crooked_mount(runs, name):
    _full_fit_holds(runs[name])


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
