"""On the virtual bench, through real ports: the chains in code reproduce the streams, neutralising
and inverting give the same raw data, and the upload is refused, verified or restored as it must be."""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from mavcal.errors import ParamError
from mavcal.mavlink_bridge import ParamClient, connect
from mavcal.params import files
from mavcal.params.firmware import firmware
from mavcal.params.neutral import raw_from_reported, stream_chain
from mavcal.params.upload import neutralise, restore, upload
from tests.params.bench import RATES, SPEEDUP, settled_means, tolerance, write_truth
from tests.simbench import run_bench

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
        "SENS_BOARD_X_OFF": 4.0, "SENS_BOARD_Y_OFF": -3.0, "SENS_BOARD_Z_OFF": 30.0,
        "CAL_ACC0_XOFF": 0.3, "CAL_ACC0_YOFF": -0.2, "CAL_ACC0_ZOFF": 0.5,
        "CAL_ACC0_XSCALE": 1.05, "CAL_ACC0_YSCALE": 0.97, "CAL_ACC0_ZSCALE": 1.1,
        "CAL_ACC1_XOFF": -0.4, "CAL_ACC1_YSCALE": 1.08,
        "CAL_GYRO0_XOFF": 0.01, "CAL_GYRO0_ZOFF": -0.02, "CAL_GYRO1_YOFF": 0.03,
        "CAL_MAG0_XOFF": 0.08, "CAL_MAG0_XSCALE": 1.1, "CAL_MAG0_XODIAG": 0.05, "CAL_MAG0_ROT": 4,
    },
}  # fmt: skip


@pytest.fixture(params=["ardupilot", "px4"])
def bench(request, tmp_path):
    with run_bench(truth=write_truth(tmp_path), speedup=SPEEDUP, flavour=request.param) as b:
        vehicle = connect(b.fc, timeout=10)
        try:
            yield request.param, b, vehicle
        finally:
            vehicle.close()


def _chain(flavour, params, sensor, instance, source):
    """The stream's chain. The bench's HIGHRES_IMU carries PX4's calibrated mag with no EKF bias at rest,
    so there the firmware chain applies directly (stream_chain refuses PX4 HIGHRES_IMU on real vehicles)."""
    if flavour == "px4" and source == "HIGHRES_IMU":
        return firmware("px4").chain(params, sensor, instance)
    return stream_chain(flavour, params, sensor, instance, source)


def test_chains_reproduce_the_streams_and_inverting_equals_neutralising(bench, tmp_path):
    flavour, _, vehicle = bench
    with vehicle.record(RATES) as rec:
        neutral = neutralise(vehicle, tmp_path)
        raw = settled_means(rec)
        current = files.read(neutral.backup).values | {n: after for n, (_, after) in neutral.changed.items()}
        report = upload(vehicle, CALIBRATED[flavour], tmp_path, current=current)
        assert not report.rebooted and report.changed
        params = current | vehicle.params.get_many(list(CALIBRATED[flavour]))
        reported = settled_means(rec)
    moved = 0
    for (sensor, i, source), y in reported.items():
        tol = tolerance(sensor, source)
        chain = _chain(flavour, params, sensor, i, source)
        # the firmware's formula in code, applied to the neutral stream, gives the calibrated stream
        assert np.abs(chain.apply(raw[(sensor, i, source)]) - y).max() < tol, (sensor, i, source)
        # and the other way: inverting the calibrated stream without touching the vehicle gives raw data
        if not (flavour == "px4" and source == "HIGHRES_IMU"):
            back = raw_from_reported(flavour, params, sensor, i, y, source)
            assert np.abs(back - raw[(sensor, i, source)]).max() < tol, (sensor, i, source)
        moved += np.abs(y - raw[(sensor, i, source)]).max() > 20 * tol
    assert moved >= 5  # the calibration changed most streams by far more than the tolerance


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


def test_restore_by_hand_puts_the_backup_back(bench, tmp_path):
    flavour, _, vehicle = bench
    report = upload(vehicle, CALIBRATED[flavour], tmp_path)
    assert report.post_steps if flavour == "ardupilot" else not report.post_steps
    restored = restore(vehicle, report.backup)
    assert sorted(restored) == sorted(report.changed)
    saved = files.read(report.backup).values
    assert files.diff(saved, vehicle.params.get_many(list(saved))) == []
