"""Longitudinal dynamics: closed-form coast-down, no reversing, grade and force inverses."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from koopenv.vehicle import (
    PACIFICA_HYBRID,
    acceleration_mps2,
    grade_force_n,
    road_load_force_n,
    step_speed,
    tractive_force_n,
)

P = PACIFICA_HYBRID
A, B, C = P.road_load_a_n, P.road_load_b_n_per_mps, P.road_load_c_n_per_mps2
M = P.m_eff_kg


def coastdown_closed_form(t: np.ndarray, v0: float) -> np.ndarray:
    """Solution of M dv/dt = -(A + B v + C v^2) on a level road, 0 after the stop.

    With b = B/2C and w^2 = A/C - b^2 > 0 (4AC > B^2):
    v(t) = w tan(atan((v0 + b)/w) - C w t / M) - b.
    """
    b = B / (2.0 * C)
    w = math.sqrt(A / C - b * b)
    v = w * np.tan(math.atan((v0 + b) / w) - C * w * t / M) - b
    t_stop = (math.atan((v0 + b) / w) - math.atan(b / w)) * M / (C * w)
    return np.where(t < t_stop, v, 0.0)


def coastdown_stop_time(v0: float) -> float:
    b = B / (2.0 * C)
    w = math.sqrt(A / C - b * b)
    return (math.atan((v0 + b) / w) - math.atan(b / w)) * M / (C * w)


def integrate_coastdown(v0: float, dt: float, n: int) -> np.ndarray:
    v = np.empty(n + 1)
    v[0] = v0
    for k in range(n):
        v[k + 1] = step_speed(v[k], 0.0, 0.0, dt)
    return v


def test_si_coefficients_match_reference():
    assert A == pytest.approx(139.7, abs=0.05)
    assert B == pytest.approx(4.827, abs=0.001)
    assert C == pytest.approx(0.5037, abs=0.0001)
    assert P.mass_kg == pytest.approx(2381.0, abs=0.5)
    assert 4.0 * A * C - B * B > 0.0  # arctan branch of the closed form


def test_coastdown_matches_closed_form():
    dt, v0 = 0.025, 30.0
    t_stop = coastdown_stop_time(v0)
    n = int(math.ceil((t_stop + 5.0) / dt))
    t = dt * np.arange(n + 1)
    v = integrate_coastdown(v0, dt, n)
    exact = coastdown_closed_form(t, v0)
    assert np.max(np.abs(v - exact)) < 1e-6
    # stops within one step of the closed-form stop time and stays stopped
    first_zero = t[np.argmax(v == 0.0)]
    assert t_stop <= first_zero <= t_stop + dt
    assert np.all(v[t > t_stop + dt] == 0.0)
    # a 30 m/s coast-down of this minivan takes a few minutes (sanity of the physics)
    assert 150.0 < t_stop < 400.0


def test_coastdown_matches_solve_ivp():
    dt, v0, t_end = 0.025, 30.0, 60.0
    n = int(round(t_end / dt))
    v = integrate_coastdown(v0, dt, n)
    sol = solve_ivp(
        lambda _t, y: [-(A + B * y[0] + C * y[0] ** 2) / M], (0.0, t_end), [v0],
        t_eval=dt * np.arange(n + 1), rtol=1e-11, atol=1e-11,
    )
    assert np.max(np.abs(v - sol.y[0])) < 1e-6


@settings(max_examples=300, deadline=None)
@given(
    v=st.floats(0.0, 45.0),
    f=st.floats(-3.0e4, 3.0e4),
    grade=st.floats(-0.15, 0.15),
    dt=st.floats(1e-3, 2.0),
)
def test_speed_never_negative(v, f, grade, dt):
    assert step_speed(v, f, grade, dt) >= 0.0


def test_speed_never_negative_batched_hard_braking():
    rng = np.random.default_rng(0)
    v = rng.uniform(0.0, 2.0, 1000)
    f = rng.uniform(-2.0e4, 0.0, 1000)
    v_next = step_speed(v, f, rng.uniform(-0.1, 0.1, 1000), 0.5)
    assert v_next.shape == (1000,)
    assert np.all(v_next >= 0.0)
    assert np.any(v_next == 0.0)


def test_at_rest_below_breakaway_stays_at_rest():
    # below the breakaway resistance A on the level, and on a downhill held by the brakes
    assert step_speed(0.0, 0.5 * A, 0.0, 0.025) == 0.0
    assert step_speed(0.0, -1500.0, -0.05, 0.025) == 0.0
    # a weak brake on a 5 % downhill does not hold the car: gravity wins and it rolls forward
    assert step_speed(0.0, -500.0, -0.05, 0.025) > 0.0
    assert acceleration_mps2(0.0, 0.5 * A) == 0.0
    # above it the car pulls away against A
    v1 = step_speed(0.0, A + 1000.0, 0.0, 0.025)
    assert v1 == pytest.approx(1000.0 / M * 0.025, rel=1e-3)


def test_road_load_zero_at_rest_and_quadratic_when_moving():
    assert road_load_force_n(0.0) == 0.0
    assert road_load_force_n(10.0) == pytest.approx(A + 10.0 * B + 100.0 * C)


def test_grade_force_sign_and_magnitude():
    assert grade_force_n(0.0) == 0.0
    up, down = grade_force_n(0.05), grade_force_n(-0.05)
    assert up > 0.0 and down == pytest.approx(-up)
    assert up == pytest.approx(P.mass_kg * P.gravity_mps2 * math.sin(math.atan(0.05)))
    # uphill decelerates, downhill accelerates at equal tractive force
    assert acceleration_mps2(15.0, 1000.0, 0.05) < acceleration_mps2(15.0, 1000.0, 0.0)
    assert acceleration_mps2(15.0, 1000.0, -0.05) > acceleration_mps2(15.0, 1000.0, 0.0)


def test_tractive_force_inverts_acceleration_while_moving():
    v = np.linspace(0.5, 35.0, 50)
    a = np.linspace(-3.0, 2.5, 50)
    g = np.linspace(-0.06, 0.06, 50)
    f = tractive_force_n(v, a, g)
    np.testing.assert_allclose(acceleration_mps2(v, f, g), a, atol=1e-12)


def test_step_speed_rejects_bad_dt():
    with pytest.raises(ValueError, match="dt_s"):
        step_speed(1.0, 0.0, 0.0, 0.0)
