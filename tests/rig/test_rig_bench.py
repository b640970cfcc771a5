"""The rig client against the bench's rig emulator, through its pty and the real Dynamixel protocol."""

from __future__ import annotations

import json
import signal
import time

import dynamixel_sdk as dxl
import numpy as np
import pytest
from conftest import rig_port

from mavcal.cli import main
from mavcal.errors import HardwareError, RigError, UserAbort
from mavcal.rig import plans as pl
from mavcal.rig.config import AXES, JointConfig, RigConfig
from mavcal.rig.config import load as load_config
from mavcal.rig.config import save as save_config
from mavcal.rig.driver import ADDR_GOAL_POSITION, ADDR_TORQUE_ENABLE, ServoBus
from mavcal.rig.kinematics import RAD_PER_STEP
from mavcal.rig.runner import Rig

D = np.deg2rad
pytestmark = pytest.mark.timeout(60)


def _register(bus: ServoBus, addr: int, size: int) -> list[int]:
    """Read one control-table item of all three servos with the SDK itself (roll, pitch, yaw order)."""
    read = {1: bus._ph.read1ByteTxRx, 4: bus._ph.read4ByteTxRx}[size]
    values = []
    for dxl_id in bus.ids:
        value, result, _err = read(bus._port, dxl_id, addr)
        assert result == dxl.COMM_SUCCESS
        values.append(value)
    return values


def _torque(port: str) -> list[int]:
    bus = ServoBus(port, 57600, {a: RigConfig().joints[a].id for a in AXES})
    bus.open()
    try:
        return _register(bus, ADDR_TORQUE_ENABLE, 1)
    finally:
        bus.close()


def test_ping_model_and_present(ideal_rig):
    with Rig(RigConfig(port=ideal_rig)) as rig:
        assert _register(rig.bus, ADDR_TORQUE_ENABLE, 1) == [1, 1, 1]
        reached = rig.move_to(D([20.0, -10.0, 45.0]))
        assert np.allclose(reached, D([20.0, -10.0, 45.0]), atol=4.5 * RAD_PER_STEP)
    assert _torque(ideal_rig) == [0, 0, 0]


def test_wrong_id_says_so_fast(ideal_rig):
    joints = dict(RigConfig().joints)
    joints["pitch"] = JointConfig(id=7, min_deg=-90.0, max_deg=90.0)
    t0 = time.monotonic()
    with pytest.raises(
        RigError, match=r"joint pitch: no servo with ID 7 answered.*the bus has IDs \[1, 2, 3\].*wrong ID"
    ):
        Rig(RigConfig(port=ideal_rig, joints=joints)).open()
    assert time.monotonic() - t0 < 5.0


def test_all_ids_wrong_lists_those_on_the_bus(ideal_rig):
    joints = {a: JointConfig(id=10 + j.id, min_deg=j.min_deg, max_deg=j.max_deg) for a, j in RigConfig().joints.items()}
    with pytest.raises(RigError, match=r"joint roll: no servo with ID 13 .* the bus has IDs \[1, 2, 3\]"):
        Rig(RigConfig(port=ideal_rig, joints=joints)).open()


def test_wrong_baud_says_so_fast(ideal_rig):
    t0 = time.monotonic()
    with pytest.raises(RigError, match=r"no servo answered .* at 115200 baud, but ID 3 answers at 57600 baud"):
        Rig(RigConfig(port=ideal_rig, baud=115200)).open()
    assert time.monotonic() - t0 < 8.0


def test_missing_port_is_a_rig_error(tmp_path):
    with pytest.raises(RigError, match="cannot open the servo bus"):
        Rig(RigConfig(port=str(tmp_path / "ttyNONE"))).open()


