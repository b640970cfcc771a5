"""`mavcal calibrate`, `demo`, `fit`, `report` (and the fleet/service commands of fleet_cli)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _add_calibrate_options(p: argparse.ArgumentParser, *, demo: bool) -> None:
    if not demo:
        p.add_argument("--fc", help="FC connection: udp:14550, udpin:H:P, udpout:H:P, tcp:H:P, /dev/ttyACM0,115200")
        p.add_argument("--sim", action="store_true", help="start the virtual bench and calibrate it (the demo)")
    p.add_argument("--fc-sysid", type=int, help="MAVLink system id of the vehicle when several answer")
    rig = p.add_mutually_exclusive_group()
    rig.add_argument("--rig", help="rig serial port (e.g. /dev/ttyUSB0) with the default rig config")
    rig.add_argument("--rig-config", type=Path, help="rig config TOML (see README)")
    p.add_argument("--plan", default="fast", help="fast (default), paper, or a plan file")
    p.add_argument("--autopilot", choices=["auto", "ardupilot", "px4"], default="auto")
    up = p.add_mutually_exclusive_group()
    up.add_argument("--upload", dest="upload", action="store_true", default=True, help="upload the result (default)")
    up.add_argument("--no-upload", dest="upload", action="store_false", help="fit and verify, change nothing")
    p.add_argument("--out", type=Path, help="session folder (default: a new one under ./mavcal-sessions)")
    p.add_argument("--gravity", type=float, default=9.80665, help="local gravity, m/s² (default: standard)")
    p.add_argument(
        "--field-intensity",
        type=float,
        help="local magnetic field intensity, gauss (default: keep the compass's scale)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress, only the verdict")
    p.add_argument("--json", action="store_true", help="print the verdict as JSON")
    bench = p.add_argument_group("virtual bench (with --sim / demo)")
    bench.add_argument("--truth", type=Path, help="the bench's truth file")
    bench.add_argument("--seed", type=int, help="draw the bench's sensor errors from this seed")
    bench.add_argument("--speedup", type=float, default=5.0, help="bench clock speed-up (default 5)")
    bench.add_argument("--flavour", choices=["ardupilot", "px4"], default="ardupilot")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate the FC on the rig (or the virtual bench with --sim)")
    _add_calibrate_options(p, demo=False)
    p.set_defaults(func=_calibrate)
    p = sub.add_parser("demo", help="calibrate the built-in virtual bench end to end (= calibrate --sim)")
    _add_calibrate_options(p, demo=True)
    p.set_defaults(func=_calibrate, sim=True, fc=None)
    p = sub.add_parser("fit", help="refit a session bundle offline from its recordings")
    p.add_argument("session", type=Path)
    p.set_defaults(func=_fit)
    p = sub.add_parser("report", help="rebuild a session's report.html")
    p.add_argument("session", type=Path)
    p.set_defaults(func=_report)
    from mavcal.service import fleet_cli

    fleet_cli.register(sub)


def _calibrate(args: argparse.Namespace) -> int:
    import contextlib

    from mavcal.errors import InputError
    from mavcal.service.inputs import check_inputs, check_options
    from mavcal.service.progress import ConsoleProgress
    from mavcal.service.session import CalibrateOptions, calibrate
    from mavcal.service.verdict import print_verdict

    if not args.sim and not args.fc:
        raise InputError("--fc is required (e.g. --fc udp:14550), or --sim for the virtual bench")
    opts = CalibrateOptions(
        fc=args.fc or "",
        rig=args.rig,
        rig_config=args.rig_config,
        plan=args.plan,
        autopilot=args.autopilot,
        upload=args.upload,
        out=args.out,
        fc_sysid=args.fc_sysid,
        gravity=args.gravity,
        field_intensity=args.field_intensity,
    )
    check_options(opts)
    with contextlib.ExitStack() as stack:
        if args.sim:
            from mavcal.service.simproc import run_bench

            bench = stack.enter_context(
                run_bench(truth=args.truth, seed=args.seed, speedup=args.speedup, flavour=args.flavour)
            )
            opts.fc, opts.rig, opts.rig_config = bench.fc, bench.serial, None
        inputs = check_inputs(opts)  # usage errors: before any session folder, progress line, rig or FC
        if not args.quiet:
            print(f"rig: {inputs.rig.source}", file=sys.stderr, flush=True)
        with ConsoleProgress(enabled=not (args.quiet or args.json)) as progress:
            result = calibrate(opts, progress=progress, inputs=inputs)
    if args.json:
        json.dump(result.verdict(), sys.stdout, indent=2)
        print()
    else:
        print_verdict(result)
    return result.exit_code


def _fit(args: argparse.Namespace) -> int:
    from mavcal.service.session import refit

    path = refit(args.session)
    print(f"refitted: {path}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from mavcal.service.report import build_report

    print(f"report: {build_report(args.session)}")
    return 0
