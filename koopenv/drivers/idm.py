r"""Intelligent Driver Model (IDM): the physics-based reference driver.

Longitudinal acceleration of a driver with speed ``v`` whose desired speed is ``v0`` (here:
the advisory) behind a leader at centre-to-centre distance ``d`` moving at ``v_l``:

.. math::

    a = a_c \left[1 - \left(\frac{\max(v, 0)}{|v_0|}\right)^\delta
        - \left(\frac{d^*}{d}\right)^2\right], \qquad
    d^* = d_0 + v T + \frac{v (v - v_l)}{2 \sqrt{a_c b}},

with ``b = -a_min`` the comfortable deceleration; the interaction term is absent on a free
road. This is exactly the formula of highway-env's ``IDMVehicle.acceleration`` (including its
conventions: ``d`` measured between vehicle reference points, so ``d_0 = 5 m + 5 m`` vehicle
length; ``v0`` and ``d`` kept away from zero by +-0.01; ``v0`` clipped to ``[0, speed limit]``
when a limit is given; no floor on ``d*``), compiled with numba (:func:`idm_accel_row`, one
driver; :func:`idm_acceleration` over arrays). highway-env clips the
command to +-``acc_max`` only when acting; :meth:`IDMDriver.step` does the same.

A stop line (stop sign, red light) is a virtual stopped leader: :func:`stop_line_gap_m` turns
the distance to the line into the leader distance at which IDM halts with its reference point
at the line.

Source: M. Treiber, A. Hennecke, D. Helbing, "Congested traffic states in empirical
observations and microscopic simulations", Phys. Rev. E 62 (2000); highway-env 1.x,
``highway_env/vehicle/behavior.py`` (parameter values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from koopenv.drivers.kinematic import KinematicDriver
from koopenv.jit import INLINE, JIT

__all__ = ["IDMParams", "idm_acceleration", "stop_line_gap_m", "IDMDriver", "STOP_MARGIN_M"]

_NOT_ZERO_EPS = 1e-2
"""Magnitude below which highway-env's ``utils.not_zero`` replaces a divisor [same unit]."""


@dataclass(frozen=True)
class IDMParams:
    """IDM parameters; defaults are highway-env's ``IDMVehicle`` class constants."""

    comfort_acc_max_mps2: float = 3.0
    """Maximum comfortable acceleration a_c [m/s^2] (highway-env COMFORT_ACC_MAX)."""
    comfort_acc_min_mps2: float = -5.0
    """Comfortable deceleration, negative [m/s^2] (highway-env COMFORT_ACC_MIN)."""
    acc_max_mps2: float = 6.0
    """Bound on the commanded acceleration magnitude [m/s^2] (highway-env ACC_MAX)."""
    distance_wanted_m: float = 10.0
    """Jam distance d_0 between reference points [m] (highway-env: 5 m + vehicle length 5 m)."""
    time_wanted_s: float = 1.5
    """Desired time gap T [s] (highway-env TIME_WANTED)."""
    delta: float = 4.0
    """Free-road acceleration exponent [-] (highway-env DELTA)."""

    def __post_init__(self) -> None:
        if not self.comfort_acc_max_mps2 > 0 or not self.comfort_acc_min_mps2 < 0:
            raise ValueError("comfort_acc_max_mps2 must be > 0 and comfort_acc_min_mps2 < 0")
        if self.acc_max_mps2 <= 0 or self.distance_wanted_m < 0 or self.time_wanted_s < 0:
            raise ValueError("acc_max_mps2 must be > 0, distance_wanted_m and time_wanted_s >= 0")


@njit(**INLINE)
def not_zero(x: float, eps: float = _NOT_ZERO_EPS) -> float:
    """highway-env's ``not_zero``: a value within ``eps`` of 0 becomes ``+-eps``."""
    if abs(x) > eps:
        return x
    return eps if x >= 0 else -eps


@njit(**INLINE)
def idm_accel_row(v: float, v0: float, gap: float, v_lead: float, ac: float, acc_min: float,
                  d0: float, time_wanted: float, delta: float) -> float:
    """IDM acceleration of one driver (unclipped) [m/s^2]: highway-env's
    ``IDMVehicle.acceleration`` (module docstring). The one implementation; the compiled
    leaders of :mod:`koopenv.envs.sample` call it per sample, :func:`idm_acceleration`
    over arrays.

    :param v: own speed [m/s]
    :param v0: desired speed [m/s]
    :param gap: distance to the leader between reference points [m] (``inf``: free road)
    :param v_lead: leader speed [m/s]
    :param ac: comfortable acceleration [m/s^2]; ``acc_min`` comfortable deceleration,
        negative [m/s^2]; ``d0`` jam distance [m]; ``time_wanted`` [s]; ``delta`` [-]
    """
    acc = ac * (1.0 - math.pow((v if v > 0.0 else 0.0) / abs(not_zero(v0)), delta))
    if gap < math.inf:
        acc -= idm_interaction_row(v, gap, v_lead, ac, acc_min, d0, time_wanted)
    return acc


