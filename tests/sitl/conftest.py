"""Real firmware in the suite: ArduCopter SITL (../shared/sitl) and PX4 SITL (../shared/px4), each driven by
its rig twin. A checkout without them skips these tests with one line; CI sets MAVCAL_REQUIRE_SITL=1, so
there a missing firmware folder fails instead of skipping silently."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
ARDUPILOT = SHARED / "sitl"
PX4 = SHARED / "px4"


def require(folder: Path, what: str) -> Path:
    """The firmware folder, or a skip (a fail when MAVCAL_REQUIRE_SITL=1) naming what is missing."""
    marker = folder / ("bin/arducopter" if folder == ARDUPILOT else "px4_sitl_sih.tar.gz")
    if marker.exists():
        return folder
    reason = f"{what} not found at {folder} (this checkout has no ../shared)"
    if os.environ.get("MAVCAL_REQUIRE_SITL") == "1":
        pytest.fail(reason + "; MAVCAL_REQUIRE_SITL=1 says it must be there")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def ardupilot_sitl() -> Path:
    return require(ARDUPILOT, "ArduCopter SITL")


@pytest.fixture(scope="session")
def px4_sitl() -> Path:
    return require(PX4, "PX4 SITL")