def test_plan_logged_within_encoder_error(tmp_path):
    """A realistic rig (offsets, backlash, encoder nonlinearity): the log matches the plan."""
    truth = {
        a: {
            "offset_steps": 2.5,
            "backlash_deg": 0.08,
            "encoder_nonlinearity_deg": 0.05,
            "axis_error_rad": [1e-3, -1e-3],
        }
        for a in AXES
    }
    plan = pl.Plan(
        "test",
        (
            pl.StaticPose(tuple(D([30.0, -20.0, 10.0])), 30),
            pl.Rotation("yaw", 45.0, -90.0),
            pl.Sweep((tuple(D([0.0, 0.0, 0.0])), tuple(D([40.0, 20.0, 0.0])), tuple(D([-40.0, 20.0, 20.0]))), 30.0),
            pl.StaticPose(tuple(D([0.0, 45.0, -30.0])), 30),
        ),
    )
    cfg = RigConfig(poll_rate_hz=50.0)
    progress = []
    with rig_port(tmp_path, truth, speedup=5.0) as port, Rig(cfg.with_port(port)) as rig:
        log = rig.run(plan, on_progress=progress.append)
    assert len(log) == len(log.t_host) == len(log.joints) == len(log.segment)
    assert np.all(np.diff(log.t_host) > 0)
    assert set(np.unique(log.segment)) == {-1, 0, 1, 2, 3}
    tol = cfg.settle_tolerance_steps * RAD_PER_STEP  # what "standing still at the pose" means
    for i in (0, 3):
        held = log.joints[log.segment == i]
        assert len(held) >= 2 and not log.moving[log.segment == i].any()
        assert np.all(np.abs(held - np.array(plan.segments[i].euler)) <= tol)
        span = np.ptp(log.t_servo[log.segment == i])  # no FC: 30 samples at 100 Hz on the servo clock
        assert 0.3 - 1e-9 <= span < 0.3 + 2.0  # 30 ticks of 10 ms, summed in floating point
    for i in (1, 2):  # a motion starts only once the servos stand still (a hold starts on that very sample)
        first = np.flatnonzero(log.segment == i)[0]
        assert not log.moving[first - 1]
    rot = log.segment == 1
    assert np.allclose(log.joints[rot][-1], D([30.0, -20.0, -80.0]), atol=tol)
    cruise = log.joint_rates[rot][np.abs(log.joint_rates[rot][:, 2]) > 0]
    assert np.median(cruise[:, 2]) == pytest.approx(-pl.servo_velocity(45.0) * np.pi / 180, rel=0.02)
    assert np.allclose(cruise[:, :2], 0.0)
    sweep = log.segment == 2
    moving = np.flatnonzero(log.moving[sweep])
    stops = moving[-1] - moving[0] + 1 - len(moving)
    assert len(moving) >= 5 and stops <= 1  # continuous: the legs follow each other without stopping
    assert np.allclose(log.joints[sweep][-1], D([-40.0, 20.0, 20.0]), atol=tol)
    assert progress and {"segment", "segments", "phase"} <= set(progress[-1])
    assert json.dumps(progress)  # the service streams these events as JSON
    # 50 polls per second of the servos' clock, not the host's: at speed-up 5 host pacing left 10 Hz
    assert np.median(np.diff(log.t_servo)) <= 1.5 / cfg.poll_rate_hz


def test_hold_counts_fc_samples(ideal_rig):
    calls = {"n": 0}

    def fc_samples() -> int:  # an FC that has taken one more sample each time it is asked
        calls["n"] += 1
        return calls["n"]

    with Rig(RigConfig(port=ideal_rig)) as rig:
        log = rig.run(pl.Plan("hold", (pl.StaticPose((0.0, 0.0, 0.0), 12),)), fc_samples=fc_samples)
    assert (log.segment == 0).sum() == 12  # one poll per FC sample asked