@njit(**INLINE)
def idm_interaction_row(v: float, gap: float, v_lead: float, ac: float, acc_min: float,
                        d0: float, time_wanted: float) -> float:
    """The interaction term of :func:`idm_accel_row` [m/s^2], ``a (d*/d)^2`` with the
    desired gap ``d* = d0 + v T + v (v - v_lead) / (2 sqrt(-a acc_min))``: what the leader at
    ``gap`` [m] (finite) takes off the free-road acceleration (parameters as there)."""
    d_star = d0 + v * time_wanted + v * (v - v_lead) / (2.0 * math.sqrt(-ac * acc_min))
    return ac * math.pow(d_star / not_zero(gap), 2.0)


@njit(**JIT)
def _idm_rows(v, v0, gap, v_lead, ac, acc_min, d0, time_wanted, delta, out) -> None:
    for i in range(v.shape[0]):
        out[i] = idm_accel_row(v[i], v0[i], gap[i], v_lead[i], ac, acc_min, d0, time_wanted,
                               delta)


def idm_acceleration(v_mps, v_desired_mps, gap_m=np.inf, v_lead_mps=0.0,
                     params: IDMParams = IDMParams(), speed_limit_mps=None) -> np.ndarray:
    """IDM acceleration (unclipped), vectorised by broadcasting (:func:`idm_accel_row`).

    :param v_mps: own speed [m/s].
    :param v_desired_mps: desired speed [m/s] (the advisory).
    :param gap_m: distance to the leader between reference points [m]; ``inf`` = free road.
    :param v_lead_mps: leader speed [m/s] (0 for a stop line).
    :param params: IDM parameters.
    :param speed_limit_mps: if given, the desired speed is clipped to ``[0, limit]``.
    :return: acceleration [m/s^2].
    """
    v0 = np.asarray(v_desired_mps, dtype=float)
    if speed_limit_mps is not None:
        v0 = np.clip(v0, 0.0, speed_limit_mps)
    arrays = np.broadcast_arrays(np.asarray(v_mps, dtype=float), v0,
                                 np.asarray(gap_m, dtype=float),
                                 np.asarray(v_lead_mps, dtype=float))
    flat = [np.ascontiguousarray(a).ravel() for a in arrays]
    out = np.empty(flat[0].size)
    p = params
    _idm_rows(*flat, p.comfort_acc_max_mps2, p.comfort_acc_min_mps2, p.distance_wanted_m,
              p.time_wanted_s, p.delta, out)
    return out.reshape(arrays[0].shape)


STOP_MARGIN_M = 1.0
"""Distance short of a stop line at which IDM's equilibrium is put [m]: discrete-time IDM
creeps up to about 0.7 m past its equilibrium gap at 40 Hz, so it stops at, not over, the line.
Design choice."""


def stop_line_gap_m(distance_to_line_m, params: IDMParams = IDMParams(),
                    margin_m: float = STOP_MARGIN_M) -> np.ndarray:
    """Leader distance of a virtual stopped vehicle that makes IDM halt at a stop line.

    At rest IDM settles at ``d = d_0`` behind a stopped leader, so the leader is put
    ``d_0 - margin_m`` beyond the line.

    :param distance_to_line_m: distance from the reference point to the line [m] (inf: none).
    :param params: IDM parameters (for ``d_0``).
    :param margin_m: how far short of the line the equilibrium lies [m].
    :return: ``gap_m`` for :func:`idm_acceleration` with ``v_lead_mps = 0``.
    """
    return np.asarray(distance_to_line_m, dtype=float) + params.distance_wanted_m - margin_m


