"""Subcommands of this room; handlers import their heavy modules lazily so `mavcal --help` stays quick.

mavcal rig setup [--rig PORT] [--baud N]            first run: servo IDs and baud, zero pose, station rig config
mavcal rig check [--rig PORT | --rig-config FILE]   ping, read, print joint angles, a small test motion
mavcal rig zero [--rig-config FILE] [--level-pitch DEG]  record the present pose as zero (and a level's pitch there)
(without --rig/--rig-config: the station's rig config, else the rig found on the serial ports; rig/discovery.py)
mavcal plan show NAME|FILE [--rig-config FILE]      the plan's segments and the rig time it needs
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    """Add this room's subcommands (each sets ``func(args) -> int``)."""
    rig = sub.add_parser("rig", help="the gimbal rig: set it up, check the servos, set the zero")
    rig_sub = rig.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    setup = rig_sub.add_parser(
        "setup", help="first run: find the servos, set their IDs and baud, record the zero, write the station config"
    )
    setup.add_argument("--rig", metavar="PORT", help="serial port of the servo bus (default: find it)")
    setup.add_argument("--baud", type=int, default=57600, help="baud rate to set the servos to (default 57600)")
    setup.add_argument("--config", type=Path, metavar="FILE", help="where to write (default: the station's rig config)")
    setup.set_defaults(func=_setup)
    check = rig_sub.add_parser("check", help="ping the servos, print the joint angles, move each joint a little")
    _rig_options(check)
    check.add_argument("--no-motion", action="store_true", help="only ping and read, do not move")
    check.set_defaults(func=_check)
    zero = rig_sub.add_parser("zero", help="record the present pose (torque off, set by hand) as zero")
    zero.add_argument("--rig-config", metavar="FILE", help="rig config TOML to update (default: the station's)")
    zero.add_argument("--rig", metavar="PORT", help="serial port (overrides the config's bus.port)")
    zero.add_argument(
        "--level-pitch", type=float, metavar="DEG", help="the plate's pitch a level reads at this zero (nose up +)"
    )
    zero.add_argument("--level-sigma", type=float, default=0.05, metavar="DEG", help="the level's 1-sigma (0.05)")
    zero.set_defaults(func=_zero)

    plan = sub.add_parser("plan", help="motion plans")
    plan_sub = plan.add_subparsers(dest="plan_command", metavar="ACTION", required=True)
    show = plan_sub.add_parser("show", help="print a plan's segments and the rig time it needs")
    show.add_argument("plan", metavar="NAME|FILE", help="paper, fast, verify or a plan TOML file")
    show.add_argument("--rig-config", metavar="FILE", help="rig config for the servo profiles (default: defaults)")
    show.add_argument("--imu-rate", type=float, default=100.0, metavar="HZ", help="FC samples per second (100)")
    show.set_defaults(func=_show)


def _rig_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", metavar="PORT", help="serial port of the servo bus (with default settings)")
    p.add_argument("--rig-config", metavar="FILE", help="rig config TOML")


def _config(args: argparse.Namespace):
    from mavcal.rig import discovery

    choice = discovery.resolve(args.rig, args.rig_config)
    print(f"rig: {choice.source}")
    return choice.config


def _setup(args: argparse.Namespace) -> int:
    from mavcal.rig import discovery
    from mavcal.rig.setup import run_setup

    path = args.config or discovery.station_config_path()
    run_setup(args.rig, args.baud, path, ask=_ask, say=lambda line: print(line, flush=True))
    return 0


def _ask(prompt: str) -> str:
    from mavcal.errors import InputError

    try:
        return input(prompt + " ")
    except EOFError:
        raise InputError("rig setup is interactive: it waits for Enter at each step, and stdin ended") from None


def _angles(joints) -> str:
    import numpy as np

    r, p, y = np.rad2deg(joints)
    return f"roll {r:8.3f}  pitch {p:8.3f}  yaw {y:8.3f} deg"


def _check(args: argparse.Namespace) -> int:
    from mavcal.rig.check import check_rig
    from mavcal.rig.config import AXES

    cfg = _config(args)
    result = check_rig(cfg, motion=not args.no_motion)
    print(f"servos on {cfg.port} at {cfg.baud} baud: " + ", ".join(f"{a} ID {cfg.joints[a].id}" for a in AXES))
    print(f"present: {_angles(result.start)}")
    for m in result.moves:
        print(f"moved {m.axis:5s} {m.step_deg:+.1f} deg: {_angles(m.reached)}  (off by {m.error_deg:+.3f} deg)")
    print("rig check passed; torque is off")
    return 0


def _zero(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from mavcal.errors import InputError
    from mavcal.rig import config, discovery
    from mavcal.rig.config import AXES
    from mavcal.rig.setup import read_zero

    path = args.rig_config or discovery.station_config_path()
    if not args.rig_config and not path.exists():
        raise InputError(f"no station rig config at {path}: run `mavcal rig setup`, or give --rig-config FILE")
    cfg = config.load(path)
    if args.rig:
        cfg = cfg.with_port(args.rig)
    zeros = read_zero(cfg, {a: cfg.joints[a].id for a in AXES})
    joints = {a: replace(cfg.joints[a], zero=zeros[a]) for a in AXES}
    level = {"level_pitch_deg": args.level_pitch, "level_sigma_deg": args.level_sigma}
    config.save(replace(cfg, joints=joints, **(level if args.level_pitch is not None else {})), path)
    print(f"zero recorded in {path}: " + ", ".join(f"{a} {zeros[a]}" for a in AXES))
    return 0


def _show(args: argparse.Namespace) -> int:
    from mavcal.rig import config, plans

    plan = plans.resolve(args.plan)
    cfg = config.load(args.rig_config) if args.rig_config else config.RigConfig()
    for i, seg in enumerate(plan.segments):
        print(f"{i:4d}  {plans.describe(seg)}")
    seconds = plans.rig_time(plan, cfg, args.imu_rate)
    print(f"plan {plan.name}: {len(plan.segments)} segments, rig time {seconds:.1f} s ({seconds / 60:.1f} min)")
    return 0
