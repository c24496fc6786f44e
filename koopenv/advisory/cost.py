"""The eco-driving stage cost and its evaluation on any speed-versus-distance profile.

Stage cost (the paper's eq. 14), for one distance step of length ``ds``::

    c = (gamma * mdot_eqf / mdot_norm + (1 - gamma)) * dt

with ``mdot_eqf = mdot_f + s P_batt / Q_lhv`` the ECMS equivalent fuel rate [g/s]
(:func:`koopenv.vehicle.equivalent_fuel_rate_gps`), ``mdot_norm`` a normalising fuel rate [g/s]
and ``gamma`` in [0, 1] the trade-off between fuel (``gamma = 1``) and time (``gamma = 0``).
The cost has the unit of seconds: at ``gamma = 0`` it is the trip time, and one second of
driving at the normalising fuel rate costs one unit whatever ``gamma`` is.

One step of the distance-domain model
    Between grid points ``s_k`` and ``s_{k+1} = s_k + ds`` the speed goes from ``v_k`` to
    ``v_{k+1}`` at constant acceleration::

        a    = (v_{k+1}^2 - v_k^2) / (2 ds)
        dt   = 2 ds / (v_k + v_{k+1})             (both zero is not a step: forbidden)
        vbar = ds / dt = (v_k + v_{k+1}) / 2
        F_tr = m_eff a + F_rl(vbar) + m g sin(theta(s_k + ds/2))

    and the powertrain runs at ``(F_tr, vbar)`` for ``dt`` seconds (quasi-static), so the wheel
    work is ``F_tr ds`` exactly. The same function serves the dynamic program
    (:mod:`koopenv.advisory.dp`) and :func:`evaluate_profile_cost`, so a hand-made profile and
    the optimiser's answer are priced identically.

Normalising fuel rate
    ``mdot_norm`` defaults to the equivalent fuel rate of steady cruising at
    ``V_NORM_MPS`` (35 mph) on a level road in electric mode (:func:`reference_mdot_norm`),
    about 0.40 g/s for the Pacifica. With it, one second of cruising at 35 mph costs exactly
    one unit whatever ``gamma`` is, and at ``gamma = 0.5`` a second of trip time weighs as
    much as a second's worth of that cruise's equivalent fuel. The paper does not publish
    its value; this choice is this package's and is a parameter everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopenv.units import MPS_PER_MPH
from koopenv.vehicle import (
    PACIFICA_HYBRID,
    PHEVParams,
    equivalent_fuel_rate_gps,
    power_flow,
    soc_rate_per_s,
    tractive_force_n,
)
from koopenv.vehicle.params import J_PER_KWH

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

V_NORM_MPS = 35.0 * MPS_PER_MPH
"""Reference cruise speed for the default normalising fuel rate [m/s] = 35 mph, the middle
speed limit of the default route (a modelling choice of this package)."""


DP_EQUIVALENCE_FACTOR = 1.0
"""Default equivalence factor of the advisory [-]: battery energy counted at its energy
content, the convention of EPA's MPGe (33.7 kWh per gallon of gasoline, which is the energy
of that gallon). The advisory is a charge-depleting plan: the scarcity of charge is the SoC
state's job (``soc_final_min``), not a price. With the vehicle's charge-sustaining ECMS value
(2.7) the programme, which has no engine-start cost, pulses the engine ~8 % of the trip on
the default route; from s ~ 2.45 down it drives electrically, as the paper's profile does
("maximizes the use of EV mode, avoids activating the ICE"). Because the default
``mdot_norm`` is itself an electric-mode fuel rate, J of an all-electric profile does not
depend on ``s``."""


def stage_cost(
    mdot_eqf_gps: ArrayLike, dt_s: ArrayLike, gamma: float, mdot_norm_gps: float
) -> FloatArray:
    """Stage cost ``(gamma * mdot_eqf / mdot_norm + (1 - gamma)) * dt`` [s-equivalent].

    :param mdot_eqf_gps: equivalent fuel rate over the step [g/s]
    :param dt_s: duration of the step [s]
    :param gamma: fuel-versus-time weight in [0, 1]
    :param mdot_norm_gps: normalising fuel rate [g/s] (> 0)
    """
    m = np.asarray(mdot_eqf_gps, dtype=float)
    return (gamma * m / mdot_norm_gps + (1.0 - gamma)) * np.asarray(dt_s, dtype=float)


def reference_mdot_norm(
    vehicle: PHEVParams = PACIFICA_HYBRID,
    v_ref_mps: float = V_NORM_MPS,
    soc: float = 0.4,
    equivalence_factor: float | None = DP_EQUIVALENCE_FACTOR,
) -> float:
    """Equivalent fuel rate of steady cruising at ``v_ref_mps`` on a level road, ICE off [g/s].

    :param vehicle: vehicle parameters
    :param v_ref_mps: cruise speed [m/s] (> 0)
    :param soc: state of charge for the battery model [-]
    :param equivalence_factor: equivalence factor ``s`` (default
        :data:`DP_EQUIVALENCE_FACTOR`); ``None`` takes the vehicle's ECMS value
    """
    if not v_ref_mps > 0.0:
        raise ValueError(f"v_ref_mps must be > 0, got {v_ref_mps!r}")
    f = tractive_force_n(v_ref_mps, 0.0, 0.0, vehicle)
    pf = power_flow(f, v_ref_mps, False, soc, vehicle)
    return float(equivalent_fuel_rate_gps(pf.fuel_rate_gps, pf.p_batt_w, equivalence_factor,
                                          vehicle))


@dataclass(frozen=True)
class StepPhysics:
    """Physics of distance steps ``v0 -> v1`` over ``ds`` (arrays of the broadcast shape)."""

    dt_s: FloatArray
    """Step duration [s]; ``inf`` for a both-zero step."""
    a_mps2: FloatArray
    """Constant acceleration over the step [m/s^2]."""
    f_tr_n: FloatArray
    """Net tractive force at the wheels [N]."""
    p_engine_w: FloatArray
    """Engine brake power [W]."""
    p_motor_w: FloatArray
    """Traction-motor mechanical power [W] (negative when regenerating)."""
    p_batt_w: FloatArray
    """Battery terminal power [W] (+ discharging)."""
    fuel_rate_gps: FloatArray
    """Fuel mass flow [g/s]."""
    mdot_eqf_gps: FloatArray
    """Equivalent fuel rate [g/s]."""
    dsoc: FloatArray
    """SoC change over the step [-]."""
    feasible: BoolArray
    """Whether the step is a step (not both zero) and the powertrain can deliver it."""



def step_physics(
    v0_mps: ArrayLike,
    v1_mps: ArrayLike,
    ds_m: ArrayLike,
    grade: ArrayLike,
    ice_on: ArrayLike,
    soc: ArrayLike,
    vehicle: PHEVParams = PACIFICA_HYBRID,
    equivalence_factor: float | None = DP_EQUIVALENCE_FACTOR,
) -> StepPhysics:
    """Evaluate distance steps ``v0 -> v1`` (see the module docstring for the model).

    :param v0_mps: speed at the start of the step [m/s] (>= 0)
    :param v1_mps: speed at the end of the step [m/s] (>= 0)
    :param ds_m: step length [m] (> 0)
    :param grade: road grade over the step [-]
    :param ice_on: engine on during the step
    :param soc: state of charge for the battery model [-]
    :param vehicle: vehicle parameters
    :param equivalence_factor: equivalence factor ``s`` (default
        :data:`DP_EQUIVALENCE_FACTOR`); ``None`` takes the vehicle's ECMS value
    """
    v0 = np.asarray(v0_mps, dtype=float)
    v1 = np.asarray(v1_mps, dtype=float)
    ds = np.asarray(ds_m, dtype=float)
    vsum = v0 + v1
    moving = vsum > 0.0
    with np.errstate(divide="ignore"):
        dt = np.where(moving, 2.0 * ds / np.where(moving, vsum, 1.0), np.inf)
    a = (v1 * v1 - v0 * v0) / (2.0 * ds)
    vbar = 0.5 * vsum
    f = tractive_force_n(vbar, a, grade, vehicle)
    pf = power_flow(f, vbar, ice_on, soc, vehicle)
    mdot = equivalent_fuel_rate_gps(pf.fuel_rate_gps, pf.p_batt_w, equivalence_factor, vehicle)
    dsoc = np.where(moving, soc_rate_per_s(pf.p_batt_w, soc, vehicle) * np.where(moving, dt, 0.0),
                    0.0)
    return StepPhysics(dt_s=dt, a_mps2=a, f_tr_n=f, p_engine_w=pf.p_engine_w,
                       p_motor_w=pf.p_motor_w, p_batt_w=pf.p_batt_w,
                       fuel_rate_gps=pf.fuel_rate_gps, mdot_eqf_gps=mdot, dsoc=dsoc,
                       feasible=pf.feasible & moving)


@dataclass(frozen=True)
class ProfileCost:
    """A speed profile priced with the DP's stage cost. Step arrays have length ``n - 1``."""

    J: float
    """Total cost: the sum of stage costs (``inf`` if any step is infeasible)."""
    stage: FloatArray
    """Stage costs."""
    t_s: FloatArray
    """Time at each grid point [s] (length ``n``), starting at 0."""
    soc: FloatArray
    """State of charge at each grid point [-] (length ``n``)."""
    ice_on: NDArray[np.bool_]
    """Engine mode per step."""
    a_mps2: FloatArray
    """Acceleration per step [m/s^2]."""
    p_engine_w: FloatArray
    """Engine brake power per step [W]."""
    p_motor_w: FloatArray
    """Traction-motor mechanical power per step [W]."""
    p_batt_w: FloatArray
    """Battery terminal power per step [W]."""
    fuel_rate_gps: FloatArray
    """Fuel mass flow per step [g/s]."""
    mdot_eqf_gps: FloatArray
    """Equivalent fuel rate per step [g/s]."""
    fuel_g: float
    """Fuel burnt [g]."""
    eq_fuel_g: float
    """Equivalent fuel ``sum(mdot_eqf dt)`` [g]."""
    battery_kwh: float
    """Net energy out of the battery terminals [kWh] (negative if it was charged)."""
    feasible: NDArray[np.bool_]
    """Per step: the powertrain can deliver it."""

    @property
    def trip_time_s(self) -> float:
        """Trip time [s]."""
        return float(self.t_s[-1])

    @property
    def final_soc(self) -> float:
        """State of charge at the end [-]."""
        return float(self.soc[-1])


