"""`mavcal fleet run|status|report`, `mavcal history UID` and `mavcal serve`: wiring only.

Where the store is: ``--store URL``, else the manifest's ``batch.store``, else ``$MAVCAL_STORE``, else
``fleet.db`` in the current folder.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import threading
from pathlib import Path
from typing import Any

DEFAULT_STORE = "sqlite:///fleet.db"


def register(sub: argparse._SubParsersAction) -> None:
    """Add `fleet`, `history` and `serve` (each sets ``func(args) -> int``)."""
    fleet = sub.add_parser("fleet", help="calibrate many FCs in a batch; status and reports")
    fleet_sub = fleet.add_subparsers(dest="fleet_command", metavar="ACTION", required=True)

    run = fleet_sub.add_parser("run", help="run (or resume) the batch of a manifest")
    run.add_argument("manifest", type=Path, help="fleet manifest (TOML, see mavcal.fleet.manifest)")
    _store_option(run)
    run.add_argument("--retry-failed", action="store_true", help="calibrate failed vehicles again")
    run.add_argument("--quiet", action="store_true", help="no progress lines, only the summary")
    run.set_defaults(func=cmd_fleet_run)

    status = fleet_sub.add_parser("status", help="where each vehicle of a batch stands")
    status.add_argument("manifest", type=Path, nargs="?", help="the manifest (for its batch and store)")
    _store_option(status)
    status.add_argument("--batch", help="batch name (default: the manifest's; without either: every batch)")
    status.set_defaults(func=cmd_fleet_status)

    report = fleet_sub.add_parser("report", help="a batch's results as HTML and/or CSV")
    report.add_argument("manifest", type=Path, nargs="?", help="the manifest (for its batch and store)")
    _store_option(report)
    report.add_argument("--batch", help="batch name (default: the manifest's)")
    report.add_argument("--html", type=Path, help="write a self-contained HTML page here")
    report.add_argument("--csv", type=Path, help="write a CSV table here")
    report.set_defaults(func=cmd_fleet_report)

    history = sub.add_parser("history", help="every calibration of one FC and how far it drifted")
    history.add_argument("uid", type=_uid, help="the FC's uid (decimal or 0x hex)")
    _store_option(history)
    history.add_argument("--manifest", type=Path, help="take the store from this manifest")
    history.add_argument("--k", type=float, default=3.0, help="flag moves beyond k combined sigma (default 3)")
    history.add_argument("--json", action="store_true", help="print history and drift as JSON")
    history.add_argument("--plot", type=Path, metavar="FILE", help="also write a drift chart (PNG) to FILE")
    history.set_defaults(func=cmd_history)

    serve = sub.add_parser("serve", help="the calibration service (HTTP API with bearer token)")
    serve.add_argument("--manifest", type=Path, help="the station's rigs (and store) from a manifest")
    _store_option(serve)
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8321, help="TCP port (default 8321)")
    serve.add_argument("--token", default=os.environ.get("MAVCAL_TOKEN"), help="bearer token (or $MAVCAL_TOKEN)")
    serve.add_argument("--out", type=Path, default=Path("mavcal-sessions"), help="folder for job bundles")
    serve.add_argument("--plans", type=Path, help="folder of the plan files a job may name (default: named plans only)")
    serve.set_defaults(func=cmd_serve)


def _store_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", help="SQLAlchemy URL of the results store (sqlite:///FILE, postgresql+psycopg://…)")


def _uid(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a uid: {text!r} (decimal or 0x hex)") from None
    if not 0 <= value < 2**64:
        raise argparse.ArgumentTypeError(f"uid {text} out of range 0..2**64-1")
    return value


def _open_store(args: argparse.Namespace, manifest=None):
    from mavcal.fleet.store import Store

    url = args.store or (manifest.batch.store if manifest else None) or os.environ.get("MAVCAL_STORE")
    return Store(url or DEFAULT_STORE)


def _manifest(path: Path | None):
    if path is None:
        return None
    from mavcal.fleet.manifest import load_manifest

    return load_manifest(path)


# -- fleet run ---------------------------------------------------------------------------------------


def cmd_fleet_run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from mavcal.fleet.batch import BatchRunner

    manifest = _manifest(args.manifest)
    store = _open_store(args, manifest)
    console = Console()
    stop = threading.Event()
    prompt_lock = threading.Lock()

    def operator(rig, vehicle) -> None:
        uid = f" (uid {vehicle.uid})" if vehicle.uid is not None else ""
        line = f"mount {vehicle.name}{uid} on {rig.name}"
        if manifest.batch.mount == "detect":
            print(f"{line}: waiting for its heartbeat on {vehicle.connection or rig.fc}", flush=True)
            return
        with prompt_lock:
            print(f"{line}, then press Enter", flush=True)
            _wait_for_enter(stop)

    last_phase: dict[str, str] = {}

    def progress(event: dict[str, Any]) -> None:
        if "traceback" in event:  # a bug, not a failure of the vehicle: show it whole, even with --quiet
            print(event["traceback"], file=sys.stderr, flush=True)
        key = f"{event['rig']}/{event['vehicle']}"
        phase = str(event.get("phase", ""))
        if args.quiet or last_phase.get(key) == phase:
            return
        last_phase[key] = phase
        print(f"[{event['rig']}] {event['vehicle']}: {phase}", flush=True)

    runner = BatchRunner(
        manifest, store, operator=operator, progress=progress, stop=stop, retry_failed=args.retry_failed
    )
    try:
        outcomes = runner.run()
    finally:
        store.close()
    _summary(console, manifest.batch.name, outcomes)
    return batch_exit_code(outcomes)


def batch_exit_code(outcomes) -> int:
    """0 when every vehicle is done; else the first failed vehicle's code (130 if any was not reached)."""
    from mavcal.errors import UserAbort

    if any(o.status == "pending" for o in outcomes):
        return UserAbort.exit_code
    failed = [o for o in outcomes if o.status == "failed"]
    return (failed[0].exit_code or 1) if failed else 0


