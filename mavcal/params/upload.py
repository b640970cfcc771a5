"""Safe upload: validate, back up, set and verify, post-steps, reboot and read back; restore on failure.

The order is what keeps a vehicle from ending up half-calibrated: nothing is sent before the values
pass validation and the full parameter set is on disk (written and fsynced); any failure after the
first change restores every parameter touched so far from that backup and says so. The same
:func:`restore` puts a backup back by hand (``mavcal params restore BACKUP --fc ...``).
"""

from __future__ import annotations

import datetime
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from mavcal.errors import LinkError, MavcalError, ParamError, RebootRefused, UserAbort, ctrl_c_held
from mavcal.params import files
from mavcal.params.autopilot import Autopilot, autopilot
from mavcal.params.neutral import neutral_plan
from mavcal.params.validate import validate
from mavcal.params.values import canonical

MAV_CMD_PREFLIGHT_CALIBRATION = 241
MAV_RESULT_ACCEPTED = 0
MAV_MODE_FLAG_SAFETY_ARMED = 128
#: Values a restore never writes back: counters and bookkeeping the firmware keeps itself
#: (pymavlink mavparm's exclude_load and Mission Planner's skip list, autopilot_facts.md §5.3).
NOT_RESTORED = {
    "ARSPD_OFFSET", "CMD_INDEX", "CMD_TOTAL", "FENCE_TOTAL", "FORMAT_VERSION", "GND_ABS_PRESS", "GND_TEMP",
    "LOG_LASTFILE", "MIS_TOTAL", "SYSID_SW_MREV", "SYS_NUM_RESETS", "WP_TOTAL", "_HASH_CHECK",
}  # fmt: skip
#: ... and what the firmware measures at every boot and refuses to be written (ArduPilot's ground pressure and
#: temperature, AP_PARAM_FLAG_INTERNAL_USE_ONLY: SITL echoed its own 101324.99 to a restore's 94503.82 and the
#: whole restore failed, after an upload that had rebooted)
NOT_RESTORED_PREFIXES = ("STAT_", "BARO1_GND_", "BARO2_GND_", "BARO3_GND_")

Progress = Callable[[str, float], None]
#: told where the vehicle's changes stand: ("changing" | "changed" | "restored" | "restore failed", the backup)
JournalHook = Callable[[str, Path], None]


class Vehicle(Protocol):
    """What upload needs of mavcal.mavlink_bridge's vehicle."""

    identity: object
    params: object

    def command_long(self, command: int, *params: float, timeout: float = 3.0) -> int: ...

    def reboot(self, timeout: float = 30.0) -> None: ...


@dataclass(frozen=True)
class UploadReport:
    backup: Path
    changed: dict[str, tuple[float, float]]  #: name -> (before, after)
    rebooted: bool
    post_steps: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=())

    def summary(self) -> str:
        lines = [f"backed up to {self.backup}", f"changed {len(self.changed)} parameters"]
        lines += [f"  {n}: {before:.9g} -> {after:.9g}" for n, (before, after) in self.changed.items()]
        lines += list(self.post_steps) + (["rebooted and read back"] if self.rebooted else []) + list(self.notes)
        return "\n".join(lines)


def read_all(vehicle: Vehicle) -> dict[str, float]:
    """Every parameter the vehicle has: its list, and those it answers by name but leaves out of the list
    (``Autopilot.unlisted``: ArduPilot's CUST_ROTn_* while CUST_ROT_ENABLE=0), so that a backup holds them, a
    restore puts them back and a projection may use them. One that never answers by name is left out."""
    ap = autopilot(vehicle.identity.autopilot)
    values = vehicle.params.fetch_all()
    hidden = [n for enable, names in ap.unlisted.items() if enable in values for n in names if n not in values]
    return values | (vehicle.params.get_many(hidden, missing_ok=True) if hidden else {})


