"""The results store on SQLite and on a real PostgreSQL: sessions, FCs, history, drift, batch state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavcal.errors import InputError
from mavcal.fleet.store import DONE, FAILED, PENDING, RUNNING, Store

UID = 2**64 - 3  # a uint64 uid beyond a signed BIGINT


def result(b_acc, sigma_b=0.01, ok=True, uid=UID, verified=True) -> dict:
    """A session result as SessionResult.to_dict() gives it (numpy inside, as the session may leave it)."""
    return {
        "ok": ok,
        "exit_code": 0 if ok else 5,
        "error": None if ok else "fit quality: acc residuals too large",
        "bundle": "/tmp/bundle",
        "identity": {"autopilot": "ardupilot", "uid": uid, "firmware_version": "4.6.2", "board": "CubeOrange"},
        "calibration": {
            "sensors": {
                "acc0": {
                    "K": np.eye(3) * 1.01,
                    "b": np.asarray(b_acc),
                    "sigma_K": np.full((3, 3), 0.001),
                    "sigma_b": np.full(3, sigma_b),
                    "residual_rms": 0.003,
                },
                "gyro0": {"K": np.eye(3), "b": [0.001, 0.0, -0.002], "sigma_K": None, "sigma_b": None},
            },
            "projection": {"lost": {"acc0": "off-diagonal K"}},
        },
        "params": {"INS_ACCOFFS_X": float(b_acc[0]), "INS_ACCSCAL_X": 1.01},
        "backup": {"INS_ACCOFFS_X": 0.0, "INS_ACCSCAL_X": 1.0},
        "verification": {"passed": verified, "maneuvers": [{"name": "roll+15", "before": {"rms_deg": 3.0}}]},
    }


def test_a_session_round_trips(store):
    sid = store.open_session(vehicle="quad-01", rig="rig-a", batch="b1", plan="fast")
    assert store.session(sid)["finished_at"] is None
    store.finish_session(sid, result([0.1, -0.2, 0.3]))
    s = store.session(sid)
    assert s["ok"] is True and s["uid"] == UID and s["vehicle"] == "quad-01" and s["batch"] == "b1"
    acc = s["calibration"]["sensors"]["acc0"]
    assert acc["K"] == (np.eye(3) * 1.01).tolist()
    assert acc["b"] == [0.1, -0.2, 0.3] and acc["sigma_b"] == [0.01] * 3 and acc["residual_rms"] == 0.003
    assert s["calibration"]["projection"] == {"lost": {"acc0": "off-diagonal K"}}
    assert s["params"] == {"INS_ACCOFFS_X": 0.1, "INS_ACCSCAL_X": 1.01}
    assert s["backup"] == {"INS_ACCOFFS_X": 0.0, "INS_ACCSCAL_X": 1.0}
    assert s["verification"]["passed"] is True and s["verification"]["maneuvers"][0]["name"] == "roll+15"
    fc = store.fc(UID)
    assert fc["autopilot"] == "ardupilot" and fc["board"] == "CubeOrange" and fc["name"] == "quad-01"
    assert [f["uid"] for f in store.fcs()] == [UID]


def test_a_session_that_failed_before_identifying_the_fc_has_no_fc(store):
    sid = store.open_session(vehicle="quad-09")
    store.finish_session(sid, {"ok": False, "exit_code": 3, "error": "no heartbeat", "identity": {}})
    s = store.session(sid)
    assert s["uid"] is None and s["exit_code"] == 3 and s["error"] == "no heartbeat"
    assert store.fcs() == []


def test_history_and_drift_of_an_fc_calibrated_twice(store):
    first = store.open_session(vehicle="quad-01")
    store.finish_session(first, result([0.10, 0.0, 0.0]))
    failed = store.open_session(vehicle="quad-01")
    store.finish_session(failed, result([9.0, 9.0, 9.0], ok=False))
    second = store.open_session(vehicle="quad-01")
    store.finish_session(second, result([0.15, 0.005, 0.0]))

    history = store.history(UID)
    assert [h["id"] for h in history] == [first, failed, second]
    assert [h["ok"] for h in history] == [True, False, True]

    drift = {(d.sensor, d.element): d for d in store.drift(UID)}  # the failed session is not a calibration
    assert len(drift) == 2 * 12
    bx = drift[("acc0", "b[0]")]
    assert (bx.from_session, bx.to_session) == (first, second)
    assert bx.delta == pytest.approx(0.05) and bx.sigma == pytest.approx(math.hypot(0.01, 0.01))
    assert bx.z == pytest.approx(0.05 / math.hypot(0.01, 0.01)) and bx.exceeds  # 3.5 sigma
    by = drift[("acc0", "b[1]")]
    assert by.delta == pytest.approx(0.005) and not by.exceeds  # 0.35 sigma
    assert drift[("acc0", "K[1][1]")].delta == 0.0 and not drift[("acc0", "K[1][1]")].exceeds
    gz = drift[("gyro0", "b[2]")]
    assert gz.delta == 0.0 and math.isnan(gz.sigma) and not gz.exceeds  # no sigma recorded: never flagged
    assert not any(d.exceeds for d in store.drift(UID, k=4.0))


def test_batch_state(store):
    store.set_entry("b1", "quad-01", PENDING)
    store.set_entry("b1", "quad-02", PENDING)
    sid = store.open_session(vehicle="quad-01", batch="b1")
    store.set_entry("b1", "quad-01", RUNNING, rig="rig-a", session_id=sid)
    store.set_entry("b1", "quad-01", DONE)
    store.set_entry("b1", "quad-02", FAILED, rig="rig-b")
    entries = store.batch_entries("b1")
    assert list(entries) == ["quad-01", "quad-02"]
    assert entries["quad-01"]["status"] == DONE and entries["quad-01"]["session_id"] == sid
    assert entries["quad-01"]["rig"] == "rig-a" and entries["quad-02"]["status"] == FAILED
    assert store.batches() == ["b1"] and store.batch_entries("other") == {}


def test_an_abandoned_session_is_closed_once(store):
    sid = store.open_session(vehicle="quad-01")
    store.abandon_session(sid, "interrupted")
    store.abandon_session(sid, "again")
    s = store.session(sid)
    assert s["ok"] is False and s["exit_code"] == 130 and s["error"] == "interrupted"


def test_two_stores_share_one_database(store):
    other = Store(store.url)
    sid = other.open_session(vehicle="quad-07")
    other.finish_session(sid, result([0.0, 0.0, 0.0]))
    other.close()
    assert store.session(sid)["vehicle"] == "quad-07"


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("not a url", "not a valid SQLAlchemy URL"),
        ("nosuchdb://x/y", "not a valid SQLAlchemy URL"),
        ("sqlite:////nonexistent-dir/x/store.db", "cannot open the store"),
        ("postgresql+psycopg://u:secret@127.0.0.1:1/db", "cannot open the store"),
    ],
)
def test_a_bad_store_url_is_an_input_error(url, why):
    with pytest.raises(InputError, match=why) as info:
        Store(url)
    assert "secret" not in str(info.value)


def test_verification_without_a_passed_flag_reads_the_exit_code(store):
    """The session reports maneuvers and summaries and raises VerificationError (exit 6) on a failed check."""
    summary = {"after_worst": {"rms_deg": 0.7, "max_deg": 1.7}, "maneuvers": [{"name": "roll+15"}]}
    good, bad = store.open_session(), store.open_session()
    store.finish_session(good, {"ok": True, "exit_code": 0, "identity": {"uid": 9}, "verification": summary})
    store.finish_session(bad, {"ok": False, "exit_code": 6, "identity": {"uid": 9}, "verification": summary})
    assert store.session(good)["verification"] == {"passed": True, **summary}
    assert store.session(bad)["verification_passed"] is False