def _wait_for_enter(stop: threading.Event) -> None:
    """Read one line from stdin without blocking Ctrl-C handling (the batch may be stopped meanwhile)."""
    from mavcal.errors import UserAbort

    while not stop.is_set():
        ready, _, _ = select.select([sys.stdin], [], [], 0.2)
        if ready:
            if not sys.stdin.readline():
                raise UserAbort("stdin closed while waiting for the operator")
            return
    raise UserAbort("batch stopped while waiting for the operator")


def _summary(console, batch: str, outcomes) -> None:
    from rich.table import Table

    table = Table(title=f"batch {batch}")
    for column in ("vehicle", "rig", "status", "uid", "session", "exit", "verified", "note"):
        table.add_column(column)
    style = {"done": "green", "failed": "red", "pending": "yellow"}
    for o in outcomes:
        note = "finished earlier (not redone)" if o.resumed else (o.error or "")
        table.add_row(
            o.vehicle,
            o.rig or "",
            f"[{style.get(o.status, '')}]{o.status}[/]",
            "" if o.uid is None else str(o.uid),
            "" if o.session_id is None else str(o.session_id),
            "" if o.exit_code is None else str(o.exit_code),
            {True: "yes", False: "no", None: ""}[o.verification_passed],
            note,
        )
    console.print(table)


# -- fleet status / report ---------------------------------------------------------------------------


