"""Fixed-time signals (koopenv.route.signals): the time into the cycle read back from what a
driver is shown."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.route.signals import fixed_time_phase, time_into_cycle


@pytest.mark.parametrize("cycle, green, yellow, offset", [(90.0, 45.0, 4.0, 10.0),
                                                         (120.0, 70.0, 4.5, 50.0),
                                                         (45.3, 20.1, 3.7, -12.9)])
def test_time_into_cycle_inverts_the_phase_and_its_time_to_change(cycle, green, yellow, offset):
    t = np.random.default_rng(0).uniform(-300.0, 3000.0, 2000)
    phase, ttc = fixed_time_phase(t, cycle, green, yellow, offset)
    tau = time_into_cycle(phase, ttc, cycle, green, yellow)
    want = np.mod(t - offset, cycle)
    np.testing.assert_allclose(tau, want, atol=1e-9)
    assert set(np.unique(phase)) == {0, 1, 2}  # every phase was read back


def test_time_into_cycle_refuses_an_unknown_phase():
    with pytest.raises(ValueError, match="phase codes must be"):
        time_into_cycle(np.array([0, 3]), np.array([1.0, 1.0]), 90.0, 45.0, 4.0)
