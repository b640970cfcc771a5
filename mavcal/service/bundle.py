"""The session bundle: one folder per calibration with everything needed to refit, report and audit it.

Layout (documented in README.md):
  manifest.json        mavcal version, FC identity, rig config, plan, options, times
  backup.json          every FC parameter before the first change (fsynced before any change is made)
  calibration.tlog     the FC's MAVLink stream during the plan (standard .tlog)
  verify_before.tlog / verify_after.tlog   the FC during the verify maneuvers
  rig_calibration.npz, rig_verify_before.npz, rig_verify_after.npz   the rig logs (mavcal.samples.RigLog)
  calibration.json     per sensor/instance K, b, 1-sigma, residuals, projection and what was lost
  params/              the projected parameters as .param, MAVProxy .parm, QGC .params and JSON;
                       journal.json: where the changes to the vehicle stand (mavcal.service.journal)
  verification.json    per maneuver attitude error before/after (mavcal EKF and the autopilot's ATTITUDE)
  report.html          a self-contained page with the plots
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError
from mavcal.samples import RigLog
from mavcal.tomlfile import Table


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
    text = json.dumps(jsonable(data), indent=2, sort_keys=False) + "\n"
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:  # a full disk or a read-only folder: no half-written file is left behind
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {path}: {exc.strerror}") from exc
    if fsync:
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


MAX_JSON_BYTES = 64 * 2**20  #: far above any bundle file mavcal writes; a bigger one is not ours


def read_json(path: Path) -> Any:
    """The parsed file; InputError naming it when it is missing, unreadable, too big, not UTF-8 or not JSON."""
    try:
        if path.stat().st_size > MAX_JSON_BYTES:
            raise InputError(f"{path}: {path.stat().st_size} bytes, more than a bundle file can be")
        return json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError as exc:
        raise InputError(f"{path}: no such file (is this a mavcal session folder?)") from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
    except (RecursionError, ValueError) as exc:  # nesting too deep, an integer of thousands of digits
        raise InputError(f"{path}: not valid JSON ({type(exc).__name__})") from exc


def read_table(path: Path) -> Table:
    """A bundle JSON object read key by key (types checked, errors naming the file and the key)."""
    return Table(read_json(path), str(path))


def save_rig_log(path: Path, log: RigLog, wall_offset: float) -> None:
    """Save a rig log; ``wall_offset`` = time.time() - time.monotonic() while it was taken, so that the
    log can be put on the .tlog's wall-clock stamps when the phase is replayed."""
    arrays = {k: getattr(log, k) for k in ("t_host", "joints", "joint_rates", "moving", "segment", "t_servo")}
    np.savez_compressed(path, wall_offset=np.float64(wall_offset), **arrays)


def load_rig_log(path: Path) -> RigLog:
    """The rig log with its host times on the wall clock (as the .tlog of the same phase)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            log = {k: np.asarray(z[k], float) for k in _RIG_ARRAYS}
            wall_offset = float(z["wall_offset"])
    except Exception as exc:  # noqa: BLE001 - a damaged zip fails in many ways (zipfile, zlib, numpy, OSError)
        raise InputError(f"{path}: not a readable rig log ({type(exc).__name__})") from exc
    n = len(log["t_host"])
    shapes = {"t_host": (n,), "joints": (n, 3), "joint_rates": (n, 3), "moving": (n,), "segment": (n,), "t_servo": (n,)}
    for key, shape in shapes.items():
        if log[key].shape != shape or not np.all(np.isfinite(log[key])):
            raise InputError(f"{path}: not a readable rig log ({key} is not {shape} finite numbers)")
    if not math.isfinite(wall_offset):
        raise InputError(f"{path}: not a readable rig log (wall_offset is not finite)")
    return RigLog(
        t_host=log["t_host"] + wall_offset,
        joints=log["joints"],
        joint_rates=log["joint_rates"],
        moving=log["moving"].astype(bool),
        segment=log["segment"].astype(int),
        t_servo=log["t_servo"],
    )


_RIG_ARRAYS = ("t_host", "joints", "joint_rates", "moving", "segment", "t_servo")
