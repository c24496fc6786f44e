"""Cycle simulation: EPA validation, charge sustaining, energy conservation, bad input."""

import numpy as np
import pytest

from koopenv.vehicle import PACIFICA_HYBRID, load_epa_cycle, simulate_cycle

EPA_RAW_CS_MPG = {"udds": 43.3, "hwfet": 42.9, "us06": 30.7}


@pytest.fixture(scope="module")
def cs_results():
    return {name: simulate_cycle(*load_epa_cycle(name), strategy="cs") for name in EPA_RAW_CS_MPG}


@pytest.fixture(scope="module")
def cd_udds():
    return simulate_cycle(*load_epa_cycle("udds"), strategy="cd")


def test_epa_cycles_load():
    t, v, g = load_epa_cycle("udds")
    assert t.shape == v.shape == g.shape == (1370,)
    assert np.trapezoid(v, t) == pytest.approx(11990.0, rel=2e-3)  # 7.45 mi
    with pytest.raises(ValueError, match="valid names"):
        load_epa_cycle("nedc")


@pytest.mark.parametrize("name", sorted(EPA_RAW_CS_MPG))
def test_cs_fuel_economy_within_15pct_of_epa(cs_results, name):
    assert cs_results[name].mpg == pytest.approx(EPA_RAW_CS_MPG[name], rel=0.15)


@pytest.mark.parametrize("name", sorted(EPA_RAW_CS_MPG))
def test_cs_ends_within_1pct_soc(cs_results, name):
    r = cs_results[name]
    assert abs(r.final_soc - r.soc0) <= 0.01
    assert r.fuel_g > 0.0 and r.n_infeasible == 0
    assert r.ice_on.any() and not r.ice_on.all()  # a hybrid, not a pure ICE or EV


def test_cd_udds_electric_and_in_plausible_band(cd_udds):
    assert cd_udds.fuel_g == 0.0 and not cd_udds.ice_on.any()
    assert 250.0 <= cd_udds.battery_wh_per_mi <= 450.0
    assert cd_udds.final_soc < cd_udds.soc0
    # SoC drop times the pack's nominal energy is close to the chemical energy drawn
    drop_kwh = (cd_udds.soc0 - cd_udds.final_soc) * PACIFICA_HYBRID.battery_capacity_kwh
    assert drop_kwh == pytest.approx(cd_udds.battery_chem_kwh, rel=0.12)
    assert cd_udds.mpge > 90.0 and cd_udds.mpge_wall < cd_udds.mpge


@pytest.mark.parametrize("strategy", ["cd", "cs"])
def test_energy_conservation_over_cycle(strategy, cs_results, cd_udds):
    r = cs_results["us06"] if strategy == "cs" else cd_udds
    e = r.energy_j
    rhs = (e["fuel"] + e["batt_chem"] - e["loss_engine"] - e["loss_drive"] - e["loss_batt"]
           - e["aux"] - e["brake"])
    assert rhs == pytest.approx(e["wheel"], rel=1e-9)
    assert e["batt_chem"] - e["loss_batt"] == pytest.approx(e["batt_terminal"], rel=1e-9)
    # the net wheel energy is the road-load work of the trace (flat, starts and ends at rest)
    dt = np.diff(r.t_s)
    vm = 0.5 * (r.v_mps[:-1] + r.v_mps[1:])
    p = PACIFICA_HYBRID
    road = np.where(vm > 0, p.road_load_a_n + p.road_load_b_n_per_mps * vm
                    + p.road_load_c_n_per_mps2 * vm**2, 0.0)
    assert e["wheel"] == pytest.approx(float(np.sum(road * vm * dt)), rel=1e-9)


def test_result_consistency(cs_results):
    r = cs_results["udds"]
    n = r.t_s.size
    assert r.soc.shape == (n,) and r.p_batt_w.shape == (n - 1,) and r.ice_on.shape == (n - 1,)
    assert r.battery_kwh == pytest.approx(float(np.dot(r.p_batt_w, np.diff(r.t_s))) / 3.6e6)
    assert r.fuel_g == pytest.approx(float(np.dot(r.fuel_rate_gps, np.diff(r.t_s))))
    gallons = r.fuel_g / 1000 / 0.745 / 3.785411784
    assert r.mpg == pytest.approx(r.distance_m / 1609.344 / gallons)
    assert np.all(r.p_brake_w >= 0.0)


def test_deterministic():
    t, v, g = load_epa_cycle("us06")
    a, b = simulate_cycle(t, v, g, strategy="cs"), simulate_cycle(t, v, g, strategy="cs")
    assert a.fuel_g == b.fuel_g and np.array_equal(a.soc, b.soc)


def test_fixed_equivalence_factor_orders_battery_use():
    t, v, g = load_epa_cycle("udds")
    cheap = simulate_cycle(t, v, g, strategy="cs", equivalence_factor=1.5, soc_feedback_gain=0)
    dear = simulate_cycle(t, v, g, strategy="cs", equivalence_factor=4.0, soc_feedback_gain=0)
    assert cheap.equivalence_factor == 1.5
    assert cheap.final_soc < dear.final_soc and cheap.fuel_g < dear.fuel_g


def test_grade_costs_energy():
    t = np.arange(0.0, 120.0)
    v = np.full_like(t, 15.0)
    flat = simulate_cycle(t, v, 0.0, strategy="cd", soc0=0.8)
    uphill = simulate_cycle(t, v, 0.03, strategy="cd", soc0=0.8)
    assert uphill.battery_kwh > flat.battery_kwh


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(t_s=[0, 1, 2], v_mps=[0, 1]), "length"),
        (dict(t_s=[0, 2, 1], v_mps=[0, 1, 0]), "strictly increasing"),
        (dict(t_s=[0, 1, 1], v_mps=[0, 1, 0]), "strictly increasing"),
        (dict(t_s=[0, 1, 2], v_mps=[0, -1, 0]), ">= 0"),
        (dict(t_s=[0, 1, 2], v_mps=[0, np.nan, 0]), "NaN"),
        (dict(t_s=[0, 1, 2], v_mps=[0, 1, 0], grade=[0, 0]), "grade"),
        (dict(t_s=[0], v_mps=[0]), "at least 2"),
        (dict(t_s=[0, 1, 2], v_mps=[0, 1, 0], strategy="eco"), "valid strategies"),
        (dict(t_s=[0, 1, 2], v_mps=[0, 1, 0], soc0=1.5), "soc0"),
    ],
)
def test_bad_input_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate_cycle(**kwargs)