def cmd_fleet_status(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    manifest = _manifest(args.manifest)
    store = _open_store(args, manifest)
    try:
        batch = args.batch or (manifest.batch.name if manifest else None)
        batches = [batch] if batch else store.batches()
        console = Console()
        for name in batches:
            entries = store.batch_entries(name)
            if manifest is not None and name == manifest.batch.name:
                for vehicle in manifest.vehicles:  # vehicles the batch has not reached yet
                    entries.setdefault(vehicle.name, {"rig": vehicle.rig, "status": "pending", "session_id": None})
            table = Table(title=f"batch {name}")
            for column in ("vehicle", "rig", "status", "session", "updated"):
                table.add_column(column)
            for vehicle, entry in entries.items():
                table.add_row(
                    vehicle,
                    entry["rig"] or "",
                    entry["status"],
                    "" if entry["session_id"] is None else str(entry["session_id"]),
                    entry.get("updated_at") or "",
                )
            console.print(table)
        if not batches:
            console.print("no batches in the store")
    finally:
        store.close()
    return 0


def cmd_fleet_report(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from mavcal.errors import InputError
    from mavcal.fleet.report import COLUMNS, batch_rows, format_cell, write_csv, write_html

    manifest = _manifest(args.manifest)
    batch = args.batch or (manifest.batch.name if manifest else None)
    if batch is None:
        raise InputError("fleet report: give a MANIFEST or --batch NAME")
    store = _open_store(args, manifest)
    try:
        rows = batch_rows(store, batch)
    finally:
        store.close()
    if not rows:
        raise InputError(f"fleet report: no batch {batch!r} in the store")
    if args.csv:
        write_csv(rows, args.csv)
        print(f"csv={args.csv}")
    if args.html:
        write_html(rows, args.html, f"mavcal fleet report: batch {batch}")
        print(f"html={args.html}")
    if not (args.csv or args.html):
        table = Table(title=f"batch {batch}")
        shown = [c for c in COLUMNS if c not in ("batch", "bundle")]
        for column in shown:
            table.add_column(column)
        for row in rows:
            table.add_row(*(format_cell(row[c]) for c in shown))
        Console().print(table)
    return 0


# -- history / serve ---------------------------------------------------------------------------------


def cmd_history(args: argparse.Namespace) -> int:
    import json

    from rich.console import Console
    from rich.table import Table

    from mavcal.errors import InputError

    store = _open_store(args, _manifest(args.manifest))
    try:
        fc = store.fc(args.uid)
        if fc is None:
            raise InputError(f"no FC with uid {args.uid} in the store {store.url}")
        sessions = store.sessions(uid=args.uid)
        drift = store.drift(args.uid, args.k)
        if args.plot is not None:
            from mavcal.fleet.report import drift_plot

            drift_plot(store.history(args.uid), drift, args.plot, f"FC {fc['uid']:#x}")
    finally:
        store.close()
    if args.json:
        print(json.dumps({"fc": fc, "sessions": sessions, "drift": [d.to_dict() for d in drift]}, indent=2))
        return 0
    console = Console()
    if args.plot is not None:
        console.print(f"drift chart: {args.plot}")
    table = Table(title=f"FC {fc['uid']} ({fc['autopilot'] or '?'}, {fc['board'] or '?'}), last seen {fc['last_seen']}")
    for column in ("session", "vehicle", "rig", "batch", "started", "ok", "exit", "verified", "error"):
        table.add_column(column)
    for s in sessions:
        table.add_row(
            str(s["id"]),
            s["vehicle"] or "",
            s["rig"] or "",
            s["batch"] or "",
            s["started_at"] or "",
            {True: "yes", False: "no", None: ""}[s["ok"]],
            "" if s["exit_code"] is None else str(s["exit_code"]),
            {True: "yes", False: "no", None: ""}[s["verification_passed"]],
            s["error"] or "",
        )
    console.print(table)
    moved = [d for d in drift if d.exceeds]
    if not drift:
        console.print("drift: fewer than two good calibrations")
        return 0
    drift_table = Table(title=f"drift beyond {args.k:g} combined sigma: {len(moved)} of {len(drift)} elements")
    for column in ("sensor", "element", "sessions", "old", "new", "delta", "sigma", "z"):
        drift_table.add_column(column)
    for d in moved:
        drift_table.add_row(
            d.sensor,
            d.element,
            f"{d.from_session}->{d.to_session}",
            f"{d.old:.6g}",
            f"{d.new:.6g}",
            f"{d.delta:+.3g}",
            f"{d.sigma:.3g}",
            f"{d.z:.1f}",
        )
    console.print(drift_table)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from mavcal.server.api import serve

    manifest = _manifest(args.manifest)
    store = _open_store(args, manifest)
    try:
        return serve(
            store,
            manifest.rigs if manifest else [],
            host=args.host,
            port=args.port,
            token=args.token,
            out=args.out,
            plans=args.plans,
            announce=lambda line: print(line, flush=True),
        )
    finally:
        store.close()
