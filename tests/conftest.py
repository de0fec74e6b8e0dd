"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from bus.session import loopback_sessions


@pytest.fixture
def sessions():
    """Two real Zenoh peer sessions on loopback (multicast scouting off) that find each other."""
    ss = loopback_sessions(2)
    yield ss
    for s in ss:
        s.close()
