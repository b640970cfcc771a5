"""The `mavcal` command: one parser per command group (this package), one error boundary (main)."""

from __future__ import annotations

import argparse
import sys

from mavcal import __version__
from mavcal.cli import calibrate as service_cli
from mavcal.cli import params as params_cli
from mavcal.cli import rig as rig_cli
from mavcal.errors import MavcalError, UserAbort
from mavcal.sim import cli as sim_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mavcal", description="Rig calibration of autopilot IMUs (accel, gyro, compass) over MAVLink."
    )
    parser.add_argument("--version", action="version", version=f"mavcal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for room in (service_cli, rig_cli, params_cli, sim_cli):
        room.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("mavcal: interrupted", file=sys.stderr)
        return UserAbort.exit_code
    except MavcalError as exc:
        print(f"mavcal: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
