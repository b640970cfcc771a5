"""On the virtual bench, through real ports: the chains in code reproduce the streams, neutralising
and inverting give the same raw data, and the upload is refused, verified or restored as it must be."""

from __future__ import annotations

import os
import signal
import threading
import time
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavcal.cli import main
from mavcal.conventions.frames import G0
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import ParamError, UserAbort
from mavcal.mavlink_bridge import ParamClient, connect
from mavcal.params import files
from mavcal.params.autopilot import autopilot
from mavcal.params.neutral import raw_from_reported, stream_chain
from mavcal.params.projection import project
from mavcal.params.upload import neutralise, read_all, restore, upload
from mavcal.sim.truth import Imu, Truth
from tests.params.bench import RATES, SPEEDUP, TRUTH, settled_means, tolerance, write_truth
from tests.simbench import run_bench
from tests.vehicle_params import changed_parameters

pytestmark = pytest.mark.timeout(90)

#: Calibration values with every term of each chain visible (live parameters only: no reboot).
CALIBRATED = {
    "ardupilot": {
        "AHRS_ORIENTATION": 2,  # yaw 90: board rotation shared by the IMUs and the internal compass
        "INS_ACCOFFS_X": 0.3, "INS_ACCOFFS_Y": -0.2, "INS_ACCOFFS_Z": 0.5,
        "INS_ACCSCAL_X": 1.05, "INS_ACCSCAL_Y": 0.97, "INS_ACCSCAL_Z": 1.1,
        "INS_ACC2OFFS_X": -0.4, "INS_ACC2SCAL_Y": 1.08,
        "INS_GYROFFS_X": 0.01, "INS_GYROFFS_Z": -0.02, "INS_GYR2OFFS_Y": 0.03,
        "COMPASS_OFS_X": 80.0, "COMPASS_OFS_Y": -50.0, "COMPASS_OFS_Z": 120.0,  # mGauss, added
        "COMPASS_DIA_X": 1.1, "COMPASS_DIA_Y": 0.9, "COMPASS_ODI_X": 0.05, "COMPASS_ODI_Z": -0.04,
        "COMPASS_SCALE": 1.2, "COMPASS_ORIENT": 4,  # compass 0 is external: its own rotation
        "COMPASS_OFS2_X": -60.0, "COMPASS_DIA2_Z": 1.15, "COMPASS_ODI2_Y": 0.03,
    },
    "px4": {
        "CAL_MAG0_ROT": 4,  # an int32 early on: restored bytewise in the link-cut test
        "SENS_BOARD_X_OFF": 4.0, "SENS_BOARD_Y_OFF": -3.0, "SENS_BOARD_Z_OFF": 30.0,
        "CAL_ACC0_XOFF": 0.3, "CAL_ACC0_YOFF": -0.2, "CAL_ACC0_ZOFF": 0.5,
        "CAL_ACC0_XSCALE": 1.05, "CAL_ACC0_YSCALE": 0.97, "CAL_ACC0_ZSCALE": 1.1,
        "CAL_ACC1_XOFF": -0.4, "CAL_ACC1_YSCALE": 1.08,
        "CAL_GYRO0_XOFF": 0.01, "CAL_GYRO0_ZOFF": -0.02, "CAL_GYRO1_YOFF": 0.03,
        "CAL_MAG0_XOFF": 0.08, "CAL_MAG0_XSCALE": 1.1, "CAL_MAG0_XODIAG": 0.05,
    },
}  # fmt: skip


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def sim(request, tmp_path_factory):
    """One bench per flavour for the module; every test connects its own vehicle and reads the state afresh."""
    with run_bench(truth=write_truth(tmp_path_factory.mktemp("truth")), speedup=SPEEDUP, flavour=request.param) as b:
        yield request.param, b


@pytest.fixture
def bench(sim):
    flavour, b = sim
    vehicle = connect(b.fc, timeout=10)
    try:
        yield flavour, b, vehicle
    finally:
        vehicle.close()


def _neutralised(vehicle, folder) -> dict[str, float]:
    """Neutralise, and return every parameter as it is now (without a second full read of the list)."""
    report = neutralise(vehicle, folder)
    return files.read(report.backup).values | {n: after for n, (_, after) in report.changed.items()}


