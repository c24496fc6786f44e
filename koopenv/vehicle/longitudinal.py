"""Longitudinal vehicle dynamics.

The vehicle is a point mass on a road of grade ``theta`` (grade = rise/run = tan theta)::

    m_eff dv/dt = F_tr - F_rl(v) - m g sin(theta)
    F_rl(v)     = A + B v + C v^2     for v > 0,   0 at rest

``F_tr`` [N] is the signed net tractive force at the wheels (powertrain positive, regenerative
plus friction braking negative), ``A, B, C`` the EPA road-load target coefficients and
``m_eff = rotating_inertia_factor * m``. The EPA coefficients describe a coast-down on a
level road; they already contain tyre rolling resistance, drivetrain drag and aerodynamic
drag, so no separate rolling or drag terms are added.

At rest the road load is zero: the road cannot push the car backwards. A car at rest stays
there unless ``F_tr - m g sin(theta)`` exceeds the breakaway resistance ``A`` (brakes or
static friction hold it otherwise), and speed never becomes negative (no rolling back).

All functions broadcast over numpy arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopenv.vehicle.params import PACIFICA_HYBRID, PHEVParams

FloatArray = NDArray[np.float64]


def road_load_force_n(v_mps: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID) -> FloatArray:
    """Road-load force ``A + B v + C v^2`` [N] for ``v > 0``, zero at (or below) rest.

    :param v_mps: speed [m/s].
    :param vehicle: vehicle parameters.
    """
    v = np.asarray(v_mps, dtype=float)
    f = vehicle.road_load_a_n + v * (vehicle.road_load_b_n_per_mps
                                     + vehicle.road_load_c_n_per_mps2 * v)
    return np.where(v > 0.0, f, 0.0)


def grade_force_n(grade: ArrayLike, vehicle: PHEVParams = PACIFICA_HYBRID) -> FloatArray:
    """Gravity force along the road ``m g sin(atan(grade))`` [N]; positive uphill.

    :param grade: road grade, rise over run [-].
    :param vehicle: vehicle parameters.
    """
    g = np.asarray(grade, dtype=float)
    # sin(atan(x)) = x / sqrt(1 + x^2), without the trigonometric round trip
    return vehicle.mass_kg * vehicle.gravity_mps2 * g / np.sqrt(1.0 + g * g)


def tractive_force_n(
    v_mps: ArrayLike,
    a_mps2: ArrayLike,
    grade: ArrayLike = 0.0,
    vehicle: PHEVParams = PACIFICA_HYBRID,
) -> FloatArray:
    """Net tractive force at the wheels [N] that gives acceleration ``a`` at speed ``v``.

    ``F_tr = m_eff a + F_rl(v) + m g sin(theta)`` (the inverse of :func:`acceleration_mps2`
    while moving).

    :param v_mps: speed [m/s].
    :param a_mps2: acceleration [m/s^2].
    :param grade: road grade [-].
    :param vehicle: vehicle parameters.
    """
    a = np.asarray(a_mps2, dtype=float)
    return vehicle.m_eff_kg * a + road_load_force_n(v_mps, vehicle) + grade_force_n(grade, vehicle)


def acceleration_mps2(
    v_mps: ArrayLike,
    f_tr_n: ArrayLike,
    grade: ArrayLike = 0.0,
    vehicle: PHEVParams = PACIFICA_HYBRID,
) -> FloatArray:
    """Acceleration ``dv/dt`` [m/s^2] from the longitudinal ODE.

    At rest the result is never negative (no rolling backwards) and is zero while
    ``F_tr - m g sin(theta)`` does not exceed the breakaway resistance ``A``; above it the car
    pulls away against ``A``.

    :param v_mps: speed [m/s] (>= 0).
    :param f_tr_n: net tractive force at the wheels [N].
    :param grade: road grade [-].
    :param vehicle: vehicle parameters.
    """
    v = np.asarray(v_mps, dtype=float)
    net = np.asarray(f_tr_n, dtype=float) - grade_force_n(grade, vehicle)
    moving = (net - road_load_force_n(v, vehicle)) / vehicle.m_eff_kg
    at_rest = np.maximum(net - vehicle.road_load_a_n, 0.0) / vehicle.m_eff_kg
    return np.where(v > 0.0, moving, at_rest)


def step_speed(
    v_mps: ArrayLike,
    f_tr_n: ArrayLike,
    grade: ArrayLike,
    dt_s: float,
    vehicle: PHEVParams = PACIFICA_HYBRID,
) -> FloatArray:
    """Advance the speed by ``dt_s`` with ``F_tr`` and grade held constant (classical RK4).

    The step is clamped at zero: a braking or uphill-rolling car stops and stays stopped
    instead of reversing. At ``dt = 0.025 s`` the RK4 error on a coast-down is below 1e-9 m/s.

    :param v_mps: speed at the start of the step [m/s] (>= 0).
    :param f_tr_n: net tractive force at the wheels during the step [N].
    :param grade: road grade during the step [-].
    :param dt_s: step length [s] (> 0).
    :param vehicle: vehicle parameters.
    :returns: speed at the end of the step [m/s], >= 0.
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    v0 = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
    f = np.asarray(f_tr_n, dtype=float)
    fg = grade_force_n(grade, vehicle)
    a_coef = vehicle.road_load_a_n
    b_coef = vehicle.road_load_b_n_per_mps
    c_coef = vehicle.road_load_c_n_per_mps2
    inv_m = 1.0 / vehicle.m_eff_kg
    net = f - fg

    def accel(v: FloatArray) -> FloatArray:
        # intermediate RK stages may dip below zero near a stop; treat them as moving so that
        # the stage slopes stay smooth, and clamp the result afterwards
        vp = np.maximum(v, 0.0)
        return (net - a_coef - vp * (b_coef + c_coef * vp)) * inv_m

    k1 = accel(v0)
    k2 = accel(v0 + 0.5 * dt_s * k1)
    k3 = accel(v0 + 0.5 * dt_s * k2)
    k4 = accel(v0 + dt_s * k3)
    v1 = v0 + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    held = (v0 <= 0.0) & (net <= a_coef)
    return np.where(held, 0.0, np.maximum(v1, 0.0))
