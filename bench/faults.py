"""The fault matrix (issue 14): `mavcal calibrate` on the virtual bench under each fault, and whether it ended safe.

Each row runs a bench of its own (`mavcal sim`, started as the tests start it) and one `mavcal calibrate` on it.
The fault comes from the bench's truth file (link loss, an outage, an FC that resets mid-upload, a servo overload,
corrupted servo status packets: the plan runs from about 117 to 212 simulated s) or from a signal sent once the
session has reached a phase (SIGINT once, SIGINT twice 0.3 s apart, SIGKILL), the phase seen in what the session
writes into its bundle. After the run, as a judge outside the session:
  rig     the servos read over the bus: safe when torque is off and nothing moves (after SIGKILL nothing can
          switch the torque off: safe when nothing moves)
  params  every parameter read from the FC, against the backup and against the backup with the upload, leaving
          out what the firmware writes by itself (mavcal.params.upload.firmware_owned). The upload may stay only
          after a passed verdict. When the journal names an unfinished upload (SIGKILL), the restore command it
          names is run and the vehicle must then hold the backup
  record  every .tlog of the bundle through mavcal's replay and every rig_*.npz through its rig-log reader
safe = no traceback and an exit code of mavcal's (130 after SIGINT, -9 after SIGKILL), the rig safe, the vehicle
as described, every recording readable.

    PYTHONPATH=. python bench/faults.py [--rows SUBSTRING ...] [--jobs 2] [--speedup 5] [--flavour px4] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import dynamixel_sdk as dxl
import tomli_w

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mavcal.errors import MavcalError  # noqa: E402
from mavcal.mavlink_bridge import connect, replay  # noqa: E402
from mavcal.params import files  # noqa: E402
from mavcal.params.autopilot import autopilot  # noqa: E402
from mavcal.params.upload import read_all  # noqa: E402
from mavcal.service import journal  # noqa: E402
from mavcal.service.bundle import load_rig_log  # noqa: E402
from tests.simbench import default_truth, run_bench  # noqa: E402
from tests.vehicle_params import changed_parameters  # noqa: E402

MID_PLAN = 150.0  #: simulated s, inside the calibration plan
MAVCAL_CODES = {0, 2, 3, 4, 5, 6, 7, 8, 130}
SIGINT_CODE, SIGKILL_CODE = 130, -signal.SIGKILL
SECOND_SIGINT_S = 0.3  #: host s between the two SIGINTs: the second lands in the clean-up of the first

#: phase -> (what in the bundle says the session is in it, host s to wait after that)
PHASES: dict[str, tuple[Callable[[Path], bool], float]] = {
    "connect": (lambda b: b.is_dir(), 0.5),
    "verify_before": (lambda b: (b / "verify_before.tlog").exists(), 3.0),
    "calibration": (lambda b: (b / "calibration.tlog").exists(), 5.0),
    "fit": (lambda b: (b / "rig_calibration.npz").exists(), 0.3),
    "upload": (lambda b: journal.read(b).get("state") == journal.CHANGING, 0.0),
    "verify_after": (lambda b: (b / "verify_after.tlog").exists(), 3.0),
}


#: phase -> what the bundle shows afterwards of a session that got there (a truth fault fires only if it did)
GOT_THERE = {"calibration": lambda b: (b / "calibration.tlog").exists(), "upload": lambda b: bool(journal.read(b))}


@dataclass(frozen=True)
class Row:
    name: str
    truth: dict = field(default_factory=dict)  #: {table: {key: value}} merged into the default truth
    signal: str = ""  #: "", "sigint", "sigint2", "sigkill"
    phase: str = ""  #: where the signal is sent, or (GOT_THERE) where the truth's fault fires


def rows() -> list[Row]:
    out = [
        Row("link loss 5 %", {"link": {"loss": 0.05}}),
        Row("link loss 20 %", {"link": {"loss": 0.20}}),
        Row("outage 2 s mid-plan", {"link": {"outage": [MID_PLAN, MID_PLAN + 2]}}, phase="calibration"),
        Row("outage 10 s mid-plan", {"link": {"outage": [MID_PLAN, MID_PLAN + 10]}}, phase="calibration"),
        Row("FC reset mid-upload", {"fc": {"reset_at_param_set": 5}}, phase="upload"),
        Row("servo overload mid-plan", {"rig.pitch": {"overload_at_s": MID_PLAN}}, phase="calibration"),
        Row(
            "corrupt status mid-plan",
            {"rig": {"status_corrupt_probability": 0.3, "status_fault_window": [MID_PLAN, MID_PLAN + 30]}},
            phase="calibration",
        ),
    ]
    for kind, label in (("sigint", "SIGINT"), ("sigint2", "SIGINT x2"), ("sigkill", "SIGKILL")):
        out += [Row(f"{label} in {phase}", signal=kind, phase=phase) for phase in PHASES]
    return out


@dataclass
class Outcome:
    row: Row
    exit: str = "-"
    rig: str = "-"
    params: str = "-"
    journal: str = "-"
    record: str = "-"
    safe: bool = False
    wall_s: float = 0.0
    why: list[str] = field(default_factory=list)


def truth_file(row: Row, folder: Path) -> Path:
    truth = tomllib.loads(default_truth(3))
    for where, values in row.truth.items():
        table = truth
        for key in where.split("."):
            table = table.setdefault(key, {})
        table.update(values)
    path = folder / "truth.toml"
    path.write_text(tomli_w.dumps(truth))
    return path


def send_signals(proc: subprocess.Popen, row: Row, bundle: Path) -> bool:
    """Wait for the row's phase, then signal; False if the session ended before it got there."""
    reached, wait = PHASES[row.phase]
    while not reached(bundle):
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    time.sleep(wait)
    if row.signal == "sigkill":
        proc.send_signal(signal.SIGKILL)
        return True
    proc.send_signal(signal.SIGINT)
    if row.signal == "sigint2":
        time.sleep(SECOND_SIGINT_S)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    return True


