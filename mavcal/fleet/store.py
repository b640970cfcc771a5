"""The results store: every FC (by uid), every session, its calibration, verification and parameter backup.

SQLAlchemy 2.x ORM over a SQLite file by default (embedded, nothing to install) or PostgreSQL by URL
(``postgresql+psycopg://user:pw@host/db``) when several stations share one store. It also keeps the
state of each fleet batch so that an interrupted batch resumes without redoing finished vehicles.

The uid is kept as decimal text: an ArduPilot uid is a uint64, which overflows a signed BIGINT.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    delete,
    select,
    update,
)
from sqlalchemy.exc import ArgumentError, IntegrityError, NoSuchModuleError, OperationalError, ProgrammingError
from sqlalchemy.orm import (
    DeclarativeBase,
    Mapped,
    Session,
    mapped_column,
    relationship,
    selectinload,
    sessionmaker,
)

from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError, VerificationError
from mavcal.service.records import SessionRecord

PENDING, RUNNING, DONE, FAILED = "pending", "running", "done", "failed"


class Base(DeclarativeBase):
    pass


class FC(Base):
    __tablename__ = "fcs"
    uid: Mapped[str] = mapped_column(String(24), primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    autopilot: Mapped[str | None] = mapped_column(String(40))
    board: Mapped[str | None] = mapped_column(String(200))
    firmware_version: Mapped[str | None] = mapped_column(String(100))
    first_seen: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    last_seen: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    sessions: Mapped[list[CalSession]] = relationship(back_populates="fc", order_by="CalSession.id")


class CalSession(Base):
    __tablename__ = "sessions"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    fc_uid: Mapped[str | None] = mapped_column(ForeignKey("fcs.uid"))
    vehicle: Mapped[str | None] = mapped_column(String(200))
    rig: Mapped[str | None] = mapped_column(String(200))
    batch: Mapped[str | None] = mapped_column(String(200))
    plan: Mapped[str | None] = mapped_column(String(400))
    upload: Mapped[bool] = mapped_column(Boolean, default=True)
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    ok: Mapped[bool | None] = mapped_column(Boolean)
    exit_code: Mapped[int | None] = mapped_column(Integer)
    error: Mapped[str | None] = mapped_column(Text)
    bundle: Mapped[str | None] = mapped_column(Text)
    identity: Mapped[dict] = mapped_column(JSON, default=dict)
    calibration_meta: Mapped[dict] = mapped_column(JSON, default=dict)  #: calibration.json but its sensors
    fc: Mapped[FC | None] = relationship(back_populates="sessions")
    calibrations: Mapped[list[Calibration]] = relationship(cascade="all, delete-orphan", order_by="Calibration.sensor")
    verification: Mapped[Verification | None] = relationship(cascade="all, delete-orphan")
    parameters: Mapped[list[ParameterSet]] = relationship(cascade="all, delete-orphan")


class Calibration(Base):
    """One sensor's fit: y_cal = K @ y_raw + b with 1-sigma per element (SI, see calibration.json)."""

    __tablename__ = "calibrations"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    sensor: Mapped[str] = mapped_column(String(40))
    K: Mapped[list] = mapped_column(JSON)
    b: Mapped[list] = mapped_column(JSON)
    sigma_K: Mapped[list | None] = mapped_column(JSON)
    sigma_b: Mapped[list | None] = mapped_column(JSON)
    details: Mapped[dict] = mapped_column(JSON, default=dict)


class Verification(Base):
    __tablename__ = "verifications"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), unique=True)
    passed: Mapped[bool | None] = mapped_column(Boolean)
    details: Mapped[dict] = mapped_column(JSON, default=dict)  #: verification.json but "passed"


