"""Benches for the bridge's tests: the virtual autopilot over UDP on 127.0.0.1, one per module and flavour."""

from __future__ import annotations

import time

import pytest

from tests.simbench import run_bench

SPEEDUP = 2.0  #: enough to save time, little enough for a loaded 2-core machine to keep up

IDS = {"imus": [2753028, 2818564], "compasses": [97539, 590114]}


def truth_text(*, firmware: str = "4.6.2", link: str = "", fc: str = "") -> str:
    """A truth file with known identity and, optionally, link faults (schema: mavcal/sim/truth.py)."""
    imus = "".join(f"[[imu]]\naccel_id = {i}\ngyro_id = {i + 1}\n\n" for i in IDS["imus"])
    compasses = "".join(f"[[compass]]\ndevice_id = {c}\n\n" for c in IDS["compasses"])
    return (
        f'{imus}{compasses}[fc]\nuid = "0x0123456789abcdef"\nfirmware = "{firmware}"\nboard_version = 140\n'
        f"vendor_id = 4617\nproduct_id = 140\nboot_delay = 0.5\n"
        # identity at once: late IMU registration and Vehicle.wait_started are test_ardupilot_like_sitl's
        f"sensors_start = 0.0\n{fc}\n[link]\n{link}\n"
    )


@pytest.fixture(scope="module")
def bench_factory(tmp_path_factory):
    """Start benches with a given truth and flavour, stopped when the module ends (an idle bench
    still costs a fifth of a core, which a loaded machine needs for the running one)."""
    yield from _factory(tmp_path_factory)


@pytest.fixture
def own_bench(tmp_path_factory):
    """Like bench_factory, but the bench stops when the test ends."""
    yield from _factory(tmp_path_factory)


def _factory(tmp_path_factory):
    stack = []

    def start(flavour: str = "ardupilot", *, speedup: float = SPEEDUP, **truth) -> object:
        path = tmp_path_factory.mktemp("truth") / "truth.toml"
        path.write_text(truth_text(firmware="1.15.2" if flavour == "px4" else "4.6.2", **truth))
        launched = time.monotonic()
        cm = run_bench(truth=path, speedup=speedup, flavour=flavour)
        bench = cm.__enter__()
        bench.launched, bench.ready = launched, time.monotonic()
        stack.append(cm)
        return bench

    yield start
    for cm in reversed(stack):
        cm.__exit__(None, None, None)


@pytest.fixture(scope="module")
def ap(bench_factory):
    """A fault-free ArduPilot bench shared by the tests (each restores what it changes)."""
    return bench_factory("ardupilot")


@pytest.fixture(scope="module")
def px4(bench_factory):
    return bench_factory("px4")