def _ekf_biased(flavour: str, sensor: str, source: str) -> bool:
    """PX4's HIGHRES_IMU gyro has the estimator's bias subtracted (as on the real firmware): no chain holds it."""
    return flavour == "px4" and sensor == "gyro" and source == "HIGHRES_IMU"


def _chain(flavour, params, sensor, instance, source):
    """The stream's chain. The bench's HIGHRES_IMU carries PX4's calibrated mag with no EKF bias at rest,
    so there the firmware chain applies directly (stream_chain refuses PX4 HIGHRES_IMU on real vehicles)."""
    if flavour == "px4" and source == "HIGHRES_IMU":
        return autopilot("px4").chain(params, sensor, instance)
    return stream_chain(flavour, params, sensor, instance, source)


def test_chains_reproduce_the_streams_and_inverting_equals_neutralising(bench, tmp_path):
    flavour, _, vehicle = bench
    with vehicle.record(RATES) as rec:
        current = _neutralised(vehicle, tmp_path)
        raw = settled_means(rec)
        report = upload(vehicle, CALIBRATED[flavour], tmp_path, current=current)
        assert not report.rebooted and report.changed
        params = current | vehicle.params.get_many(list(CALIBRATED[flavour]))
        reported = settled_means(rec)
    moved = 0
    for (sensor, i, source), y in reported.items():
        if _ekf_biased(flavour, sensor, source):
            continue
        tol = tolerance(sensor, source)
        chain = _chain(flavour, params, sensor, i, source)
        # the firmware's formula in code, applied to the neutral stream, gives the calibrated stream
        assert np.abs(chain.apply(raw[(sensor, i, source)]) - y).max() < tol, (sensor, i, source)
        # and the other way: inverting the calibrated stream without touching the vehicle gives raw data
        if not (flavour == "px4" and source == "HIGHRES_IMU"):
            back = raw_from_reported(flavour, params, sensor, i, y, source)
            assert np.abs(back - raw[(sensor, i, source)]).max() < tol, (sensor, i, source)
        moved += np.abs(y - raw[(sensor, i, source)]).max() > 20 * tol
    assert moved >= 4  # the calibration changed most streams by far more than the tolerance


def test_out_of_range_value_is_refused_before_anything_is_sent(bench, tmp_path):
    flavour, _, vehicle = bench
    before = vehicle.params.fetch_all()
    names = list(before)
    bad = {
        "ardupilot": {"INS_ACCOFFS_X": 0.2, "INS_ACCSCAL_X": 1.25},
        "px4": {"CAL_ACC0_XOFF": 0.2, "CAL_ACC0_XSCALE": 3.5},
    }
    with pytest.raises(ParamError, match=r"(INS_ACCSCAL_X=1\.25|CAL_ACC0_XSCALE=3\.5) is outside"):
        upload(vehicle, bad[flavour], tmp_path, current=before)
    assert vehicle.params.get_many(names) == before
    assert not (tmp_path / "params").exists()  # refused before even the backup


def test_upload_with_the_link_cut_halfway_restores_the_backup(bench, tmp_path):
    flavour, b, vehicle = bench
    _neutralised(vehicle, tmp_path / "first")  # so that every calibrated value is a change
    # the bridge's own client with short retries, so a dead link is noticed in about a second
    vehicle.params = ParamClient(
        vehicle.link, vehicle.target, lambda: vehicle.identity.param_encoding, attempts=2, timeout=0.5
    )
    before = vehicle.params.fetch_all()
    values = CALIBRATED[flavour]

    def cut_after_the_fifth(name: str, value: float) -> None:
        if list(values).index(name) == 4:
            os.kill(b.process.pid, signal.SIGSTOP)  # the vehicle stops answering mid-upload...
            threading.Timer(2.5, os.kill, (b.process.pid, signal.SIGCONT)).start()  # ...and comes back later

    with pytest.raises(ParamError) as err:
        upload(vehicle, values, tmp_path, on_progress=cut_after_the_fifth, current=before)
    message = str(err.value)
    failed_at = list(values)[5]
    assert f"upload failed at {failed_at}" in message and "restored 6 parameters from" in message
    after = vehicle.params.get_many(list(values))
    assert after == {n: before[n] for n in values}
    (backup,) = (tmp_path / "params").glob("backup-*.params")
    assert files.read(backup).values == {n: files.canonical(v, vehicle.params.types[n]) for n, v in before.items()}


