"""calibration.json and result.json as records: one JSON rule, round trips, the previous version read back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mavcal.calib.results import SensorFit
from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError
from mavcal.service.bundle import write_json
from mavcal.service.records import FORMAT_VERSION, CalibrationRecord, SensorRecord, SessionRecord


def _fit() -> SensorFit:
    rng = np.random.default_rng(4)
    cov = np.diag(rng.uniform(1e-8, 1e-6, 12))
    return SensorFit(
        "acc", 0, "referenced", np.eye(3) + 1e-3 * rng.normal(size=(3, 3)), rng.normal(size=3), cov, cov / 2,
        residual_rms=0.004, chi2_red=1.1, n_used=42, condition=3.0, rejected=(5,), warnings=("one pose dropped",),
    )  # fmt: skip


def _record() -> CalibrationRecord:
    sensor = SensorRecord.from_dict(_fit().to_dict() | {"source": "RAW_IMU"})
    return CalibrationRecord(
        autopilot="px4",
        sensors={"acc0": sensor},
        warnings=["w"],
        stream_shortfalls={"calibration": ["SCALED_IMU2 at 40 Hz"]},
        projection={"values": {"CAL_ACC0_XOFF": 0.1}, "reboot": [], "losses": [], "notes": []},
        outcome={"exit_code": 0, "error": None, "phase": "verify"},
        extras={"added_by_a_newer_writer": {"x": 1}},
    )


def test_one_json_rule_for_numpy_paths_and_non_finite_numbers():
    value = {1: (np.float32(0.5), np.int64(3), np.bool_(True)), "p": Path("/a/b"), "n": [math.nan, -math.inf]}
    assert jsonable(value) == {"1": [0.5, 3, True], "p": "/a/b", "n": [None, None]}
    assert jsonable(np.array([np.inf, 1.0])) == [None, 1.0] and jsonable(np.float64("nan")) is None
    assert json.dumps(jsonable(_record())) == json.dumps(_record().to_dict())  # records encode as their to_dict


def test_calibration_json_round_trips_through_the_file(tmp_path):
    record = _record()
    write_json(tmp_path / "calibration.json", record)
    text = json.loads((tmp_path / "calibration.json").read_text())
    assert text["format_version"] == FORMAT_VERSION and text["added_by_a_newer_writer"] == {"x": 1}
    back = CalibrationRecord.read(tmp_path / "calibration.json")
    assert back == record and back.to_dict() == text
    acc = back.sensors["acc0"]
    assert np.allclose(acc.K, _fit().K, atol=0) and acc.source == "RAW_IMU" and acc.details["n_used"] == 42
    assert np.allclose(acc.sigma_b, _fit().sigma_b, atol=0)


def test_the_previous_unversioned_calibration_json_is_read():
    previous = {  # as mavcal wrote it before format_version (session.calibration_json + projection + noise)
        "autopilot": "ardupilot",
        "sensors": {"gyro0": {"sensor": "gyro", "instance": 0, "K": np.eye(3).tolist(), "b": [0.01, 0, 0],
                              "sigma_K": None, "sigma_b": None, "source": "HIGHRES_IMU"}},
        "warnings": [],
        "stream_shortfalls": {},
        "projection": {"values": {"INS_GYROFFS_X": 0.01}},
        "noise": {"gyro0": {"white": 0.001}},
    }  # fmt: skip
    record = CalibrationRecord.from_dict(previous)
    assert record.autopilot == "ardupilot" and record.sensors["gyro0"].b == [0.01, 0, 0]
    assert record.sensors["gyro0"].details == {"sensor": "gyro", "instance": 0}
    assert record.projection == {"values": {"INS_GYROFFS_X": 0.01}} and record.upload is None
    added = {"format_version": FORMAT_VERSION, "upload": None, "outcome": None, "rig": None, "learned_by_firmware": {}}
    assert record.to_dict() == previous | added


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"format_version": FORMAT_VERSION + 1}, "format_version 3 is not one this mavcal reads"),
        ({"sensors": {"acc0": {"K": np.eye(3).tolist()}}}, "sensor acc0 has no K and b"),
        ({"sensors": []}, "sensors must be an object"),
        ([], "expected a JSON object"),
    ],
)
def test_a_calibration_json_mavcal_cannot_read_is_refused_by_name(data, message):
    with pytest.raises(InputError, match=message):
        CalibrationRecord.from_dict(data)


def test_session_record_round_trips_and_result_json_leaves_out_the_backup(tmp_path):
    record = SessionRecord(
        ok=False, exit_code=6, error="verification failed", bundle=tmp_path, identity={"uid": 7},
        calibration=_record(), params={"CAL_ACC0_XOFF": 0.1}, backup={"CAL_ACC0_XOFF": 0.0},
        verification={"passed": False}, restored=True,
    )  # fmt: skip
    assert SessionRecord.from_dict(record.to_dict()) == record
    write_json(tmp_path / "result.json", record.verdict())
    back = SessionRecord.read(tmp_path / "result.json")
    assert back.backup == {} and back.calibration == record.calibration and back.bundle == tmp_path
