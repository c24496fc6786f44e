r"""Recursive least squares (RLS) update of the Koopman operator (the paper's Algorithm 1).

Notation: regressor ``z_k = [psi_s(x_k); u_s,k]`` (``p = N + 1`` scaled lifted state and
input, see :mod:`koopenv.drivers.koopman`), target ``y_k = psi_s(x_{k+1})`` (the polynomial
observables), parameter ``Theta = [A_s B_s]^T`` (``p x n``) so that ``y_k ~ Theta^T z_k``.
Everything is in the model's scaled coordinates, where ``P0 = lambda^-1 I`` (the paper's
choice) is a sensible prior; the adopted operator is mapped back to SI by the model.

Sample mode (the paper, literally)
----------------------------------
Per 40 Hz sample, with forgetting ``lambda``:

.. math::

    \epsilon = y_k - \Theta^T z_k,\quad K = \frac{P z_k}{\lambda + z_k^T P z_k},\quad
    \Theta \leftarrow \Theta + K \epsilon^T,\quad
    P \leftarrow \lambda^{-1} (P - K z_k^T P).

It minimises ``sum_k lambda^(m-k) ||y_k - Theta^T z_k||^2``: at ``lambda = 0.9`` per sample
the memory is ``1 / (1 - lambda) = 10`` samples = 0.25 s. In every direction the 0.25 s of
data do not excite, ``P`` grows by ``1/lambda`` per sample (the *wind-up*, 1.1^40 = 68x per
second). Guards: ``P`` is symmetrised and its trace capped at ``p_max`` (scaled down when
above), and the operator is refreshed every ``update_every_s`` only if stable.

Block mode (default)
--------------------
The samples of each ``update_every_s`` block ``j`` (``Z_j``, ``Y_j``; ``b = 40`` rows at 1 s)
enter at once and the forgetting acts once per block, i.e. the exact minimiser of

.. math::

    J_m(\Theta) = \sum_{j \le m} \lambda^{m-j} \|Y_j - Z_j \Theta\|_F^2
      + \lambda^m \|\Theta - \Theta_0\|^2_{P_0^{-1}}
      + c \sum_{j \le m} \lambda^{m-j} \|\Theta - \Theta_0\|_F^2 .

Setting the gradient to zero gives the information-form recursion with ``R = P^{-1}``

.. math::

    R_m = \lambda R_{m-1} + Z_m^T Z_m + c I,\qquad
    S_m = \lambda S_{m-1} + Z_m^T Y_m + c \Theta_0,\qquad \Theta_m = R_m^{-1} S_m,

equivalently, in the paper's covariance form with ``G = Z^T Z``, ``H = Z^T Y``,
``P_m = (\lambda P_{m-1}^{-1} + G + cI)^{-1}`` and
``Theta_m = Theta_{m-1} + P_m (H - G Theta_{m-1})`` (for ``b = 1``, ``c = 0`` this is the
sample-mode update above by the matrix inversion lemma). Memory: 10 blocks = 10 s at
``lambda = 0.9``. The term ``c = (1 - lambda) / p_max`` (regularised forgetting, Gunnarsson
1996) keeps ``R >= I / p_max`` by induction, so every eigenvalue of ``P`` stays below
``p_max`` and unexcited directions relax to the offline operator ``Theta_0`` instead of
winding up; at ``lambda = 1`` it vanishes and RLS is exactly batch least squares with the
prior ``P0``. The recursion is linear in ``(R, S)``, so a whole trajectory is processed at
once: per-block ``G, H`` by one batched matmul, the recursion by a weighted cumulative sum,
all ``Theta_m`` by one batched solve.

Adoption guard (both modes)
---------------------------
At each refresh (every block) the candidate's ``A`` (polynomial part) must have spectral
radius <= 1. The estimate itself keeps evolving (it is the least-squares solution of the data
seen); only the operator that is *used* is guarded, in one of two ways:

* ``stability="clip"`` (default): the eigenvalues of ``A`` outside the cap radius (the prior's
  own spectral radius, at most 1) are scaled onto it, ``w -> w rho_cap / |w|``, and the result
  is adopted: the smallest change of the spectrum that makes it stable, every stable mode as
  the data estimated it;
* ``stability="reject"``: the last stable operator stays in use.

``n_rejected`` counts the refreshes at which the guard acted. With ``"clip"``, of the
refreshes inside one :meth:`RLSKoopman.update_trajectory` call only the last one's operator is
ever used, so only that one is guarded and counted (all of them with ``return_history``):
the eigen-decomposition is most of an update's cost. A driver model has a mode
within 1e-4 of the unit circle (speed integrates force, at 40 Hz): candidates estimated from
10 s of data cross it often, and on the default study's driver 18 (515-630 s, lambda = 0.9)
rejecting them kept the offline operator in use for 50-80 % of the refreshes, so that the
online model gained little (``scripts/reproduce_paper.py`` reports both guards).

Wind-up, measured (``scripts/bench_koopman.py``; the synthetic delayed, previewing follower
of ``tests/drivers``, a driver who does *not* change; offline fit on 4 drivers x 5 min with
0.9 s look-ahead, then RLS on 8 min of a fifth driver fed 1 s at a time, lambda = 0.9, 1 s
refresh; RMSE on the next 2 min with re-initialisation every 5 s / 50 s):

=============================  ==========  ==========  =========  ==============  ==========
mode, bound on P, guard        max eig P   final tr P  guard      RMSE v, F 5 s   at 50 s
=============================  ==========  ==========  =========  ==============  ==========
sample, none, clip             2.3e89      -2.1e64     448 / 480  1.4e6 m/s       1.1e7
sample, trace cap 1e4, clip    9.3e3       1.0e4       317 / 480  0.066, 116 N    0.500, 747
sample, trace cap 1e4, reject  9.3e3       1.0e4       317 / 480  0.034, 66       0.022, 71
block, 1e4, clip (default)     9.9e3       2.5e4       249 / 480  0.093, 171      0.766, 1266
block, 1e4, reject             9.9e3       2.5e4       249 / 480  0.029, 67       0.020, 60
offline, no update             -           -           -          0.015, 62       0.019, 65
=============================  ==========  ==========  =========  ==============  ==========

The paper's update taken per sample winds up (P grows to 1e89 and loses definiteness: its
trace turns negative) and the adopted model is useless; with a bound on P both readings stay
bounded. This driver does not change, so no RLS beats the offline model here: with a 10 s
memory RLS re-estimates 90 parameters from ~10 s of data, and clipping admits operators
that rejection would have refused, so clipping is the worse guard for an unchanging driver.
For a driver who does change (the default study's driver 18 in its inattention episode,
``scripts/reproduce_paper.py``: ``results/paper/rls_ablation.md``) it is the other way round:
rejection kept the offline operator most of the time and gained little, clipping with the
covariance bounded by ``P0`` gained 20-56 % at every horizon. Block mode with clipping is the
default because tracking a change is what the online update is for.

Source: M. F. Ozkan et al. (``paper/koopman_driver_rls.tex``, Algorithm 1); R. Isermann and
M. Muenchhof, "Identification of Dynamic Systems", Springer 2011, ch. 9 (RLS with forgetting);
S. Gunnarsson, "Combining tracking and regularization in recursive least squares
identification", Proc. 35th IEEE CDC, 1996.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopenv.drivers.koopman import (
    STABILITY_TOL,
    KoopmanDriverModel,
    clip_spectrum,
    preview_input,
    rollout_scaled,
    spectral_radius,
)

__all__ = ["RLSKoopman", "RLSHistory", "DEFAULT_P_MAX"]

DEFAULT_P_MAX = 1e4
"""Default bound on the eigenvalues of ``P`` (scaled units) [-]; raised to ``P0``'s largest
eigenvalue when that is larger. Design choice: 1e4 is ~1e3 times the paper's ``P0``, so the
regularised forgetting hardly biases the estimate (an exactly linear switching system is
tracked to 1e-4). A bound at ``P0`` itself (``p_max = 1 / lambda``) pulls unexcited directions
back to the offline operator within the memory: it biased that linear system by ~20 %, but on
the default study's driver 18 it was the better online model at every horizon
(``scripts/reproduce_paper.py`` reports both)."""

_MAX_CHUNK_GROWTH = 1e50
"""Largest ``lambda^-L`` allowed inside one vectorised chunk of ``L`` blocks (no overflow)."""


@dataclass(frozen=True)
class RLSHistory:
    """The operators adopted at each refresh of one :meth:`RLSKoopman.update_trajectory` call."""

    sample_index: np.ndarray
    """``(n_refresh,)`` index into the call's ``x`` from which each operator is in use (the
    refresh happened once the pair ending at that sample was seen) [-]."""
    theta_scaled: np.ndarray
    """``(n_refresh, n_drivers, p, n)`` adopted ``[A_s B_s]^T`` in scaled coordinates."""
    adopted: np.ndarray
    """``(n_refresh, n_drivers)`` True where the refresh's candidate was stable and adopted."""


