"""The HTTP service: bearer token on every route but /health, jobs per rig (409 when busy), SSE progress,
results, bundles and parameter files, 4xx with a reason for bad input, the OpenAPI schema.

The job-board tests inject a calibrate-like callable (the real session runs in test_fleet.py and in
test_api_against_the_bench below) so that a job can be held "running" while the test pokes the API.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import httpx
import pytest
import uvicorn

from mavcal.errors import UserAbort
from mavcal.fleet.manifest import RigSpec
from mavcal.fleet.store import Store
from mavcal.rig.plans import NAMED_PLANS
from mavcal.server.api import create_app

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
RIGS = [RigSpec("rig-a", "udpin:127.0.0.1:14550", port="/dev/ttyUSB0"), RigSpec("rig-b", "udp:14551", port="/x")]


class HeldSession:
    """Calibrate-like: reports three segments, then waits for ``release`` (or stop), writes a bundle."""

    def __init__(self, ok: bool = True) -> None:
        self.release = threading.Event()
        self.ok = ok
        self.options = []

    def __call__(self, opts, progress=None, stop=None):
        self.options.append(opts)
        for k in range(3):
            progress(
                {"phase": "plan", "segment": k + 1, "segments": 3, "samples": 100 * (k + 1), "rig_time_left": 2 - k}
            )
        while not self.release.wait(0.01):
            if stop.is_set():
                raise UserAbort("stopped by the operator")
        (opts.out / "params").mkdir(parents=True)
        (opts.out / "params" / "calibration.param").write_text("INS_ACCOFFS_X,0.125\n")
        (opts.out / "params" / "backup-20261214T180900Z.params").write_text("1\t1\tINS_ACCOFFS_X\t0.0\t9\n")
        (opts.out / "calibration.json").write_text("{}")
        return {
            "ok": self.ok,
            "exit_code": 0 if self.ok else 6,
            "error": None if self.ok else "verification failed: roll+30 error 4.1 deg",
            "bundle": str(opts.out),
            "identity": {"uid": 77, "autopilot": "ardupilot"},
            "calibration": {"sensors": {"acc0": {"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "b": [0.125, 0, 0]}}},
            "params": {"INS_ACCOFFS_X": 0.125},
            "backup": {"INS_ACCOFFS_X": 0.0},
            "verification": {"passed": self.ok, "maneuvers": []},
        }


@contextlib.contextmanager
def serving(app):
    """The app on uvicorn on a free 127.0.0.1 port, in a thread; an httpx client pointed at it."""
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=free_tcp_port(), log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.02)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{server.config.port}", timeout=30) as client:
            yield client
    finally:
        server.should_exit = True
        thread.join(30)


@pytest.fixture
def service(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'store.db'}")
    session = HeldSession()
    app = create_app(store, RIGS, TOKEN, out=tmp_path / "sessions", calibrate=session)
    with serving(app) as client:
        yield client, session
        session.release.set()
    store.close()


def wait_for(client, job_id, status, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/jobs/{job_id}", headers=AUTH).json()
        if job["status"] == status:
            return job
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} never reached {status}: {job}")


def test_health_needs_no_token_and_everything_else_does(service):
    client, _ = service
    assert client.get("/health").json() == {"status": "ok"}
    for path in ("/rigs", "/fcs", "/jobs", "/sessions", "/openapi.json", "/jobs/x/events", "/sessions/1/bundle"):
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
            r = client.get(path, headers=headers)
            assert r.status_code == 401, (path, headers, r.text)
            assert "token" in r.json()["detail"]
    assert client.post("/jobs", json={"rig": "rig-a"}).status_code == 401
    assert client.get("/rigs", headers=AUTH).status_code == 200


def test_the_dashboard_loads_without_the_token_and_fetches_nothing_from_elsewhere(service):
    client, _ = service
    root = client.get("/", follow_redirects=False)
    assert root.status_code == 307 and root.headers["location"] == "/ui/"
    page = client.get("/ui/")
    assert page.status_code == 200 and "<title>mavcal station</title>" in page.text
    assert "Authorization: `Bearer" in client.get("/ui/app.js").text  # the page sends the token it is given
    for name in ("", "app.js", "style.css"):
        static = client.get(f"/ui/{name}")
        assert static.status_code == 200, name
        text = static.text.replace('"http://www.w3.org/2000/svg"', "")  # a namespace name, never fetched
        assert "http:" not in text and "https:" not in text and "//" not in text.replace("// ", ""), name
    for path in ("/uix", "/ui", "/health/x"):  # only the folder and the two open paths are open
        assert client.get(path, follow_redirects=False).status_code == 401, path


def test_openapi_schema_is_published_to_token_holders(service):
    client, _ = service
    schema = client.get("/openapi.json", headers=AUTH).json()
    assert schema["info"]["title"] == "mavcal"
    for path in (
        "/health",
        "/rigs",
        "/fcs",
        "/fcs/{uid}",
        "/jobs",
        "/jobs/{job_id}/events",
        "/sessions/{session_id}/bundle",
    ):
        assert path in schema["paths"], path
    assert "HTTPBearer" in schema["components"]["securitySchemes"]
    assert "JobRequest" in schema["components"]["schemas"]


@pytest.mark.parametrize(
    ("body", "status", "reason"),
    [
        ({"rig": "rig-z"}, 404, "no rig named 'rig-z'"),
        ({"rig": "rig-a", "plan": "/no/such/plan.toml"}, 400, f"plan: one of {', '.join(NAMED_PLANS)}"),
        ({"rig": "rig-a", "gravity": 980.665}, 400, "gravity 980.665 m/s² is not one found on Earth"),
        ({"rig": "rig-a", "fc": "carrier-pigeon"}, 400, "carrier-pigeon"),
        ({"rig": "rig-a", "autopilot": "inav"}, 422, "autopilot"),
        ({"rig": "rig-a", "expected_uid": -1}, 422, "expected_uid"),
        ({"rig": "rig-a", "colour": "red"}, 422, "colour"),
        ({}, 422, "rig"),
    ],
)
def test_bad_job_requests_get_a_4xx_with_a_reason(service, body, status, reason):
    client, session = service
    r = client.post("/jobs", json=body, headers=AUTH)
    assert r.status_code == status, r.text
    assert reason in r.text
    assert session.options == []


def test_bad_paths_and_queries_are_4xx(service):
    client, _ = service
    assert client.get("/jobs/nope", headers=AUTH).status_code == 404
    assert client.get("/sessions/999", headers=AUTH).status_code == 404
    assert client.get("/sessions/abc", headers=AUTH).status_code == 422
    assert client.get("/fcs/-4", headers=AUTH).status_code == 422
    assert client.get("/fcs/123", headers=AUTH).status_code == 404
    assert client.get("/fcs/1", params={"k": 0}, headers=AUTH).status_code == 422
    assert (
        client.post("/jobs", content=b"{not json", headers={**AUTH, "Content-Type": "application/json"}).status_code
        == 422
    )


def test_a_job_runs_streams_its_progress_and_its_results_can_be_fetched(service):
    client, session = service
    r = client.post("/jobs", json={"rig": "rig-a", "vehicle": "quad-01", "expected_uid": 77}, headers=AUTH)
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["rig"] == "rig-a" and job["status"] in ("queued", "running")
    wait_for(client, job["id"], "running")
    assert [rig["job"] for rig in client.get("/rigs", headers=AUTH).json()] == [job["id"], None]

    busy = client.post("/jobs", json={"rig": "rig-a"}, headers=AUTH)
    assert busy.status_code == 409 and job["id"] in busy.json()["detail"]
    assert len(session.options) == 1
    opts = session.options[0]
    assert opts.fc == "udpin:127.0.0.1:14550" and opts.rig == "/dev/ttyUSB0" and opts.expected_uid == 77

    events, ended = [], None
    threading.Timer(0.3, session.release.set).start()
    with client.stream("GET", f"/jobs/{job['id']}/events", headers=AUTH) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        kind = None
        for line in stream.iter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                data = json.loads(line[6:])
                if kind == "end":
                    ended = data
                    break
                events.append(data)
    assert [e["segment"] for e in events] == [1, 2, 3] and events[-1]["samples"] == 300
    assert ended["status"] == "done" and ended["session_id"] is not None

    sid = ended["session_id"]
    result = client.get(f"/sessions/{sid}", headers=AUTH).json()
    assert result["ok"] is True and result["uid"] == 77 and result["vehicle"] == "quad-01"
    assert result["params"] == {"INS_ACCOFFS_X": 0.125}
    param = client.get(f"/sessions/{sid}/params", headers=AUTH)
    assert param.status_code == 200 and param.text == "INS_ACCOFFS_X,0.125\n"
    backup = client.get(f"/sessions/{sid}/params", params={"format": "backup"}, headers=AUTH)
    assert backup.status_code == 200 and backup.text == "1\t1\tINS_ACCOFFS_X\t0.0\t9\n"
    assert client.get(f"/sessions/{sid}/params", params={"format": "params"}, headers=AUTH).status_code == 404
    assert client.get(f"/sessions/{sid}/params", params={"format": "xml"}, headers=AUTH).status_code == 422
    bundle = client.get(f"/sessions/{sid}/bundle", headers=AUTH)
    assert bundle.headers["content-type"] == "application/zip"
    names = zipfile.ZipFile(io.BytesIO(bundle.content)).namelist()
    assert sorted(names) == ["calibration.json", "params/backup-20261214T180900Z.params", "params/calibration.param"]
    assert client.get(f"/sessions/{sid}/report", headers=AUTH).status_code == 404  # this session wrote none
    (Path(result["bundle"]) / "report.html").write_text("<!DOCTYPE html><p>the report</p>")
    assert client.get(f"/sessions/{sid}/report").status_code == 401
    report = client.get(f"/sessions/{sid}/report", headers=AUTH)
    assert report.headers["content-type"].startswith("text/html") and report.text.endswith("<p>the report</p>")
    assert [fc["uid"] for fc in client.get("/fcs", headers=AUTH).json()] == [77]
    history = client.get("/fcs/77", headers=AUTH).json()
    assert [s["id"] for s in history["sessions"]] == [sid] and history["drift"] == []

    # the rig is free again; replaying the finished job's events still ends with its verdict
    assert client.get("/rigs", headers=AUTH).json()[0]["job"] is None
    with client.stream("GET", f"/jobs/{job['id']}/events", headers={**AUTH, "Last-Event-ID": "1"}) as stream:
        text = "".join(stream.iter_text())
    assert text.count("event: progress") == 1 and "event: end" in text


def test_a_cancelled_job_frees_the_rig(service):
    client, _ = service
    job = client.post("/jobs", json={"rig": "rig-b"}, headers=AUTH).json()
    wait_for(client, job["id"], "running")
    assert client.post(f"/jobs/{job['id']}/cancel", headers=AUTH).status_code == 202
    done = wait_for(client, job["id"], "cancelled")
    assert "stopped" in done["error"]
    assert client.post(f"/jobs/{job['id']}/cancel", headers=AUTH).status_code == 409
    session = client.get(f"/sessions/{done['session_id']}", headers=AUTH).json()
    assert session["ok"] is False and session["exit_code"] == 130
    assert client.post("/jobs", json={"rig": "rig-b"}, headers=AUTH).status_code == 202


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_binds_localhost_and_prints_a_generated_token(tmp_path):
    port = free_tcp_port()
    env = {k: v for k, v in os.environ.items() if k != "MAVCAL_TOKEN"}
    cmd = [sys.executable, "-m", "mavcal", "serve", "--port", str(port)]
    cmd += ["--store", f"sqlite:///{tmp_path / 'store.db'}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        token = proc.stdout.readline().strip().removeprefix("token=")
        assert proc.stdout.readline().strip() == f"url=http://127.0.0.1:{port}"
        assert len(token) >= 24
        deadline = time.monotonic() + 20
        while True:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/health", timeout=1)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
                time.sleep(0.1)
        assert health.json() == {"status": "ok"}
        assert httpx.get(f"http://127.0.0.1:{port}/rigs").status_code == 401
        rigs = httpx.get(f"http://127.0.0.1:{port}/rigs", headers={"Authorization": f"Bearer {token}"})
        assert rigs.status_code == 200 and rigs.json() == []
        with socket.socket() as s:  # bound to 127.0.0.1 only
            s.settimeout(1)
            other = socket.gethostbyname(socket.gethostname())
            if not other.startswith("127."):
                assert s.connect_ex((other, port)) != 0
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0


@pytest.mark.timeout(600)
def test_a_real_job_on_the_bench_streams_progress_and_lands_within_3_sigma(tmp_path):
    """The real session behind the API: one job on a virtual bench, followed over SSE to its verdict."""
    from mavcal.service.simproc import run_bench

    from .benchfleet import SPEEDUP, local_field, outside_3_sigma, truth_uid, write_truth

    truth_path, truth = write_truth(tmp_path, 21)
    store = Store(f"sqlite:///{tmp_path / 'store.db'}")
    with run_bench(truth=truth_path, speedup=SPEEDUP, workdir=tmp_path / "state") as bench:
        rigs = [RigSpec("bench", bench.fc, port=bench.serial)]
        with serving(create_app(store, rigs, TOKEN, out=tmp_path / "sessions")) as client:
            body = {"rig": "bench", "expected_uid": truth_uid(truth), "field_intensity": local_field(truth)}
            job = client.post("/jobs", json=body, headers=AUTH).json()
            assert client.post("/jobs", json={"rig": "bench"}, headers=AUTH).status_code == 409
            phases, ended = [], None
            with client.stream("GET", f"/jobs/{job['id']}/events", headers=AUTH) as stream:
                kind = None
                for line in stream.iter_lines():
                    if line.startswith("event: "):
                        kind = line[7:]
                    elif line.startswith("data: "):
                        data = json.loads(line[6:])
                        if kind == "end":
                            ended = data
                            break
                        phases.append(data["phase"])
            sid = ended["session_id"]
            param = client.get(f"/sessions/{sid}/params", headers=AUTH)
            bundle = zipfile.ZipFile(io.BytesIO(client.get(f"/sessions/{sid}/bundle", headers=AUTH).content))
    assert "calibration.json" in bundle.namelist() and "manifest.json" in bundle.namelist()
    assert param.status_code == 200 and "INS_ACCOFFS_X" in param.text
    assert ended["status"] == "done", ended["error"]
    assert len(set(phases)) >= 3, phases
    session = store.session(ended["session_id"])
    assert session["uid"] == truth_uid(truth) and session["verification_passed"] is True
    assert not outside_3_sigma(session["calibration"], truth, Path(session["bundle"]))
    store.close()


def test_serve_on_a_busy_port_says_so(tmp_path, capsys):
    from mavcal.cli import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = main(["serve", "--port", str(port), "--token", "t", "--store", f"sqlite:///{tmp_path / 's.db'}"])
    assert code == 2 and f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err
