"""What a person sees in the pages, in a real browser: headless Chromium from Debian's packages (.ci/run installs
it) driven by playwright. A demo's report.html (the ``demo`` bundle of tests/conftest.py, shared with the e2e
tests) and the dashboard of a running `mavcal serve` with a store holding two calibrated boards and a rig with a
virtual bench on it. Screenshots are saved under the test's tmp dir and, when MAVCAL_ARTIFACTS is set, there.
No request may leave 127.0.0.1: every other one is refused and fails the test."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path
from urllib.parse import urlparse

import pytest

from mavcal.fleet.store import Store
from mavcal.service.records import SessionRecord
from tests.service.test_store import result
from tests.simbench import default_truth, run_bench

CHROMIUM = Path("/usr/bin/chromium")
TOKEN = "browser-test-token"
#: a second board, calibrated twice with a known move of acc0 b[0] (0.05 m/s², 3.5 combined sigma)
OTHER_UID = 0x5EED


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium under playwright; a failure under CI (env CI set) when either is missing, else a skip."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not CHROMIUM.exists():
        why = "playwright is not installed" if sync_playwright is None else f"no {CHROMIUM} (apt-get install chromium)"
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but {why}: .ci/run installs both")
        pytest.skip(why)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM))
        yield browser
        browser.close()


class Offline:
    """A browser context whose requests may go to 127.0.0.1 (or stay in the page: file, data, blob) and nowhere
    else; any other request is aborted and remembered."""

    LOCAL = ("file", "data", "blob", "about")

    def __init__(self, browser) -> None:
        self.context = browser.new_context(viewport={"width": 1366, "height": 900}, accept_downloads=True)
        self.refused: list[str] = []
        self.errors: list[str] = []
        self.context.route("**/*", self._route)

    def _route(self, route) -> None:
        url = urlparse(route.request.url)
        if url.scheme in self.LOCAL or url.hostname == "127.0.0.1":
            route.continue_()
        else:
            self.refused.append(route.request.url)
            route.abort()

    def page(self):
        page = self.context.new_page()
        page.on("pageerror", lambda error: self.errors.append(str(error)))
        return page

    def close(self) -> None:
        self.context.close()
        assert self.refused == [], f"requests that would leave the machine: {self.refused}"
        assert self.errors == [], f"script errors in the page: {self.errors}"


def headline(code: int, outcome: str) -> str:
    """What report.html's verdict opens with."""
    from mavcal.service.report import HEADLINES

    if code == 0:
        assert outcome == "kept"
        return "Calibrated: the new parameters are on the vehicle and verified."
    return HEADLINES[outcome]


def screenshot(page, tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    page.screenshot(path=path, full_page=True)
    if os.environ.get("MAVCAL_ARTIFACTS"):
        folder = Path(os.environ["MAVCAL_ARTIFACTS"])
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, folder / name)


@pytest.mark.parametrize("demo", ["ardupilot"], indirect=True)
@pytest.mark.timeout(600)  # the first test of the session to ask for the demo runs its calibration
def test_a_demo_report_reads_in_the_browser(demo, browser, tmp_path):
    out, _, code, _ = demo
    verification = json.loads((out / "verification.json").read_text())
    offline = Offline(browser)
    page = offline.page()
    page.goto((out / "report.html").as_uri())
    verdict = page.locator(".verdict")
    outcome = verification["verdict"]["outcome"]  # a loaded bench may fail the demo: the page must say so too
    assert headline(code, outcome) in verdict.locator("h2").inner_text()
    text = verdict.inner_text()
    assert f"verdict: {outcome}" in text and "(a) calibration:" in text and "(c) the autopilot after the upload" in text
    sensors = page.locator("table.sensors tbody tr")
    names = json.loads((out / "calibration.json").read_text())["sensors"]
    assert sensors.count() == len(names) >= 3
    assert [sensors.nth(k).locator("td b").inner_text() for k in range(len(names))] == list(names)
    overview = page.locator("figure.overview svg.bars")
    assert overview.is_visible() and overview.bounding_box()["y"] < 900  # on the first screen, beside the verdict
    charts = page.locator("figure.maneuver svg")
    assert charts.count() == len(verification["maneuvers"]) >= 18
    charts.first.scroll_into_view_if_needed()
    assert charts.first.is_visible() and charts.first.bounding_box()["width"] > 400
    screenshot(page, tmp_path, "report.png")
    page.emulate_media(media="print")
    screenshot(page, tmp_path, "report-print.png")
    offline.close()