def test_a_link_that_never_comes_back_says_how_to_restore_by_hand(sim, tmp_path):
    flavour, b = sim
    with connect(b.fc, timeout=10) as vehicle:
        neutralise(vehicle, tmp_path / "first")
        vehicle.params = ParamClient(
            vehicle.link, vehicle.target, lambda: vehicle.identity.param_encoding, attempts=1, timeout=0.3
        )
        values = CALIBRATED[flavour]

        def stop(name: str, value: float) -> None:
            if name == list(values)[1]:
                os.kill(b.process.pid, signal.SIGSTOP)  # and it stays stopped until the upload gave up

        try:
            with pytest.raises(ParamError) as err:
                upload(vehicle, values, tmp_path, on_progress=stop, restore_timeout=1.0)
        finally:
            os.kill(b.process.pid, signal.SIGCONT)
    message = str(err.value)
    assert f"upload failed at {list(values)[2]}" in message and "restoring failed too" in message
    assert "mavcal params restore" in message and str(tmp_path / "params" / "backup-") in message


def test_ctrl_c_during_the_upload_restores_and_aborts(bench, tmp_path):
    flavour, _, vehicle = bench
    current = _neutralised(vehicle, tmp_path / "first")
    values = CALIBRATED[flavour]

    def interrupt(name: str, value: float) -> None:
        if name == list(values)[2]:
            raise KeyboardInterrupt

    with pytest.raises(UserAbort, match="interrupted by the user; restored 3 parameters"):
        upload(vehicle, values, tmp_path, on_progress=interrupt, current=current)
    first = list(values)[:3]
    assert vehicle.params.get_many(first) == {n: current[n] for n in first}


class _CtrlCWhileRestoring(ParamClient):
    """The bridge's own client; once armed, the next value it sets (the restore's first) comes with a real Ctrl-C."""

    armed = False

    def set(self, name: str, value: float) -> float:
        if self.armed:
            self.armed = False
            os.kill(os.getpid(), signal.SIGINT)
        return super().set(name, value)


def test_a_second_ctrl_c_while_the_backup_goes_back_waits_until_it_is_back(bench, tmp_path):
    flavour, _, vehicle = bench
    current = _neutralised(vehicle, tmp_path / "first")
    params = _CtrlCWhileRestoring(vehicle.link, vehicle.target, lambda: vehicle.identity.param_encoding)
    vehicle.params = params
    values = CALIBRATED[flavour]

    def interrupt(name: str, value: float) -> None:
        if name == list(values)[2]:
            params.armed = True
            raise KeyboardInterrupt

    try:
        with pytest.raises(UserAbort, match="interrupted by the user; restored 3 parameters"):
            upload(vehicle, values, tmp_path, on_progress=interrupt, current=current)
    except KeyboardInterrupt:
        pytest.fail("the second Ctrl-C cut the restore off: the vehicle was left half put back")
    assert not params.armed  # the second Ctrl-C did come
    first = list(values)[:3]
    assert vehicle.params.get_many(first) == {n: current[n] for n in first}


def test_neutralising_reboots_when_a_neutral_value_needs_it(bench, tmp_path):
    flavour, _, vehicle = bench
    name = {"ardupilot": "INS_TCAL1_ENABLE", "px4": "SENS_BOARD_ROT"}[flavour]
    vehicle.params.set(name, 1 if flavour == "ardupilot" else 2)
    report = neutralise(vehicle, tmp_path)
    assert report.rebooted and report.changed[name][1] == 0
    assert vehicle.params.get(name) == 0


