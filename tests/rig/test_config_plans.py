"""Rig config and plan files: round trips, clear errors on bad input, rig time against a hand computation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavcal.errors import InputError
from mavcal.rig import config as rc
from mavcal.rig import plans as pl

D = np.deg2rad


def test_config_round_trip(tmp_path):
    joints = dict(rc.RigConfig().joints)
    joints["pitch"] = rc.JointConfig(id=7, zero=1000, sign=-1, min_deg=-60.0, max_deg=45.0)
    cfg = rc.RigConfig(
        port="/dev/ttyX",
        baud=1_000_000,
        settle_tolerance_steps=2,
        joints=joints,
        level_pitch_deg=0.12,
        level_sigma_deg=0.02,
    )
    rc.save(cfg, tmp_path / "rig.toml")
    back = rc.load(tmp_path / "rig.toml")
    assert back == cfg
    assert back.ids().tolist() == [3, 7, 1]
    assert np.allclose(back.limits_rad()[1], D([180, 45, 180]))


def test_config_defaults_from_empty_file(tmp_path):
    (tmp_path / "rig.toml").write_text("")
    assert rc.load(tmp_path / "rig.toml") == rc.RigConfig()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[bus]\nbaud = 12345\n", "bus.baud = 12345"),
        ("[bus]\nport = 3\n", "bus.port = 3 must be str"),
        ("[joints.pitch]\nmax_deg = 120\n", r"joints.pitch.max_deg = 120.0 is outside \[-90.0, 90.0\]"),
        ("[joints.roll]\nsign = 0\n", "joints.roll.sign = 0 must be 1 or -1"),
        ("[joints.yaw]\nid = 3\n", "three different IDs"),
        ("[motion]\npoll_rate = 50\n", "unknown key motion.poll_rate"),
        ("[motion]\nsettle_tolerance_steps = 'x'\n", "settle_tolerance_steps = 'x' must be int"),
        ("[bus\nport = 1\n", r"not valid TOML.*line 1"),
        ("[level]\npitch_deg = 20\n", r"level.pitch_deg = 20.0 is outside"),
        ("[level]\nroll_deg = 0.1\n", "unknown key level.roll_deg"),
    ],
)
def test_config_errors_name_the_key(tmp_path, text, match):
    (tmp_path / "rig.toml").write_text(text)
    with pytest.raises(InputError, match=match):
        rc.load(tmp_path / "rig.toml")


def test_config_missing_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        rc.load(tmp_path / "nope.toml")


def test_plan_file_round_trip(tmp_path):
    plan = pl.fast_plan()
    pl.save(plan, tmp_path / "p.toml")
    back = pl.load(tmp_path / "p.toml")
    assert back.name == "fast" and len(back.segments) == len(plan.segments)
    for a, b in zip(plan.segments, back.segments, strict=True):
        assert type(a) is type(b)
        if isinstance(a, pl.StaticPose):
            assert np.allclose(a.euler, b.euler, atol=1e-12) and a.samples == b.samples
        elif isinstance(a, pl.Rotation):
            assert a == b
        else:
            assert np.allclose(a.poses, b.poses, atol=1e-12) and a.rate_dps == b.rate_dps


@pytest.mark.parametrize(
    ("segment", "match"),
    [
        ('type = "static"\neuler_deg = [0, 0]\nsamples = 10', r"segment 1 \(static\).*triple"),
        ('type = "static"\neuler_deg = [0, 0, 0]\nsamples = 0', r"segment 1 \(StaticPose\): samples = 0"),
        ('type = "rotation"\naxis = "tilt"\nrate_dps = 10\nangle_deg = 90', r"segment 1 \(Rotation\): axis 'tilt'"),
        ('type = "rotation"\naxis = "yaw"\nrate_dps = 0\nangle_deg = 90', r"segment 1 \(Rotation\): rate_dps = 0"),
        ('type = "rotation"\naxis = "yaw"\nrate_dps = 10', r"segment 1 \(rotation\): missing \['angle_deg'\]"),
        ('type = "sweep"\nrate_dps = 10\nposes_deg = [[0, 0, 0]]', r"segment 1 \(Sweep\): poses"),
        ('type = "spin"', r"segment 1: type = 'spin'"),
        ('type = "static"\neuler_deg = [0, "a", 0]\nsamples = 1', r"segment 1 \(static\): 'a' is not a number"),
    ],
)
def test_plan_errors_name_the_segment(tmp_path, segment, match):
    text = '[[segments]]\ntype = "static"\neuler_deg = [0, 0, 0]\nsamples = 5\n\n[[segments]]\n' + segment + "\n"
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(InputError, match=match):
        pl.load(tmp_path / "p.toml")


def test_plan_resolve_unknown_name():
    with pytest.raises(InputError, match="no plan named 'nosuch'"):
        pl.resolve("nosuch")


def test_rig_time_by_hand():
    # exact servo units: 10 velocity units = 13.74 deg/s, 20 acceleration units = 429.154 deg/s^2
    cfg = rc.RigConfig(profile_velocity_dps=13.74, profile_acceleration_dps2=429.154)
    plan = pl.Plan(
        "hand",
        (
            pl.StaticPose(tuple(D([90, 0, 30])), 200),  # roll 90 dominates; hold 2 s at 100 Hz
            pl.Rotation("yaw", 27.48, -45.0),  # 20 units
            pl.StaticPose(tuple(D([90, 0.1, -15])), 1),  # pitch 0.1 deg: a triangle, never at full speed
        ),
    )
    v, a, vr = 13.74, 429.154, 27.48
    expected = (90 / v + v / a + 2.0) + (45 / vr + vr / a) + (2 * math.sqrt(0.1 / a) + 0.01)
    assert pl.rig_time(plan, cfg, 100.0) == pytest.approx(expected, rel=1e-12)


def test_named_plans_shape_and_limits():
    lo, hi = rc.RigConfig().limits_rad()
    for name, build in pl.NAMED_PLANS.items():
        plan = build()
        for targets in pl.joint_targets(plan):
            for t in targets:
                assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9), name
    fast = pl.fast_plan()
    statics = [s for s in fast.segments if isinstance(s, pl.StaticPose) and s.samples == 100]
    assert 12 <= len(statics) <= 24
    gravity = np.array([[np.sin(s.euler[1]), -np.sin(s.euler[0]) * np.cos(s.euler[1])] for s in statics])
    assert np.sum(np.abs(gravity).max(axis=1) > 0.3) >= 8  # not only the 6 axis-aligned poses
    rotations = [s for s in fast.segments if isinstance(s, pl.Rotation)]
    assert {np.sign(s.angle_deg) for s in rotations} == {1, -1}
    # turns both ways in two sizes: the gear play is then no scale error (rig_model.estimate_yaw_play)
    assert {abs(s.angle_deg) for s in rotations} == {180.0, 360.0}
    assert not any(isinstance(s, pl.Sweep) for s in fast.segments)  # the compass is fitted on still poses
    verify = pl.verify_plan()
    assert len(verify.segments) == 2 + 2 * 9 * 2
    for plan in (fast, verify):  # level reached moving up on every joint: its gear play on a known side at once
        assert plan.segments[0].samples == 1 and plan.segments[1].euler == pl.LEVEL
        np.testing.assert_allclose(plan.segments[0].euler, -np.deg2rad(pl.APPROACH_DEG), rtol=1e-12)
    paper = pl.paper_plan()
    assert sum(isinstance(s, pl.Rotation) for s in paper.segments) == 6
    cfg = rc.RigConfig()
    assert pl.rig_time(pl.fast_plan(), cfg, 100) < pl.rig_time(pl.paper_plan(), cfg, 100)
    hold = pl.NAMED_PLANS["fast-hold"]()  # fast, opening with the 2 min still hold the report's Allan plots need
    assert hold.segments[1] == pl.StaticPose(pl.LEVEL, 12000)
    assert hold.segments[:1] + hold.segments[2:] == fast.segments
    assert pl.rig_time(hold, cfg, 100) == pytest.approx(pl.rig_time(fast, cfg, 100) + 120.0)
    precise = pl.NAMED_PLANS["precise"]()  # fast's moves, every hold 4x (the turn ends 2x): half the noise sigma
    assert [type(s) for s in precise.segments] == [type(s) for s in fast.segments]
    assert [s.samples for s in precise.segments if isinstance(s, pl.StaticPose)] == [
        {100: 400, 50: 100}.get(s.samples, s.samples) for s in fast.segments if isinstance(s, pl.StaticPose)
    ]
    extra = 14 * 3.0 + 13 * 0.5  # 14 poses 3 s longer; 0.5 s more at each axis's start, its 3 turn ends, the last level
    assert pl.rig_time(precise, cfg, 100) == pytest.approx(pl.rig_time(fast, cfg, 100) + extra)


def test_fast_plan_keeps_accel_and_gyro_models_observable():
    """Regressors of y = K x + b (x = [f_B/g | w_B], one row per static pose or rotation) are well conditioned."""
    from mavcal.rig import kinematics as k

    fast = pl.fast_plan()
    targets = pl.joint_targets(fast)
    statics = [s for s in fast.segments if isinstance(s, pl.StaticPose)]
    f_b = np.array([k.r_be_from_joints(np.array(s.euler)) @ [0, 0, -1.0] for s in statics])
    accel = np.column_stack([f_b, np.ones(len(f_b))])
    assert np.linalg.matrix_rank(accel) == 4 and np.linalg.cond(accel) < 5
    rows = []
    for i, seg in enumerate(fast.segments):
        if isinstance(seg, pl.Rotation):
            start = targets[i - 1][-1]
            joint_rate = np.zeros(3)
            joint_rate[pl.AXES.index(seg.axis)] = D(seg.rate_dps) * np.sign(seg.angle_deg)
            rows.append(k.body_rates_from_joints(start, joint_rate))
    gyro = np.column_stack([np.vstack([rows, np.zeros((1, 3))]), np.ones(len(rows) + 1)])
    assert np.linalg.matrix_rank(gyro) == 4 and np.linalg.cond(gyro) < 10
    body_axes = {int(np.argmax(np.abs(r))) for r in rows}
    assert body_axes == {0, 1, 2}  # whole turns about every body axis
