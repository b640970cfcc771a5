"""The session bundle: one folder per calibration with everything needed to refit, report and audit it.

Layout (documented in README.md):
  manifest.json        mavcal version, FC identity, rig config, plan, options, times
  backup.json          every FC parameter before the first change (fsynced before any change is made)
  calibration.tlog     the FC's MAVLink stream during the plan (standard .tlog)
  verify_before.tlog / verify_after.tlog   the FC during the verify maneuvers
  rig_calibration.npz, rig_verify_before.npz, rig_verify_after.npz   the rig logs (mavcal.samples.RigLog)
  calibration.json     per sensor/instance K, b, 1-sigma, residuals, projection and what was lost
  params/              the projected parameters as .param, MAVProxy .parm, QGC .params and JSON
  verification.json    per maneuver attitude error before/after (mavcal EKF and the autopilot's ATTITUDE)
  report.html          a self-contained page with the plots
"""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError
from mavcal.samples import RigLog


def new_session_dir(out: Path | None, base: Path = Path("mavcal-sessions")) -> Path:
    """``out`` if given (created), else a new timestamped folder under ``base``."""
    if out is None:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        out = base / f"session-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_json(path: Path, data: Any, *, fsync: bool = False) -> None:
    """Write JSON (mavcal.conventions.jsonable) atomically (temp file + rename), optionally fsynced."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(jsonable(data), fh, indent=2, sort_keys=False)
        fh.write("\n")
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    if fsync:
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise InputError(f"{path}: no such file (is this a mavcal session folder?)") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc


def save_rig_log(path: Path, log: RigLog, wall_offset: float) -> None:
    """Save a rig log; ``wall_offset`` = time.time() - time.monotonic() while it was taken, so that the
    log can be put on the .tlog's wall-clock stamps when the phase is replayed."""
    arrays = {k: getattr(log, k) for k in ("t_host", "joints", "joint_rates", "moving", "segment", "t_servo")}
    np.savez_compressed(path, wall_offset=np.float64(wall_offset), **arrays)


def load_rig_log(path: Path) -> RigLog:
    """The rig log with its host times on the wall clock (as the .tlog of the same phase)."""
    try:
        with np.load(path) as z:
            return RigLog(
                t_host=z["t_host"] + float(z["wall_offset"]),
                joints=z["joints"],
                joint_rates=z["joint_rates"],
                moving=z["moving"],
                segment=z["segment"],
                t_servo=z["t_servo"],
            )
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: not a readable rig log ({exc})") from exc
