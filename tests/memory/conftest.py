"""The PostgreSQL server fixtures (tests/support/postgres.py) for the memory tests."""

from tests.support.postgres import postgis_url, postgres_server  # noqa: F401
