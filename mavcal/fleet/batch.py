"""Fleet batches: one vehicle after another on each rig, several rigs side by side, all recorded.

For each vehicle the rig's worker asks the operator to mount it (``operator``), waits for its FC on the
rig's link when the batch's mount mode is "detect" (a heartbeat with a uid that this batch has not
handled yet, or the vehicle's expected uid), runs the single calibration session, and records the result
in the store. A failed vehicle is recorded and the batch goes on; Ctrl-C (``stop``) makes the running
session safe and leaves that vehicle pending. The batch's state lives in the store, so running the same
manifest again resumes where it stopped and never redoes a finished vehicle.
"""

from __future__ import annotations

import functools
import json
import os
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from mavcal.errors import InputError, LinkError, MavcalError, UserAbort
from mavcal.fleet.manifest import Manifest, RigSpec, VehicleSpec
from mavcal.fleet.store import CLAIM_LEASE_S, DONE, FAILED, PENDING, RUNNING, Store
from mavcal.service.options import CalibrateOptions

Operator = Callable[[RigSpec, VehicleSpec], None]  #: "mount this vehicle on this rig" (may block)
Progress = Callable[[dict[str, Any]], None]  #: session progress events plus "rig" and "vehicle"


@dataclass(frozen=True)
class VehicleOutcome:
    vehicle: str
    rig: str | None
    status: str  #: "done", "failed", or "pending" (interrupted / not reached)
    session_id: int | None = None
    uid: int | None = None
    exit_code: int | None = None
    error: str | None = None
    verification_passed: bool | None = None
    resumed: bool = False  #: finished in an earlier run of the batch, not redone


def session_options(rig: RigSpec, *, out: Path | None = None, **given: Any) -> CalibrateOptions:
    """The single session's options for a board on ``rig`` (shared by the fleet runner and the API):
    ``given`` by their names in mavcal.service.options, None for the session's default (``fc``: the rig's)."""
    given = {name: value for name, value in given.items() if value is not None}
    return CalibrateOptions(**{"fc": rig.fc, **given}, rig=rig.port, rig_config=rig.config, out=out)


def wait_for_fc(
    connection: str,
    *,
    handled: set[int],
    expected: int | None,
    timeout: float,
    stop: threading.Event,
    connect: Callable[..., Any],
) -> int:
    """Block until a heartbeat on ``connection`` comes from the next board; returns its uid.

    The next board is the one with the ``expected`` uid, or, without one, any uid not in ``handled``
    (the board just calibrated keeps sending heartbeats until the operator swaps it).
    """
    deadline = time.monotonic() + timeout
    seen: int | None = None
    while not stop.is_set():
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            vehicle = connect(connection, timeout=min(left, 5.0))
            try:
                uid = int(vehicle.identity.uid)
            finally:
                vehicle.close()
        except LinkError:  # nothing there yet, or the board went away while it was being asked
            continue
        if uid and ((expected is None and uid not in handled) or uid == expected):
            return uid
        seen = uid  # the previous board (or one without a uid): keep waiting for the swap
        stop.wait(0.2)
    if stop.is_set():
        raise UserAbort("batch stopped while waiting for the next FC")
    want = f"uid {expected}" if expected is not None else "a new FC"
    last = "" if seen is None else f" (only uid {seen} answered)"
    raise LinkError(f"no heartbeat from {want} on {connection} within {timeout:.0f} s{last}")


def restore_interrupted(bundle: Path, connection: str, uid: int, connect: Callable[..., Any]) -> bool:
    """Put back the parameter backup of a session that was killed mid-way (it may have left the FC
    neutralised or half uploaded), so that the new session backs up the vehicle's own values.

    Only when that session got as far as its backup, and only onto the same board (its manifest's uid).
    Returns whether anything was restored.
    """
    from mavcal.params.upload import restore

    backups = sorted((bundle / "params").glob("backup-*.params"))
    try:
        identity = json.loads((bundle / "manifest.json").read_text())["identity"]
    except (OSError, ValueError, KeyError):
        return False
    if not backups or int(identity.get("uid") or 0) != uid:
        return False
    from mavcal.service.journal import RESTORED, Journal

    vehicle = connect(connection, timeout=10.0)
    try:
        restore(vehicle, backups[-1])
    finally:
        vehicle.close()
    Journal(bundle, connection)(RESTORED, backups[-1])
    return True


