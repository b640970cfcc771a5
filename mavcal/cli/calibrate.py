"""`mavcal calibrate`, `demo`, `fit`, `report`; registers the fleet commands of mavcal.cli.fleet."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from mavcal.params import AUTOPILOT_NAMES
from mavcal.service import options

#: calibrate's own flags, not session options: how to run and what to print
CLI_ONLY = ("sim", "quiet", "json", "truth", "seed", "speedup", "flavour")


def _add_calibrate_options(p: argparse.ArgumentParser, *, demo: bool) -> None:
    """The session's options from their one definition (mavcal.service.options), then the CLI's own."""
    groups: dict[str, argparse._MutuallyExclusiveGroup] = {}
    for f in options.options("cli"):
        spec, kind = f.metadata["spec"], options.kind(f)
        if demo and f.name == "fc":
            continue
        flag = "--" + f.name.replace("_", "-")
        if spec.exclusive and spec.exclusive not in groups:
            groups[spec.exclusive] = p.add_mutually_exclusive_group()
        where = groups[spec.exclusive] if spec.exclusive else p
        if kind is bool:
            pair = p.add_mutually_exclusive_group()
            pair.add_argument(flag, dest=f.name, action="store_true", default=f.default, help=spec.help)
            negative = flag.replace("--", "--no-", 1)
            pair.add_argument(negative, dest=f.name, action="store_false", help=f"the opposite of {flag}")
        elif kind is dict:
            where.add_argument(
                flag.removesuffix("s"), dest=f.name, action="append", type=_pair, metavar="NAME=VALUE",
                help=spec.help + " (repeatable)",
            )  # fmt: skip
        else:
            default = None if f.default is dataclasses.MISSING else f.default
            where.add_argument(flag, type=_value(kind), default=default, choices=spec.choices, help=spec.help)
    if not demo:
        p.add_argument("--sim", action="store_true", help="start the virtual bench and calibrate it (the demo)")
    p.add_argument("--quiet", action="store_true", help="no progress, only the verdict")
    p.add_argument("--json", action="store_true", help="print the verdict as JSON")
    bench = p.add_argument_group("virtual bench (with --sim / demo)")
    bench.add_argument("--truth", type=Path, help="the bench's truth file")
    bench.add_argument("--seed", type=int, help="draw the bench's sensor errors from this seed")
    bench.add_argument("--speedup", type=float, default=5.0, help="bench clock speed-up (default 5)")
    bench.add_argument("--flavour", choices=AUTOPILOT_NAMES, default="ardupilot")


def _value(kind: type):
    """An argparse type: the text as ``kind`` (integers also in hex); ranges are checked with the other
    inputs (mavcal.service.inputs), as for the API and the manifest."""

    def parse(text: str):
        try:
            return int(text, 0) if kind is int else kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None

    parse.__name__ = kind.__name__
    return parse


def _pair(text: str) -> tuple[str, float]:
    """NAME=NUMBER, e.g. a threshold."""
    name, _, number = text.partition("=")
    try:
        value = float(number)
    except ValueError:
        value = None
    if not name.strip() or value is None:
        raise argparse.ArgumentTypeError(f"expected NAME=NUMBER, got {text!r}")
    return name.strip(), value


def calibrate_options(args: argparse.Namespace) -> options.CalibrateOptions:
    """The session's options from parsed flags (every CLI option by its name)."""
    given = {f.name: getattr(args, f.name) for f in options.options("cli") if hasattr(args, f.name)}
    given["fc"] = given.get("fc") or ""
    given["thresholds"] = dict(given.get("thresholds") or [])
    return options.CalibrateOptions(**given)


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
    p = sub.add_parser("export", help="export a session's full model (Kalibr/OpenVINS IMU YAML or plain JSON)")
    p.add_argument("session", type=Path)
    p.add_argument("--format", choices=["kalibr", "json"], default="kalibr", dest="fmt")
    p.add_argument("--out", type=Path, help="file to write (default: in the session folder)")
    p.set_defaults(func=_export)
    from mavcal.cli import fleet as fleet_cli

    fleet_cli.register(sub)


def _calibrate(args: argparse.Namespace) -> int:
    import contextlib

    from mavcal.cli.progress import ConsoleProgress
    from mavcal.cli.verdict_table import print_verdict
    from mavcal.errors import InputError
    from mavcal.service.inputs import check_inputs, check_options
    from mavcal.service.session import calibrate

    if not args.sim and not args.fc:
        raise InputError("--fc is required (e.g. --fc udp:14550), or --sim for the virtual bench")
    opts = calibrate_options(args)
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


def warn_unfinished(session: Path) -> None:
    """A session whose upload never settled (killed mid-way): say so, and how to put the vehicle back."""
    from mavcal.service.journal import unfinished

    message = unfinished(session)
    if message is not None:
        print(f"mavcal: warning: {message}", file=sys.stderr, flush=True)


def _fit(args: argparse.Namespace) -> int:
    from mavcal.service.session import refit

    warn_unfinished(args.session)
    path = refit(args.session)
    print(f"refitted: {path}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from mavcal.service.report import build_report

    warn_unfinished(args.session)
    print(f"report: {build_report(args.session)}")
    return 0


def _export(args: argparse.Namespace) -> int:
    from mavcal.service.export import export

    warn_unfinished(args.session)
    print(f"exported: {export(args.session, args.fmt, args.out)}")
    return 0