@pytest.fixture
def station(demo, tmp_path):
    """`mavcal serve` on a free port, over a store with two calibrated boards: the demo's (its real bundle:
    report, parameters) and OTHER_UID's two calibrations with a drift, and one rig with a virtual bench."""
    from tests.service.test_api import free_tcp_port

    out, _, _, _ = demo
    store = Store(f"sqlite:///{tmp_path / 'store.db'}")
    record = SessionRecord.read(out / "result.json")
    record.bundle = out
    sid = store.open_session(vehicle="demo", rig="bench", plan="fast", bundle=str(out))
    store.finish_session(sid, record)
    for b_x in (0.10, 0.15):
        sid = store.open_session(vehicle="quad-2", rig="bench", plan="fast")
        store.finish_session(sid, result([b_x, 0.0, 0.0], uid=OTHER_UID))
    store.close()
    truth = tmp_path / "truth.toml"
    truth.write_text(default_truth(11))
    with run_bench(truth=truth, speedup=2) as bench:
        (tmp_path / "station.toml").write_text(
            f'[batch]\nstore = "sqlite:///store.db"\n\n[[rigs]]\nname = "bench"\nport = "{bench.serial}"\n'
            f'fc = "{bench.fc}"\n'
        )
        port = free_tcp_port()
        cmd = [sys.executable, "-m", "mavcal", "serve", "--manifest", str(tmp_path / "station.toml")]
        cmd += ["--port", str(port), "--token", TOKEN, "--out", str(tmp_path / "sessions")]
        serve = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert serve.stdout.readline().strip() == f"url=http://127.0.0.1:{port}", serve.stderr.read()
            yield f"http://127.0.0.1:{port}", tomllib.loads(truth.read_text()), record
        finally:
            serve.send_signal(signal.SIGINT)  # the server stops its jobs safely, then exits
            assert serve.wait(timeout=60) == 0, serve.stderr.read()


@pytest.mark.parametrize("demo", ["ardupilot"], indirect=True)
@pytest.mark.timeout(600)
def test_the_station_dashboard_shows_rigs_boards_drift_and_a_job_live(station, browser, tmp_path):
    url, truth, record = station
    offline = Offline(browser)
    page = offline.page()
    page.goto(url + "/")
    page.fill("#token", TOKEN)
    page.click("#login button")

    boards = page.locator("#boards tbody tr[data-uid]")
    boards.first.wait_for()
    assert boards.count() == 2
    shown = {boards.nth(k).locator("td").first.inner_text() for k in range(2)}
    assert shown == {hex(int(record.identity["uid"])), hex(OTHER_UID)}  # 64-bit uids shown exactly
    assert page.locator("#rigs tbody td", has_text="bench").count() == 1
    assert page.locator("#rigs tbody td.idle").inner_text() == "idle"

    page.locator(f'#boards tr[data-uid="{OTHER_UID}"] button').click()
    page.locator("#drift svg.drift-chart").first.wait_for()
    assert page.locator("#drift svg.drift-chart").count() == 2  # acc0 and gyro0
    assert page.locator('#drift svg[data-sensor="acc0"] circle.flagged').count() == 1
    assert "acc0 b[0]" in page.locator("#drift-note").inner_text()
    assert page.locator("#sessions tbody tr").count() == 2
    screenshot(page, tmp_path, "dashboard-drift.png")

    page.locator(f'#boards tr[data-uid="{record.identity["uid"]}"] button').click()
    page.locator("#sessions tbody tr", has_text="demo").wait_for()
    with page.context.expect_page() as opened:
        page.locator("#sessions tbody tr", has_text="demo").locator("button", has_text="report").click()
    report = opened.value
    report.locator(".verdict h2").wait_for()
    outcome = json.loads((Path(record.bundle) / "verification.json").read_text())["verdict"]["outcome"]
    assert headline(record.exit_code, outcome) in report.locator(".verdict h2").inner_text()
    report.close()
    with page.expect_download() as download:
        page.locator("#sessions button", has_text=".param").first.click()
    assert "INS_ACCOFFS_X" in Path(download.value.path()).read_text()

    page.select_option("#start select[name=rig]", "bench")
    page.fill("#start input[name=field_intensity]", str(truth["earth"]["field_intensity"]))
    page.click("#start button[type=submit]")
    page.locator("#jobs td.progress").first.wait_for()
    page.wait_for_function(  # the events arrive while the job runs: the autopilot settling, its waited time rising
        "() => /settle · settling [1-9]/.test(document.querySelector('#jobs td.progress')?.textContent || '')",
        timeout=240_000,
    )
    assert page.locator("#rigs tbody td.busy").inner_text().startswith("busy: job")
    screenshot(page, tmp_path, "dashboard-job.png")
    page.locator("#jobs button", has_text="cancel").click()
    page.locator("#jobs td.cancelled").wait_for(timeout=120_000)
    assert page.locator("#rigs tbody td.idle").inner_text() == "idle"
    offline.close()
