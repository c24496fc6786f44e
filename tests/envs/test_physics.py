"""The env's physics equals the vehicle model's."""

import numpy as np

from koopenv.envs.physics import period_energy
from koopenv.vehicle import (
    PACIFICA_HYBRID as V,
)
from koopenv.vehicle import (
    equivalent_fuel_rate_gps,
    power_flow,
    soc_rate_per_s,
)


def test_period_energy_equals_power_flow_with_ecms_choice():
    rng = np.random.default_rng(2)
    f = rng.uniform(-6000, 6000, (4, 40))
    v = rng.uniform(0, 25, (4, 40))
    dt = np.full((4, 40), 0.025)
    soc = np.array([0.4, 0.2, 0.16, 0.9])
    e = period_energy(f, v, dt, soc)
    off = power_flow(f, v, False, soc[:, None])
    on = power_flow(f, v, True, soc[:, None])
    q = V.fuel_lhv_j_per_g
    eq_off = equivalent_fuel_rate_gps(off.fuel_rate_gps, off.p_batt_w)
    eq_on = equivalent_fuel_rate_gps(on.fuel_rate_gps, on.p_batt_w)
    c_off = np.where(off.feasible, eq_off, np.inf)
    c_on = np.where(on.feasible, eq_on, np.inf)
    pick = (c_on < c_off) | ~(on.feasible | off.feasible)
    pb = np.where(pick, on.p_batt_w, off.p_batt_w)
    fuel = np.where(pick, on.fuel_rate_gps, 0.0)
    np.testing.assert_allclose(e.fuel_g, np.sum(fuel * dt, axis=1), rtol=1e-12)
    np.testing.assert_allclose(e.batt_j, np.sum(pb * dt, axis=1), rtol=1e-12)
    np.testing.assert_allclose(e.eqf_g, np.sum((fuel + V.equivalence_factor * pb / q) * dt, 1),
                               rtol=1e-12)
    np.testing.assert_allclose(e.dsoc, np.sum(soc_rate_per_s(pb, soc[:, None]) * dt, 1),
                               rtol=1e-12)
