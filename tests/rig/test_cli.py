"""`mavcal plan show` through the real command line entry point (rig check/zero: test_rig_bench.py)."""

from __future__ import annotations

from mavcal.cli import main


def test_plan_show_named_and_file(tmp_path, capsys):
    assert main(["plan", "show", "verify"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 39 and lines[-1].startswith("plan verify: 38 segments, rig time")
    (tmp_path / "p.toml").write_text(
        '[[segments]]\ntype = "rotation"\naxis = "yaw"\nrate_dps = 13.74\nangle_deg = 360\n'
    )
    assert main(["plan", "show", str(tmp_path / "p.toml"), "--imu-rate", "50"]) == 0
    seconds = 360 / 13.74 + 13.74 / (17 * 21.4577)  # 10 velocity units; 360 deg/s^2 is 17 acceleration units
    assert f"rig time {seconds:.1f} s" in capsys.readouterr().out


def test_plan_show_bad_plan_exits_2(tmp_path, capsys):
    (tmp_path / "p.toml").write_text('[[segments]]\ntype = "rotation"\naxis = "up"\nrate_dps = 10\nangle_deg = 1\n')
    assert main(["plan", "show", str(tmp_path / "p.toml")]) == 2
    assert "segment 0 (Rotation): axis 'up'" in capsys.readouterr().err


def test_rig_check_needs_a_port(capsys):
    assert main(["rig", "check"]) == 2
    assert "--rig PORT or --rig-config FILE" in capsys.readouterr().err


def test_plan_show_flags_gimbal_lock_poses(capsys):
    assert main(["plan", "show", "paper"]) == 0
    out = capsys.readouterr().out
    assert out.count("gimbal lock") == 2 + 2 * 37  # the +-90 deg pitch poses and the sphere's poles


def test_rig_zero_without_a_config_points_to_setup(capsys):
    assert main(["rig", "zero"]) == 2
    err = capsys.readouterr().err
    assert "no station rig config at" in err and "run `mavcal rig setup`" in err
