"""The PostgreSQL server fixtures (tests/support/postgres.py) for the memory tests."""

from hcviz_testkit.postgres import postgis_url, postgres_server  # noqa: F401