def write_backup(folder: Path, values: Mapping[str, float], types: Mapping[str, int], sysid: int, compid: int) -> Path:
    """Every parameter as a QGroundControl .params file, fsynced with its directory before returning."""
    folder.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    path = folder / f"backup-{stamp}.params"
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w") as f:
        f.write(files.dumps(values, "qgc", dict(types), sysid=sysid, compid=compid))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def _differs(current: Mapping[str, float], types: Mapping[str, int], name: str, value: float) -> bool:
    return canonical(current[name], types.get(name)) != canonical(value, types.get(name))


def _post_steps(vehicle: Vehicle, ap: Autopilot, changed: list[str]) -> list[str]:
    """Force-save what the autopilot would otherwise not accept without an onboard calibration."""
    done = []
    for what, args, which in ap.save_commands(changed):
        result = vehicle.command_long(MAV_CMD_PREFLIGHT_CALIBRATION, *args)
        if result != MAV_RESULT_ACCEPTED:
            raise ParamError(f"the autopilot refused to save the {what} calibration (MAV_RESULT {result})")
        done.append(f"saved the {what} calibration (MAV_CMD_PREFLIGHT_CALIBRATION {which}=76)")
    return done


#: a live-reloaded vector is moved by this many times the firmware's threshold and back (more than 2 is needed)
LIVE_NUDGE = 3.0
#: the FC's clock must move on by this many of its parameter-check periods before a nudge is set back
RELOAD_MARGIN = 1.2
POLL_S = 0.05  #: host s between two SYSTEM_TIME requests while waiting for the FC's clock


def _reload_live(vehicle: Vehicle, ap: Autopilot, values: Mapping[str, float]) -> list[str]:
    """Make the firmware use the values just set in every vector it reloads live only when it moves by more than
    ``ap.live_reload_min`` (PX4 kept a 7 mrad/s gyro offset upload out of its gyro while the parameters read
    back as uploaded): one entry of each is set LIVE_NUDGE thresholds away, the firmware given time to see it
    (it looks at parameter changes once per ``ap.live_reload_s``), then set back and the firmware given time
    again. Whatever the firmware held, one of the two reloads moves each vector by more than the threshold and
    the last leaves it at the values. Returns the names nudged."""
    names = [next(n for n in vector if n in values) for vector in ap.live_vectors(list(values))]
    if not names:
        return []
    step = LIVE_NUDGE * ap.live_reload_min
    for name in names:
        vehicle.params.set(name, values[name] - step if values[name] > 0 else values[name] + step)
    _fc_time_passes(vehicle, RELOAD_MARGIN * ap.live_reload_s)
    for name in names:
        vehicle.params.set(name, values[name])
    _fc_time_passes(vehicle, RELOAD_MARGIN * ap.live_reload_s)
    return names


def _fc_time_passes(vehicle: Vehicle, seconds: float, timeout: float = 10.0) -> None:
    """Wait until the FC's own clock moved on by ``seconds`` (its sensor tasks ran and reloaded), asking its
    SYSTEM_TIME every POLL_S (asked back to back, PX4 SITL's lockstep clock moved 36 ms in 0.6 s); goes on
    after ``timeout`` host s (the FC's clock stalled: the read-back and the verdict still judge the result)."""
    boot_time = getattr(vehicle, "boot_time", None)
    if boot_time is None:
        return
    deadline = time.monotonic() + timeout
    start = boot_time(wait=1.0)
    while start is not None and time.monotonic() < deadline:
        time.sleep(POLL_S)
        now = boot_time(wait=1.0)
        if now is not None and (now >= start + seconds or now < start):  # (or it rebooted)
            return


def _read_back(vehicle: Vehicle, expected: Mapping[str, float]) -> None:
    types = vehicle.params.types
    got = (
        vehicle.params.get_many(sorted(expected))
        if hasattr(vehicle.params, "get_many")
        else {n: vehicle.params.get(n) for n in expected}
    )
    wrong = [f"{n}={got[n]:.9g} (wanted {v:.9g})" for n, v in expected.items() if _differs(got, types, n, v)]
    if wrong:
        raise ParamError("read back after the upload differs: " + ", ".join(wrong))


