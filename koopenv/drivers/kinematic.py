"""Shared machinery of the reference drivers that model speed and take force from physics.

The IDM and first-order-lag drivers keep their own speed state, decide an acceleration each
sample, and command the tractive force that produces it, taken from the vehicle model
(``koopenv.vehicle.tractive_force_n``) or a caller's ``force_fn``.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class KinematicDriver:
    """Base of batched drivers with a speed state and a force from the vehicle model.

    :param params: the model's parameters.
    :param dt: sample time [s].
    :param vehicle: ``koopenv.vehicle.PHEVParams`` (default ``PACIFICA_HYBRID``).
    :param force_fn: optional ``f(v_mps, a_mps2, grade) -> F_tr [N]`` replacing the vehicle
        model (e.g. another vehicle or a test double).
    """

    def __init__(self, params: Any, dt: float = 0.025, vehicle=None, force_fn=None) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.params = params
        self.dt = float(dt)
        self.vehicle = vehicle
        self.force_fn = force_fn
        self.v_mps = np.zeros(0)
        self.f_tr_n = np.zeros(0)

    def _force(self, v, a, grade):
        if self.force_fn is not None:
            return self.force_fn(v, a, grade)
        from koopenv.vehicle import PACIFICA_HYBRID, tractive_force_n  # lower layer, lazily

        return tractive_force_n(v, a, grade, vehicle=self.vehicle or PACIFICA_HYBRID)

    def reset(self, v0_mps, f0_n, *, rng=None) -> None:
        """Set the state of every driver.

        :param v0_mps: ``(N,)`` speeds [m/s].
        :param f0_n: ``(N,)`` tractive forces [N].
        :param rng: unused (the model is deterministic); accepted for the common interface.
        """
        self.v_mps = np.array(v0_mps, dtype=float, ndmin=1)
        self.f_tr_n = np.broadcast_to(np.asarray(f0_n, dtype=float), self.v_mps.shape).copy()
