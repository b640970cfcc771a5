"""The calibration service: `mavcal serve`, a FastAPI app over the store and the rigs of this station.

Every route but ``/health`` wants ``Authorization: Bearer TOKEN`` (the OpenAPI schema at
``/openapi.json`` too, so nothing about the station leaks). A job runs the single calibration session
on one rig in a thread; its progress is kept and replayed to any number of followers as server-sent
events (``GET /jobs/{id}/events``: ``progress`` events, then one ``end`` event). A rig runs one job at
a time (409 otherwise). Bad input gets a 4xx naming what was wrong, never echoing it.

Before the app sees a request, :class:`Guard` refuses a missing or wrong token (401) and a body over
MAX_BODY_BYTES (413, by its Content-Length or as it streams in): nothing is buffered or parsed first.
A job's ``plan`` is a named plan or the name of a file in the station's plans folder, never a path.

The dashboard (``/ui/``, static files of mavcal/server/static, no token needed to load them) is a page over
this same API: the token is typed into it once and sent with every call.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import json
import os
import re
import secrets
import threading
import uuid
import zipfile
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, RedirectResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.sse import EventSourceResponse, ServerSentEvent
from fastapi.staticfiles import StaticFiles
from pydantic import ConfigDict, Field, create_model

from mavcal.conventions.jsonable import jsonable
from mavcal.errors import InputError, MavcalError, UserAbort, brief
from mavcal.fleet.batch import session_options
from mavcal.fleet.manifest import RigSpec
from mavcal.fleet.store import Store
from mavcal.service import options
from mavcal.service.inputs import check_options

PARAM_FORMATS = {"param": ".param", "parm": ".parm", "params": ".params", "json": ".json"}
MAX_BODY_BYTES = 64 * 1024  #: a job request is a few hundred bytes
PLAN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")  #: a plan file's name in the plans folder
STATIC = Path(__file__).parent / "static"  #: the dashboard
MAX_ID = 2**63 - 1  #: the store's integer ids (SQL BIGINT)
BEARER = HTTPBearer(auto_error=False, description="the token printed by `mavcal serve`")


def _job_field(f: dataclasses.Field) -> tuple[Any, Any]:
    """A session option (mavcal.service.options) as a pydantic field: its type, default, range and help."""
    spec, kind = f.metadata["spec"], options.kind(f)
    if kind is dict:
        return dict[str, float], Field(default_factory=dict, description=spec.help)
    annotation: Any = Literal[spec.choices] if spec.choices else kind
    default = None if f.default is dataclasses.MISSING else f.default
    if default is None:
        annotation = annotation | None
    bounds = {k: getattr(spec, k) for k in ("gt", "ge", "lt") if getattr(spec, k) is not None}
    return annotation, Field(default, description=spec.help, **bounds)


#: Start a calibration of the board mounted on ``rig``: the rig, a name for the record, and the session's
#: options an API caller may set (``fc`` left out: the rig's own link).
JobRequest = create_model(
    "JobRequest",
    __config__=ConfigDict(extra="forbid"),
    __doc__="Start a calibration of the board mounted on ``rig``.",
    rig=(str, Field(min_length=1, description="a rig of this station (GET /rigs)")),
    vehicle=(str | None, Field(None, max_length=200, description="a name to record with the session")),
    **{f.name: _job_field(f) for f in options.options("api")},
)


class Guard:
    """ASGI middleware: the token and the body size checked from the headers, before the app reads or
    parses a byte of the body; a body without Content-Length is cut off at ``max_body`` as it streams."""

    def __init__(
        self,
        app: Any,
        token: str,
        max_body: int = MAX_BODY_BYTES,
        open_paths: tuple = ("/health",),
        open_prefixes: tuple = (),
    ):
        self.app, self.token, self.max_body = app, token.encode(), max_body
        self.open_paths, self.open_prefixes = open_paths, open_prefixes

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v for k, v in scope["headers"]}
        path = scope["path"]
        public = path in self.open_paths or path.startswith(self.open_prefixes)
        if not public and not self._authorised(headers.get("authorization", b"")):
            return await _reply(send, 401, "missing or wrong bearer token", [(b"www-authenticate", b"Bearer")])
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            return await _reply(send, 413, f"request body over {self.max_body} bytes")
        seen, replied = 0, False

        async def limited_receive() -> dict:
            nonlocal seen, replied
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > self.max_body and not replied:
                replied = True  # answer now; the app sees the client gone and its own answer is dropped
                await _reply(send, 413, f"request body over {self.max_body} bytes")
            return {"type": "http.disconnect"} if replied else message

        async def guarded_send(message: dict) -> None:
            if not replied:
                await send(message)

        await self.app(scope, limited_receive, guarded_send)

    def _authorised(self, value: bytes) -> bool:
        scheme, _, credentials = value.partition(b" ")
        return scheme.lower() == b"bearer" and secrets.compare_digest(credentials.strip(), self.token)


async def _reply(send: Callable, status: int, detail: str, headers: list | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    head = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *(headers or [])]
    await send({"type": "http.response.start", "status": status, "headers": head})
    await send({"type": "http.response.body", "body": body})


@dataclass
class Job:
    id: str
    rig: str
    request: dict[str, Any]
    created_at: str
    status: str = "queued"  #: queued | running | done | failed | cancelled
    session_id: int | None = None
    error: str | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None

    @property
    def finished(self) -> bool:
        return self.status in ("done", "failed", "cancelled")

    def to_dict(self) -> dict[str, Any]:
        last = self.events[-1] if self.events else None
        return {
            "id": self.id,
            "rig": self.rig,
            "status": self.status,
            "created_at": self.created_at,
            "session_id": self.session_id,
            "error": self.error,
            "request": self.request,
            "events": len(self.events),
            "last_event": last,
        }


class JobBoard:
    """The jobs of this server process; one at a time per rig."""

    def __init__(
        self, store: Store, rigs: list[RigSpec], out: Path, calibrate: Callable[..., Any] | None, plans: Path | None
    ) -> None:
        self.store, self.out, self.plans = store, out, plans
        self.rigs = {rig.name: rig for rig in rigs}
        self._calibrate = calibrate
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def busy(self, rig: str) -> Job | None:
        with self._lock:
            return next((j for j in self._jobs.values() if j.rig == rig and not j.finished), None)

    def jobs(self) -> list[Job]:
        with self._lock:
            return list(self._jobs.values())

    def get(self, job_id: str) -> Job:
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no job {brief(job_id)}")
        return job

    def start(self, request: JobRequest) -> Job:
        rig = self.rigs.get(request.rig)
        if rig is None:
            known = ", ".join(sorted(self.rigs)) or "none"
            raise HTTPException(404, f"no rig named {brief(request.rig)}; known: {known}")
        if request.fc is not None:
            _check_connection(request.fc)
        try:  # the session's own checks (plan, output folder, gravity, field), answered here as a 400
            check_options(self._options(rig, request, self.out))
        except InputError as exc:
            raise HTTPException(400, str(exc)) from exc
        with self._lock:
            running = next((j for j in self._jobs.values() if j.rig == rig.name and not j.finished), None)
            if running is not None:
                raise HTTPException(409, f"rig {rig.name!r} is busy with job {running.id}")
            job = Job(uuid.uuid4().hex[:12], rig.name, request.model_dump(), datetime.now(UTC).isoformat())
            self._jobs[job.id] = job
        try:
            job.session_id = self.store.open_session(
                vehicle=request.vehicle, rig=rig.name, batch=None, plan=request.plan, upload=request.upload
            )
        except Exception:
            with self._lock:  # never leave the rig marked busy by a job that did not start
                del self._jobs[job.id]
            raise
        job.thread = threading.Thread(target=self._run, args=(job, rig, request), name=f"job-{job.id}", daemon=True)
        job.thread.start()
        return job

    def shutdown(self, timeout: float = 60.0) -> None:
        """Stop every running job safely (the session makes the rig and the FC safe) and wait for them."""
        for job in self.jobs():
            job.stop.set()
        for job in self.jobs():
            if job.thread is not None:
                job.thread.join(timeout)

    def _options(self, rig: RigSpec, request: JobRequest, out: Path):
        given = {f.name: getattr(request, f.name) for f in options.options("api")}
        given["plan"] = self._plan(request.plan)
        return session_options(rig, out=out, **given)

    def _plan(self, name: str) -> str:
        """A named plan, or the path of the plan file ``name`` (or ``name``.toml) in the plans folder."""
        from mavcal.rig.plans import NAMED_PLANS

        if name in NAMED_PLANS:
            return name
        named = ", ".join(NAMED_PLANS)
        if self.plans is None:
            raise HTTPException(400, f"plan: one of {named} (this station has no plans folder)")
        if PLAN_NAME.fullmatch(name):
            for candidate in (self.plans / name, self.plans / f"{name}.toml"):
                if candidate.is_file() and not candidate.is_symlink():
                    return str(candidate)
        raise HTTPException(400, f"plan: one of {named} or the name of a plan file in the station's plans folder")

    def _run(self, job: Job, rig: RigSpec, request: JobRequest) -> None:
        job.status = "running"
        opts = self._options(rig, request, self.out / f"job-{job.id}-s{job.session_id}")
        calibrate = self._calibrate
        if calibrate is None:
            from mavcal.service.session import calibrate
        try:
            result = calibrate(opts, progress=lambda e: job.events.append(jsonable(e)), stop=job.stop)
        except UserAbort as exc:
            job.error = str(exc) or "cancelled"
            self.store.abandon_session(job.session_id, f"cancelled: {job.error}")
            job.status = "cancelled"
            return
        except Exception as exc:  # the session should not raise; keep the job board consistent anyway
            job.error = str(exc) if isinstance(exc, MavcalError) else f"internal error: {exc!r}"
            self.store.abandon_session(job.session_id, job.error, getattr(exc, "exit_code", 1))
            job.status = "failed"
            return
        self.store.finish_session(job.session_id, result)
        session = self.store.session(job.session_id)
        job.error = session["error"]
        job.status = "done" if session["ok"] else "failed"


def create_app(
    store: Store,
    rigs: list[RigSpec],
    token: str,
    *,
    out: Path = Path("mavcal-sessions"),
    plans: Path | None = None,
    calibrate: Callable[..., Any] | None = None,
) -> FastAPI:
    """The app; ``plans``: the folder of the plan files a job may name; ``calibrate`` defaults to the real
    session (tests of the API alone may pass another)."""
    if not token:
        raise InputError("the service needs a non-empty token")
    board = JobBoard(store, rigs, out, calibrate, plans)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        yield
        await asyncio.to_thread(board.shutdown)

    app = FastAPI(
        title="mavcal",
        summary="Rig calibration of autopilot IMUs: rigs, FCs, jobs and their results",
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.board = board
    app.add_middleware(Guard, token=token, open_paths=("/health", "/"), open_prefixes=("/ui/",))
    app.mount("/ui", StaticFiles(directory=STATIC, html=True), name="ui")

    def authorised(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> None:
        given = credentials.credentials if credentials else ""
        if not secrets.compare_digest(given.encode(), token.encode()):
            raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        """Where and why, never the input itself (it may be huge, or someone's file)."""
        detail = [
            {"loc": [brief(part, 40) if isinstance(part, str) else part for part in e.get("loc", ())],
             "msg": brief(e.get("msg", ""), 200), "type": e.get("type")}
            for e in exc.errors()[:20]
        ]  # fmt: skip
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(MavcalError)
    async def mavcal_error(_: Request, exc: MavcalError) -> JSONResponse:
        return JSONResponse({"detail": brief(str(exc), 500)}, status_code=400)

    @app.get("/", include_in_schema=False)
    def dashboard() -> RedirectResponse:
        return RedirectResponse("/ui/")

    @app.get("/health", tags=["service"])
    def health() -> dict[str, str]:
        """Liveness, without a token."""
        return {"status": "ok"}

    api = APIRouter(dependencies=[Depends(authorised)])

    @api.get("/openapi.json", include_in_schema=False)
    def openapi() -> dict[str, Any]:
        return app.openapi()

    @api.get("/rigs", tags=["rigs"])
    def list_rigs() -> list[dict[str, Any]]:
        """The rigs of this station, and the job each is busy with (or null)."""
        return [
            {
                "name": rig.name,
                "fc": rig.fc,
                "port": rig.port,
                "config": None if rig.config is None else str(rig.config),
                "job": None if (job := board.busy(rig.name)) is None else job.id,
            }
            for rig in board.rigs.values()
        ]

    @api.get("/fcs", tags=["fcs"])
    def list_fcs() -> list[dict[str, Any]]:
        """Every FC the store has seen, most recent first."""
        return store.fcs()

    @api.get("/fcs/{uid}", tags=["fcs"])
    def fc_history(
        uid: Annotated[int, PathParam(ge=0, lt=2**64)], k: Annotated[float, Query(gt=0)] = 3.0
    ) -> dict[str, Any]:
        """One FC: its sessions oldest first and its drift (moves beyond ``k`` combined sigma flagged)."""
        fc = store.fc(uid)
        if fc is None:
            raise HTTPException(404, f"no FC with uid {uid} in the store")
        return {
            "fc": fc,
            "sessions": store.sessions(uid=uid),
            "drift": [item.to_dict() for item in store.drift(uid, k)],
        }

    @api.get("/jobs", tags=["jobs"])
    def list_jobs() -> list[dict[str, Any]]:
        return [job.to_dict() for job in board.jobs()]

    @api.post("/jobs", status_code=202, tags=["jobs"])
    def start_job(request: JobRequest) -> dict[str, Any]:
        """Start a calibration on a rig; 404 for an unknown rig, 409 while the rig is busy."""
        return board.start(request).to_dict()

    @api.get("/jobs/{job_id}", tags=["jobs"])
    def get_job(job_id: str) -> dict[str, Any]:
        return board.get(job_id).to_dict()

    @api.post("/jobs/{job_id}/cancel", status_code=202, tags=["jobs"])
    def cancel_job(job_id: str) -> dict[str, Any]:
        """Ask a running job to stop; the session brings the rig and the FC back to safety first."""
        job = board.get(job_id)
        if job.finished:
            raise HTTPException(409, f"job {job_id} already ended ({job.status})")
        job.stop.set()
        return job.to_dict()

    @api.get("/jobs/{job_id}/events", response_class=EventSourceResponse, tags=["jobs"])
    async def job_events(job_id: str, request: Request) -> AsyncIterator[ServerSentEvent]:
        """Progress as server-sent events from the first (``progress``, id = index), then ``end``."""
        job = board.get(job_id)
        start = request.headers.get("last-event-id", "")
        sent = int(start) + 1 if start.isdigit() else 0
        while True:
            finished = job.finished
            while sent < len(job.events):
                yield ServerSentEvent(event="progress", id=str(sent), data=job.events[sent])
                sent += 1
            if finished:
                yield ServerSentEvent(event="end", data=job.to_dict())
                return
            await asyncio.sleep(0.05)

    @api.get("/sessions", tags=["sessions"])
    def list_sessions(batch: str | None = None, uid: Annotated[int | None, Query(ge=0, lt=2**64)] = None) -> list[dict]:
        return store.sessions(batch=batch, uid=uid)

    @api.get("/sessions/{session_id}", tags=["sessions"])
    def get_session(session_id: int) -> dict[str, Any]:
        """The full result: identity, calibration, verification, parameters and the backup."""
        return _session(store, session_id)

    @api.get("/sessions/{session_id}/bundle", tags=["sessions"], response_class=Response)
    def get_bundle(session_id: int) -> Response:
        """The session folder as a zip."""
        folder = _bundle(store, session_id)
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in _bundle_files(folder):
                archive.write(path, path.relative_to(folder))
        headers = {"Content-Disposition": f'attachment; filename="session-{session_id}.zip"'}
        return Response(buffer.getvalue(), media_type="application/zip", headers=headers)

    @api.get("/sessions/{session_id}/report", tags=["sessions"], response_class=HTMLResponse)
    def get_report(session_id: int) -> Response:
        """The session's report.html (self-contained)."""
        path = _bundle(store, session_id) / "report.html"
        if not path.is_file() or path.is_symlink():
            raise HTTPException(404, f"session {session_id} has no report")
        return HTMLResponse(path.read_bytes())

    @api.get("/sessions/{session_id}/params", tags=["sessions"], response_class=PlainTextResponse)
    def get_params(
        session_id: int,
        format: Annotated[Literal["param", "parm", "params", "json", "backup"], Query()] = "param",
    ) -> Response:
        """A parameter file of the session: what it exported (ArduPilot .param, MAVProxy .parm, QGC
        .params, JSON), or ``backup``, every parameter before the first change (QGC .params)."""
        folder = _bundle(store, session_id) / "params"
        found = [f for f in sorted(folder.glob("*")) if f.is_file() and not f.is_symlink()] if folder.is_dir() else []
        files = [f for f in found if f.name.startswith("backup-") and f.suffix == ".params"]
        if format != "backup":
            files = [f for f in found if f.suffix == PARAM_FORMATS[format] and f not in files]
        if not files:
            raise HTTPException(404, f"session {session_id} has no {format} parameter file")
        media = "application/json" if format == "json" else "text/plain"
        headers = {"Content-Disposition": f'attachment; filename="session-{session_id}-{files[0].name}"'}
        return Response(files[0].read_bytes(), media_type=media, headers=headers)

    app.include_router(api)
    return app


def _bundle_files(folder: Path) -> list[Path]:
    """The bundle's regular files, symlinks (to files or folders) left out: a zip holds only the bundle."""
    found = []
    for root, dirs, names in os.walk(folder, followlinks=False):
        dirs[:] = sorted(d for d in dirs if not os.path.islink(os.path.join(root, d)))
        found += [Path(root, n) for n in sorted(names) if not os.path.islink(os.path.join(root, n))]
    return [path for path in found if path.is_file()]


def _session(store: Store, session_id: int) -> dict[str, Any]:
    if not 0 < session_id <= MAX_ID:
        raise HTTPException(404, f"no session {session_id}")
    session = store.session(session_id)
    if session is None:
        raise HTTPException(404, f"no session {session_id}")
    return session


def _bundle(store: Store, session_id: int) -> Path:
    session = _session(store, session_id)
    folder = Path(session["bundle"]) if session["bundle"] else None
    if folder is None or not folder.is_dir():
        raise HTTPException(404, f"session {session_id} has no bundle on this server")
    return folder


def _check_connection(text: str) -> None:
    from mavcal.mavlink_bridge.connection import parse_connection

    try:
        parse_connection(text)
    except InputError as exc:
        raise HTTPException(400, str(exc)) from exc


def serve(
    store: Store,
    rigs: list[RigSpec],
    *,
    host: str,
    port: int,
    token: str | None,
    out: Path,
    plans: Path | None = None,
    announce: Callable[[str], None] = lambda line: None,
) -> int:
    """Run the service until Ctrl-C; ``announce`` gets the protocol lines ``url=...`` and, when it made one
    up, ``token=...`` (the CLI prints them)."""
    import socket

    import uvicorn

    with socket.socket() as probe:  # a clear message rather than uvicorn's log line and exit(1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise InputError(f"cannot listen on {host}:{port}: {exc.strerror}") from exc
    if token is None:
        token = secrets.token_urlsafe(24)
        announce(f"token={token}")
    app = create_app(store, rigs, token, out=out, plans=plans)
    announce(f"url=http://{host}:{port}")
    uvicorn.run(app, host=host, port=port, log_level="warning")
    return 0
