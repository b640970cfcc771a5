"""Fleet batches against the virtual bench, with the real calibration session.

Each vehicle is its own bench truth (seed, sensor errors, uid); mounting the next board is restarting
the rig's bench with that truth on the same port and serial link, and the runner detects the new FC by
its uid on the link. Every result must land inside 3 sigma of the truth it was drawn from.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from mavcal.errors import UserAbort
from mavcal.fleet.batch import BatchRunner
from mavcal.fleet.manifest import load_manifest
from mavcal.fleet.store import Store
from mavcal.service.simproc import free_udp_port

from .benchfleet import SPEEDUP, BoardSwapper, local_field, outside_3_sigma, truth_uid, write_truth


def manifest_text(rigs: dict[str, tuple[int, Path]], vehicles: list[tuple[str, int | None]], field: float) -> str:
    text = '[batch]\nname = "line"\nplan = "fast"\nmount = "detect"\ndetect_timeout = 60\n'
    text += f"field_intensity = {field}\n"
    for name, (port, link) in rigs.items():
        text += f'[[rigs]]\nname = "{name}"\nport = "{link}"\nfc = "udpin:127.0.0.1:{port}"\n'
    for name, uid in vehicles:
        text += f'[[vehicles]]\nname = "{name}"\n'
        if uid is not None:
            text += f"uid = {uid}\n"
    return text


def check_results(store: Store, batch: str, truths: dict[str, dict]) -> None:
    entries = store.batch_entries(batch)
    for vehicle, truth in truths.items():
        session = store.session(entries[vehicle]["session_id"])
        assert entries[vehicle]["status"] == "done", (vehicle, session["error"])
        assert session["ok"] and session["uid"] == truth_uid(truth), vehicle
        assert session["verification_passed"] is True, vehicle
        misses = outside_3_sigma(session["calibration"], truth, Path(session["bundle"]))
        assert not misses, f"{vehicle}: " + "; ".join(misses)


@pytest.mark.timeout(900)
def test_two_rigs_run_side_by_side_with_an_ardupilot_and_a_px4_vehicle(tmp_path):
    rigs = {name: (free_udp_port(), tmp_path / f"{name}.pty") for name in ("rig-a", "rig-b")}
    seeds = {"quad-a": 31, "quad-b": 32}
    flavours = {"quad-a": "ardupilot", "quad-b": "px4"}
    truths = {v: write_truth(tmp_path, s) for v, s in seeds.items()}
    manifest_path = tmp_path / "line.toml"
    vehicles = [("quad-a", None), ("quad-b", truth_uid(truths["quad-b"][1]))]
    manifest_path.write_text(manifest_text(rigs, vehicles, local_field(truths["quad-a"][1])))
    manifest = load_manifest(manifest_path)
    store = Store(manifest.batch.store)
    # two benches and two sessions at once: half the speed-up, or a 2-core machine falls behind and so do the fits
    swapper = BoardSwapper(tmp_path, rigs, {v: p for v, (p, _) in truths.items()}, SPEEDUP / 2, flavours)
    try:
        outcomes = BatchRunner(manifest, store, operator=swapper).run()
    finally:
        swapper.close()
    assert sorted(o.rig for o in outcomes) == ["rig-a", "rig-b"]
    found = {o.vehicle: store.session(o.session_id)["identity"]["autopilot"] for o in outcomes}
    assert found == flavours
    check_results(store, "line", {v: t for v, (_, t) in truths.items()})
    a, b = (store.session(o.session_id) for o in outcomes)
    assert a["started_at"] < b["finished_at"] and b["started_at"] < a["finished_at"]  # they overlapped
    store.close()


@pytest.mark.timeout(1800)
def test_a_batch_of_five_killed_midway_resumes_and_finishes(tmp_path):
    """Five boards on one rig through `fleet run`; the batch is SIGKILLed in the third's plan, run again,
    and it puts that board's backup back, then finishes the last three without redoing the first two."""
    port, link = free_udp_port(), tmp_path / "rig-a.pty"
    seeds = {f"quad-{i}": 40 + i for i in range(1, 6)}
    truths = {v: write_truth(tmp_path, s) for v, s in seeds.items()}
    uids = {v: truth_uid(t) for v, (_, t) in truths.items()}
    vehicles = [(v, uids[v] if i % 2 == 0 else None) for i, v in enumerate(seeds)]  # some uids given, some not
    manifest_path = tmp_path / "line.toml"
    manifest_path.write_text(manifest_text({"rig-a": (port, link)}, vehicles, local_field(truths["quad-1"][1])))
    store = Store(load_manifest(manifest_path).batch.store)
    swapper = BoardSwapper(tmp_path, {"rig-a": (port, link)}, {v: p for v, (p, _) in truths.items()})
    cmd = [sys.executable, "-m", "mavcal", "fleet", "run", str(manifest_path)]

    def run_batch(kill_during: str | None) -> tuple[int, list[str]]:
        env = {**os.environ, "COLUMNS": "250"}  # the summary table on one line per vehicle
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=env)
        lines: list[str] = []
        for line in proc.stdout:
            lines.append(line.rstrip())
            if line.startswith("mount "):
                swapper.mount("rig-a", line.split()[1])
            elif kill_during and line.startswith(f"[rig-a] {kill_during}: calibration"):
                proc.send_signal(signal.SIGKILL)  # mid-plan: backed up, possibly neutralised
        return proc.wait(timeout=30), lines

    try:
        code, lines = run_batch(kill_during="quad-3")
        assert code == -signal.SIGKILL, "\n".join(lines)
        entries = store.batch_entries("line")
        finished = ("done", "failed")  # a failed vehicle is recorded and the batch goes on; quality: below
        assert [entries[v]["status"] in finished for v in ("quad-1", "quad-2")] == [True, True], entries
        assert entries["quad-3"]["status"] == "running"
        assert "quad-4" not in entries or entries["quad-4"]["status"] == "pending"
        first = {v: entries[v]["session_id"] for v in ("quad-1", "quad-2", "quad-3")}

        code, lines = run_batch(kill_during=None)
        assert code in (0, 4, 5, 6, 7), "\n".join(lines)  # all done, or the first failure's exit code
        mounts = [line.split()[1] for line in lines if line.startswith("mount ")]
        assert mounts == ["quad-3", "quad-4", "quad-5"]  # the finished two were not redone
        assert "finished earlier" in "\n".join(lines)
        assert "[rig-a] quad-3: restoring the interrupted session's backup" in lines
    finally:
        swapper.close()
    entries = store.batch_entries("line")
    assert {v: entries[v]["session_id"] for v in ("quad-1", "quad-2")} == {v: first[v] for v in ("quad-1", "quad-2")}
    killed = store.session(first["quad-3"])
    assert killed["ok"] is False and "interrupted" in killed["error"]
    assert [len(store.history(uids[v])) for v in seeds] == [1, 1, 1, 1, 1]  # the killed one never got a uid
    check_results(store, "line", {v: t for v, (_, t) in truths.items()})
    store.close()