def upload(
    vehicle: Vehicle,
    values: Mapping[str, float],
    session_dir: str | Path,
    *,
    on_progress: Progress | None = None,
    reboot_timeout: float = 60.0,
    restore_timeout: float = 30.0,
    neutral: bool = False,
    current: Mapping[str, float] | None = None,
    journal: JournalHook | None = None,
) -> UploadReport:
    """Upload ``values`` safely; ParamError (saying what was restored) if anything goes wrong, UserAbort
    (after restoring likewise) on Ctrl-C.

    ``neutral=True`` is for identity values (:func:`neutralise`): the pre-arm checks are expected
    to fail on them, so they are not applied, and no calibration is force-saved. ``current`` saves a
    second full read when the caller has just fetched every parameter; it becomes the backup. ``journal``
    is told before the first parameter is set and after the last (mavcal.service.journal).
    """
    flavour = vehicle.identity.autopilot
    ap = autopilot(flavour)
    heartbeat = getattr(vehicle, "heartbeat", None)
    if heartbeat is not None and heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
        raise ParamError("the vehicle is armed: disarm it before changing its calibration (nothing was sent)")
    current = dict(current) if current is not None else read_all(vehicle)
    types = dict(vehicle.params.types)
    validate(flavour, values, current, prearm=not neutral)
    changes = {n: float(v) for n, v in values.items() if _differs(current, types, n, v)}
    backup = write_backup(Path(session_dir) / "params", current, types, vehicle.identity.sysid, vehicle.identity.compid)
    if not changes:
        return UploadReport(backup, {}, False, notes=("nothing to change: the vehicle already holds these values",))
    touched: list[str] = []
    stage = ""
    note = journal or (lambda state, backup: None)
    note("changing", backup)
    try:
        for name, value in changes.items():
            touched.append(name)
            stage = f"at {name}"
            vehicle.params.set(name, value)
            if on_progress is not None:
                on_progress(name, value)
        stage = "making the firmware reload them"
        _reload_live(vehicle, ap, changes)
        stage = "in the post-steps"
        steps = [] if neutral else _post_steps(vehicle, ap, list(changes))
        rebooted = any(ap.needs_reboot(n) for n in changes)
        if rebooted:
            stage = "in the reboot"
            vehicle.reboot(timeout=reboot_timeout)
        stage = "reading back"
        _read_back(vehicle, changes)
    except (MavcalError, KeyboardInterrupt) as exc:
        error = _restore_after_failure(vehicle, current, touched, backup, exc, stage, restore_timeout, note)
        if isinstance(exc, KeyboardInterrupt):
            raise UserAbort(str(error)) from exc
        raise error from exc
    note("changed", backup)
    changed = {n: (current[n], v) for n, v in changes.items()}
    notes = ap.learner_notes({**current, **changes}, touched)
    return UploadReport(backup, changed, rebooted, tuple(steps), tuple(notes))


def neutralise(vehicle: Vehicle, session_dir: str | Path, **options) -> UploadReport:
    """Make the vehicle stream raw sensor data (mavcal.params.neutral), backed up and verified like an upload."""
    current = read_all(vehicle)
    plan = neutral_plan(vehicle.identity.autopilot, current)
    return upload(vehicle, plan.values, session_dir, neutral=True, current=current, **options)


def _restore_after_failure(
    vehicle: Vehicle,
    current: Mapping[str, float],
    touched: list[str],
    backup: Path,
    exc: BaseException,
    where: str,
    timeout: float,
    note: JournalHook,
) -> ParamError:
    failed = f"upload failed {where}: {str(exc) or 'interrupted by the user'}"
    try:
        with ctrl_c_held():
            restored = _put_back(vehicle, {n: current[n] for n in touched}, timeout)
    except MavcalError as again:
        note("restore failed", backup)
        return ParamError(
            f"{failed}; restoring failed too ({again}): the vehicle may hold part of the new values. "
            f"Restore by hand: mavcal params restore {backup} --fc ..."
        )
    note("restored", backup)
    names = ", ".join(restored) if restored else "nothing needed restoring"
    return ParamError(f"{failed}; restored {len(restored)} parameters from {backup}: {names}")


