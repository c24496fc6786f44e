"""A small deterministic driver-like nonlinear system at 40 Hz, for testing the Koopman fit.

Not a model of people (that is ``koopenv.drivers.human``): a follower of a piecewise advisory
with a reaction delay, a look-ahead, a saturated proportional speed controller, a first-order
pedal (force) lag and quadratic road load, so that the data are nonlinear and driver-like.

    a_des = clip(k (u(t - delay + preview) - v), a_min, a_max)
    tau_f dF/dt = m a_des + R(v) - F,     m dv/dt = F - R(v),   R(v) = A + B v + C v^2 (v > 0)
"""

from __future__ import annotations

import numpy as np

DT = 0.025
MASS_KG = 2450.0
ROAD_A_N, ROAD_B_N_PER_MPS, ROAD_C_N_PER_MPS2 = 140.0, 4.8, 0.50


def advisory(n_drivers: int, duration_s: float, seed: int, *, dt: float = DT) -> np.ndarray:
    """Piecewise advisory: random levels held 6-25 s, joined by ramps of at most 1.5 m/s^2.

    :return: ``(n_drivers, T)`` [m/s].
    """
    rng = np.random.default_rng(seed)
    t_n = int(round(duration_s / dt))
    out = np.empty((n_drivers, t_n))
    for i in range(n_drivers):
        levels, k = [], 0
        while k < t_n:
            hold = int(rng.uniform(6.0, 25.0) / dt)
            level = 0.0 if rng.random() < 0.12 else rng.uniform(4.0, 25.0)
            levels.append(np.full(hold, level))
            k += hold
        raw = np.concatenate(levels)[:t_n]
        ramp = np.empty(t_n)  # rate-limited copy: the advisory does not jump
        ramp[0] = raw[0]
        dv_max = 1.5 * dt
        for j in range(1, t_n):
            ramp[j] = ramp[j - 1] + np.clip(raw[j] - ramp[j - 1], -dv_max, dv_max)
        out[i] = ramp
    return out


def road_load_n(v: np.ndarray) -> np.ndarray:
    return np.where(v > 1e-3, ROAD_A_N + ROAD_B_N_PER_MPS * v + ROAD_C_N_PER_MPS2 * v**2, 0.0)


def follow(u: np.ndarray, *, gain_per_s=0.6, delay_s=0.6, preview_s=1.5, tau_f_s=0.35,
           a_min=-3.0, a_max=2.0, noise_n=0.0, seed=0, v0=None, dt: float = DT) -> np.ndarray:
    """Simulate the follower on advisories ``u`` (n, T) -> states ``(n, T, 2)`` [v, F].

    Scalars or ``(n,)`` arrays for the parameters (one per driver).
    """
    rng = np.random.default_rng(seed)
    u = np.atleast_2d(u)
    n, t_n = u.shape
    shift = int(round((preview_s - delay_s) / dt))
    idx = np.clip(np.arange(t_n) + shift, 0, t_n - 1)
    seen = u[:, idx]
    k, tf = np.broadcast_to(gain_per_s, (n,)), np.broadcast_to(tau_f_s, (n,))
    v = u[:, 0].copy() if v0 is None else np.broadcast_to(v0, (n,)).astype(float)
    f = road_load_n(v)
    x = np.empty((n, t_n, 2))
    alpha = 1.0 - np.exp(-dt / tf)
    for j in range(t_n):
        x[:, j, 0], x[:, j, 1] = v, f
        a_des = np.clip(k * (seen[:, j] - v), a_min, a_max)
        f_des = MASS_KG * a_des + road_load_n(v)
        f = f + alpha * (f_des - f) + (noise_n * rng.standard_normal(n) if noise_n else 0.0)
        v = np.maximum(v + dt * (f - road_load_n(v)) / MASS_KG, 0.0)
    return x


def dataset(n_drivers=3, duration_s=240.0, seed=0, **kw) -> tuple[list, list]:
    """Lists of ``(T, 2)`` states and ``(T,)`` advisories, one per driver."""
    u = advisory(n_drivers, duration_s, seed)
    x = follow(u, seed=seed + 1, **kw)
    return list(x), list(u)
