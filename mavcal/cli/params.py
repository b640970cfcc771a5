"""Subcommands of this room; handlers import their heavy modules lazily so `mavcal --help` stays quick.

mavcal params diff A B                 what differs between two parameter files
mavcal params export SRC OUT           convert a parameter file (or --fc: the vehicle's set) to OUT's format
mavcal params restore BACKUP --fc C    put a backup back on the vehicle
mavcal params upload SESSION --fc C    upload a finished session's parameters safely (also `mavcal upload`)
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from mavcal.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    """Add this room's subcommands (each sets ``func(args) -> int``)."""
    params = sub.add_parser("params", help="autopilot parameter files: diff, export, restore, upload")
    psub = params.add_subparsers(dest="params_command", metavar="ACTION", required=True)

    p = psub.add_parser("diff", help="show the parameters that differ between two files (stored float32 values)")
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.set_defaults(func=_diff)

    p = psub.add_parser("export", help="write a parameter file (.param, .parm, .params or .json by OUT's suffix)")
    p.add_argument("source", type=Path, nargs="?", help="a parameter file to convert (or use --fc)")
    p.add_argument("out", type=Path)
    p.add_argument("--fc", help="read every parameter from this vehicle instead, e.g. udpin:127.0.0.1:14550")
    _vehicle_options(p)
    p.add_argument("--format", choices=["mission_planner", "mavproxy", "qgc", "json"], help="override OUT's suffix")
    p.set_defaults(func=_export)

    p = psub.add_parser("restore", help="restore a backup (e.g. SESSION/params/backup-*.params) onto the vehicle")
    p.add_argument("backup", type=Path)
    _fc(p)
    p.set_defaults(func=_restore)

    for parent in (psub, sub):
        if parent is sub and "upload" in sub.choices:
            continue  # another room already offers a top-level upload
        p = parent.add_parser(
            "upload", help="upload a finished session's parameters (backup, verify, restore on failure)"
        )
        p.add_argument("session", type=Path, help="the session folder (holds params/ardupilot.param or px4.params)")
        _fc(p)
        p.set_defaults(func=_upload)


def _fc(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fc", required=True, help="the vehicle's connection, e.g. udpin:127.0.0.1:14550")
    _vehicle_options(p)


def _vehicle_options(p: argparse.ArgumentParser) -> None:
    """Which vehicle on the link, and how to talk to it: shared by every FC command of this room."""
    p.add_argument("--fc-sysid", type=int, metavar="N", help="the vehicle's MAVLink system id when several answer")
    key = p.add_mutually_exclusive_group()
    key.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing: 64 hex digits or a passphrase")
    key.add_argument("--signing-key-file", type=Path, metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument(
        "--timeout", type=_seconds, default=10.0, help="seconds to wait for the heartbeat (default 10)"
    )


def _connect(args: argparse.Namespace, fc: str):
    """The vehicle of ``fc`` (``--fc-sysid``, signing), its sysid and identity printed: one vehicle per command."""
    from mavcal.mavlink_bridge import connect
    from mavcal.mavlink_bridge.vehicle import key_from_text

    key = key_from_text(args.signing_key) if args.signing_key is not None else args.signing_key_file
    vehicle = connect(fc, sysid=args.fc_sysid, timeout=getattr(args, "timeout", 10.0), signing_key=key)
    ident = vehicle.identity
    print(f"vehicle: sysid {ident.sysid} component {ident.compid}, {ident.autopilot}, uid {ident.uid}", flush=True)
    return vehicle


def _seconds(text: str) -> float:
    """An argparse type: a finite positive number of seconds (nan would wait forever)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


def _diff(args: argparse.Namespace) -> int:
    from mavcal.params import files

    changes = files.diff(files.read(args.a).values, files.read(args.b).values)
    for c in changes:
        before = "-" if c.before is None else files.format_value(c.before)
        after = "-" if c.after is None else files.format_value(c.after)
        print(f"{c.name:<16} {before:>16} -> {after}")
    print(f"{len(changes)} parameters differ" if changes else "no differences")
    return 0


def _export(args: argparse.Namespace) -> int:
    from mavcal.params import files

    if (args.source is None) == (args.fc is None):
        raise InputError("params export: give either a SOURCE file or --fc, not both")
    if args.fc:
        from mavcal.params.upload import read_all

        with _connect(args, args.fc) as vehicle:
            values, types = read_all(vehicle), dict(vehicle.params.types)
            ids = {"sysid": vehicle.identity.sysid, "compid": vehicle.identity.compid}
    else:
        source = files.read(args.source)
        values, types, ids = source.values, source.types, {}
    path = files.write(args.out, values, args.format, types=types, **ids)
    print(f"wrote {len(values)} parameters to {path}")
    return 0


def _restore(args: argparse.Namespace) -> int:
    from mavcal.params import files
    from mavcal.params.upload import restore
    from mavcal.service import journal

    saved = files.read(args.backup).values  # refuse a malformed or empty backup before connecting
    if not saved:
        raise InputError(f"{args.backup}: no parameters in it; nothing to restore")
    with _connect(args, args.fc) as vehicle:
        if not set(saved) & set(vehicle.params.fetch_all()):
            ident = vehicle.identity
            raise InputError(
                f"{args.backup}: none of its {len(saved)} parameters exist on this vehicle (sysid {ident.sysid}, "
                f"{ident.autopilot}): a backup of another firmware? Nothing was restored"
            )
        restored = restore(vehicle, args.backup)
    bundle = Path(args.backup).resolve().parent.parent  # a session's own backup: its journal is settled now
    if journal.read(bundle).get("backup") == str(Path(args.backup).resolve()):
        journal.Journal(bundle, args.fc)(journal.RESTORED, Path(args.backup))
    print(f"restored {len(restored)} parameters from {args.backup}" + (": " + ", ".join(restored) if restored else ""))
    return 0


def _upload(args: argparse.Namespace) -> int:
    from mavcal.cli.calibrate import warn_unfinished
    from mavcal.params import files
    from mavcal.params.autopilot import autopilot
    from mavcal.params.upload import upload
    from mavcal.service.journal import KEPT, Journal

    if not args.session.is_dir():
        raise InputError(f"{args.session} is not a session folder")
    warn_unfinished(args.session)
    journal = Journal(args.session, args.fc)
    with _connect(args, args.fc) as vehicle:
        name = autopilot(vehicle.identity.autopilot).param_files[0]
        path = args.session / "params" / name
        if not path.is_file():
            raise InputError(f"{args.session} has no params/{name} for this {vehicle.identity.autopilot} vehicle")
        report = upload(vehicle, files.read(path).values, args.session, journal=journal)
        journal(KEPT)  # uploaded by hand: no verdict follows
    print(report.summary())
    return 0
