"""Stores for the service tests: a SQLite file, and the real PostgreSQL of .ci/postgres.sh."""

from __future__ import annotations

import os

import pytest

from mavcal.fleet.store import Base, Store


def postgres_url() -> str:
    """MAVCAL_TEST_PG_URL; on CI its absence is a failure, locally a skip."""
    url = os.environ.get("MAVCAL_TEST_PG_URL")
    if not url:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but MAVCAL_TEST_PG_URL is unset: .ci/run must source .ci/postgres.sh")
        pytest.skip("MAVCAL_TEST_PG_URL unset (run `. .ci/postgres.sh`)")
    return url


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store(request, tmp_path):
    """An empty store of each kind."""
    if request.param == "sqlite":
        s = Store(f"sqlite:///{tmp_path / 'store.db'}")
    else:
        s = Store(postgres_url())
        Base.metadata.drop_all(s.engine)
        Base.metadata.create_all(s.engine)
    yield s
    s.close()
