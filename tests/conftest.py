"""Every test runs as on a fresh station: no station rig config, no virtual ports listed for the rig scan
(a developer's own ~/.config/mavcal/rig.toml must not change what a test sees)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def fresh_station(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("MAVCAL_RIG_CONFIG", str(tmp_path_factory.mktemp("station") / "rig.toml"))
    monkeypatch.setenv("MAVCAL_RIG_PORTS", "")