def _put_back(vehicle: Vehicle, values: Mapping[str, float], timeout: float) -> list[str]:
    """Set each value, retrying through a link that is down for up to ``timeout`` s; reboot if needed.

    Enables (``Autopilot.unlisted``) go back last: ArduPilot turns CUST_ROT_ENABLE on again by itself when
    AHRS_ORIENTATION=101 meets a custom rotation it has not built yet, so the rotation codes go back first."""
    ap = autopilot(vehicle.identity.autopilot)
    deadline = time.monotonic() + timeout
    pending = {n: v for n, v in values.items() if n not in ap.unlisted} | {
        n: v for n, v in values.items() if n in ap.unlisted
    }
    while pending:
        name, value = next(iter(pending.items()))
        try:
            vehicle.params.set(name, value)
        except LinkError:
            if time.monotonic() > deadline:
                raise
            continue
        del pending[name]
    _reload_live(vehicle, ap, values)
    expected = dict(values)
    if any(ap.needs_reboot(n) for n in values):
        try:
            vehicle.reboot(timeout=max(timeout, 30.0))
        except RebootRefused:
            pass  # it did not reboot for the upload either: the new values never acted, the old ones will
        else:  # a boot-time learner put back on (ArduPilot INS_GYR_CAL=1) relearns the gyro offsets at this boot
            relearned = relearned_at_boot(ap, values)
            expected = {n: v for n, v in values.items() if n not in relearned}
    _read_back(vehicle, expected)
    return list(values)


def _not_restored(name: str) -> bool:
    return name in NOT_RESTORED or name.startswith(NOT_RESTORED_PREFIXES)


def relearned_at_boot(ap: Autopilot, params: Mapping[str, float]) -> set[str]:
    """The gyro offsets that a boot-time learner left on by ``params`` (ArduPilot INS_GYR_CAL=1) relearns at boot."""
    if not any(params.get(n) == 1 for n in ap.boot_learners):
        return set()
    return {n for i in ap.instances(params, "gyro") for n in ap.offset_names("gyro", i)}


def firmware_owned(flavour: str, params: Mapping[str, float]) -> set[str]:
    """The names of ``params`` that the firmware writes by itself, so that no comparison of a vehicle with what
    mavcal left on it (a backup, an upload) may count them: counters and bookkeeping (NOT_RESTORED), what it
    measures at every boot (NOT_RESTORED_PREFIXES), what it learns while it runs (``Autopilot.self_learned``) and
    the gyro offsets relearned at boot (:func:`relearned_at_boot`)."""
    ap = autopilot(flavour)
    owned = {n for n in params if _not_restored(n)}
    return owned | set(ap.self_learned(params)) | relearned_at_boot(ap, params)


def restore(vehicle: Vehicle, backup: str | Path | Mapping[str, float], *, timeout: float = 30.0) -> list[str]:
    """Put a backup (a parameter file, or the values themselves) back: every parameter whose value
    differs now, counters excepted. Returns the names written; names the vehicle lacks are skipped.
    Ctrl-C waits until it is done (bounded by ``timeout``): a vehicle half put back is worse than either state.
    """
    saved = backup if isinstance(backup, Mapping) else files.read(backup).values
    with ctrl_c_held():
        current = read_all(vehicle)
        types = dict(vehicle.params.types)
        wanted = {
            n: v for n, v in saved.items() if n in current and not _not_restored(n) and _differs(current, types, n, v)
        }
        return _put_back(vehicle, wanted, timeout) if wanted else []