def recorded_store(tmp_path: Path) -> tuple[str, int]:
    """A store holding batch "line": quad-1 calibrated (twice, drifted), quad-2 failed, quad-3 not reached."""
    from .test_store import UID, result

    url = f"sqlite:///{tmp_path / 'fleet.db'}"
    store = Store(url)
    for b_x, ok, vehicle in ((0.10, True, "quad-1"), (0.15, True, "quad-1"), (0.0, False, "quad-2")):
        sid = store.open_session(vehicle=vehicle, rig="rig-a", batch="line", plan="fast")
        store.finish_session(sid, result([b_x, 0.0, 0.0], ok=ok, uid=UID if ok else 5))
        store.set_entry("line", vehicle, "done" if ok else "failed", rig="rig-a", session_id=sid)
    store.set_entry("line", "quad-3", "pending")
    store.close()
    return url, UID


@pytest.fixture
def fleet_cli(capsys, monkeypatch):
    """Run this room's commands in-process, as `mavcal` would; returns (exit code, stdout, stderr)."""
    from mavcal.cli import main

    monkeypatch.setenv("COLUMNS", "200")

    def run(*argv: str) -> tuple[int, str, str]:
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse refusing an argument
            code = exc.code
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


def test_fleet_report_csv_and_html(tmp_path, fleet_cli):
    url, uid = recorded_store(tmp_path)
    csv_path, html_path = tmp_path / "line.csv", tmp_path / "line.html"
    code, _, err = fleet_cli(
        "fleet", "report", "--store", url, "--batch", "line", "--csv", str(csv_path), "--html", str(html_path)
    )
    assert code == 0, err
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["vehicle"], r["status"]) for r in rows] == [
        ("quad-1", "done"),
        ("quad-2", "failed"),
        ("quad-3", "pending"),
    ]
    assert rows[0]["uid"] == str(uid) and rows[0]["verification"] == "True" and rows[0]["sensors"] == "acc0 gyro0"
    assert rows[1]["exit_code"] == "5" and "fit quality" in rows[1]["error"] and rows[2]["session"] == ""
    page = html_path.read_text()
    parser = _Tags()
    parser.feed(page)
    assert parser.open == [] and parser.counts["tr"] == 4 and "<script" not in page
    assert "1 done, 1 failed, 1 pending" in page
    code, _, err = fleet_cli("fleet", "report", "--store", url, "--batch", "nope")
    assert code == 2 and "no batch 'nope'" in err