def test_plan_outside_limits_refused_before_anything_moves(ideal_rig):
    joints = dict(RigConfig().joints)
    joints["yaw"] = JointConfig(id=1, min_deg=-90.0, max_deg=90.0)
    plan = pl.Plan("wide", (pl.StaticPose(tuple(D([0.0, 0.0, 30.0])), 5), pl.Rotation("yaw", 30.0, 360.0)))
    with Rig(RigConfig(port=ideal_rig, joints=joints)) as rig:
        goals, before = _register(rig.bus, ADDR_GOAL_POSITION, 4), rig.present()
        with pytest.raises(RigError, match=r"segment 1 \(Rotation\): joint yaw would reach 390.00 deg.*limit 90.00"):
            rig.run(plan)
        assert _register(rig.bus, ADDR_GOAL_POSITION, 4) == goals
        assert np.allclose(rig.present(), before, atol=RAD_PER_STEP)


def test_overload_stops_the_plan_torque_off(tmp_path):
    truth = {"yaw": {"overload_at_s": 100.0}}  # simulated s: ~5 s into the run at speedup 20
    with rig_port(tmp_path, truth, speedup=20.0) as port:
        with pytest.raises(HardwareError, match=r"joint yaw \(ID 1\): hardware error: overload.*torque is off"):
            with Rig(RigConfig(port=port)) as rig:
                rig.run(pl.verify_plan(hold_samples=400))
        assert _torque(port) == [0, 0, 0]


def test_ctrl_c_parks_and_switches_torque_off(ideal_rig):
    def interrupt(info: dict) -> None:
        if info["segment"] == 2:
            signal.raise_signal(signal.SIGINT)  # what the terminal's Ctrl-C does

    plan = pl.Plan("p", tuple(pl.StaticPose(tuple(D([10.0 * k, 5.0 * k, 20.0 * k])), 20) for k in range(1, 5)))
    rig = Rig(RigConfig(port=ideal_rig))
    rig.open()
    kept = []
    try:
        with pytest.raises(UserAbort, match="interrupted; the rig stopped, returned to zero, torque is off"):
            rig.run(plan, on_progress=interrupt, on_abort=kept.append)
        assert np.allclose(rig.present(), 0.0, atol=4.5 * RAD_PER_STEP)
    finally:
        rig.close()
    assert _torque(ideal_rig) == [0, 0, 0]
    (log,) = kept  # what was logged until the interrupt, handed over rather than lost
    assert set(log.segment.tolist()) >= {0, 1} and 3 not in log.segment
    assert np.allclose(log.joints[log.segment == 0].mean(axis=0), D([10.0, 5.0, 20.0]), atol=4.5 * RAD_PER_STEP)


def test_second_ctrl_c_skips_parking_but_torque_goes_off(own_rig):
    hits = {"n": 0}

    def interrupt(info: dict) -> None:
        if info["segment"] == 1 or hits["n"]:
            hits["n"] += 1
            if hits["n"] in (1, 3):  # once in the plan, once more while it parks
                signal.raise_signal(signal.SIGINT)

    plan = pl.Plan(
        "p", (pl.StaticPose(tuple(D([60.0, 30.0, 90.0])), 5), pl.StaticPose(tuple(D([-60.0, -30.0, -90.0])), 5))
    )
    rig = Rig(RigConfig(port=own_rig))
    rig.open()
    with pytest.raises(UserAbort, match="return to zero skipped .interrupted again., torque is off"):
        rig.run(plan, on_progress=interrupt)
    rig.close()
    assert _torque(own_rig) == [0, 0, 0]


#: PX4's EKF2 takes the vehicle as at rest 1 s after its gyro last read above 0.05 rad/s
#: (EstimatorInterface::checkIfVehicleAtRest)
PX4_AT_REST_S, PX4_MOVING_RAD_S = 1.0, 0.05


