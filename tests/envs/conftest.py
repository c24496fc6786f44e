"""Shared stand-ins for the env tests."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.envs.registration import register_envs
from koopenv.vehicle import tractive_force_n


class LagDriver:
    """A lab's own driver: first-order lag of speed towards the advisory (batched)."""

    def __init__(self, tau_s: float = 2.0, dt: float = 0.025) -> None:
        self.tau_s, self.dt = tau_s, dt

    def reset(self, v0_mps, f0_n, *, rng=None) -> None:
        self.n = len(np.atleast_1d(v0_mps))

    def step(self, v_adv_mps, road):
        a = np.clip((np.asarray(v_adv_mps) - road.v_mps) / self.tau_s, -2.0, 1.5)
        return tractive_force_n(road.v_mps, a, road.grade)


@pytest.fixture(scope="session", autouse=True)
def _registered():
    register_envs()


@pytest.fixture
def lag_driver():
    return LagDriver()
