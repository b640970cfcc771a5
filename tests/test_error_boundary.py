"""The CLI's one error boundary and the inputs that used to crash or mislead (issue 14): each a known answer."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from mavcal.cli import main
from mavcal.errors import InputError, MavcalError
from mavcal.params import files
from mavcal.rig import config as rig_config
from mavcal.service.bundle import read_json, write_json
from mavcal.service.records import CalibrationRecord
from mavcal.service.simproc import free_udp_port, run_bench

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("a.param", "INS_ACCOFFS_X,1e39\n", r"a.param:1: value '1e39' of INS_ACCOFFS_X is not finite"),
        ("a.param", "INS_ACC_ID,0x" + "f" * 400 + "\n", r"a.param:1: value '0xffff.*\(402 long\).* not a number"),
        ("a.params", "1\t1\tINS_ACC_ID\t3\t²\n", r"a.params:1: vehicle id, component id and type must be integers"),
        ("a.json", '{"params": ' * 5000 + "}" * 5000, r"a.json:1: not JSON \(RecursionError\)"),
    ],
)
def test_parameter_files_refuse_with_file_and_line(tmp_path, name, text, match):
    (tmp_path / name).write_text(text)
    with pytest.raises(InputError, match=match):
        files.read(tmp_path / name)


def test_non_utf8_and_nan_in_toml_name_the_file(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_bytes(b"[bus]\nport = \"\xff\"\n")
    with pytest.raises(InputError, match=r"rig config .*rig.toml: not a text file"):
        rig_config.load(path)
    path.write_text("[motion]\npoll_rate_hz = nan\n")
    with pytest.raises(InputError, match=r"rig.toml: motion.poll_rate_hz = nan must be a finite number"):
        rig_config.load(path)


def test_bundle_json_refusals_name_the_file(tmp_path):
    path = tmp_path / "verification.json"
    path.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(InputError, match=r"verification.json: not UTF-8 text \(byte 7\)"):
        read_json(path)
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match=r"verification.json: not valid JSON \(RecursionError\)"):
        read_json(path)


def _bundle(tmp_path: Path) -> Path:
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    write_json(bundle / "manifest.json", {"identity": {"autopilot": "ardupilot"}})
    write_json(bundle / "calibration.json", CalibrationRecord(autopilot="ardupilot"))
    return bundle


def test_report_rejects_a_malformed_verification_json_by_key(tmp_path, capsys):
    bundle = _bundle(tmp_path)
    (bundle / "verification.json").write_text(json.dumps({"maneuvers": [{"name": "roll", "ekf_before": {"rms": 1}}]}))
    assert main(["report", str(bundle)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "verification.json: maneuvers[0].ekf_before.rms_deg: missing" in err


def test_an_unexpected_error_is_one_line_exit_1_and_a_traceback_in_a_named_log(tmp_path, capsys):
    bundle = _bundle(tmp_path)
    (bundle / "report.html").mkdir()  # writing the report fails with an OSError nobody expected
    assert main(["report", str(bundle)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mavcal: internal error (IsADirectoryError")
    log = Path(err.rsplit("traceback in ", 1)[1].strip())
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "report" in text.splitlines()[0]
    log.unlink()


def test_write_json_on_a_read_only_folder_leaves_no_tmp_file(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        if os.access(folder, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        with pytest.raises(InputError, match=r"cannot write .*calibration.json"):
            write_json(folder / "calibration.json", {"a": 1})
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o700)


def test_demo_with_a_bad_truth_file_is_an_input_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[imu\n")
    with pytest.raises(MavcalError, match=r"virtual bench exited early: .*bad.toml: not valid TOML") as caught:
        with run_bench(truth=bad):
            pass
    assert caught.value.exit_code == 2


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_the_bench_dies_with_a_sigkilled_demo(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    demo = subprocess.Popen(
        [sys.executable, "-m", "mavcal", "demo", "--speedup", "3", "--out", str(tmp_path / "s")],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline, bench = time.monotonic() + 120, None
        while bench is None and time.monotonic() < deadline and demo.poll() is None:
            time.sleep(0.2)
            bench = next((c for c in _children(demo.pid) if b" sim" in Path(f"/proc/{c}/cmdline").read_bytes()
                          .replace(b"\0", b" ")), None)  # fmt: skip
        assert bench is not None, "the demo never started its bench"
        time.sleep(1.0)
        demo.send_signal(signal.SIGKILL)
        demo.wait()
        deadline = time.monotonic() + 10
        while _alive(bench) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(bench), "the bench outlived the demo that started it"
        # it went quietly: its stderr died with the demo, and telling it so once ended in a traceback
        logs = Path(tempfile.gettempdir()).glob("mavcal-crash-*.log")
        crashes = [f for f in logs if f"--parent-pid {demo.pid}" in f.read_text()]
        assert not crashes, crashes[0].read_text()
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()


def test_a_second_ctrl_c_while_mavcal_exits_keeps_exit_130(tmp_path):
    """Python takes about a second to wind down after a command; a Ctrl-C then used to end it by SIGINT (-2)."""
    fc = f"udpin:127.0.0.1:{free_udp_port()}"  # nobody there: the command waits for a heartbeat
    command = [sys.executable, "-m", "mavcal", "params", "export", str(tmp_path / "all.json"), "--fc", fc]
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, cwd=REPO)
    time.sleep(3.0)  # into the wait
    proc.send_signal(signal.SIGINT)
    assert proc.stderr.readline().strip() == "mavcal: interrupted"
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 130


def test_an_empty_backup_is_refused_before_connecting(tmp_path, capsys):
    (tmp_path / "empty.params").write_text("# Onboard parameters for Vehicle 1\n")
    assert main(["params", "restore", str(tmp_path / "empty.params"), "--fc", "udpin:127.0.0.1:9"]) == 2
    assert "empty.params: no parameters in it; nothing to restore" in capsys.readouterr().err


def test_a_nan_heartbeat_timeout_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as caught:
        main(["params", "restore", "x.params", "--fc", "udp:14550", "--timeout", "nan"])
    assert caught.value.code == 2 and "expected a positive number of seconds, got 'nan'" in capsys.readouterr().err


def test_a_foreign_backup_restores_nothing_and_says_so(tmp_path, capsys):
    """A backup whose names the vehicle has none of (another firmware's) used to 'restore 0 parameters', exit 0."""
    foreign = tmp_path / "px4.params"
    files.write(foreign, {"CAL_ACC0_XOFF": 0.5, "SENS_BOARD_ROT": 0}, types={"CAL_ACC0_XOFF": 9, "SENS_BOARD_ROT": 6})
    with run_bench(speedup=3, flavour="ardupilot") as bench:
        code = main(["params", "restore", str(foreign), "--fc", bench.fc, "--timeout", "30"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "px4.params: none of its 2 parameters exist on this vehicle (sysid 1, ardupilot)" in err


def test_fc_commands_bind_to_one_sysid_and_print_it(tmp_path, capsys):
    backup = tmp_path / "backup.params"
    files.write(backup, {"INS_ACCOFFS_X": 0.0}, types={"INS_ACCOFFS_X": 9})
    with run_bench(speedup=3) as bench:
        assert main(["params", "export", str(tmp_path / "all.json"), "--fc", bench.fc, "--fc-sysid", "1"]) == 0
        out = capsys.readouterr().out
        assert out.startswith("vehicle: sysid 1 component 1, ardupilot, uid ") and "wrote " in out
        code = main(["params", "restore", str(backup), "--fc", bench.fc, "--fc-sysid", "7", "--timeout", "3"])
        assert code == 3 and "7" in capsys.readouterr().err  # the bench is sysid 1: nothing answers as 7
    with pytest.raises(SystemExit):
        main(["params", "restore", str(backup), "--fc", "udp:1", "--signing-key", "k", "--signing-key-file", "f"])