class IDMDriver(KinematicDriver):
    """IDM as a batched driver in the loop: the advisory is the desired speed.

    Speed is integrated as ``v <- max(v + a dt, 0)``; the tractive force that produces ``a``
    comes from the vehicle model (``koopenv.vehicle.tractive_force_n``).

    :param params: IDM parameters.
    :param dt: sample time [s].
    :param vehicle: ``koopenv.vehicle.PHEVParams`` (default ``PACIFICA_HYBRID``).
    :param force_fn: optional ``f(v_mps, a_mps2, grade) -> F_tr [N]`` replacing the vehicle
        model (e.g. another vehicle or a test double).
    """

    def __init__(self, params: IDMParams = IDMParams(), dt: float = 0.025, vehicle=None,
                 force_fn=None) -> None:
        super().__init__(params, dt, vehicle, force_fn)
        self.stop_reached_m = 2.0
        """Distance to a stop line [m] within which a halted car has served the stop."""

    def reset(self, v0_mps, f0_n, *, rng=None) -> None:
        """Set the state of every driver (see :meth:`KinematicDriver.reset`)."""
        super().reset(v0_mps, f0_n, rng=rng)
        self._served_stop_m = np.full(self.v_mps.shape, np.nan)

    def _leader(self, road) -> tuple[np.ndarray, np.ndarray]:
        """Leader distance and speed: explicit, or virtual stopped cars at stop lines."""
        if road is None:
            return np.inf, 0.0
        if hasattr(road, "gap_m"):
            return road.gap_m, getattr(road, "lead_speed_mps", 0.0)
        dist = np.full(self.v_mps.shape, np.inf)
        if hasattr(road, "stop_dist_m"):  # a RoadAhead: stop signs, then lights
            pending = road.stop_pos_m != self._served_stop_m
            dist = np.where(pending, road.stop_dist_m, np.inf)
            served = pending & (road.stop_dist_m < self.stop_reached_m) & (self.v_mps < 0.1)
            self._served_stop_m = np.where(served, road.stop_pos_m, self._served_stop_m)
        if hasattr(road, "light_dist_m"):
            braking_m = self.v_mps**2 / (-2.0 * self.params.comfort_acc_min_mps2)
            halt = (road.light_phase == 2) | ((road.light_phase == 1)
                                              & (road.light_dist_m > braking_m))
            dist = np.minimum(dist, np.where(halt, road.light_dist_m, np.inf))
        return stop_line_gap_m(dist, self.params), 0.0

    def acceleration(self, v_adv_mps, road=None) -> np.ndarray:
        """Clipped IDM acceleration for the current speeds.

        :param v_adv_mps: ``(N,)`` advisory [m/s] (the desired speed).
        :param road: None (free road); an object with ``gap_m`` and ``lead_speed_mps`` (an
            explicit leader); or a :class:`koopenv.drivers.road.RoadAhead`, whose stop signs
            (until served: standing within ``stop_reached_m`` of the line) and red lights,
            and yellow lights it can still stop for comfortably, become stopped leaders.
        """
        gap, v_lead = self._leader(road)
        a = idm_acceleration(self.v_mps, v_adv_mps, gap, v_lead, self.params)
        return np.clip(a, -self.params.acc_max_mps2, self.params.acc_max_mps2)

    def step(self, v_adv_mps, road=None) -> np.ndarray:
        """Advance one sample; return the commanded tractive force ``(N,)`` [N].

        :param v_adv_mps: ``(N,)`` advisory [m/s].
        :param road: see :meth:`acceleration`; its ``grade`` (rise/run) is used if present.
            Speed is integrated here; an environment that integrates the vehicle itself
            should pass the resulting speed back through :meth:`reset` or ``v_mps``.
        """
        a = self.acceleration(v_adv_mps, road)
        grade = getattr(road, "grade", 0.0) if road is not None else 0.0
        self.f_tr_n = np.asarray(self._force(self.v_mps, a, grade), dtype=float)
        self.v_mps = np.maximum(self.v_mps + a * self.dt, 0.0)
        return self.f_tr_n

    def simulate(self, x0, u_seq, grade=0.0) -> np.ndarray:
        """Open-loop run on a free road, like :meth:`KoopmanDriverModel.simulate`.

        :param x0: ``(2,)`` initial ``[v, F]``.
        :param u_seq: ``(H,)`` advisory [m/s].
        :param grade: scalar or ``(H,)`` grade along the run.
        :return: ``(H + 1, 2)``: ``[v_k, F_k]`` with ``F_k`` the force applied from ``k`` to
            ``k + 1`` (``F_0`` as given, the last force repeated at ``H``).
        """
        u_seq = np.asarray(u_seq, dtype=float)
        grade = np.broadcast_to(np.asarray(grade, dtype=float), u_seq.shape)
        self.reset([x0[0]], [x0[1]])
        out = np.empty((len(u_seq) + 1, 2))
        out[0] = x0
        road = _Grade()
        for k in range(len(u_seq)):
            road.grade = grade[k]
            f = self.step(u_seq[k : k + 1], road)
            if k > 0:
                out[k, 1] = f[0]
            out[k + 1] = self.v_mps[0], f[0]
        return out


class _Grade:
    """Minimal road description carrying only a grade (free road)."""

    gap_m = np.inf
    lead_speed_mps = 0.0
    grade = 0.0
