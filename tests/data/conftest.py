"""One synthetic study per test session, on the default route with the DP advisory."""

from __future__ import annotations

import pytest

from koopenv.advisory import solve_eco_driving
from koopenv.data import Study, generate_study
from koopenv.route import Route


@pytest.fixture(scope="session")
def route() -> Route:
    return Route.default()


@pytest.fixture(scope="session")
def profile(route):
    return solve_eco_driving(route)


@pytest.fixture(scope="session")
def study(route, profile) -> Study:
    return generate_study(18, seed=0, route=route, profile=profile)
