"""The `mavcal` command: one parser per command group (this package), one error boundary (main)."""

from __future__ import annotations

import argparse
import os
import signal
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
    except (KeyboardInterrupt, UserAbort) as exc:
        # stopping already: another Ctrl-C while Python winds down (about a second) would make the exit a death by
        # SIGINT instead of 130
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print(f"mavcal: {one_line(str(exc)) or 'interrupted'}", file=sys.stderr)
        return UserAbort.exit_code
    except MavcalError as exc:
        print(f"mavcal: {one_line(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except Exception as exc:  # noqa: BLE001 - the one boundary: a bug is one line and a log, never a traceback
        log = _write_traceback(argv)
        what = f"{type(exc).__name__}: {one_line(str(exc))}"
        print(f"mavcal: internal error ({what}); traceback in {log}", file=sys.stderr)
        return 1


def one_line(text: str, limit: int = 500) -> str:
    """A message on one line, cut to ``limit`` characters."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _write_traceback(argv: list[str] | None) -> str:
    """The current exception's traceback, with the command line, in a new temp file; its path."""
    import tempfile
    import traceback

    fd, path = tempfile.mkstemp(prefix="mavcal-crash-", suffix=".log")
    with os.fdopen(fd, "w") as fh:
        fh.write(f"mavcal {__version__}: {' '.join(sys.argv if argv is None else ['mavcal', *argv])}\n")
        traceback.print_exc(file=fh)
    return path


if __name__ == "__main__":
    sys.exit(main())