def _check_profile(s: np.ndarray, v: np.ndarray) -> None:
    if s.ndim != 1 or s.shape != v.shape or s.size < 2:
        raise ValueError(f"s and v must be 1-D arrays of the same length >= 2, got shapes "
                         f"{s.shape} and {v.shape}")
    if np.any(np.diff(s) <= 0.0):
        raise ValueError("s must be strictly increasing")
    if not np.all(np.isfinite(v)) or np.any(v < 0.0):
        raise ValueError("v must be finite and >= 0")
    if np.any((v[:-1] == 0.0) & (v[1:] == 0.0)):
        k = int(np.flatnonzero((v[:-1] == 0.0) & (v[1:] == 0.0))[0])
        raise ValueError(f"v is zero at both ends of step {k} (s = {s[k]:g} m): a standstill "
                         "has no duration in the distance domain")


def evaluate_profile_cost(
    route,
    s_m: ArrayLike,
    v_mps: ArrayLike,
    *,
    vehicle: PHEVParams = PACIFICA_HYBRID,
    gamma: float = 0.5,
    soc0: float = 0.40,
    mdot_norm_gps: float | None = None,
    ice_on: ArrayLike | None = None,
    equivalence_factor: float | None = DP_EQUIVALENCE_FACTOR,
) -> ProfileCost:
    """Price a speed-versus-distance profile with the DP's stage cost and vehicle model.

    The grade of each step is read at its midpoint. Without ``ice_on`` each step takes the
    cheaper feasible engine mode (ICE off on ties), which is what the DP does when the SoC
    constraint is slack. The SoC trace is computed in two passes: powers at ``soc0``, then at
    the SoC trace of the first pass (the battery model depends on SoC only through the OCV).

    :param route: a :class:`koopenv.route.Route` (for the grade)
    :param s_m: strictly increasing positions [m]
    :param v_mps: speeds at ``s_m`` [m/s]; no two consecutive zeros
    :param vehicle: vehicle parameters
    :param gamma: fuel-versus-time weight in [0, 1]
    :param soc0: initial state of charge [-]
    :param mdot_norm_gps: normalising fuel rate [g/s]; ``None``: :func:`reference_mdot_norm`
        (the DP's default; a profile solved with another one records it in
        ``profile.meta["mdot_norm_gps"]`` -- pass that to compare like with like)
    :param ice_on: engine mode per step (length ``n - 1``); ``None`` chooses per step
    :param equivalence_factor: equivalence factor ``s`` (default
        :data:`DP_EQUIVALENCE_FACTOR`); ``None`` takes the vehicle's ECMS value
    """
    s = np.asarray(s_m, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    _check_profile(s, v)
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    if mdot_norm_gps is None:
        mdot_norm_gps = reference_mdot_norm(vehicle, soc=soc0,
                                            equivalence_factor=equivalence_factor)
    ds = np.diff(s)
    grade = np.asarray(route.grade_at(s[:-1] + 0.5 * ds), dtype=float)
    soc_steps = np.full(ds.shape, float(soc0))
    for _ in range(2):
        phys, ice = _choose_mode(v, ds, grade, ice_on, soc_steps, vehicle, gamma,
                                 mdot_norm_gps, equivalence_factor)
        soc = float(soc0) + np.concatenate(([0.0], np.cumsum(phys.dsoc)))
        soc_steps = soc[:-1]
    stage = stage_cost(phys.mdot_eqf_gps, phys.dt_s, gamma, mdot_norm_gps)
    feasible = phys.feasible
    total = float(np.sum(stage)) if np.all(feasible) else float("inf")
    return ProfileCost(
        J=total, stage=stage, t_s=np.concatenate(([0.0], np.cumsum(phys.dt_s))), soc=soc,
        ice_on=ice, a_mps2=phys.a_mps2, p_engine_w=phys.p_engine_w, p_motor_w=phys.p_motor_w,
        p_batt_w=phys.p_batt_w, fuel_rate_gps=phys.fuel_rate_gps,
        mdot_eqf_gps=phys.mdot_eqf_gps, fuel_g=float(np.sum(phys.fuel_rate_gps * phys.dt_s)),
        eq_fuel_g=float(np.sum(phys.mdot_eqf_gps * phys.dt_s)),
        battery_kwh=float(np.sum(phys.p_batt_w * phys.dt_s)) / J_PER_KWH, feasible=feasible)


def _choose_mode(v, ds, grade, ice_on, soc, vehicle, gamma, mdot_norm, eqf):
    """Step physics with the given engine modes, or with the cheaper feasible mode per step."""
    if ice_on is not None:
        ice = np.asarray(ice_on, dtype=bool)
        if ice.shape != ds.shape:
            raise ValueError(f"ice_on must have one entry per step ({ds.size}), got {ice.shape}")
        return step_physics(v[:-1], v[1:], ds, grade, ice, soc, vehicle, eqf), ice
    both = step_physics(v[:-1], v[1:], ds, grade, np.array([[False], [True]]), soc, vehicle, eqf)
    cost = np.where(both.feasible, stage_cost(both.mdot_eqf_gps, both.dt_s, gamma, mdot_norm),
                    np.inf)
    ice = cost[1] < cost[0]
    pick = ice.astype(int)
    cols = np.arange(ds.size)
    fields = {name: np.broadcast_to(getattr(both, name), cost.shape)[pick, cols]
              for name in StepPhysics.__dataclass_fields__}
    return StepPhysics(**fields), ice
