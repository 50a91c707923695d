"""Fixtures for tests that start real node processes (DDS on loopback, own domain id)."""

from __future__ import annotations

import os
import random

import pytest


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of one test: a ROS domain of its own (0-101), discovery on localhost only."""
    base = int(os.environ.get('ROS_DOMAIN_ID', random.randint(1, 101)))
    domain = (base + random.randint(1, 100)) % 102
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return dict(os.environ)
