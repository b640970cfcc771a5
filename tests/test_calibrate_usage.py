"""`mavcal calibrate` usage errors: exit 2 with one line naming the cause, before any session folder,
progress line, rig or FC (nothing listens on the FC ports used here, and no rig is found)."""

from __future__ import annotations

import os

import pytest

from mavcal.cli import main


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--fc", "udp:14550"], "no rig found (looked at: no USB serial adapter and nothing in $MAVCAL_RIG_PORTS)"),
        (["--fc", "udp:99999", "--rig", "/dev/ttyUSB9"], "port 99999 out of range"),
        (["--fc", "serial-fc", "--rig", "/dev/ttyUSB9"], "connection 'serial-fc': not understood"),
        (["--fc", "udp:14550", "--rig", "/dev/ttyUSB9", "--plan", "nope"], "no plan named 'nope'"),
        (["--fc", "udp:14550", "--rig-config", "missing.toml"], "rig config missing.toml: cannot read"),
        (["--fc", "udp:14550", "--rig", "/dev/ttyUSB9", "--out", "a-file/session"], "a-file is not a folder"),
        (["--fc", "udp:14550", "--rig", "/dev/ttyUSB9"], "rig port /dev/ttyUSB9 does not exist"),
        (["--sim", "--plan", "nope"], "no plan named 'nope'"),  # before the demo starts its bench
        (["--sim", "--gravity", "980.665"], "gravity 980.665 m/s² is not one found on Earth's surface"),
        (["--fc", "udp:14550", "--field-intensity", "48.5"], "field intensity 48.5 gauss is not one found"),
    ],
)
def test_usage_errors_leave_nothing_behind(tmp_path, monkeypatch, capsys, args, why):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").write_text("")
    assert main(["calibrate", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1 and why in captured.err, captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_rig_setup_without_answers_says_it_is_interactive(tmp_path, capsys, monkeypatch):
    import io

    master, slave = os.openpty()  # a port with nothing on it: the setup asks for the yaw servo at once
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    try:
        code = main(["rig", "setup", "--rig", os.ttyname(slave), "--config", str(tmp_path / "rig.toml")])
    finally:
        os.close(master)
        os.close(slave)
    assert code == 2
    assert "rig setup is interactive" in capsys.readouterr().err
    assert not (tmp_path / "rig.toml").exists()
