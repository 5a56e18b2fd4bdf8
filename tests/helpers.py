"""Test helpers importable as `from helpers import ...`."""

from conftest import free_port, wait_until  # noqa: F401