def test_cli_uploads_a_session_and_restores_its_backup_by_hand(sim, tmp_path, capsys):
    flavour, b = sim
    with connect(b.fc, timeout=10) as vehicle:
        neutralise(vehicle, tmp_path / "first")  # so that the upload changes every value
    session = tmp_path / "session"
    values = CALIBRATED[flavour]
    (session / "params").mkdir(parents=True)
    files.write(session / "params" / autopilot(flavour).param_files[0], values)
    assert main(["upload", str(session), "--fc", b.fc]) == 0
    assert f"changed {len(values)} parameters" in capsys.readouterr().out
    (backup,) = (session / "params").glob("backup-*.params")
    assert main(["params", "restore", str(backup), "--fc", b.fc]) == 0
    restored = capsys.readouterr().out
    saved = files.read(backup).values
    with connect(b.fc, timeout=10) as vehicle:
        assert files.diff(saved, vehicle.params.get_many(list(saved))) == []
    assert f"restored {len(values)} parameters" in restored
    assert main(["params", "restore", str(tmp_path / "missing.params"), "--fc", b.fc]) == 2  # InputError, no traceback
    assert main(["params", "export", str(tmp_path / "all.params"), "--fc", b.fc]) == 0
    exported = files.read(tmp_path / "all.params")
    assert (
        files.diff(saved, exported.values) == []
        and exported.types["INS_ACC_ID" if flavour == "ardupilot" else "CAL_ACC0_ID"] == 6
    )


def _truth_fit() -> dict[tuple[str, int], Affine3]:
    """The perfect fit of the bench's truth: K = M^-1, b = -M^-1 o for every sensor."""
    truth = tomllib.loads(TRUTH)

    def inverse(m, o) -> Affine3:
        return Affine3(np.asarray(m, float), np.asarray(o, float)).inverse()

    fit = {}
    for i, imu in enumerate(truth["imu"]):
        fit[("acc", i)] = inverse(imu["accel_M"], imu["accel_o"])
        fit[("gyro", i)] = inverse(np.eye(3), imu["gyro_o"])
    for i, compass in enumerate(truth["compass"]):
        fit[("mag", i)] = inverse(compass["M"], compass["o"])
    return fit


def test_projected_fit_uploads_and_the_vehicle_outputs_what_the_projection_predicts(bench, tmp_path):
    flavour, _, vehicle = bench
    fit = _truth_fit()
    with vehicle.record(RATES) as rec:
        current = _neutralised(vehicle, tmp_path)
        raw = settled_means(rec)
        projection = project(flavour, fit, current)
        report = upload(vehicle, projection.values, tmp_path, current=current)
        reported = settled_means(rec)
    assert report.rebooted == bool(projection.reboot) == (flavour == "ardupilot")  # CUST_ROT1 needs a reboot
    losses = {(loss.sensor, loss.instance): loss for loss in projection.losses}
    assert "cross-axis" in losses[("acc", 0)].message  # the truth's accel 0 has cross-axis terms
    for (sensor, i, source), y in reported.items():
        if _ekf_biased(flavour, sensor, source):
            continue
        x = raw[(sensor, i, source)]
        if flavour == "px4" and sensor == "mag" and source != "HIGHRES_IMU":
            predicted = x  # PX4's SCALED_IMU mag stays raw
        else:
            predicted = projection.held[(sensor, i)].apply(x)
        assert np.abs(y - predicted).max() < tolerance(sensor, source), (sensor, i, source)
        if sensor == "acc":  # what remains wrong is within the predicted worst case over all orientations
            true = fit[(sensor, i)].apply(x)
            angle = np.degrees(np.arccos(np.clip(y @ true / np.linalg.norm(y) / np.linalg.norm(true), -1, 1)))
            assert angle <= losses[(sensor, i)].worst_deg + np.degrees(tolerance(sensor, source) / 9.8)
        if sensor == "gyro":  # offsets are held exactly: at rest the gyro reads zero
            assert np.abs(y).max() < tolerance(sensor, source)


#: the FC sits crooked on the plate: y_raw = MOUNT @ f_B (R_SB of roll 2, pitch -1.5, yaw 1 deg, 3-2-1)
MOUNT = Rotation.from_euler("ZYX", [1.0, -1.5, 2.0], degrees=True).inv().as_matrix()
CUSTOM = [f"CUST_ROT{k}_{a}" for k in (1, 2) for a in ("ROLL", "PITCH", "YAW")]


def _level_accel(rec, n: int = 8, skip: int = 4, timeout: float = 15.0) -> np.ndarray:
    """The mean of n HIGHRES_IMU accel samples after ``skip`` more arrived from now on (counted in FC samples)."""
    start = len(rec.series("acc", 0, "HIGHRES_IMU"))
    deadline = time.monotonic() + timeout
    while len(series := rec.series("acc", 0, "HIGHRES_IMU")) < start + skip + n:
        assert time.monotonic() < deadline, "HIGHRES_IMU stopped"
        time.sleep(0.02)
    return series.xyz[start + skip : start + skip + n].mean(axis=0)