class RLSKoopman:
    """Online RLS update of one or many Koopman driver models (see the module docstring).

    :param model: a fitted :class:`KoopmanDriverModel`, or a list of them (one per driver,
        same hyper-parameters); its operator is ``Theta_0``.
    :param forgetting: ``lambda`` in (0, 1] (per block in block mode, per sample otherwise).
    :param update_every_s: refresh period [s] (block length in block mode).
    :param dt: sample time [s]; defaults to ``model.dt`` and must match it.
    :param mode: ``"block"`` (default, one update per block) or ``"sample"`` (the paper's
        literal per-sample update).
    :param p0: initial covariance: None (``lambda^-1 I``, the paper), a scalar (times ``I``),
        a ``(p, p)`` or ``(n_drivers, p, p)`` array.
    :param p_max: bound on ``P``'s eigenvalues (block) / trace (sample); None:
        :data:`DEFAULT_P_MAX` or ``P0``'s largest eigenvalue (block) / trace (sample) if
        larger; ``inf``: no guard.
    :param n_drivers: batch size when one model is replicated; None with a single model means
        unbatched (arrays without the driver axis).
    :param stability: the adoption guard for a candidate whose ``A`` has spectral radius above
        the cap (the prior's radius, at most 1): ``"clip"`` (default) scales its unstable
        eigenvalues onto the cap and adopts the result; ``"reject"`` keeps the last adopted
        operator. ``n_rejected`` counts the refreshes at which the guard acted (with
        ``"clip"``: on the operators put to use, see the module docstring).
    """

    def __init__(self, model: KoopmanDriverModel | Sequence[KoopmanDriverModel],
                 forgetting: float = 0.9, update_every_s: float = 1.0,
                 dt: float | None = None, *, mode: str = "block", p0=None,
                 p_max: float | None = None, n_drivers: int | None = None,
                 stability: str = "clip") -> None:
        models = list(model) if isinstance(model, Sequence) else [model]
        self._init_models(models, n_drivers)
        if stability not in ("clip", "reject"):
            raise ValueError(f"stability must be 'clip' or 'reject', got {stability!r}")
        self.stability = stability
        self.forgetting = float(forgetting)
        if not 0 < self.forgetting <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting}")
        if mode not in ("block", "sample"):
            raise ValueError(f"mode must be 'block' or 'sample', got {mode!r}")
        self.mode = mode
        self.dt = self._template.dt if dt is None else float(dt)
        if not np.isclose(self.dt, self._template.dt):
            raise ValueError(f"dt={self.dt} differs from the model's dt={self._template.dt}")
        block = update_every_s / self.dt
        if block < 1 - 1e-9 or abs(block - round(block)) > 1e-6:
            raise ValueError(f"update_every_s={update_every_s} must be a whole number >= 1 of "
                             f"samples dt={self.dt}")
        self.update_every_s = float(update_every_s)
        self.block_size = int(round(block))
        self._init_covariance(p0, p_max)
        self.n_samples = 0
        self.n_refreshes = 0
        self.n_rejected = np.zeros(self.n_drivers, dtype=np.int64)
        self.n_capped = np.zeros(self.n_drivers, dtype=np.int64)
        self.update_time_s = 0.0
        self._buf_z = np.empty((self.n_drivers, self.block_size, self.n_reg))
        self._buf_y = np.empty((self.n_drivers, self.block_size, self.n_out))
        self._buf_n = 0

    # ------------------------------------------------------------------ set-up
    def _init_models(self, models: list, n_drivers: int | None) -> None:
        if not models or not all(isinstance(m, KoopmanDriverModel) and m.is_fitted
                                 for m in models):
            raise ValueError("model must be a fitted KoopmanDriverModel or a list of them")
        t = models[0]
        key = (t.degree, t.include_constant, t.speed_scale, t.force_scale, t.dt,
               t.preview_steps_)
        for m in models[1:]:
            if (m.degree, m.include_constant, m.speed_scale, m.force_scale, m.dt,
                    m.preview_steps_) != key:
                raise ValueError("all models must share degree, constant term, scaling, dt and "
                                 "preview")
        if len(models) > 1 and n_drivers not in (None, len(models)):
            raise ValueError(f"n_drivers={n_drivers} but {len(models)} models given")
        self.batched = len(models) > 1 or n_drivers is not None
        self.n_drivers = len(models) if len(models) > 1 else int(n_drivers or 1)
        if self.n_drivers < 1:
            raise ValueError("n_drivers must be >= 1")
        self._template = t
        self.lifting = t.lifting
        theta0 = np.stack([m._theta.T for m in models])  # (n_models, p, n)
        self.theta0 = np.broadcast_to(theta0, (self.n_drivers, *theta0.shape[1:])).copy()
        self.n_reg, self.n_out = self.theta0.shape[1:]
        self.theta = self.theta0.copy()
        self.adopted_theta = self.theta0.copy()
        # the guard's cap: the prior's own radius (it was good enough to be fitted), at most 1
        rho0 = spectral_radius(np.swapaxes(self.theta0[:, : self.n_out, :], -1, -2))
        self.rho_cap = np.minimum(rho0, 1.0)

    def _init_covariance(self, p0, p_max) -> None:
        eye = np.eye(self.n_reg)
        if p0 is None:
            p0 = eye / self.forgetting
        elif np.ndim(p0) == 0:
            p0 = float(p0) * eye
        p0 = np.broadcast_to(np.asarray(p0, dtype=float),
                             (self.n_drivers, self.n_reg, self.n_reg)).copy()
        if not np.all(np.isfinite(p0)) or np.any(np.linalg.eigvalsh(p0) <= 0):
            raise ValueError("p0 must be symmetric positive definite")
        if p_max is None:
            bound = np.trace(p0, axis1=1, axis2=2) if self.mode == "sample" \
                else np.linalg.eigvalsh(p0)[:, -1]
            p_max = max(DEFAULT_P_MAX, float(np.max(bound)))
        if not p_max > 0:
            raise ValueError(f"p_max must be > 0, got {p_max}")
        self.p_max = float(p_max)
        if self.mode == "sample":
            self._p = p0
            self._p0 = p0.copy()
        else:
            self._r = np.linalg.inv(p0)
            self._r = 0.5 * (self._r + np.swapaxes(self._r, 1, 2))
            self._s = self._r @ self.theta0
            self._r0, self._s0 = self._r.copy(), self._s.copy()
            self._c = (1.0 - self.forgetting) / self.p_max if np.isfinite(self.p_max) else 0.0

    # ------------------------------------------------------------------ state access
    @property
    def P(self) -> np.ndarray:
        """Current covariance (scaled coordinates), ``(p, p)`` or ``(n_drivers, p, p)``."""
        p = self._p.copy() if self.mode == "sample" else np.linalg.inv(self._r)
        return p if self.batched else p[0]

    def _model_from(self, theta: np.ndarray) -> KoopmanDriverModel:
        t = self._template
        params = {**t.get_params(), "preview_s": t.preview_s_}
        return KoopmanDriverModel.from_operator(theta.T, t.preview_steps_, **params)

    @property
    def model(self) -> KoopmanDriverModel:
        """A :class:`KoopmanDriverModel` with the adopted operator (unbatched use)."""
        if self.n_drivers != 1:
            raise ValueError("batched RLS: use model_of(i) or models")
        return self._model_from(self.adopted_theta[0])

    def model_of(self, i: int) -> KoopmanDriverModel:
        """Adopted model of driver ``i``."""
        return self._model_from(self.adopted_theta[i])

    @property
    def models(self) -> list[KoopmanDriverModel]:
        """Adopted models of all drivers."""
        return [self.model_of(i) for i in range(self.n_drivers)]

    def _batch(self, a: np.ndarray) -> np.ndarray:
        return a if self.batched else a[0]

    @property
    def A_(self) -> np.ndarray:
        """Adopted ``A`` in SI lifted coordinates, ``(N, N)`` or ``(n_drivers, N, N)``."""
        a_s, _ = self._scaled_ab(self.adopted_theta)
        d = self.lifting.scale
        return self._batch(d[:, None] * a_s / d[None, :])

    @property
    def B_(self) -> np.ndarray:
        """Adopted ``B`` in SI lifted coordinates, ``(N, 1)`` or ``(n_drivers, N, 1)``."""
        _, b_s = self._scaled_ab(self.adopted_theta)
        return self._batch((self.lifting.scale * b_s / self._template.speed_scale)[..., None])

    def scaled_operator(self, drivers: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Adopted ``A`` and ``B`` in scaled coordinates, those of :meth:`model_of` without
        building the models: ``(N, N)``, ``(N,)`` unbatched; ``(n_drivers, N, N)``,
        ``(n_drivers, N)`` batched, or of the drivers ``drivers`` (indices) alone."""
        if drivers is None:
            a, b = self._scaled_ab(self.adopted_theta)
            return self._batch(a), self._batch(b)
        return self._scaled_ab(self.adopted_theta[np.asarray(drivers, dtype=np.int64)])

    def driver_operator(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Adopted ``A`` (N, N) and ``B`` (N, 1) of driver ``i`` in SI lifted coordinates
        (row ``i`` of :attr:`A_` and :attr:`B_`, computed for that driver alone)."""
        a_s, b_s = self._scaled_ab(self.adopted_theta[i])
        d = self.lifting.scale
        return d[:, None] * a_s / d[None, :], (d * b_s / self._template.speed_scale)[:, None]

    def _scaled_ab(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full scaled ``A`` (.., N, N) and ``B`` (.., N) from ``theta`` (.., p, n)."""
        n_obs = self.n_reg - 1
        lead = theta.shape[:-2]
        a = np.zeros((*lead, n_obs, n_obs))
        b = np.zeros((*lead, n_obs))
        a[..., : self.n_out, :] = np.swapaxes(theta[..., :n_obs, :], -1, -2)
        b[..., : self.n_out] = theta[..., n_obs, :]
        if self.lifting.include_constant:
            a[..., -1, -1] = 1.0
        return a, b

    def _stable(self, theta: np.ndarray) -> np.ndarray:
        a_poly = np.swapaxes(theta[..., : self.n_out, :], -1, -2)
        return spectral_radius(a_poly) <= 1.0 + STABILITY_TOL

    def _clip_unstable(self, cands: np.ndarray, ok: np.ndarray,
                       sel: Any = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Scale the unstable candidates' eigenvalues onto the cap radius
        (:func:`koopenv.drivers.koopman.clip_spectrum`); a candidate that cannot be clipped
        stays rejected.

        :return: candidates with the clipped ones replaced, and which are now usable.
        """
        bad = ~ok
        if not bad.any():
            return cands, ok
        n = self.n_out
        cap = np.broadcast_to(self.rho_cap[sel], ok.shape)[bad]
        a_new, usable = clip_spectrum(np.swapaxes(cands[bad][..., :n, :], -1, -2), cap)
        fixed = cands[bad].copy()
        fixed[..., :n, :] = np.swapaxes(a_new, -1, -2)
        out = cands.copy()
        out[bad] = fixed
        ok = ok.copy()
        ok[bad] = usable
        return out, ok

    # ------------------------------------------------------------------ data preparation
    def _regressors(self, x_k, u_k, x_next) -> tuple[np.ndarray, np.ndarray]:
        """Scaled ``z`` (n_drivers, ..., p) and ``y`` (n_drivers, ..., n) of SI samples."""
        lift = self.lifting
        psi = lift.lift(x_k, scaled=True)
        z = np.concatenate([psi, (u_k / self._template.speed_scale)[..., None]], axis=-1)
        y = lift.lift(x_next, scaled=True)[..., : self.n_out]
        return z, y

    def _check_sample(self, x_k, u_k, x_next):
        x_k, x_next = np.asarray(x_k, dtype=float), np.asarray(x_next, dtype=float)
        u_k = np.asarray(u_k, dtype=float)
        n = self.n_drivers
        shape_x = (n, 2) if self.batched else (2,)
        shape_u = (n,) if self.batched else ()
        if x_k.shape != shape_x or x_next.shape != shape_x:
            raise ValueError(f"x_k and x_next must have shape {shape_x}, got {x_k.shape} and "
                             f"{x_next.shape}")
        if u_k.shape != shape_u:
            raise ValueError(f"u_k must have shape {shape_u}, got {u_k.shape}")
        if not (np.all(np.isfinite(x_k)) and np.all(np.isfinite(x_next))
                and np.all(np.isfinite(u_k))):
            raise ValueError("x_k, u_k and x_next must be finite")
        return x_k.reshape(n, 2), u_k.reshape(n), x_next.reshape(n, 2)

    # ------------------------------------------------------------------ updates
    def update(self, x_k, u_k, x_next) -> bool:
        """Feed one 40 Hz sample (per driver when batched).

        :param x_k: ``(2,)`` / ``(n_drivers, 2)`` state [v m/s, F_tr N] at ``k``.
        :param u_k: scalar / ``(n_drivers,)`` *model input* at ``k`` [m/s]: with a
            look-ahead ``p`` that is the advisory at ``k + p``.
        :param x_next: state at ``k + 1``, same shape as ``x_k``.
        :return: True when this sample completed a refresh period (operator refreshed).
        """
        t0 = time.perf_counter()
        x_k, u_k, x_next = self._check_sample(x_k, u_k, x_next)
        z, y = self._regressors(x_k, u_k, x_next)
        self._buf_z[:, self._buf_n] = z
        self._buf_y[:, self._buf_n] = y
        self._buf_n += 1
        self.n_samples += 1
        if self.mode == "sample":
            self._sample_steps(z[:, None], y[:, None])
        refreshed = self._buf_n == self.block_size
        if refreshed:
            if self.mode == "block":
                self._block_steps(self._buf_z[:, None], self._buf_y[:, None])
            self._refresh(self.theta[None])
            self._buf_n = 0
        self.update_time_s += time.perf_counter() - t0
        return refreshed

    def update_trajectory(self, x, u, *, input_is_previewed: bool = False,
                          return_history: bool = False,
                          drivers: Any = None) -> RLSHistory | None:
        """Feed a whole measured trajectory (all its consecutive pairs), vectorised.

        Equivalent to calling :meth:`update` on every pair ``(x[k], u_model[k], x[k+1])``.

        :param x: ``(T, 2)`` or, batched, ``(n_drivers, T, 2)`` states (SI); with
            ``drivers``, ``(len(drivers), T, 2)``.
        :param u: ``(T,)`` or ``(n_drivers, T)`` advisory aligned with ``x`` [m/s]; the
            model's look-ahead is applied here (advisory held at its last value), unless
            ``input_is_previewed``.
        :param input_is_previewed: ``u`` already is the model input.
        :param return_history: also return the operators adopted at every refresh.
        :param drivers: update only these drivers (indices, batched use); the others keep
            their state. Their trajectories must fill whole refresh periods
            (``T - 1`` a multiple of the block size) and no samples may be buffered.
        :raises ValueError: on bad shapes, non-finite data, or a ``drivers`` update that
            does not fill whole refresh periods
        """
        t0 = time.perf_counter()
        if drivers is not None:
            return self._update_drivers(x, u, np.asarray(drivers, dtype=np.int64),
                                        input_is_previewed, return_history, t0)
        z, y = self._pair_regressors(*self._check_trajectory(x, u), input_is_previewed)
        z = np.concatenate([self._buf_z[:, : self._buf_n], z], axis=1)
        y = np.concatenate([self._buf_y[:, : self._buf_n], y], axis=1)
        offset = self._buf_n  # samples of z that precede x[0]
        n_blocks, rest = divmod(z.shape[1], self.block_size)
        used = n_blocks * self.block_size
        if self.mode == "block":
            zb = z[:, :used].reshape(self.n_drivers, n_blocks, self.block_size, self.n_reg)
            yb = y[:, :used].reshape(self.n_drivers, n_blocks, self.block_size, self.n_out)
            cands = self._block_steps(zb, yb)
        else:
            cands = self._sample_trajectory(z[:, offset:], y[:, offset:], offset, n_blocks)
        hist = self._refresh(cands, history=return_history)
        self._buf_z[:, :rest] = z[:, used:]
        self._buf_y[:, :rest] = y[:, used:]
        self._buf_n = rest
        self.n_samples += z.shape[1] - offset
        self.update_time_s += time.perf_counter() - t0
        if not return_history:
            return None
        idx = (np.arange(1, n_blocks + 1) * self.block_size - offset).astype(np.int64)
        return RLSHistory(sample_index=idx, theta_scaled=hist[0], adopted=hist[1])

    def _update_drivers(self, x, u, rows: np.ndarray, input_is_previewed: bool,
                        return_history: bool, t0: float) -> RLSHistory | None:
        """:meth:`update_trajectory` of the drivers ``rows`` alone (whole refresh periods)."""
        if rows.ndim != 1 or rows.size == 0 or rows.min() < 0 or rows.max() >= self.n_drivers:
            raise ValueError(f"drivers must be indices in 0..{self.n_drivers - 1}, got {rows}")
        x, u = self._check_trajectory(x, u, n_rows=rows.size)
        n_blocks, rest = divmod(x.shape[1] - 1, self.block_size)
        if rest or self._buf_n:
            raise ValueError(f"an update of some drivers must fill whole refresh periods of "
                             f"{self.block_size} samples with none buffered; got "
                             f"{x.shape[1] - 1} samples and {self._buf_n} buffered")
        z, y = self._pair_regressors(x, u, input_is_previewed)
        if self.mode == "block":
            zb = z.reshape(rows.size, n_blocks, self.block_size, self.n_reg)
            yb = y.reshape(rows.size, n_blocks, self.block_size, self.n_out)
            cands = self._block_steps(zb, yb, rows)
        else:
            cands = self._sample_trajectory(z, y, 0, n_blocks, rows)
        hist = self._refresh(cands, history=return_history, sel=rows)
        self.n_samples += z.shape[1]
        self.update_time_s += time.perf_counter() - t0
        if not return_history:
            return None
        idx = np.arange(1, n_blocks + 1, dtype=np.int64) * self.block_size
        return RLSHistory(sample_index=idx, theta_scaled=hist[0], adopted=hist[1])

    def reset_drivers(self, drivers: Any) -> None:
        """Start the drivers ``drivers`` afresh from the prior (operator, covariance,
        counters), e.g. when a new episode starts for them; the others keep their state.

        :param drivers: driver indices or a boolean mask over drivers
        :raises ValueError: when samples are buffered (call :meth:`flush` first)
        """
        if self._buf_n:
            raise ValueError("reset_drivers: samples are buffered; call flush() first")
        sel = np.asarray(drivers)
        self.theta[sel] = self.theta0[sel]
        self.adopted_theta[sel] = self.theta0[sel]
        if self.mode == "sample":
            self._p[sel] = self._p0[sel]
        else:
            self._r[sel] = self._r0[sel]
            self._s[sel] = self._s0[sel]
        self.n_rejected[sel] = 0
        self.n_capped[sel] = 0

    def flush(self) -> bool:
        """Close the current, partial refresh period now (e.g. at the end of a log).

        Block mode applies the buffered samples as one (shorter) block; both modes then
        refresh the operator.

        :return: True if there were buffered samples.
        """
        if self._buf_n == 0:
            return False
        if self.mode == "block":
            n = self._buf_n
            self._block_steps(self._buf_z[:, None, :n], self._buf_y[:, None, :n])
        self._refresh(self.theta[None])
        self._buf_n = 0
        return True

    def _check_trajectory(self, x, u, n_rows: int | None = None):
        """``x`` (drivers, T, 2) and ``u`` (drivers, T) as float arrays, checked: all drivers
        (an unbatched trajectory gets the driver axis; a 1-D ``u`` is shared), or, with
        ``n_rows``, that many drivers' trajectories."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if n_rows is not None:
            want, n = f"({n_rows}, T, 2)", n_rows
        elif not self.batched:
            x, u = x[None], u[None]
            want, n = "(T, 2)", 1
        else:
            if u.ndim == 1:
                u = np.broadcast_to(u, (self.n_drivers, len(u)))
            want, n = "(n_drivers, T, 2)", self.n_drivers
        if x.ndim != 3 or x.shape[0] != n or x.shape[2] != 2 or x.shape[1] < 2:
            raise ValueError(f"x must have shape {want} with T >= 2, got {np.shape(x)}")
        if u.shape != x.shape[:2]:
            raise ValueError(f"u must match x's leading shape {x.shape[:2]}, got {u.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            raise ValueError("x and u must be finite")
        return x, u

    def _pair_regressors(self, x, u, input_is_previewed: bool) -> tuple[np.ndarray, np.ndarray]:
        """Regressors ``z`` (drivers, T - 1, p) and targets ``y`` (drivers, T - 1, n) of the
        consecutive pairs of checked trajectories (the model's look-ahead applied to ``u``
        unless ``input_is_previewed``)."""
        if not input_is_previewed:
            u = preview_input(u, self._template.preview_steps_)
        psi = self.lifting.lift(x, scaled=True)  # once: x_next of one pair is x_k of the next
        z = np.concatenate([psi[:, :-1], (u[:, :-1] / self._template.speed_scale)[..., None]],
                           axis=-1)
        return z, psi[:, 1:, : self.n_out]

    def _block_steps(self, zb: np.ndarray, yb: np.ndarray, sel: Any = slice(None)) -> np.ndarray:
        """Apply blocks ``zb`` (drivers, n_blocks, b, p) to the drivers ``sel``; return every
        block's estimate."""
        n_blocks = zb.shape[1]
        if n_blocks == 0:
            return np.empty((0, zb.shape[0], *self.theta.shape[1:]))
        zt = np.swapaxes(zb, -1, -2)
        g = zt @ zb  # (n_drivers, n_blocks, p, p): the block's sum of outer products
        h = zt @ yb
        if self._c:
            g = g + self._c * np.eye(self.n_reg)
            h = h + self._c * self.theta0[sel][:, None]
        lam = self.forgetting
        r_all = np.empty_like(g)
        s_all = np.empty_like(h)
        chunk = n_blocks if lam == 1 else max(1, int(np.log(_MAX_CHUNK_GROWTH) / -np.log(lam)))
        r, s = self._r[sel], self._s[sel]
        for lo in range(0, n_blocks, chunk):
            hi = min(n_blocks, lo + chunk)
            # R_j = lam^j (R_0 + sum_{i<=j} lam^-i G_i): the linear recursion in closed form
            j = np.arange(1, hi - lo + 1)
            w = lam ** -j.astype(float)
            cum_r = np.cumsum(w[None, :, None, None] * g[:, lo:hi], axis=1)
            cum_s = np.cumsum(w[None, :, None, None] * h[:, lo:hi], axis=1)
            scale = (lam**j)[None, :, None, None]
            r_all[:, lo:hi] = scale * (r[:, None] + cum_r)
            s_all[:, lo:hi] = scale * (s[:, None] + cum_s)
            r, s = r_all[:, hi - 1], s_all[:, hi - 1]
        r_all = 0.5 * (r_all + np.swapaxes(r_all, -1, -2))
        theta_all = np.linalg.solve(r_all, s_all)  # (n_drivers, n_blocks, p, n)
        self._r[sel], self._s[sel] = r_all[:, -1], s_all[:, -1]
        self.theta[sel] = theta_all[:, -1]
        return np.swapaxes(theta_all, 0, 1)

    def _sample_steps(self, z: np.ndarray, y: np.ndarray, sel: Any = slice(None)) -> None:
        """The paper's per-sample update for samples ``z`` (drivers, m, p) of the drivers
        ``sel``, in order."""
        lam = self.forgetting
        p, theta = self._p[sel], self.theta[sel]
        for k in range(z.shape[1]):
            zk, yk = z[:, k], y[:, k]
            pz = np.einsum("nij,nj->ni", p, zk)
            gain = pz / (lam + np.einsum("ni,ni->n", zk, pz))[:, None]
            err = yk - np.einsum("nip,ni->np", theta, zk)
            theta = theta + gain[:, :, None] * err[:, None, :]
            p = (p - gain[:, :, None] * pz[:, None, :]) / lam
            p = 0.5 * (p + np.swapaxes(p, 1, 2))
            p = self._cap_trace(p, sel)
        self._p[sel], self.theta[sel] = p, theta

    def _cap_trace(self, p: np.ndarray, sel: Any = slice(None)) -> np.ndarray:
        if not np.isfinite(self.p_max):  # no guard: the paper's update as written
            return p
        tr = np.trace(p, axis1=1, axis2=2)
        over = ~(tr <= self.p_max)  # also catches inf/nan
        if np.any(over):
            self.n_capped[sel] += over
            broken = ~np.all(np.isfinite(p), axis=(1, 2))
            fac = np.where(over & ~broken, self.p_max / np.where(broken, 1.0, tr), 1.0)
            p = p * fac[:, None, None]
            # an overflowed P restarts as an uninformed prior at the bound
            p[broken] = np.eye(self.n_reg) * (self.p_max / self.n_reg)
        return p

    def _sample_trajectory(self, z, y, offset: int, n_blocks: int,
                           sel: Any = slice(None)) -> np.ndarray:
        """Per-sample updates over a trajectory of the drivers ``sel``; return the estimate
        at every refresh."""
        cands = np.empty((n_blocks, z.shape[0], *self.theta.shape[1:]))
        start = 0
        for j in range(n_blocks):
            stop = (j + 1) * self.block_size - offset
            self._sample_steps(z[:, start:stop], y[:, start:stop], sel)
            cands[j] = self.theta[sel]
            start = stop
        self._sample_steps(z[:, start:], y[:, start:], sel)
        return cands

    def _refresh(self, cands: np.ndarray, history: bool = False, sel: Any = slice(None)):
        """Adopt each refresh's candidate (n_refresh, drivers, p, n) of the drivers ``sel``
        where it is stable."""
        n_ref = len(cands)
        adopted_now = self.adopted_theta[sel]
        n_drv = adopted_now.shape[0]
        if n_ref == 0:
            empty = np.empty((0, n_drv, *self.theta.shape[1:])), np.empty((0, n_drv), bool)
            return empty if history else None
        if self.stability == "clip" and not history:
            # only the last refresh's operator is ever put to use: guard that one alone
            self.n_refreshes += n_ref
            ok = self._stable(cands[-1:])
            self.n_rejected[sel] += np.sum(~ok, axis=0)
            last, ok = self._clip_unstable(cands[-1:], ok, sel)
            self.adopted_theta[sel] = np.where(ok[0][:, None, None], last[0], adopted_now)
            return None
        ok = self._stable(cands)  # (n_refresh, drivers)
        self.n_refreshes += n_ref
        self.n_rejected[sel] += np.sum(~ok, axis=0)
        if self.stability == "clip":
            cands, ok = self._clip_unstable(cands, ok, sel)
        # index of the latest stable candidate at or before each refresh (-1: none yet)
        idx = np.where(ok, np.arange(n_ref)[:, None], -1)
        last = np.maximum.accumulate(idx, axis=0)
        drv = np.arange(n_drv)
        if history:
            adopted = np.where((last >= 0)[..., None, None],
                               cands[np.maximum(last, 0), drv[None, :]], adopted_now[None])
        final = last[-1]
        self.adopted_theta[sel] = np.where((final >= 0)[:, None, None],
                                           cands[np.maximum(final, 0), drv], adopted_now)
        return (adopted, ok) if history else None

    # ------------------------------------------------------------------ prediction
    def simulate(self, x0, u_seq, *, relift: bool = False) -> np.ndarray:
        """Open-loop runs with each driver's adopted operator (see
        :meth:`KoopmanDriverModel.simulate`).

        :param x0: ``(2,)`` unbatched or ``(n_drivers, 2)`` [v m/s, F_tr N].
        :param u_seq: ``(H,)`` or ``(n_drivers, H)`` advisory [m/s] aligned with time.
        :return: ``(H + 1, 2)`` or ``(n_drivers, H + 1, 2)``.
        """
        x0 = np.asarray(x0, dtype=float).reshape(self.n_drivers, 2)
        u_seq = np.asarray(u_seq, dtype=float)
        u_seq = np.broadcast_to(u_seq, (self.n_drivers, u_seq.shape[-1]))
        t = self._template
        u_in = preview_input(u_seq, t.preview_steps_) / t.speed_scale
        a_s, b_s = self._scaled_ab(self.adopted_theta)
        xs = rollout_scaled(a_s, b_s, self.lifting, x0 / self.lifting.state_scale, u_in,
                            relift=relift) * self.lifting.state_scale
        xs[:, 0] = x0
        return self._batch(xs)