def test_fleet_status_and_history_with_drift(tmp_path, fleet_cli):
    url, uid = recorded_store(tmp_path)
    code, out, err = fleet_cli("fleet", "status", "--store", url)
    assert code == 0, err
    for vehicle, state in (("quad-1", "done"), ("quad-2", "failed"), ("quad-3", "pending")):
        assert re.search(rf"{vehicle}\s.*{state}", out), out

    code, out, err = fleet_cli("history", hex(uid), "--store", url, "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["fc"]["uid"] == uid and len(data["sessions"]) == 2
    moved = [d for d in data["drift"] if d["exceeds"]]
    assert [(d["sensor"], d["element"]) for d in moved] == [("acc0", "b[0]")]
    assert moved[0]["delta"] == pytest.approx(0.05)
    code, out, _ = fleet_cli("history", str(uid), "--store", url)
    assert code == 0 and "1 of 24 elements" in out and "b[0]" in out

    code, out, err = fleet_cli("history", str(uid), "--store", url, "--plot", str(tmp_path / "drift.png"))
    assert code == 0 and f"drift chart: {tmp_path / 'drift.png'}" in out, err
    image = matplotlib.image.imread(tmp_path / "drift.png")
    red = np.all(np.abs(image[..., :3] - np.array([0xB0, 0, 0]) / 255) < 0.05, axis=-1)
    assert image.shape[1] >= 800 and red.sum() > 20  # acc0 and gyro0 side by side; acc0 b[0]'s move circled red
    code, _, err = fleet_cli("history", "5", "--store", url, "--plot", str(tmp_path / "none.png"))
    assert code == 2 and "needs two good calibrations, the store has 0" in err and not (tmp_path / "none.png").exists()

    code, _, err = fleet_cli("history", "12345", "--store", url)
    assert code == 2 and "no FC with uid 12345" in err
    code, _, err = fleet_cli("history", "not-a-uid", "--store", url)
    assert code == 2 and "not a uid" in err


def test_fleet_run_refuses_a_bad_manifest_without_a_traceback(tmp_path, fleet_cli):
    path = tmp_path / "bad.toml"
    path.write_text('[[rigs]]\nname = "a"\nport = "/dev/x"\nfc = "udp:14550"\n[[vehicles]]\nname = "v"\nuid = "12"\n')
    code, _, err = fleet_cli("fleet", "run", str(path))
    assert code == 2 and "vehicles[0].uid" in err and "Traceback" not in err


class _Tags(HTMLParser):
    """Counts tags and checks they close (void tags aside)."""

    VOID = {"meta", "br", "hr", "img", "input", "link"}

    def __init__(self) -> None:
        super().__init__()
        self.open: list[str] = []
        self.counts: dict[str, int] = {}

    def handle_starttag(self, tag, attrs):
        self.counts[tag] = self.counts.get(tag, 0) + 1
        if tag not in self.VOID:
            self.open.append(tag)

    def handle_endtag(self, tag):
        assert self.open and self.open[-1] == tag, (tag, self.open)
        self.open.pop()


def test_detection_tells_the_board_just_calibrated_from_the_next(tmp_path):
    """On a real bench link: the board already handled is not taken for the next one; its own uid is."""
    from mavcal.errors import LinkError
    from mavcal.fleet.batch import wait_for_fc
    from mavcal.mavlink_bridge import connect
    from mavcal.service.simproc import run_bench

    truth_path, truth = write_truth(tmp_path, 51)
    uid, stop = truth_uid(truth), threading.Event()
    with run_bench(truth=truth_path, speedup=SPEEDUP, workdir=tmp_path / "state") as bench:
        args = {"timeout": 30.0, "stop": stop, "connect": connect}
        assert wait_for_fc(bench.fc, handled=set(), expected=None, **args) == uid
        assert wait_for_fc(bench.fc, handled={uid}, expected=uid, **args) == uid
        with pytest.raises(LinkError, match=f"only uid {uid} answered"):
            wait_for_fc(bench.fc, handled={uid}, expected=None, **{**args, "timeout": 4.0})
        stop.set()
        with pytest.raises(UserAbort):
            wait_for_fc(bench.fc, handled={uid}, expected=None, **args)


def test_the_operator_prompt_waits_for_enter_and_gives_way_to_a_stop(monkeypatch):
    from mavcal.cli.fleet import _wait_for_enter

    read, write = os.pipe()
    with os.fdopen(read) as stdin, os.fdopen(write, "w") as keyboard:
        monkeypatch.setattr(sys, "stdin", stdin)
        stop = threading.Event()
        threading.Timer(0.2, lambda: (keyboard.write("\n"), keyboard.flush())).start()
        _wait_for_enter(stop)  # returns once Enter arrives
        threading.Timer(0.2, stop.set).start()
        with pytest.raises(UserAbort, match="stopped"):
            _wait_for_enter(stop)
        keyboard.close()
        stop.clear()
        with pytest.raises(UserAbort, match="stdin closed"):
            _wait_for_enter(stop)


def test_resume_puts_back_the_backup_of_a_killed_session_on_the_same_board_only(tmp_path):
    """A session killed mid-plan may leave its board neutralised: the resumed batch restores that session's
    backup first, but never onto another board."""
    from mavcal.fleet.batch import restore_interrupted
    from mavcal.mavlink_bridge import connect
    from mavcal.params.upload import write_backup
    from mavcal.service.simproc import run_bench

    truth_path, truth = write_truth(tmp_path, 52)
    uid, bundle = truth_uid(truth), tmp_path / "killed-session"
    with run_bench(truth=truth_path, speedup=SPEEDUP, workdir=tmp_path / "state") as bench:
        vehicle = connect(bench.fc, timeout=20)
        try:
            ident = vehicle.identity
            backup = vehicle.params.fetch_all()
            write_backup(bundle / "params", backup, dict(vehicle.params.types), ident.sysid, ident.compid)
            (bundle / "manifest.json").write_text(json.dumps({"identity": ident.to_dict()}))
            vehicle.params.set("INS_ACCOFFS_X", backup["INS_ACCOFFS_X"] + 0.5)  # what the killed run left
        finally:
            vehicle.close()
        assert not restore_interrupted(bundle, bench.fc, uid + 1, connect)  # another board: untouched
        assert not restore_interrupted(tmp_path / "never-backed-up", bench.fc, uid, connect)
        vehicle = connect(bench.fc, timeout=20)
        try:
            assert vehicle.params.get("INS_ACCOFFS_X") == pytest.approx(backup["INS_ACCOFFS_X"] + 0.5)
        finally:
            vehicle.close()
        assert restore_interrupted(bundle, bench.fc, uid, connect)
        vehicle = connect(bench.fc, timeout=20)
        try:
            assert vehicle.params.get("INS_ACCOFFS_X") == pytest.approx(backup["INS_ACCOFFS_X"], abs=1e-6)
        finally:
            vehicle.close()


def test_a_bug_in_the_session_fails_the_vehicle_and_reaches_the_operator_as_a_traceback(tmp_path):
    """The batch goes on; the traceback goes to the progress callback (the CLI prints it), not to stderr."""
    (tmp_path / "m.toml").write_text(
        '[batch]\nmount = "prompt"\n[[rigs]]\nname = "r"\nport = "/dev/x"\nfc = "udp:14550"\n[[vehicles]]\nname = "v"\n'
    )
    manifest = load_manifest(tmp_path / "m.toml")
    store = Store(f"sqlite:///{tmp_path / 'fleet.db'}")
    events = []

    def buggy(options, progress=None, stop=None):
        raise ZeroDivisionError("a bug")

    runner = BatchRunner(manifest, store, operator=lambda rig, vehicle: None, calibrate=buggy, progress=events.append)
    outcomes = runner.run()
    assert [o.status for o in outcomes] == ["failed"] and "ZeroDivisionError" in outcomes[0].error
    (event,) = [e for e in events if "traceback" in e]
    assert event["phase"] == "internal error" and "ZeroDivisionError: a bug" in event["traceback"]
    store.close()