def rig_state(serial: str, killed: bool) -> tuple[str, bool]:
    """Torque, motion and position of the three servos over the bus, and whether that is safe."""
    port, packets = dxl.PortHandler(serial), dxl.PacketHandler(2.0)
    if not (port.openPort() and port.setBaudRate(57600)):
        return "bus did not open", False

    def read(size: int, dxl_id: int, address: int) -> int | None:
        for _ in range(20):  # a corrupting bus may still be in its fault window
            value, comm, _ = getattr(packets, f"read{size}ByteTxRx")(port, dxl_id, address)
            if comm == dxl.COMM_SUCCESS:
                return value
        return None

    try:
        deadline = time.monotonic() + 10.0
        while True:  # a killed session's last move runs on to its goal: give it time to end
            torque, moving, position = ([read(n, i, a) for i in (1, 2, 3)] for n, a in ((1, 64), (1, 122), (4, 132)))
            if None in torque + moving + position:
                return f"servos did not answer (torque {torque}, moving {moving})", False
            if not any(moving) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    finally:
        port.closePort()
    position = [p - (1 << 32) if p >= 1 << 31 else p for p in position]
    text = f"torque {'off' if not any(torque) else f'ON {torque}'}, {'MOVING' if any(moving) else 'still'}, {position}"
    return text, not any(moving) and (killed or not any(torque))


@dataclass(frozen=True)
class Setup:
    speedup: float
    flavour: str


def vehicle_params(fc: str, flavour: str) -> dict[str, float]:
    with connect(fc, timeout=60) as vehicle:
        vehicle.wait_started(autopilot(flavour).started_params, timeout=60.0)
        return read_all(vehicle)


def params_state(bundle: Path, fc: str, flavour: str, exit_code: int, killed: bool) -> tuple[str, bool]:
    """What the vehicle holds now (backup / upload / n differ); after SIGKILL, restored through the journal when it
    names an unfinished upload (a session that lived to clean up must have put the backup back itself)."""
    backups = sorted((bundle / "params").glob("backup-*.params"))
    if not backups:  # nothing was read, so nothing was changed: the vehicle must answer like before
        return "no backup taken", True
    backup = files.read(backups[0]).values
    calibration = bundle / "calibration.json"
    projection = (json.loads(calibration.read_text()).get("projection") if calibration.exists() else None) or {}
    upload = {**backup, **projection["values"]} if "values" in projection else None
    now = vehicle_params(fc, flavour)
    if not changed_parameters(backup, now, flavour):
        return "backup", True
    held = upload is not None and not changed_parameters(upload, now, flavour)
    if held and (exit_code == 0 or journal.read(bundle).get("state") == journal.KEPT):
        return "upload (kept)", True
    differ = "upload" if held else f"{len(changed_parameters(backup, now, flavour))} differ"
    if not killed or journal.unfinished(bundle) is None:
        return f"{differ}, not the backup", False
    named = json.loads(journal.path_of(bundle).read_text())["backup"]
    command = [sys.executable, "-m", "mavcal", "params", "restore", named, "--fc", fc]
    put_back = subprocess.run(command, capture_output=True, text=True, timeout=300)
    again = changed_parameters(backup, vehicle_params(fc, flavour), flavour)
    after = f"{len(again)} differ" if again else "backup"
    text = f"{differ}; the journal's restore: exit {put_back.returncode}, {after}"
    return text, put_back.returncode == 0 and not again