@pytest.fixture(scope="module")
def crooked(tmp_path_factory):
    """An ArduPilot whose one IMU sits 2.7 deg crooked on the level plate, and the fit that undoes it."""
    truth = Truth.ideal()
    truth.imu = [Imu(accel_M=MOUNT.tolist(), gyro_M=MOUNT.tolist())]
    truth.fc.boot_delay, truth.fc.reboot_time, truth.fc.compass_start, truth.fc.sensors_start = 0.5, 2.0, 0.0, 0.0
    folder = tmp_path_factory.mktemp("crooked")
    (folder / "truth.toml").write_text(truth.dumps())
    fit = {(s, 0): Affine3(MOUNT.T, np.zeros(3)) for s in ("acc", "gyro")}
    with run_bench(truth=folder / "truth.toml", speedup=SPEEDUP, flavour="ardupilot") as b:
        yield b, fit


def test_a_crooked_board_is_held_by_a_custom_rotation_and_restored_unlisted_again(crooked, tmp_path):
    """ArduPilot lists CUST_ROT1_* only while CUST_ROT_ENABLE=1, so a backup of the list alone offers no custom
    rotation and a crooked FC stays crooked; read by name, they are backed up, used, and put back."""
    b, fit = crooked
    level = np.array([0.0, 0.0, -G0])
    with connect(b.fc, timeout=10) as vehicle, vehicle.record({"HIGHRES_IMU": 50}) as rec:
        current = read_all(vehicle)
        assert not set(CUSTOM) & set(vehicle.params.fetch_all()) and set(CUSTOM) <= set(current)
        crooked_reading = _level_accel(rec)
        assert np.degrees(np.arccos(-crooked_reading[2] / np.linalg.norm(crooked_reading))) > 2.0
        projection = project("ardupilot", fit, current)
        assert projection.values["AHRS_ORIENTATION"] == 101 and projection.values["CUST_ROT_ENABLE"] == 1
        assert max(loss.worst_deg for loss in projection.losses) < 1e-3
        values = projection.values | {"INS_GYR_CAL": 0.0}  # as the session: keep the gyro offsets over the reboot
        report = upload(vehicle, values, tmp_path, current=current)
        assert report.rebooted
        assert set(CUSTOM) <= set(vehicle.params.fetch_all())  # listed now
        assert _level_accel(rec) == pytest.approx(level, abs=2e-3)  # held: level reads level (0.01 deg)
        # what a failed verify_after does: the backup goes back, and the custom rotations are unlisted again
        restore(vehicle, files.read(report.backup).values)
        assert not set(CUSTOM) & set(vehicle.params.fetch_all())
        assert vehicle.params.get_many(["AHRS_ORIENTATION", "CUST_ROT_ENABLE", *CUSTOM]) == {
            n: current[n] for n in ["AHRS_ORIENTATION", "CUST_ROT_ENABLE", *CUSTOM]
        }
        assert _level_accel(rec) == pytest.approx(crooked_reading, abs=1e-5)


def test_an_upload_interrupted_after_enabling_the_custom_rotation_leaves_the_vehicle_as_it_was(crooked, tmp_path):
    b, fit = crooked
    with connect(b.fc, timeout=10) as vehicle:
        current = read_all(vehicle)
        projection = project("ardupilot", fit, current)
        names = list(projection.values)
        assert names.index("CUST_ROT_ENABLE") < names.index("AHRS_ORIENTATION")

        def interrupt(name: str, value: float) -> None:
            if name == "AHRS_ORIENTATION":  # CUST_ROT_ENABLE=1 and the angles are on the vehicle now
                raise KeyboardInterrupt

        with pytest.raises(UserAbort, match="interrupted by the user; restored"):
            upload(vehicle, projection.values, tmp_path, on_progress=interrupt, current=current)
        assert not set(CUSTOM) & set(vehicle.params.fetch_all())
        now = read_all(vehicle)
        assert now.keys() == current.keys() and not changed_parameters(current, now)
