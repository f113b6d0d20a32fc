"""A real PostgreSQL server for the tests of this folder: one throwaway cluster per session, a fresh
database per test. A machine without the server fails these tests with how to install it (CI must
never skip them silently)."""

from __future__ import annotations

import pytest

from tests.services import postgres


@pytest.fixture(scope="session")
def pg_server():
    try:
        postgres.bindir()
    except FileNotFoundError as e:
        pytest.fail(str(e), pytrace=False)
    with postgres.cluster() as url:
        yield url


@pytest.fixture
def pg_url(pg_server) -> str:
    """An empty database of the session's server."""
    return postgres.create_database(pg_server)
