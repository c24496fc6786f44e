r"""The sample time and the energy of a batch of samples, for callers outside the env's loop.

The physics of a sample -- force limits, stop guard, RK4 vehicle step on
``m_eff dv/dt = F_tr - (A + B v + C v^2) - m g sin(theta)``, the trapezoid for the position,
lines crossed, ECMS energy -- is written once, in :mod:`koopenv.envs.sample`, and every seat
goes through it. This module keeps the sample time and :func:`period_energy`, the ECMS rule
of :func:`koopenv.envs.sample.car_energy` on ``(N, K)`` arrays of samples (the MPC advisor
scores its candidate plans with it; a test checks it against
:func:`koopenv.vehicle.power_flow`'s equations written out plainly).

**Energy management (ECMS).** Each 40 Hz sample the engine runs in the mode, off or on, with
the smaller equivalent fuel rate ``mdot_f + s P_batt / Q_lhv`` among the feasible ones (the
engine is on when neither is feasible, it relieves the battery most). With the DP's
equivalence factor ``s`` this is the per-sample minimiser of the fuel term of the reward.
The battery's open-circuit voltage and SoC window are read at the SoC of the period's start
(the SoC moves < 1e-3 in a second).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams

FloatArray = NDArray[np.float64]

DT_S = 0.025
"""Driver/vehicle sample time [s] (40 Hz, the study's rate; DESIGN.md)."""


@dataclass(frozen=True)
class PeriodEnergy:
    """Energy of one period per vehicle (arrays of shape (N,))."""

    fuel_g: FloatArray
    """Fuel burnt [g]."""
    batt_j: FloatArray
    """Energy out of the battery terminals [J] (negative when charged)."""
    eqf_g: FloatArray
    """Equivalent fuel ``sum (mdot_f + s P_batt / Q_lhv) dt`` [g]."""
    dsoc: FloatArray
    """SoC change [-]."""
    ice_s: FloatArray
    """Time with the engine on [s]."""


def period_energy(f_n: FloatArray, v_mps: FloatArray, dt_s: FloatArray | float, soc: FloatArray,
                  vehicle: PHEVParams = PACIFICA_HYBRID,
                  equivalence_factor: float | None = None) -> PeriodEnergy:
    """Fuel, battery energy, equivalent fuel and SoC change of ``(N, K)`` samples.

    The env's own ECMS rule (:func:`koopenv.envs.sample.car_energy`, the one implementation),
    for callers that hold samples as arrays (the MPC advisor, tests).

    :param f_n: net tractive force of each sample [N], (N, K)
    :param v_mps: mean speed of each sample [m/s], (N, K)
    :param dt_s: duration of each sample [s] (0 for samples after the trip ended), (N, K),
        or one duration for all
    :param soc: SoC at the start of the period [-], (N,)
    :param vehicle: vehicle parameters
    :param equivalence_factor: ECMS ``s``; None takes the vehicle's
    """
    from koopenv.envs import sample

    f = np.ascontiguousarray(f_n, dtype=float)
    if f.ndim != 2:
        raise ValueError(f"period_energy: f_n must be (N, K), got shape {f.shape}")
    v = np.ascontiguousarray(np.broadcast_to(np.asarray(v_mps, dtype=float), f.shape))
    dt = np.ascontiguousarray(np.broadcast_to(np.asarray(dt_s, dtype=float), f.shape))
    soc_n = np.ascontiguousarray(np.broadcast_to(np.asarray(soc, dtype=float), f.shape[:1]))
    s_eq = vehicle.equivalence_factor if equivalence_factor is None else equivalence_factor
    out = np.empty((f.shape[0], 5))
    sample.energy_of_samples(tuple(sample.vehicle_road(vehicle, float(s_eq))), f, v, dt, soc_n,
                             out)
    return PeriodEnergy(fuel_g=out[:, 0], batt_j=out[:, 1], eqf_g=out[:, 2], dsoc=out[:, 3],
                        ice_s=out[:, 4])
