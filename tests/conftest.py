"""Fixtures shared across test packages."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray session for every Ray test (starting Ray costs tens of seconds)."""
    ray = pytest.importorskip("ray", reason="Ray is an optional extra (pip install 'ipcc-sim[ray]')")
    from ipcc_sim.ray_session import ray_session

    with ray_session(2):
        yield ray
