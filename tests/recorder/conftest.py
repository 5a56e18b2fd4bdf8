"""Fixtures for the recorder tests (helpers live in rec_util.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rec_util import Bus  # noqa: E402


@pytest.fixture
def bus(session, hand_id):
    """Factory: a Bus client (publish contract messages, watch status) on the test's bus."""
    def make():
        return Bus(session(), hand_id)
    return make