class BatchRunner:
    """Runs one manifest's batch against one store. ``calibrate`` and ``connect`` default to the real ones."""

    def __init__(
        self,
        manifest: Manifest,
        store: Store,
        *,
        operator: Operator,
        calibrate: Callable[..., Any] | None = None,
        connect: Callable[..., Any] | None = None,
        progress: Progress | None = None,
        stop: threading.Event | None = None,
        retry_failed: bool = False,
    ) -> None:
        if not manifest.vehicles:
            raise InputError(f"{manifest.path}: no [[vehicles]] to calibrate")
        self.manifest, self.store, self.operator = manifest, store, operator
        self._calibrate = calibrate
        self._connect = connect
        self.progress = progress
        self.stop = stop or threading.Event()
        self.retry_failed = retry_failed
        self.batch = manifest.batch.name
        self._lock = threading.Lock()
        self._queue: list[VehicleSpec] = []
        self._outcomes: dict[str, VehicleOutcome] = {}
        self._handled: set[int] = set()
        self._interrupted: dict[str, Path] = {}  #: vehicle -> bundle of a session the batch was killed in
        #: this process in the store's claims (another `fleet run` on the same store skips what it holds)
        self.owner = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"

    # -- public ------------------------------------------------------------------------------------

    def run(self) -> list[VehicleOutcome]:
        """Run (or resume) the batch; returns one outcome per vehicle in manifest order."""
        self._plan()
        rigs = [r for r in self.manifest.rigs if any(self._eligible(v, r) for v in self._queue)]
        errors: list[BaseException] = []
        threads = [
            threading.Thread(target=self._worker_guard, args=(rig, errors), name=f"rig-{rig.name}", daemon=True)
            for rig in rigs
        ]
        for thread in threads:
            thread.start()
        renewed = time.monotonic()
        try:
            for thread in threads:
                while thread.is_alive():
                    thread.join(0.2)
                    if time.monotonic() - renewed > CLAIM_LEASE_S / 6:  # host time: the lease is host time
                        self.store.renew_claims(self.owner)
                        renewed = time.monotonic()
        except KeyboardInterrupt:
            self.stop.set()
            for thread in threads:
                thread.join()
            raise
        for error in errors:
            raise error
        return [self._outcomes[v.name] for v in self.manifest.vehicles]

    # -- internals ---------------------------------------------------------------------------------

    def _plan(self) -> None:
        """Read the batch state: skip finished vehicles, reopen interrupted ones."""
        elsewhere = self.store.held_elsewhere(self.batch, self.owner)  # before the entries: what it holds stays
        entries = self.store.batch_entries(self.batch)
        sessions = {s["id"]: s for s in self.store.sessions(batch=self.batch)}
        for vehicle, holder in list(elsewhere.items()):
            if _dead_here(holder):  # a killed `fleet run` on this host: its claims need not wait out the lease
                self.store.release(self.batch, vehicle, holder)
                del elsewhere[vehicle]
        for vehicle in self.manifest.vehicles:
            entry = entries.get(vehicle.name)
            status = entry["status"] if entry else PENDING
            session = sessions.get(entry["session_id"]) if entry and entry["session_id"] else None
            if vehicle.name in elsewhere:  # another `fleet run` is calibrating it right now
                self._outcomes[vehicle.name] = VehicleOutcome(
                    vehicle.name, entry["rig"] if entry else vehicle.rig, PENDING,
                    error="being calibrated by another fleet run on this store",
                )  # fmt: skip
                continue
            if status == RUNNING and session is not None:
                self.store.abandon_session(session["id"], "interrupted: the batch stopped during this session")
                if session["bundle"]:
                    self._interrupted[vehicle.name] = Path(session["bundle"])
            finished = status == DONE or (status == FAILED and not self.retry_failed)
            if finished:
                self._outcomes[vehicle.name] = _outcome(vehicle.name, entry["rig"], status, session, resumed=True)
                if session and session["uid"] is not None:
                    self._handled.add(session["uid"])
            else:
                self.store.set_entry(self.batch, vehicle.name, PENDING, expect=status)
                self._outcomes[vehicle.name] = VehicleOutcome(vehicle.name, vehicle.rig, PENDING)
                self._queue.append(vehicle)

    @staticmethod
    def _eligible(vehicle: VehicleSpec, rig: RigSpec) -> bool:
        return vehicle.rig is None or vehicle.rig == rig.name

    def _claim(self, rig: RigSpec) -> VehicleSpec | None:
        """The next vehicle for this rig: pinned vehicles first, then whichever unpinned one is next; each
        taken in the store too (Store.claim), so a vehicle another process took meanwhile is passed over."""
        with self._lock:
            for pinned_only in (True, False):
                for vehicle in list(self._queue):
                    if (vehicle.rig == rig.name) if pinned_only else vehicle.rig is None:
                        self._queue.remove(vehicle)
                        if self.store.claim(self.batch, vehicle.name, self.owner):
                            return vehicle
                        self._outcomes[vehicle.name] = self._taken_elsewhere(vehicle)
        return None

    def _taken_elsewhere(self, vehicle: VehicleSpec) -> VehicleOutcome:
        entry = self.store.batch_entries(self.batch).get(vehicle.name) or {}
        session = self.store.session(entry["session_id"]) if entry.get("session_id") else None
        if entry.get("status") in (DONE, FAILED) and session is not None:
            return _outcome(vehicle.name, entry.get("rig"), entry["status"], session, resumed=True)
        return VehicleOutcome(vehicle.name, entry.get("rig"), PENDING, error="taken by another fleet run")

    def _worker_guard(self, rig: RigSpec, errors: list[BaseException]) -> None:
        try:
            self._worker(rig)
        except UserAbort:
            self.stop.set()
        except BaseException as exc:  # a bug in a worker must not hang the batch: stop it and report
            self.stop.set()
            errors.append(exc)

    def _worker(self, rig: RigSpec) -> None:
        while not self.stop.is_set():
            vehicle = self._claim(rig)
            if vehicle is None:
                return
            try:
                self._outcomes[vehicle.name] = self._one(rig, vehicle)
            finally:
                self.store.release(self.batch, vehicle.name, self.owner)

    def _one(self, rig: RigSpec, vehicle: VehicleSpec) -> VehicleOutcome:
        batch = self.manifest.batch
        self.store.set_entry(self.batch, vehicle.name, RUNNING, rig=rig.name)
        connection = vehicle.connection or rig.fc
        detected: int | None = None
        connect = self._connect or _real_connect()
        given = (("sysid", vehicle.sysid), ("signing_key", vehicle.signing_key_file))
        if bound := {name: value for name, value in given if value is not None}:  # this vehicle, signed with its key
            connect = functools.partial(connect, **bound)
        try:
            self.operator(rig, vehicle)
            if batch.mount == "detect":
                with self._lock:
                    handled = set(self._handled)
                self._emit(rig, vehicle, {"phase": "waiting for FC"})
                detected = wait_for_fc(
                    connection,
                    handled=handled,
                    expected=vehicle.uid,
                    timeout=batch.detect_timeout,
                    stop=self.stop,
                    connect=connect,
                )
            interrupted = self._interrupted.get(vehicle.name)
            if interrupted is not None and detected is not None:
                self._emit(rig, vehicle, {"phase": "restoring the interrupted session's backup"})
                restore_interrupted(interrupted, connection, detected, connect)
        except UserAbort:
            self.store.set_entry(self.batch, vehicle.name, PENDING)
            raise
        except MavcalError as exc:
            session_id = self.store.open_session(
                vehicle=vehicle.name, rig=rig.name, batch=self.batch, plan=batch.plan, upload=batch.upload
            )
            self.store.abandon_session(session_id, str(exc), exc.exit_code)
            self.store.set_entry(self.batch, vehicle.name, FAILED, session_id=session_id)
            return VehicleOutcome(vehicle.name, rig.name, FAILED, session_id, None, exc.exit_code, str(exc))

        out = batch.out / self.batch / f"{vehicle.name}-{datetime.now():%Y%m%d-%H%M%S-%f}"
        session_id = self.store.open_session(
            vehicle=vehicle.name,
            rig=rig.name,
            batch=self.batch,
            plan=batch.plan,
            upload=batch.upload,
            bundle=str(out),
        )
        self.store.set_entry(self.batch, vehicle.name, RUNNING, session_id=session_id)
        options = session_options(rig, out=out, **batch.session_options(), **vehicle.session_options())
        calibrate = self._calibrate or _real_calibrate()
        try:
            result = calibrate(options, progress=lambda e: self._emit(rig, vehicle, e), stop=self.stop)
        except UserAbort as exc:
            self.store.abandon_session(session_id, f"interrupted: {exc}")
            self.store.set_entry(self.batch, vehicle.name, PENDING)
            raise
        except Exception as exc:  # the session promised not to raise; record it and go on with the batch
            message = str(exc) if isinstance(exc, MavcalError) else f"internal error: {exc!r}"
            code = exc.exit_code if isinstance(exc, MavcalError) else 1
            self.store.abandon_session(session_id, message, code)
            self.store.set_entry(self.batch, vehicle.name, FAILED)
            if not isinstance(exc, MavcalError):
                self._emit(rig, vehicle, {"phase": "internal error", "traceback": traceback.format_exc()})
            with self._lock:
                self._handled.update([detected] if detected else [])
            return VehicleOutcome(vehicle.name, rig.name, FAILED, session_id, detected, code, message)
        self.store.finish_session(session_id, result)
        session = self.store.session(session_id)
        status = DONE if session["ok"] else FAILED
        self.store.set_entry(self.batch, vehicle.name, status)
        with self._lock:  # this board is done with, even if the session never learnt its uid
            self._handled.update(uid for uid in (detected, session["uid"]) if uid)
        return _outcome(vehicle.name, rig.name, status, session)

    def _emit(self, rig: RigSpec, vehicle: VehicleSpec, event: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress({**event, "rig": rig.name, "vehicle": vehicle.name})


def _dead_here(owner: str) -> bool:
    """Whether the claim ``owner`` (host:pid:tag) is a process of this host that no longer runs."""
    host, _, rest = owner.partition(":")
    pid = rest.partition(":")[0]
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def _outcome(
    vehicle: str, rig: str | None, status: str, session: dict[str, Any] | None, resumed: bool = False
) -> VehicleOutcome:
    if session is None:
        return VehicleOutcome(vehicle, rig, status, resumed=resumed)
    return VehicleOutcome(
        vehicle,
        rig,
        status,
        session["id"],
        session["uid"],
        session["exit_code"],
        session["error"],
        session["verification_passed"],
        resumed,
    )


def _real_calibrate() -> Callable[..., Any]:
    from mavcal.service.session import calibrate

    return calibrate


def _real_connect() -> Callable[..., Any]:
    from mavcal.mavlink_bridge import connect

    return connect
