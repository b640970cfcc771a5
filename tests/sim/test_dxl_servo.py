"""One XL330 in-process: control-table rules and the motion profile against the e-manual's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.sim.dxl_protocol import ErrorCode
from mavcal.sim.xl330 import (
    IN_POSITION,
    ITEMS,
    PROFILE_ONGOING,
    PROFILE_TRAPEZOIDAL,
    PROFILE_TRIANGULAR,
    XL330,
    ServoPhysics,
    plan_move,
    rpm_to_steps,
)


def u32(v: int) -> bytes:
    return v.to_bytes(4, "little", signed=True)


def reg(servo: XL330, name: str, t: float) -> int:
    item = ITEMS[name]
    error, data = servo.read(item.addr, item.size, t)
    assert error == ErrorCode.NONE
    return int.from_bytes(data, "little", signed=item.signed)


def moving_servo(pv: int, pa: int, goal: int, drive_mode: int = 0) -> XL330:
    servo = XL330(1)
    assert servo.write(10, bytes([drive_mode]), 0.0) == ErrorCode.NONE
    assert servo.write(64, b"\x01", 0.0) == ErrorCode.NONE
    assert servo.write(108, u32(pa) + u32(pv) + u32(goal), 0.0) == ErrorCode.NONE  # one write, like the SDK's
    return servo


def move_end(servo: XL330) -> float:
    return servo._motion.end


def test_velocity_based_profile_follows_the_emanual_formula():
    pv, pa, dist = 200, 50, 2000
    servo = moving_servo(pv, pa, 2048 + dist)
    t1_ms = 64 * pv / pa  # e-manual: t1 = 64 * Profile Velocity / Profile Acceleration [ms]
    v = rpm_to_steps(pv * 0.229)
    t_total = dist / v + t1_ms / 1000 * (0.229 / 214.577 * 60000 / 64)  # exact units give 64.03 ms per unit
    assert move_end(servo) == pytest.approx(t_total, rel=1e-9)
    first = servo._motion.segments[0]
    assert first.dt * 1000 == pytest.approx(t1_ms, rel=1e-3)
    assert reg(servo, "moving_status", 0.5) & (PROFILE_ONGOING | 0x30) == PROFILE_ONGOING | PROFILE_TRAPEZOIDAL
    assert reg(servo, "moving", 0.5) == 1
    # cruise at the profile velocity, in the control table's 0.229 rpm units
    assert reg(servo, "present_velocity", t_total / 2) == pv
    assert reg(servo, "present_position", t_total + 0.01) == 2048 + dist
    assert reg(servo, "moving", t_total + 0.01) == 0
    assert reg(servo, "moving_status", t_total + 0.01) & IN_POSITION


def test_short_move_is_triangular():
    servo = moving_servo(200, 10, 2100)
    assert reg(servo, "moving_status", 0.01) & 0x30 == PROFILE_TRIANGULAR
    a = rpm_to_steps(10 * 214.577) / 60
    assert move_end(servo) == pytest.approx(2 * math.sqrt(52 / a), rel=1e-9)


def test_speed_is_capped_by_the_velocity_limit():
    servo = moving_servo(0, 0, 2048 + 2000)  # PV = 0: no profile, the servo runs flat out
    v_cap = rpm_to_steps(445 * 0.229)  # Velocity Limit(44) 445 x 0.229 rpm < 103 rpm no-load speed
    assert move_end(servo) == pytest.approx(2000 / v_cap, rel=1e-9)


def test_time_based_profile_takes_the_written_times():
    servo = moving_servo(1500, 300, 2048 + 1000, drive_mode=0x04)  # PV = whole move, PA = acceleration time (ms)
    assert move_end(servo) == pytest.approx(1.5, rel=1e-9)
    assert servo._motion.segments[0].dt == pytest.approx(0.3, rel=1e-9)


def test_profile_is_a_pure_function_of_time():
    servo = moving_servo(100, 20, 3000)
    early = [reg(servo, "present_position", t) for t in (0.1, 0.2, 0.3)]
    assert reg(servo, "present_position", 0.2) == early[1]  # reading again does not disturb it
    assert early == sorted(early) and early[0] > 2048


def test_new_goal_mid_move_is_continuous_and_can_reverse():
    p = plan_move(0.0, 0.0, 500.0, -100.0, 800.0, 2000.0)  # moving up at 500 steps/s, new goal below
    assert p[0].v0 == 500.0 and p[0].a < 0  # brakes first
    for a, b in zip(p, p[1:], strict=False):
        assert b.t0 == pytest.approx(a.end)
        pa, va = a.at(a.end)
        assert (b.p0, b.v0) == pytest.approx((pa, va), abs=1e-9)
    assert p[-1].p0 == -100.0 and p[-1].v0 == 0.0


def test_eeprom_refuses_writes_while_torque_is_on():
    servo = XL330(1)
    assert servo.write(64, b"\x01", 0.0) == ErrorCode.NONE
    assert servo.write(11, b"\x04", 0.0) == ErrorCode.ACCESS
    assert servo.write(64, b"\x00", 0.0) == ErrorCode.NONE
    assert servo.write(11, b"\x04", 0.0) == ErrorCode.NONE


@pytest.mark.parametrize(
    "addr, data, error",
    [
        (116, b"\x00\x08", ErrorCode.DATA_LENGTH),  # half of Goal Position
        (132, u32(0), ErrorCode.ACCESS),  # Present Position is read-only
        (14, b"\x00", ErrorCode.ACCESS),  # nothing lives there
        (8, b"\x07", ErrorCode.DATA_RANGE),  # no baud index 7
        (11, b"\x02", ErrorCode.DATA_RANGE),  # no operating mode 2
        (116, u32(5000), ErrorCode.DATA_LIMIT),  # beyond Max Position Limit(48) in position mode
    ],
)
def test_bad_writes_get_the_servos_error(addr, data, error):
    assert XL330(1).write(addr, data, 0.0) == error


def test_extended_position_mode_turns_several_times():
    servo = XL330(1)
    assert servo.write(11, b"\x04", 0.0) == ErrorCode.NONE
    assert servo.write(64, b"\x01", 0.0) == ErrorCode.NONE
    assert servo.write(116, u32(2048 + 3 * 4096), 0.0) == ErrorCode.NONE
    assert reg(servo, "present_position", 10.0) == 2048 + 3 * 4096
    servo.write(64, b"\x00", 10.0)
    assert servo.write(11, b"\x03", 10.0) == ErrorCode.NONE  # back to one turn
    assert reg(servo, "present_position", 10.0) == 2048


def test_overload_switches_torque_off_until_reboot():
    servo = XL330(1, ServoPhysics(overload_at=0.5))
    servo.write(64, b"\x01", 0.0)
    servo.write(112, u32(50), 0.0)  # 11.45 rpm: about 780 steps/s, still on the way at 0.5 s
    servo.write(116, u32(4000), 0.0)
    assert not servo.alert and reg(servo, "torque_enable", 0.4) == 1
    stopped = reg(servo, "present_position", 0.6)
    assert servo.alert and reg(servo, "hardware_error_status", 0.6) == 0x20
    assert reg(servo, "torque_enable", 0.6) == 0
    assert reg(servo, "present_position", 5.0) == stopped < 4000  # it stopped where the fault hit
    servo.write(64, b"\x01", 1.0)
    assert reg(servo, "torque_enable", 1.0) == 0  # only REBOOT brings the torque back
    servo.reboot(1.0)
    assert not servo.alert and servo.write(64, b"\x01", 1.0) == ErrorCode.NONE


def test_backlash_makes_the_horn_lag_on_reversal():
    play = 2.0
    servo = XL330(1, ServoPhysics(backlash_steps=play))
    servo.write(64, b"\x01", 0.0)
    servo.write(112, u32(10), 0.0)  # 2.29 rpm: about 156 steps/s
    servo.write(116, u32(2148), 0.0)
    assert servo.horn(5.0) == pytest.approx((2148 - play / 2, 0.0))  # dragged up: lags by half the play
    servo.write(116, u32(2048), 5.0)
    horn, rate = servo.horn(5.005)
    assert horn == pytest.approx(2148 - play / 2) and rate == 0.0  # taking up the play, the horn stays
    horn, rate = servo.horn(5.2)
    assert rate < 0 and horn == pytest.approx(servo._shaft_of(servo._motion.at(5.2)[0])[0] + play / 2)
    assert servo.horn(10.0)[0] == pytest.approx(2048 + play / 2)


def servo_after(goals: list[tuple[float, int]], play: float) -> XL330:
    servo = XL330(1, ServoPhysics(backlash_steps=play))
    servo.write(64, b"\x01", 0.0)
    servo.write(112, u32(40), 0.0)  # 9 rpm: a 100-step move takes about 0.2 s
    for t_goal, goal in goals:
        servo.write(116, u32(goal), t_goal)
    return servo


def test_the_horn_at_a_past_time_follows_the_goals_in_force_then():
    """The FC's loop asks for a batch of past times at once; on a starved bench the bus may already have taken
    the next goals (a move out and back): the horn must still give the move, not jump to its end."""
    goals = [(0.0, 2148), (0.1, 2048), (0.7, 2400)]  # out, back before it arrived, out again
    late = servo_after(goals, play=2.0)  # asked after all three goals
    for i, (t_goal, _) in enumerate(goals):
        asked_live = servo_after(goals[: i + 1], play=2.0)  # asked as the plate goes
        end = goals[i + 1][0] if i + 1 < len(goals) else 2.0
        for t in np.arange(t_goal, end, 0.01):
            assert late.horn(t) == asked_live.horn(t)
    assert 2048 < late.horn(0.09)[0] < 2148  # on its way out, not at the 2048 it was sent back to


def test_encoder_nonlinearity_moves_the_true_shaft():
    amp, phase = 0.6, 0.3
    servo = XL330(1, ServoPhysics(nonlinearity_steps=amp, nonlinearity_phase=phase))
    servo.write(64, b"\x01", 0.0)
    servo.write(116, u32(1000), 0.0)
    shaft = servo.horn(10.0)[0]
    assert reg(servo, "present_position", 10.0) == 1000
    assert shaft + amp * math.sin(2 * math.pi * shaft / 4096 + phase) == pytest.approx(1000, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(
    p0=st.floats(-5000, 5000),
    v0=st.floats(-3000, 3000),
    target=st.floats(-5000, 5000),
    v_max=st.floats(1, 7000),
    a_max=st.one_of(st.floats(10, 1e5), st.just(math.inf)),
)
def test_planned_moves_are_continuous_bounded_and_arrive(p0, v0, target, v_max, a_max):
    segs = plan_move(0.0, p0, v0, target, v_max, a_max)
    assert segs[-1].p0 == target and segs[-1].v0 == 0.0 and segs[-1].dt == math.inf
    p, v = p0, v0
    for seg in segs:
        if math.isfinite(a_max):  # with an infinite acceleration the velocity jumps
            assert seg.p0 == pytest.approx(p, abs=1e-6) and seg.v0 == pytest.approx(v, abs=1e-6)
        assert abs(seg.a) <= a_max
        assert abs(seg.v0) <= max(abs(v0), v_max) + 1e-9
        p, v = seg.at(seg.end) if seg.dt < math.inf else (seg.p0, seg.v0)
        if seg.dt < math.inf:
            v_end = seg.at(seg.end)[1]
            # one velocity sign per segment (up to round-off at the end), as the gear-play model needs
            assert abs(v_end) <= 1e-9 * (1 + abs(seg.v0)) or v_end * seg.v0 >= 0


def test_velocity_mode_ramps_to_the_goal_velocity_and_runs_on():
    servo = XL330(1)
    assert servo.write(11, b"\x01", 0.0) == ErrorCode.NONE
    assert servo.write(108, u32(20), 0.0) == ErrorCode.NONE
    assert servo.write(64, b"\x01", 0.0) == ErrorCode.NONE
    assert servo.write(104, u32(-100), 0.0) == ErrorCode.NONE  # -22.9 rpm
    ramp = 64.03 * 100 / 20 / 1000  # s, t1 of the e-manual
    assert reg(servo, "moving_status", ramp / 2) & PROFILE_ONGOING
    assert reg(servo, "present_velocity", ramp + 0.1) == -100
    assert not reg(servo, "moving_status", ramp + 0.1) & PROFILE_ONGOING and reg(servo, "moving", ramp + 0.1)
    p1, p2 = reg(servo, "present_position", 2.0), reg(servo, "present_position", 3.0)
    assert p1 - p2 == pytest.approx(rpm_to_steps(100 * 0.229), abs=1)
    assert servo.clear_multi_turn(3.0) == ErrorCode.RESULT_FAIL  # refused while moving
    assert servo.write(104, u32(0), 3.0) == ErrorCode.NONE
    assert reg(servo, "moving", 3.0 + ramp + 0.01) == 0
    assert servo.write(104, u32(500), 5.0) == ErrorCode.DATA_LIMIT  # beyond Velocity Limit(44) = 445


def test_homing_offset_shifts_present_and_goal_positions():
    servo = XL330(1)
    assert servo.write(20, u32(100), 0.0) == ErrorCode.NONE
    assert reg(servo, "present_position", 0.0) == 2148
    servo.write(64, b"\x01", 0.0)
    servo.write(116, u32(3100), 0.0)
    assert reg(servo, "present_position", 5.0) == 3100
    assert servo.horn(5.0)[0] == pytest.approx(3000)


def test_factory_reset_keeps_what_it_is_told_to():
    servo = XL330(3)
    servo.write(8, b"\x03", 0.0)
    servo.write(9, b"\x00", 0.0)
    assert servo.factory_reset(0x02, 0.0) == ErrorCode.NONE
    assert (servo.dxl_id, servo.get("baud_rate"), servo.get("return_delay_time")) == (3, 3, 250)
    assert servo.factory_reset(0xFF, 0.0) == ErrorCode.NONE
    assert (servo.dxl_id, servo.get("baud_rate")) == (1, 1)