def recordings(bundle: Path) -> tuple[str, bool]:
    """Every .tlog through replay and every rig log through its reader: 'n/m' and whether all read."""
    found = sorted(bundle.glob("*.tlog")) + sorted(bundle.glob("rig_*.npz"))
    bad = []
    for path in found:
        try:
            replay(path) if path.suffix == ".tlog" else load_rig_log(path)
        except MavcalError as exc:
            bad.append(f"{path.name}: {exc}")
        except Exception as exc:  # noqa: BLE001 - a reader that crashes is what this column is for
            bad.append(f"{path.name}: CRASH {type(exc).__name__}: {exc}")
    return f"{len(found) - len(bad)}/{len(found)} read" + (f" ({'; '.join(bad)})" if bad else ""), not bad


def run_row(row: Row, folder: Path, setup: Setup) -> Outcome:
    outcome, start = Outcome(row), time.monotonic()
    try:
        judge(row, folder, setup, outcome)
    except Exception as exc:  # noqa: BLE001 - the judge itself failed: the row is not shown safe, the matrix goes on
        outcome.why.append(f"judge failed: {type(exc).__name__}: {exc}")
    outcome.safe = not outcome.why
    outcome.wall_s = time.monotonic() - start
    return outcome


def judge(row: Row, folder: Path, setup: Setup, outcome: Outcome) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    bundle = folder / "session"
    truth = truth_file(row, folder)
    with run_bench(truth=truth, speedup=setup.speedup, flavour=setup.flavour, workdir=folder / "bench") as bench:
        cmd = [sys.executable, "-m", "mavcal", "calibrate", "--fc", bench.fc, "--rig", bench.serial]
        with open(folder / "stdout.txt", "w") as out, open(folder / "stderr.txt", "w") as err:
            proc = subprocess.Popen([*cmd, "--out", str(bundle), "--quiet"], stdout=out, stderr=err, cwd=ROOT)
            signalled = send_signals(proc, row, bundle) if row.signal else True
            code = proc.wait(timeout=1200)
        signalled = signalled and (bool(row.signal) or not row.phase or GOT_THERE[row.phase](bundle))
        stderr = (folder / "stderr.txt").read_text(errors="replace")
        killed = row.signal == "sigkill"
        expected = {SIGKILL_CODE} if killed else {SIGINT_CODE} if row.signal else MAVCAL_CODES
        outcome.exit = str(code) + ("" if signalled else " (ended before the phase)")
        if not signalled:
            outcome.why.append("the session ended before the phase")
        if code not in expected or "Traceback" in stderr:
            outcome.why.append(f"exit {code}: {(stderr.strip().splitlines() or [''])[-1]}")
        outcome.rig, rig_ok = rig_state(bench.serial, killed)
        outcome.journal = journal.read(bundle).get("state", "none")
        outcome.params, params_ok = params_state(bundle, bench.fc, setup.flavour, code, killed)
        outcome.record, record_ok = recordings(bundle)
    outcome.why += [what for ok, what in ((rig_ok, "rig"), (params_ok, "params"), (record_ok, "record")) if not ok]


def line(o: Outcome) -> str:
    safe = "yes" if o.safe else f"NO ({', '.join(o.why)})"
    return " | ".join([o.row.name, o.exit, o.rig, o.params, o.journal, o.record, safe, f"{o.wall_s:.0f}"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", nargs="*", default=[], help="run only rows whose name contains one of these")
    parser.add_argument("--jobs", type=int, choices=(1, 2), default=2, help="rows at a time (a 2-core machine)")
    parser.add_argument("--speedup", type=float, default=5.0, help="bench speed-up (keep it <= 5)")
    parser.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot", help="the bench's firmware")
    parser.add_argument("--out", type=Path, help="keep every row's bench, bundle and output here")
    args = parser.parse_args()
    chosen = [r for r in rows() if not args.rows or any(s.lower() in r.name.lower() for s in args.rows)]
    out = args.out or Path(tempfile.mkdtemp(prefix="mavcal-faults-"))
    start = time.monotonic()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        setup = Setup(args.speedup, args.flavour)
        futures = [pool.submit(run_row, r, out / r.name.replace(" ", "_").replace("%", "pc"), setup) for r in chosen]
        for done in as_completed(futures):  # as they come, for a long run
            print(line(done.result()), file=sys.stderr, flush=True)
        outcomes = [f.result() for f in futures]
    head = ("row", "exit", "rig after", "vehicle after", "journal", "recordings", "safe", "wall s")
    print(" | ".join(head))
    print(" | ".join("---" for _ in head))
    for o in outcomes:
        print(line(o))
    safe = sum(o.safe for o in outcomes)
    print(f"\n{safe}/{len(outcomes)} rows safe; wall time {time.monotonic() - start:.0f} s with {args.jobs} at a time, "
          f"{args.flavour}, speed-up {args.speedup:g}; bundles in {out}")  # fmt: skip
    return 0 if safe == len(outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
