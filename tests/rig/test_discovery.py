"""Finding the rig among the serial ports: the bench's rig and the independent emulator's
(../shared/sitl/dxl_emu.py) among other ptys, two rigs refused, the station's rig config first."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavcal.cli import main
from mavcal.rig import config, discovery
from mavcal.service.simproc import run_bench, stop_process

DXL_EMU = Path(__file__).resolve().parents[2] / ".." / "shared" / "sitl" / "dxl_emu.py"


@contextlib.contextmanager
def dxl_emu(link: Path, ids: str = "1,2,3"):
    proc = subprocess.Popen(
        [sys.executable, str(DXL_EMU), "--pty", "--check-baud", "--ids", ids, "--link", str(link)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        proc.stdout.readline()
        yield str(link)
    finally:
        stop_process(proc)


@pytest.fixture
def ports(tmp_path, monkeypatch):
    """A folder of serial ports listed for the scan, holding the usual clutter: two ptys nobody answers
    on and a bus with one servo (a rig, half set up, on another station's adapter)."""
    folder = tmp_path / "ports"
    folder.mkdir()
    silent = [os.openpty() for _ in range(2)]
    for k, (_master, slave) in enumerate(silent):
        (folder / f"silent-{k}").symlink_to(os.ttyname(slave))
    monkeypatch.setenv("MAVCAL_RIG_PORTS", str(folder / "*"))
    with dxl_emu(folder / "one-servo", ids="1"):
        yield folder
    for fds in silent:
        for fd in fds:
            os.close(fd)


def test_finds_the_benchs_rig_among_other_ptys(ports, tmp_path):
    with run_bench(workdir=tmp_path, serial_link=ports / "bench-rig"):
        t0 = time.monotonic()
        choice = discovery.resolve()
        took = time.monotonic() - t0
    assert (choice.config.port, choice.config.baud) == (str(ports / "bench-rig"), 57600)
    assert choice.source == f"found on {ports / 'bench-rig'} at 57600 baud (three XL330, IDs 1-3)"
    assert took < 5.0  # four ports scanned side by side, each bounded (a silent one ~1.5 s)


def test_finds_the_independent_emulators_rig_and_rig_check_uses_it(ports, capsys):
    with dxl_emu(ports / "dxl-rig"):
        assert main(["rig", "check", "--no-motion"]) == 0
    out = capsys.readouterr().out
    assert f"rig: found on {ports / 'dxl-rig'} at 57600 baud" in out and "rig check passed" in out


def test_two_rigs_are_refused_naming_both(ports, tmp_path, capsys):
    with run_bench(workdir=tmp_path, serial_link=ports / "bench-rig"), dxl_emu(ports / "dxl-rig"):
        assert main(["rig", "check", "--no-motion"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"2 rigs found: {ports / 'bench-rig'} (57600 baud) and {ports / 'dxl-rig'} (57600 baud)" in err
    assert "--rig PORT or --rig-config FILE" in err


def test_nothing_found_lists_what_was_seen(ports, capsys):
    assert main(["rig", "check", "--no-motion"]) == 2
    err = capsys.readouterr().err
    assert f"{ports / 'one-servo'} ($MAVCAL_RIG_PORTS): ID 1 model 1200 at 57600 baud" in err
    assert f"{ports / 'silent-0'} ($MAVCAL_RIG_PORTS): no servo answered IDs 1-3 at any baud" in err
    assert "run `mavcal rig setup`" in err


def test_the_station_config_comes_before_a_scan(ports, tmp_path, monkeypatch, capsys):
    station = tmp_path / "station" / "rig.toml"
    monkeypatch.setenv("MAVCAL_RIG_CONFIG", str(station))
    with dxl_emu(ports / "dxl-rig") as port, dxl_emu(ports / "dxl-rig-2"):  # a scan would find two rigs
        station.parent.mkdir()
        config.save(config.RigConfig(port=port, baud=57600), station)
        assert main(["rig", "check", "--no-motion"]) == 0
    assert f"rig: the station's rig config {station} ({port} at 57600 baud)" in capsys.readouterr().out


def test_station_config_path_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv("MAVCAL_RIG_CONFIG")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert discovery.station_config_path() == tmp_path / "mavcal" / "rig.toml"


def test_the_fcs_own_serial_port_is_not_scanned(ports):
    master, slave = os.openpty()
    (ports / "fc").symlink_to(os.ttyname(slave))
    listed = [c.path for c in discovery.candidates(exclude=(str(ports / "fc"),))]
    os.close(master)
    os.close(slave)
    assert str(ports / "fc") not in listed and str(ports / "one-servo") in listed


def test_a_bus_in_use_is_not_pinged_and_a_second_user_is_refused(ports, tmp_path):
    from mavcal.errors import RigError
    from mavcal.rig.config import RigConfig
    from mavcal.rig.runner import Rig

    with run_bench(workdir=tmp_path, serial_link=ports / "bench-rig"):
        with Rig(RigConfig(port=str(ports / "bench-rig"))) as rig:  # a calibration running on it
            scans = {Path(s.candidate.path).name: s for s in discovery.scan()}
            with pytest.raises(RigError, match="cannot open the servo bus .*lock"):
                Rig(RigConfig(port=str(ports / "bench-rig"))).open()
            rig.close(park=False)
    assert "lock" in scans["bench-rig"].error and not scans["bench-rig"].is_rig
