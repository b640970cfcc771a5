"""The API bounded (issue 14): token and body size checked before the body is read, errors that do not
echo their input, plans by name from the station's folder only, 404 for ids out of range, bundle zips
without what symlinks point to. Each test fails on the API as it was."""

from __future__ import annotations

import io
import socket
import time
import zipfile

import pytest

from mavcal.fleet.store import Store
from mavcal.server.api import MAX_BODY_BYTES, create_app
from tests.service.test_api import AUTH, RIGS, TOKEN, HeldSession, serving, wait_for


@pytest.fixture
def station(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'store.db'}")
    session = HeldSession()
    plans = tmp_path / "plans"
    plans.mkdir()
    (plans / "short.toml").write_text(
        'name = "short"\n[[segments]]\ntype = "static"\neuler_deg = [0, 0, 0]\nsamples = 5\n'
    )
    app = create_app(store, RIGS, TOKEN, out=tmp_path / "sessions", plans=plans, calibrate=session)
    with serving(app) as client:
        yield client, session, plans
        session.release.set()
    store.close()


def _raw(client, request: bytes, timeout: float = 5.0) -> bytes:
    """Send raw bytes and read the answer: proves the server answered without waiting for a body."""
    host, port = client.base_url.host, client.base_url.port
    answer = b""
    with socket.create_connection((host, port), timeout=timeout) as sock:
        sock.sendall(request)
        while b"}" not in answer:  # the JSON detail ends the answer
            chunk = sock.recv(65536)
            if not chunk:
                break
            answer += chunk
    return answer


def test_a_huge_body_is_refused_from_its_headers_before_a_byte_is_read(station):
    client, session, _ = station
    head = b"POST /jobs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 300000000\r\n"
    t0 = time.monotonic()
    unauthenticated = _raw(client, head + b"\r\n")
    authenticated = _raw(client, head + f"Authorization: Bearer {TOKEN}\r\n\r\n".encode())
    assert unauthenticated.startswith(b"HTTP/1.1 401") and b"bearer token" in unauthenticated
    assert authenticated.startswith(b"HTTP/1.1 413") and b"request body over" in authenticated
    assert time.monotonic() - t0 < 5 and session.options == []


def test_a_streamed_body_is_cut_off_at_the_limit(station):
    client, session, _ = station

    def chunks():
        for _ in range(100):
            yield b" " * 8192

    r = client.post("/jobs", content=chunks(), headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 413 and session.options == []
    assert 800_000 > MAX_BODY_BYTES


def test_validation_errors_do_not_echo_the_input(station):
    client, _, _ = station
    r = client.post("/jobs", json={"rig": "rig-a", "vehicle": "v" * 20_000, "k" * 20_000: 1}, headers=AUTH)
    assert r.status_code == 422 and len(r.text) < 2000, r.text[:300]
    assert "vehicle" in r.text and "vvvvvvvvvv" * 10 not in r.text
    r = client.post("/jobs", json={"rig": "r" * 50_000}, headers=AUTH)
    assert r.status_code == 404 and len(r.text) < 500


@pytest.mark.parametrize("plan", ["/etc/passwd", "../plans/short.toml", "short.toml/..", "nope"])
def test_plans_only_by_name_from_the_plans_folder(station, tmp_path, plan):
    client, session, _ = station
    secret = tmp_path / "secret.toml"
    secret.write_bytes(b"\xff\xfeTOP SECRET")
    for name in (plan, str(secret)):
        r = client.post("/jobs", json={"rig": "rig-a", "plan": name}, headers=AUTH)
        assert r.status_code == 400 and "plans folder" in r.json()["detail"], r.text
        assert "SECRET" not in r.text
    assert session.options == []


def test_a_plan_file_of_the_folder_is_taken_by_name(station):
    client, session, plans = station
    r = client.post("/jobs", json={"rig": "rig-a", "plan": "short", "upload": False}, headers=AUTH)
    assert r.status_code == 202, r.text
    deadline = time.monotonic() + 10
    while not session.options and time.monotonic() < deadline:
        time.sleep(0.02)
    assert session.options[0].plan == str(plans / "short.toml")


def test_ids_out_of_range_are_404(station):
    client, _, _ = station
    for path in (
        "/sessions/99999999999999999999",
        "/sessions/-1",
        "/sessions/0",
        "/sessions/99999999999999999999/bundle",
    ):
        assert client.get(path, headers=AUTH).status_code == 404, path
    assert client.get("/sessions", params={"uid": 2**70}, headers=AUTH).status_code == 422


def test_a_bundle_zip_leaves_symlinks_out(station, tmp_path):
    client, session, _ = station
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "private.key").write_text("not for the zip")
    job = client.post("/jobs", json={"rig": "rig-a"}, headers=AUTH).json()
    wait_for(client, job["id"], "running")
    session.release.set()
    done = wait_for(client, job["id"], "done")
    bundle = session.options[0].out
    (bundle / "link.key").symlink_to(outside / "private.key")
    (bundle / "linked_dir").symlink_to(outside)
    r = client.get(f"/sessions/{done['session_id']}/bundle", headers=AUTH)
    names = zipfile.ZipFile(io.BytesIO(r.content)).namelist()
    assert "calibration.json" in names and "params/calibration.param" in names
    assert not any("key" in n or "linked_dir" in n for n in names), names
