r"""First-order-lag follower of the advisory: the simplest reference driver.

The driver closes the gap to the advisory speed with a time constant ``tau``:

.. math::

    \tau \frac{dv}{dt} = v_{ref} - v .

Discretised exactly for a ``v_ref`` held over a sample (zero-order hold), which is stable
for any ``tau > 0``:

.. math::

    v_{k+1} = v_{ref,k} + (v_k - v_{ref,k}) e^{-\Delta t / \tau}, \qquad
    a_k = (v_{k+1} - v_k) / \Delta t,

optionally with ``a_k`` clipped to comfort limits. The tractive force is the one the vehicle
needs for that acceleration, ``F_tr = m_eff a + F_road(v) + m g sin(theta)``, taken from
``koopenv.vehicle.tractive_force_n`` (the vehicle model is the single source of that physics).
:meth:`FirstOrderLagDriver.fit` estimates ``tau`` from logs by least squares on
``v_{k+1} - v_ref,k = e^{-dt/tau} (v_k - v_ref,k)``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from koopenv.drivers.kinematic import KinematicDriver

__all__ = ["LagParams", "FirstOrderLagDriver", "lag_speed_step"]


@dataclass(frozen=True)
class LagParams:
    """Parameters of the first-order-lag follower."""

    tau_s: float = 2.0
    """Time constant tau [s] of the speed response (design default; fit it to data)."""
    acc_min_mps2: float = -np.inf
    """Lower bound on the acceleration [m/s^2] (no bound by default)."""
    acc_max_mps2: float = np.inf
    """Upper bound on the acceleration [m/s^2] (no bound by default)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau_s) and self.tau_s > 0):
            raise ValueError(f"tau_s must be a positive number of seconds, got {self.tau_s!r}")
        if not self.acc_min_mps2 < self.acc_max_mps2:
            raise ValueError("acc_min_mps2 must be below acc_max_mps2")


def lag_speed_step(v_mps, v_ref_mps, dt_s: float, params: LagParams = LagParams()):
    """One exact-discretised lag step.

    :param v_mps: speeds [m/s].
    :param v_ref_mps: advisory speeds [m/s] held over the step.
    :param dt_s: sample time [s].
    :param params: lag parameters.
    :return: ``(v_next, a)`` [m/s, m/s^2]; ``v_next >= 0``.
    """
    v = np.asarray(v_mps, dtype=float)
    v_ref = np.asarray(v_ref_mps, dtype=float)
    decay = np.exp(-dt_s / params.tau_s)
    a = (v_ref + (v - v_ref) * decay - v) / dt_s
    a = np.clip(a, params.acc_min_mps2, params.acc_max_mps2)
    a = np.maximum(a, -v / dt_s)  # no rolling backwards
    return v + a * dt_s, a


class FirstOrderLagDriver(KinematicDriver):
    """Batched first-order-lag driver with the common ``reset``/``step`` interface.

    :param params: lag parameters.
    :param dt: sample time [s].
    :param vehicle: ``koopenv.vehicle.PHEVParams`` (default ``PACIFICA_HYBRID``).
    :param force_fn: optional ``f(v_mps, a_mps2, grade) -> F_tr [N]`` replacing the vehicle
        model (e.g. another vehicle or a test double).
    """

    def __init__(self, params: LagParams = LagParams(), dt: float = 0.025, vehicle=None,
                 force_fn=None) -> None:
        super().__init__(params, dt, vehicle, force_fn)

    def step(self, v_adv_mps, road=None) -> np.ndarray:
        """Advance one sample; return the commanded tractive force ``(N,)`` [N].

        :param v_adv_mps: ``(N,)`` advisory [m/s].
        :param road: optional object whose ``grade`` (rise/run) is used if present.
        """
        v_next, a = lag_speed_step(self.v_mps, v_adv_mps, self.dt, self.params)
        grade = getattr(road, "grade", 0.0) if road is not None else 0.0
        self.f_tr_n = np.asarray(self._force(self.v_mps, a, grade), dtype=float)
        self.v_mps = v_next
        return self.f_tr_n

    def simulate(self, x0, u_seq, grade=0.0) -> np.ndarray:
        """Open-loop run, like :meth:`KoopmanDriverModel.simulate`.

        :param x0: ``(2,)`` initial ``[v, F]``.
        :param u_seq: ``(H,)`` advisory [m/s].
        :param grade: scalar or ``(H,)`` grade.
        :return: ``(H + 1, 2)``: ``[v_k, F_k]`` with ``F_k`` the force applied from ``k`` to
            ``k + 1`` (``F_0`` as given, the last force repeated at ``H``).
        """
        u_seq = np.asarray(u_seq, dtype=float)
        grade = np.broadcast_to(np.asarray(grade, dtype=float), u_seq.shape)
        v = np.empty(len(u_seq) + 1)
        v[0] = x0[0]
        acc = np.empty(len(u_seq))
        for k in range(len(u_seq)):  # scalar recursion: cheap, and clipping is nonlinear
            nxt, a = lag_speed_step(v[k], u_seq[k], self.dt, self.params)
            v[k + 1], acc[k] = nxt, a
        out = np.empty((len(u_seq) + 1, 2))
        out[:, 0] = v
        out[0, 1] = x0[1]
        if len(u_seq):
            f = np.asarray(self._force(v[:-1], acc, grade), dtype=float)
            out[1:-1, 1] = f[1:]
            out[-1, 1] = f[-1]
        self.reset(v[-1:], out[-1:, 1])
        return out

    def fit(self, x, u) -> FirstOrderLagDriver:
        """Estimate ``tau`` from logs (acceleration limits unchanged).

        :param x: ``(T, 2)`` states or a list of them (only the speed is used).
        :param u: ``(T,)`` advisories or a list of them.
        :return: ``self`` with ``params.tau_s`` replaced.
        """
        xs = [x] if isinstance(x, np.ndarray) else list(x)
        us = [u] if isinstance(u, np.ndarray) else list(u)
        num = den = 0.0
        for xi, ui in zip(xs, us, strict=True):
            v = np.asarray(xi, dtype=float)[:, 0]
            ui = np.asarray(ui, dtype=float)
            if v.shape != ui.shape or not (np.all(np.isfinite(v)) and np.all(np.isfinite(ui))):
                raise ValueError("x (T, 2) and u (T,) must be finite and aligned")
            e0, e1 = v[:-1] - ui[:-1], v[1:] - ui[:-1]
            num += float(e0 @ e1)
            den += float(e0 @ e0)
        decay = num / den if den > 0 else np.nan
        if not 0 < decay < 1:
            raise ValueError(f"data do not fit a stable lag (decay per sample {decay:.4g})")
        self.params = replace(self.params, tau_s=-self.dt / np.log(decay))
        return self
