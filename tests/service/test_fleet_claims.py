"""Two `fleet run` processes sharing one store (issue 14): a vehicle is claimed atomically, so each board
is calibrated once; a new store's schema can be created by several processes at once. SQLite and
PostgreSQL (MAVCAL_TEST_PG_URL; a database of its own, so other tests' tables are never touched).

The session itself is replaced by a short stand-in that logs who calibrated what: the claims live in
the store, which is the real one.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from mavcal.fleet.store import Base, Store

from .conftest import postgres_url

REPO = Path(__file__).resolve().parents[2]

RUNNER = """
import os, sys, time
from pathlib import Path
from mavcal.fleet.batch import BatchRunner
from mavcal.fleet.manifest import load_manifest
from mavcal.fleet.store import Store

manifest, url, log = load_manifest(sys.argv[1]), sys.argv[2], Path(sys.argv[3])

def calibrate(opts, progress=None, stop=None):
    vehicle = opts.out.name.split("-")[0]
    with open(log, "a") as fh:
        fh.write(f"{vehicle} {os.getpid()}\\n")
    time.sleep(float(os.environ.get("STAND_IN_S", "0.4")))
    uid = 1000 + int(vehicle[1:])
    return {"ok": True, "exit_code": 0, "bundle": str(opts.out), "identity": {"uid": uid, "autopilot": "ardupilot"},
            "calibration": {"sensors": {}}, "params": {}, "backup": {}, "verification": {"passed": True}}

store = Store(url)
outcomes = BatchRunner(manifest, store, operator=lambda rig, vehicle: None, calibrate=calibrate).run()
print(" ".join(f"{o.vehicle}={o.status}" for o in outcomes))
"""


def _manifest(tmp_path: Path, vehicles: int) -> Path:
    text_ = f'[batch]\nname = "claims"\nplan = "fast"\nmount = "prompt"\nout = "{tmp_path / "out"}"\n'
    text_ += '[[rigs]]\nname = "rig-a"\nport = "/dev/ttyUSB0"\nfc = "udpin:127.0.0.1:14550"\n'
    text_ += "".join(f'[[vehicles]]\nname = "v{i}"\n' for i in range(vehicles))
    path = tmp_path / "fleet.toml"
    path.write_text(text_)
    return path


def _fresh_postgres(schema: str) -> str:
    """A new empty schema in MAVCAL_TEST_PG_URL's database (other tests' tables untouched); a URL using it."""
    url = make_url(postgres_url())
    admin = create_engine(url, isolation_level="AUTOCOMMIT")
    with admin.connect() as db:
        db.execute(text(f"DROP SCHEMA IF EXISTS {schema} CASCADE"))
        db.execute(text(f"CREATE SCHEMA {schema}"))
    admin.dispose()
    return url.update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(hide_password=False)


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store_url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'store.db'}"
    return _fresh_postgres("mavcal_test_claims")


def test_two_fleet_runs_on_one_store_calibrate_each_vehicle_once(tmp_path, store_url):
    manifest, log = _manifest(tmp_path, 6), tmp_path / "calibrated.log"
    Store(store_url).close()  # the schema first: this test is about the claims (the next about the schema)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    runs = [
        subprocess.Popen([sys.executable, "-c", RUNNER, str(manifest), store_url, str(log)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]  # fmt: skip
    answers = [run.communicate(timeout=120) for run in runs]
    assert all(run.returncode == 0 for run in runs), answers
    calibrated = [line.split()[0] for line in log.read_text().splitlines()]
    assert sorted(calibrated) == [f"v{i}" for i in range(6)], calibrated  # each once, none twice
    store = Store(store_url)
    try:
        entries = store.batch_entries("claims")
        assert {v: e["status"] for v, e in entries.items()} == {f"v{i}": "done" for i in range(6)}
        assert len(store.sessions(batch="claims")) == 6
    finally:
        store.close()


def test_a_killed_fleet_run_leaves_no_claim_that_blocks_the_resume(tmp_path, store_url):
    """Its claims name a process of this host that is gone: the next run takes them without waiting the lease."""
    manifest, log = _manifest(tmp_path, 3), tmp_path / "calibrated.log"
    env = {**os.environ, "PYTHONPATH": str(REPO), "STAND_IN_S": "30"}
    cmd = [sys.executable, "-c", RUNNER, str(manifest), store_url, str(log)]
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not (log.exists() and log.read_text()) and time.monotonic() < deadline:
        time.sleep(0.1)
    first.send_signal(signal.SIGKILL)
    first.wait()
    started = time.monotonic()
    again = subprocess.run(cmd, env={**env, "STAND_IN_S": "0.1"}, capture_output=True, text=True, timeout=60)
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.split() == ["v0=done", "v1=done", "v2=done"]
    assert time.monotonic() - started < 30  # well inside the 60 s lease


def test_a_new_store_opened_by_many_at_once_gets_its_schema_once(tmp_path, store_url):
    for attempt in range(3):
        url = store_url if attempt == 0 else store_url
        if url.startswith("sqlite"):
            url = f"sqlite:///{tmp_path / f'new-{attempt}.db'}"
        else:
            probe = Store(url)
            Base.metadata.drop_all(probe.engine)
            probe.close()
        start, errors = threading.Barrier(6), []

        def open_store(url=url, start=start, errors=errors):
            start.wait()
            try:
                Store(url).close()
            except Exception as exc:  # noqa: BLE001 - collected and asserted below
                errors.append(exc)

        threads = [threading.Thread(target=open_store) for _ in range(6)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60)
        assert errors == [], errors


def test_a_store_url_whose_driver_is_missing_is_an_input_error():
    """It was a ModuleNotFoundError traceback (e.g. postgresql+psycopg:// without psycopg)."""
    import importlib.util

    from mavcal.errors import InputError

    if importlib.util.find_spec("pg8000") is not None:
        pytest.skip("pg8000 is installed here")
    with pytest.raises(InputError, match=r"database driver is not installed \(pg8000; for PostgreSQL"):
        Store("postgresql+pg8000://user:secret@127.0.0.1:1/x")
