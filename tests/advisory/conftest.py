"""Short hand-made routes for the advisory tests (fast to solve)."""

from __future__ import annotations

import pytest
from advisory_helpers import make_route


@pytest.fixture(scope="session")
def mixed_route():
    """1.2 km: 25 then 35 mph, a stop sign, a 10 mph turn, a 2 % hill, stop at the end."""
    return make_route(
        1200.0, [(0, 500, 25), (500, 1200, 35)], stops=[400.0], turns=[(800.0, 10)],
        grade=[(0, 0.0), (900, 0.0), (950, 0.02), (1050, 0.02), (1100, 0.0)], name="mixed")


@pytest.fixture(scope="session")
def straight_45():
    """3 km straight at 45 mph, flat."""
    return make_route(3000.0, [(0, 3000, 45)], name="straight45")


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    """Every test gets its own disk cache folder and a fresh memory cache."""
    from koopenv.advisory import clear_memory_cache

    monkeypatch.setenv("KOOPENV_CACHE_DIR", str(tmp_path / "dp-cache"))
    clear_memory_cache()
    yield
    clear_memory_cache()