class ParameterSet(Base):
    """A session's parameters by name: ``kind`` "backup" (every value before the first change) or
    "params" (what was uploaded, or would have been with upload off)."""

    __tablename__ = "parameter_sets"
    __table_args__ = (UniqueConstraint("session_id", "kind"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    kind: Mapped[str] = mapped_column(String(10))
    values: Mapped[dict] = mapped_column(JSON)


class BatchEntry(Base):
    """Where one vehicle of a fleet batch stands; the resume state."""

    __tablename__ = "batch_entries"
    __table_args__ = (UniqueConstraint("batch", "vehicle"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    batch: Mapped[str] = mapped_column(String(200))
    vehicle: Mapped[str] = mapped_column(String(200))
    rig: Mapped[str | None] = mapped_column(String(200))
    status: Mapped[str] = mapped_column(String(10), default=PENDING)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id"))
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class Claim(Base):
    """A vehicle of a batch being calibrated by one ``fleet run`` process (``owner``): the unique key makes
    taking it atomic, so two processes sharing a store never calibrate the same board. The owner renews
    ``renewed_at``; a claim not renewed for CLAIM_LEASE_S belongs to a process that died and may be taken."""

    __tablename__ = "batch_claims"
    __table_args__ = (UniqueConstraint("batch", "vehicle"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    batch: Mapped[str] = mapped_column(String(200))
    vehicle: Mapped[str] = mapped_column(String(200))
    owner: Mapped[str] = mapped_column(String(200))
    renewed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


CLAIM_LEASE_S = 60.0  #: a claim its owner has not renewed for this long is a dead process's


class _NotPending(Exception):
    pass


@dataclass(frozen=True)
class DriftItem:
    """How far one calibration element moved between two sessions, against their combined 1-sigma."""

    sensor: str
    element: str  #: "K[i][j]" or "b[i]"
    from_session: int
    to_session: int
    old: float
    new: float
    delta: float
    sigma: float  #: sqrt(sigma_old² + sigma_new²); NaN when a sigma was not recorded
    z: float  #: |delta| / sigma
    exceeds: bool  #: z > k (the k the drift was asked with)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: load a session's children in one query each, not one per session
_FULL = (
    selectinload(CalSession.calibrations),
    selectinload(CalSession.verification),
    selectinload(CalSession.parameters),
)


def now() -> datetime:
    return datetime.now(UTC)


class Store:
    """One results store; safe to share between threads (each call opens its own ORM session)."""

    def __init__(self, url: str) -> None:
        self.url = url
        connect_args = {"check_same_thread": False, "timeout": 30} if url.startswith("sqlite") else {}
        try:
            self.engine = create_engine(url, connect_args=connect_args)
            _create_schema(self.engine)
        except ImportError as exc:  # e.g. postgresql+psycopg:// without psycopg installed
            raise InputError(
                f"store {_safe(url)}: its database driver is not installed ({exc.name}; for PostgreSQL: "
                "pip install 'mavcal[postgres]')"
            ) from exc
        except (ArgumentError, NoSuchModuleError) as exc:
            raise InputError(f"store URL {url!r} is not a valid SQLAlchemy URL: {exc}") from exc
        except OperationalError as exc:
            raise InputError(f"cannot open the store {_safe(url)}: {exc.orig}") from exc
        self._session = sessionmaker(self.engine, expire_on_commit=False)

    def close(self) -> None:
        self.engine.dispose()

    # -- sessions -----------------------------------------------------------------------------------

    def open_session(
        self,
        *,
        vehicle: str | None = None,
        rig: str | None = None,
        batch: str | None = None,
        plan: str | None = None,
        upload: bool = True,
        bundle: str | None = None,
    ) -> int:
        """Record that a calibration started (``bundle``: its folder, if known yet); returns the session id."""
        with self._session.begin() as db:
            row = CalSession(
                vehicle=vehicle, rig=rig, batch=batch, plan=plan, upload=upload, bundle=bundle, started_at=now()
            )
            db.add(row)
            db.flush()
            return row.id

    def finish_session(self, session_id: int, result: SessionRecord | dict) -> None:
        """Record a SessionRecord (or its ``to_dict()``): FC, per sensor fit, verification, parameters."""
        record = result if isinstance(result, SessionRecord) else SessionRecord.from_dict(result, "session result")
        with self._session.begin() as db:
            row = db.get(CalSession, session_id)
            if row is None:
                raise InputError(f"no session {session_id} in the store")
            identity = jsonable(record.identity)
            row.finished_at = now()
            row.ok = bool(record.ok)
            row.exit_code = record.exit_code
            row.error = record.error
            row.bundle = row.bundle if record.bundle is None else str(record.bundle)
            row.identity = identity
            meta = record.calibration.to_dict()
            meta.pop("sensors")
            row.calibration_meta = meta
            if identity.get("uid") is not None:
                row.fc = self._touch_fc(db, identity, row.vehicle)
            for sensor, fit in record.calibration.sensors.items():
                details = fit.to_dict()
                for name in ("K", "b", "sigma_K", "sigma_b"):
                    details.pop(name)
                row.calibrations.append(
                    Calibration(
                        sensor=sensor, K=fit.K, b=fit.b, sigma_K=fit.sigma_K, sigma_b=fit.sigma_b, details=details
                    )
                )
            verification = record.verification
            if verification:
                passed = verification.get("passed")
                if passed is None:  # the session raises VerificationError (exit 6) when the check fails
                    passed = record.exit_code != VerificationError.exit_code
                details = {k: v for k, v in verification.items() if k != "passed"}
                row.verification = Verification(passed=bool(passed), details=jsonable(details))
            for kind, values in (("backup", record.backup), ("params", record.params)):
                row.parameters.append(ParameterSet(kind=kind, values={str(n): float(v) for n, v in values.items()}))

    def abandon_session(self, session_id: int, reason: str, exit_code: int = 130) -> None:
        """Close a session that never produced a result (interrupted, killed)."""
        with self._session.begin() as db:
            row = db.get(CalSession, session_id)
            if row is not None and row.finished_at is None:
                row.finished_at, row.ok, row.exit_code, row.error = now(), False, exit_code, reason

    def session(self, session_id: int) -> dict[str, Any] | None:
        with self._session() as db:
            row = db.get(CalSession, session_id)
            return None if row is None else _session_dict(row, full=True)

    def sessions(self, *, batch: str | None = None, uid: int | None = None) -> list[dict[str, Any]]:
        query = select(CalSession).options(selectinload(CalSession.verification)).order_by(CalSession.id)
        if batch is not None:
            query = query.where(CalSession.batch == batch)
        if uid is not None:
            query = query.where(CalSession.fc_uid == str(uid))
        with self._session() as db:
            return [_session_dict(row, full=False) for row in db.scalars(query)]

    # -- FCs, history, drift -----------------------------------------------------------------------

    def fcs(self) -> list[dict[str, Any]]:
        with self._session() as db:
            return [_fc_dict(row) for row in db.scalars(select(FC).order_by(FC.last_seen.desc()))]

    def fc(self, uid: int) -> dict[str, Any] | None:
        with self._session() as db:
            row = db.get(FC, str(uid))
            return None if row is None else _fc_dict(row)

    def history(self, uid: int) -> list[dict[str, Any]]:
        """Every session of one FC, oldest first, with its calibration and verification."""
        with self._session() as db:
            query = select(CalSession).options(*_FULL).where(CalSession.fc_uid == str(uid)).order_by(CalSession.id)
            return [_session_dict(row, full=True) for row in db.scalars(query)]

    def drift(self, uid: int, k: float = 3.0) -> list[DriftItem]:
        """Element by element, how each sensor's K and b moved between consecutive good calibrations.

        ``exceeds`` is set where the move is larger than ``k`` times the combined 1-sigma of the two fits:
        beyond what the fits' own uncertainty explains, so the sensor itself changed.
        """
        with self._session() as db:
            rows = db.scalars(
                select(CalSession).where(CalSession.fc_uid == str(uid), CalSession.ok.is_(True)).order_by(CalSession.id)
            ).all()
            items: list[DriftItem] = []
            last: dict[str, tuple[int, Calibration]] = {}
            for row in rows:
                for cal in row.calibrations:
                    if cal.sensor in last:
                        before_id, before = last[cal.sensor]
                        items += _drift(cal.sensor, before_id, before, row.id, cal, k)
                    last[cal.sensor] = (row.id, cal)
            return items

    # -- batch state -------------------------------------------------------------------------------

    def batch_entries(self, batch: str) -> dict[str, dict[str, Any]]:
        with self._session() as db:
            rows = db.scalars(select(BatchEntry).where(BatchEntry.batch == batch).order_by(BatchEntry.id))
            return {row.vehicle: _entry_dict(row) for row in rows}

    def batches(self) -> list[str]:
        with self._session() as db:
            return list(db.scalars(select(BatchEntry.batch).distinct().order_by(BatchEntry.batch)))

    def set_entry(
        self,
        batch: str,
        vehicle: str,
        status: str,
        *,
        rig: str | None = None,
        session_id: int | None = None,
        expect: str | None = None,
    ) -> None:
        """Set a vehicle's batch state; with ``expect``, only if it still is ``expect`` (or is new): another
        process sharing the store may have moved it on since it was read."""
        for attempt in range(2):  # two processes may add the same new entry at once: the loser updates it
            try:
                with self._session.begin() as db:
                    where = (BatchEntry.batch == batch, BatchEntry.vehicle == vehicle)
                    row = db.scalar(select(BatchEntry).where(*where))
                    if row is None:
                        row = BatchEntry(batch=batch, vehicle=vehicle)
                        db.add(row)
                    elif expect is not None and row.status != expect:
                        return
                    row.status, row.updated_at = status, now()
                    if rig is not None:
                        row.rig = rig
                    if session_id is not None:
                        row.session_id = session_id
                return
            except IntegrityError:
                if attempt:
                    raise

    def claim(self, batch: str, vehicle: str, owner: str) -> bool:
        """Take ``vehicle`` for ``owner`` and mark it running, if it is pending and nobody holds it (or
        its holder stopped renewing); False otherwise. One transaction: of two processes, one wins."""
        stale = now() - timedelta(seconds=CLAIM_LEASE_S)
        try:
            with self._session.begin() as db:
                db.execute(
                    delete(Claim).where(Claim.batch == batch, Claim.vehicle == vehicle, Claim.renewed_at < stale)
                )
                db.add(Claim(batch=batch, vehicle=vehicle, owner=owner, renewed_at=now()))
                db.flush()  # the unique key refuses a second holder here
                row = db.scalar(select(BatchEntry).where(BatchEntry.batch == batch, BatchEntry.vehicle == vehicle))
                if row is None or row.status != PENDING:
                    raise _NotPending()  # rolls the claim back
                row.status, row.updated_at = RUNNING, now()
        except (IntegrityError, _NotPending):
            return False
        return True

    def renew_claims(self, owner: str) -> None:
        with self._session.begin() as db:
            db.execute(update(Claim).where(Claim.owner == owner).values(renewed_at=now()))

    def release(self, batch: str, vehicle: str, owner: str) -> None:
        with self._session.begin() as db:
            db.execute(delete(Claim).where(Claim.batch == batch, Claim.vehicle == vehicle, Claim.owner == owner))

    def held_elsewhere(self, batch: str, owner: str) -> dict[str, str]:
        """The vehicles of ``batch`` that another owner holds and renewed within the lease: their owners."""
        stale = now() - timedelta(seconds=CLAIM_LEASE_S)
        with self._session() as db:
            rows = db.execute(
                select(Claim.vehicle, Claim.owner).where(
                    Claim.batch == batch, Claim.owner != owner, Claim.renewed_at >= stale
                )
            )
            return {vehicle: holder for vehicle, holder in rows}

    def _touch_fc(self, db: Session, identity: dict[str, Any], vehicle: str | None) -> FC:
        uid = str(int(identity["uid"]))
        fc = db.get(FC, uid)
        if fc is None:
            fc = FC(uid=uid, first_seen=now())
            db.add(fc)
        fc.last_seen = now()
        fc.name = vehicle or fc.name
        fc.autopilot = _text(identity.get("autopilot")) or fc.autopilot
        fc.board = _text(identity.get("board")) or fc.board
        fc.firmware_version = _text(identity.get("firmware_version")) or fc.firmware_version
        return fc


def _create_schema(engine: Any, tries: int = 5) -> None:
    """create_all, safe when several processes open a new store at once: the loser of a race on
    CREATE TABLE retries, and then finds every table there (create_all skips existing ones)."""
    for attempt in range(tries):
        try:
            Base.metadata.create_all(engine)
            return
        except (OperationalError, ProgrammingError, IntegrityError) as exc:
            if attempt == tries - 1 or "exist" not in str(exc).lower() and "duplicate" not in str(exc).lower():
                raise
            time.sleep(0.05 * (attempt + 1))


def _drift(
    sensor: str, before_id: int, before: Calibration, after_id: int, after: Calibration, k: float
) -> list[DriftItem]:
    pairs: list[tuple[str, float, float, float | None, float | None]] = []
    for i in range(3):
        for j in range(3):
            pairs.append(
                (f"K[{i}][{j}]", before.K[i][j], after.K[i][j], _at(before.sigma_K, i, j), _at(after.sigma_K, i, j))
            )
    for i in range(3):
        pairs.append((f"b[{i}]", before.b[i], after.b[i], _at(before.sigma_b, i), _at(after.sigma_b, i)))
    items = []
    for element, old, new, s_old, s_new in pairs:
        delta = float(new) - float(old)
        sigma = math.nan if s_old is None or s_new is None else math.hypot(s_old, s_new)
        if math.isnan(sigma):
            z = math.nan
        elif sigma > 0:
            z = abs(delta) / sigma
        else:
            z = 0.0 if delta == 0 else math.inf
        items.append(
            DriftItem(sensor, element, before_id, after_id, float(old), float(new), delta, sigma, z, bool(z > k))
        )
    return items


def _at(values: list | None, i: int, j: int | None = None) -> float | None:
    if values is None:
        return None
    value = values[i] if j is None else values[i][j]
    return None if value is None else float(value)


def _utc(stamp: datetime | None) -> str | None:
    if stamp is None:
        return None
    return (stamp if stamp.tzinfo else stamp.replace(tzinfo=UTC)).isoformat()


def _fc_dict(row: FC) -> dict[str, Any]:
    return {
        "uid": int(row.uid),
        "name": row.name,
        "autopilot": row.autopilot,
        "board": row.board,
        "firmware_version": row.firmware_version,
        "first_seen": _utc(row.first_seen),
        "last_seen": _utc(row.last_seen),
        "sessions": len(row.sessions),
    }


def _session_dict(row: CalSession, *, full: bool) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": row.id,
        "uid": None if row.fc_uid is None else int(row.fc_uid),
        "vehicle": row.vehicle,
        "rig": row.rig,
        "batch": row.batch,
        "plan": row.plan,
        "upload": row.upload,
        "started_at": _utc(row.started_at),
        "finished_at": _utc(row.finished_at),
        "ok": row.ok,
        "exit_code": row.exit_code,
        "error": row.error,
        "bundle": row.bundle,
        "verification_passed": None if row.verification is None else row.verification.passed,
    }
    if full:
        out["identity"] = row.identity
        out["calibration"] = {
            **row.calibration_meta,
            "sensors": {
                c.sensor: {"K": c.K, "b": c.b, "sigma_K": c.sigma_K, "sigma_b": c.sigma_b, **c.details}
                for c in row.calibrations
            },
        }
        out["verification"] = (
            None if row.verification is None else {"passed": row.verification.passed, **row.verification.details}
        )
        sets = {p.kind: p.values for p in row.parameters}
        out["params"] = sets.get("params", {})
        out["backup"] = sets.get("backup", {})
    return out


def _entry_dict(row: BatchEntry) -> dict[str, Any]:
    return {
        "vehicle": row.vehicle,
        "rig": row.rig,
        "status": row.status,
        "session_id": row.session_id,
        "updated_at": _utc(row.updated_at),
    }


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


def _safe(url: str) -> str:
    """The URL without its password, for messages."""
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return url
