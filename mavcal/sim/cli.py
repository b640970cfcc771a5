"""Subcommands of this room; handlers import their heavy modules lazily so `mavcal --help` stays quick."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add this room's subcommands (each sets ``func(args) -> int``)."""
    p = sub.add_parser(
        "sim",
        help="run the virtual bench: an XL330 rig on a serial pty and a virtual autopilot on MAVLink",
        description=(
            "Run the virtual calibration bench until SIGINT/SIGTERM. Prints serial=PATH, mavlink=ENDPOINT "
            "and ready on stdout, one per line."
        ),
    )
    p.add_argument(
        "--truth", metavar="FILE", help="truth TOML, schema in mavcal/sim/truth.py (default: the drawn default truth)"
    )
    p.add_argument("--speedup", type=float, default=1.0, metavar="N", help="simulated seconds per host second")
    p.add_argument(
        "--mavlink",
        default="udpout:127.0.0.1:14550",
        metavar="ENDPOINT",
        help="udpout:HOST:PORT (default udpout:127.0.0.1:14550) or udpin:HOST:PORT",
    )
    p.add_argument("--serial-link", metavar="PATH", help="also make the rig's pty reachable at PATH (a symlink)")
    p.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot", help="autopilot firmware")
    p.add_argument("--seed", type=int, help="draw another default truth (and noise) from this seed")
    p.add_argument("--state-dir", metavar="DIR", help="persist the FC's parameters here (survive a restart)")
    p.add_argument(
        "--write-default-truth", action="store_true", help="print the default truth TOML (for --seed) and exit"
    )
    p.add_argument(
        "--parent-pid", type=int, metavar="PID",
        help="stop when this process (the one that started the bench) is gone, however it died",
    )  # fmt: skip
    p.set_defaults(func=_sim)


def _sim(args: argparse.Namespace) -> int:
    from mavcal.sim.truth import Truth
    from mavcal.sim.virtual_bench import load_truth, run

    if args.write_default_truth:
        print(Truth.default(args.seed).dumps(), end="")
        return 0
    truth = load_truth(args.truth, args.seed)
    return run(
        truth=truth,
        speedup=args.speedup,
        mavlink=args.mavlink,
        serial_link=args.serial_link,
        flavour=args.flavour,
        seed=args.seed,
        state_dir=args.state_dir,
        parent_pid=args.parent_pid,
    )