def test_verify_plan_holds_stay_clear_of_px4s_at_rest_onset(ideal_rig):
    """Between maneuvers the plate stands still well under PX4's at-rest window (a move that began as the flag
    came on was taken as gyro bias: 2-3 deg of heading, plans.VERIFY_HOLD_SAMPLES), and the opening pose well
    over it, measured on the servos' clock from what they report. The 1 s holds before stood still 1.06-1.2 s."""
    with Rig(RigConfig(port=ideal_rig)) as rig:
        log = rig.run(pl.verify_plan())
    still = np.linalg.norm(log.joint_rates, axis=1) < PX4_MOVING_RAD_S
    runs = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]]))).reshape(-1, 2)
    held = np.array([log.t_servo[e - 1] - log.t_servo[b] for b, e in runs])
    opening = int(np.argmax(held > PX4_AT_REST_S))
    assert held[opening] > 1.5 * PX4_AT_REST_S, held
    maneuvers = held[opening + 1 : -1]  # the last still time is the plan's end
    assert len(maneuvers) == 2 * 9 * 2 - 1 and maneuvers.max() < 0.85 * PX4_AT_REST_S, held


def test_lost_bus_is_a_clear_rig_error(tmp_path):
    with rig_port(tmp_path, {}) as port:
        rig = Rig(RigConfig(port=port))
        rig.open()
    t0 = time.monotonic()
    with pytest.raises(
        RigError, match=r"(lost the servo bus|no status packet).*TORQUE MAY STILL BE ON: cut the servo power"
    ):
        rig.run(pl.verify_plan())
    assert time.monotonic() - t0 < 10.0
    rig.close()


def test_cli_rig_check_and_zero(ideal_rig, tmp_path, capsys):
    assert main(["rig", "check", "--rig", ideal_rig]) == 0
    out = capsys.readouterr().out
    assert "present: roll" in out and out.count("moved ") == 3 and "rig check passed" in out
    cfg_file = tmp_path / "rig.toml"
    save_config(RigConfig(port=ideal_rig), cfg_file)
    with Rig(load_config(cfg_file)) as rig:
        rig.move_to(D([10.0, -5.0, 30.0]))
        rig.close(park=False)  # torque off at that pose, as a user sets the plate level by hand
    assert main(["rig", "zero", "--rig-config", str(cfg_file)]) == 0
    zeros = load_config(cfg_file).zeros()
    expected = 2048 + np.rint(np.array([10.0, -5.0, 30.0]) / 360 * 4096)
    assert np.all(np.abs(zeros - expected) <= 4)
    with Rig(load_config(cfg_file)) as rig:
        assert np.allclose(rig.present(), 0.0, atol=4.5 * RAD_PER_STEP)


def test_cli_rig_check_wrong_baud_exits_4(ideal_rig, tmp_path, capsys):
    save_config(RigConfig(port=ideal_rig, baud=1_000_000), tmp_path / "rig.toml")
    assert main(["rig", "check", "--no-motion", "--rig-config", str(tmp_path / "rig.toml")]) == 4
    assert "at 1000000 baud, but ID 3 answers at 57600 baud" in capsys.readouterr().err


def test_lost_and_corrupt_status_packets_are_retried(tmp_path):
    truth = {"status_drop_probability": 0.03, "status_corrupt_probability": 0.03, "fault_seed": 7}
    plan = pl.Plan("p", (pl.StaticPose(tuple(D([20.0, 10.0, -30.0])), 50), pl.Rotation("roll", 60.0, -45.0)))
    with rig_port(tmp_path, truth) as port, Rig(RigConfig(port=port)) as rig:
        log = rig.run(plan)
    assert np.allclose(log.joints[-1], D([-25.0, 10.0, -30.0]), atol=4.5 * RAD_PER_STEP)


def test_servo_in_hardware_error_at_start_fails_open(tmp_path):
    with rig_port(tmp_path, {"pitch": {"overload_at_s": 0.0}}) as port:
        with pytest.raises(HardwareError, match=r"joint pitch \(ID 2\): hardware error: overload.*torque is off"):
            Rig(RigConfig(port=port)).open()
        assert _torque(port) == [0, 0, 0]
