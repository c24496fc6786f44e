r"""Koopman driver model identified by EDMD (the paper's section II.A-B).

Model
-----
State ``x_k = [v_k, F_tr,k]`` (speed [m/s], net tractive force [N]), input ``u_k`` the
advisory speed [m/s]. With the polynomial observables ``psi`` of
:mod:`koopenv.drivers.lifting` (column vectors, the paper's convention)

.. math::

    \psi(x_{k+1}) = A \psi(x_k) + B u_{k+p} + \epsilon_k, \qquad \hat x_k = C \psi(x_k),
    \qquad C = [I_2 \; 0].

``p = round(preview_s / dt)`` is the input's look-ahead in samples: people react to the
advisory they see coming, so the input that explains the step ``k -> k+1`` can be the advisory
``p`` samples ahead (held at its last value past the end of the data). ``preview_s = 0`` is
exactly the paper's model. ``preview_s = "auto"`` picks ``p`` from a grid by open-loop error on
validation data (see :meth:`KoopmanDriverModel.fit`).

EDMD
----
With ``X = [psi(x_1) ... psi(x_T)]``, ``X+ = [psi(x_2) ... psi(x_T+1)]`` and
``U = [u_1 ... u_T]``, ``[A B] = X+ [X; U]^+`` (the Moore-Penrose solution of
``min ||X+ - A X - B U||_F``). A list of trajectories is cascaded column-wise, each one
contributing only its own pairs ``(k, k+1)``, so no transition crosses a boundary.

The regression is solved in **scaled units** (``v / s_v``, ``F / s_F``, ``u / s_v``), an exact
change of basis: with ``psi_SI = D psi_s`` (``D`` diagonal, :func:`~koopenv.drivers.lifting.
lifted_scale`) and ``u_SI = s_v u_s``, the scaled operator ``(A_s, B_s)`` maps to

.. math::

    A = D A_s D^{-1}, \qquad B = D B_s / s_v,

which is what ``A_`` and ``B_`` hold (SI-unit lifted coordinates). Predictions are computed
in scaled coordinates (better rounding) and equal the SI ones. Solver: the singular values of
``[X; U]`` come from its Gram matrix; when its condition number is at most 1e4 the normal
equations are solved (one pass over the data, ~8 correct digits), otherwise
:func:`numpy.linalg.lstsq` (SVD). The numerical rank and the condition number are reported,
and a fit that is rank-deficient or whose ``A`` has spectral radius above 1 raises a
:class:`KoopmanFitWarning`. In raw SI units the condition number is near 1e11 and the SVD
cut-off drops directions; scaled, it is in the hundreds.

The optional constant observable is not regressed: its row of ``A`` is fixed to
``[0 ... 0 1]`` and its entry of ``B`` to 0, so its trivial eigenvalue 1 is excluded from
``spectral_radius_``.

Simulation
----------
:meth:`KoopmanDriverModel.simulate` evolves the lifted state linearly (the paper's
predictor, ``psi_{k+1} = A psi_k + B u``); ``relift=True`` re-lifts the predicted state
each step (``psi_{k+1} = psi(C (A psi_k + B u))``) instead. Both are batched over initial
states. :meth:`~KoopmanDriverModel.simulate_horizons` re-initialises from measurements at the
start of every horizon, as the paper's online/offline comparison does.

Source: M. F. Ozkan et al., "Modeling Driver Behavior in Speed Advisory Systems: Koopman-based
Approach with Online Update" (``paper/koopman_driver_rls.tex``); M. Korda and I. Mezic,
"Linear predictors for nonlinear dynamical systems: Koopman operator meets model predictive
control", Automatica 93 (2018); M. O. Williams et al., "A data-driven approximation of the
Koopman operator: extending dynamic mode decomposition", J. Nonlinear Sci. 25 (2015).
"""

from __future__ import annotations

import io
import json
import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from koopenv.atomic import write_atomic
from koopenv.drivers.advice_map import AdviceMap
from koopenv.drivers.lifting import (
    DEFAULT_FORCE_SCALE_N,
    DEFAULT_SPEED_SCALE_MPS,
    PolynomialLifting,
)
from koopenv.fileio import read_model_npz

__all__ = ["KoopmanDriverModel", "KoopmanFitWarning", "clip_spectrum", "FORMAT_NAME",
           "FORMAT_VERSION", "DEFAULT_PREVIEW_GRID_S", "spectral_radius", "preview_input",
           "rollout_scaled", "horizon_windows"]

FORMAT_NAME = "koopenv.KoopmanDriverModel"
"""Name written into saved model files."""
FORMAT_VERSION = 1
"""Version of the saved-model format; :meth:`KoopmanDriverModel.load` accepts only this one."""
DEFAULT_PREVIEW_GRID_S = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)
"""Look-aheads [s] tried by ``preview_s="auto"``. The range reaches well past a person's
reaction time: the input's look-ahead also stands in for the intention the linear model
cannot form itself; on the default study the validation error kept falling up to 4-5 s."""
STABILITY_TOL = 1e-9
"""Slack [-] above 1 before a spectral radius counts as unstable (rounding of eigvals)."""


class KoopmanFitWarning(UserWarning):
    """A fit is rank-deficient or its operator is unstable (spectral radius > 1)."""


def spectral_radius(a: np.ndarray) -> np.ndarray:
    """Largest eigenvalue modulus of square matrices, batched over leading axes.

    :param a: ``(..., n, n)``.
    :return: ``(...)``; ``inf`` where ``a`` has non-finite entries.
    """
    a = np.asarray(a, dtype=float)
    finite = np.all(np.isfinite(a), axis=(-2, -1))
    safe = np.where(finite[..., None, None], a, 0.0)
    rho = np.max(np.abs(np.linalg.eigvals(safe)), axis=-1)
    return np.where(finite, rho, np.inf)


# ---------------------------------------------------------------------------- input handling
def _as_trajectories(x, u) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Validate ``x``/``u`` (one trajectory or lists of them) into lists of float arrays."""
    if isinstance(x, np.ndarray) or not isinstance(x, Sequence):
        xs, us = [x], [u]
    else:
        xs, us = list(x), list(u) if isinstance(u, Sequence) else None
        if us is None or len(xs) != len(us):
            raise ValueError("x and u must both be arrays or lists of the same length")
    if not xs:
        raise ValueError("no trajectories given")
    out_x, out_u = [], []
    for i, (xi, ui) in enumerate(zip(xs, us, strict=True)):
        xi = np.asarray(xi, dtype=float)
        ui = np.asarray(ui, dtype=float)
        if xi.ndim != 2 or xi.shape[1] != 2:
            raise ValueError(f"trajectory {i}: x must have shape (T, 2) [v, F_tr], got {xi.shape}")
        if ui.ndim == 2 and ui.shape[1] == 1:
            ui = ui[:, 0]
        if ui.shape != (len(xi),):
            raise ValueError(f"trajectory {i}: u must have shape ({len(xi)},), got {ui.shape}")
        if len(xi) < 2:
            raise ValueError(f"trajectory {i}: needs at least 2 samples, got {len(xi)}")
        if not (np.all(np.isfinite(xi)) and np.all(np.isfinite(ui))):
            raise ValueError(f"trajectory {i}: x and u must be finite (found NaN or inf)")
        out_x.append(xi)
        out_u.append(ui)
    return out_x, out_u


NORMAL_EQUATIONS_MAX_COND = 1e4
"""Largest condition number of ``[X; U]`` [-] for which the normal equations are used (their
condition number is its square, 1e8, leaving ~8 correct digits); above it, SVD (lstsq)."""


def _least_squares(z: np.ndarray, y: np.ndarray, rcond: float | None):
    """Minimum-norm ``theta`` of ``min ||z theta - y||``, numerical rank, singular values of z.

    The singular values come from the Gram matrix ``z^T z`` (cheap: one pass over the data);
    when ``z`` is well conditioned the normal equations are solved in that eigenbasis, else
    :func:`numpy.linalg.lstsq` (SVD of ``z``) does it, so no direction is silently lost.
    """
    gram = z.T @ z
    w, v = np.linalg.eigh(gram)
    sv = np.sqrt(np.clip(w[::-1], 0.0, None))
    cond = sv[0] / sv[-1] if sv[-1] > 0 else np.inf
    if cond <= NORMAL_EQUATIONS_MAX_COND and rcond is None:
        theta = v @ ((v.T @ (z.T @ y)) / w[:, None])
        return theta, len(sv), sv
    theta, _, rank, sv = np.linalg.lstsq(z, y, rcond=rcond)
    return theta, int(rank), sv


def clip_spectrum(a: np.ndarray, rho_max) -> tuple[np.ndarray, np.ndarray]:
    """Scale the eigenvalues of ``a`` whose modulus exceeds ``rho_max`` onto that radius.

    ``a = V diag(w) V^-1`` becomes ``V diag(w') V^-1`` with ``w' = w rho_max / |w|`` where
    ``|w| > rho_max``: the smallest change of the spectrum that makes the operator stable,
    every other mode unchanged (conjugate pairs stay pairs, so the result is real). A matrix
    whose eigenvectors are too ill-conditioned for that is returned unchanged and not ok;
    one already within the cap is returned unchanged and ok.

    :param a: ``(..., n, n)`` square matrices.
    :param rho_max: cap on the spectral radius, scalar or broadcastable to ``a.shape[:-2]``.
    :return: ``(clipped, ok)``; ``ok`` is True where the result's radius is within the cap.
    """
    a = np.asarray(a, dtype=float)
    cap = np.broadcast_to(np.asarray(rho_max, dtype=float), a.shape[:-2])
    w, v = np.linalg.eig(a)
    r = np.abs(w)
    w_clip = np.where(r > cap[..., None], w * (cap[..., None] / np.maximum(r, 1e-300)), w)
    usable = np.linalg.cond(v) < 1e8
    v = np.where(usable[..., None, None], v, np.eye(a.shape[-1]))
    # V diag(w') V^-1 as the solution of V^T X = (V diag(w'))^T, without an explicit inverse
    out = np.swapaxes(np.real(np.linalg.solve(np.swapaxes(v, -1, -2),
                                              np.swapaxes(v * w_clip[..., None, :], -1, -2))),
                      -1, -2)
    needed = np.any(r > cap[..., None], axis=-1)
    clipped = needed & usable & (spectral_radius(out) <= cap + 1e-9)
    return np.where(clipped[..., None, None], out, a), ~needed | clipped


def preview_input(u: np.ndarray, steps: int) -> np.ndarray:
    """The model's input sequence: ``u[k + steps]``, held at ``u[-1]`` past the end.

    :param u: ``(..., T)`` advisory aligned with time.
    :param steps: look-ahead in samples (>= 0).
    """
    u = np.asarray(u, dtype=float)
    if steps == 0:
        return u
    idx = np.minimum(np.arange(u.shape[-1]) + steps, u.shape[-1] - 1)
    return u[..., idx]


def rollout_scaled(a_s: np.ndarray, b_s: np.ndarray, lifting: PolynomialLifting,
                   xs0: np.ndarray, u_s: np.ndarray, *, relift: bool = False,
                   clip: tuple | None = None) -> np.ndarray:
    """Open-loop rollout in scaled coordinates, batched over runs.

    :param a_s: ``(N, N)`` shared or ``(n, N, N)`` per-run scaled ``A``.
    :param b_s: ``(N,)`` shared or ``(n, N)`` per-run scaled ``B``.
    :param lifting: the lifting (scaled observables).
    :param xs0: ``(n, 2)`` scaled initial states.
    :param u_s: ``(n, H)`` scaled model inputs (look-ahead already applied).
    :param relift: re-lift the predicted state each step.
    :param clip: ``(lo, hi)`` scaled state bounds ``(2,)`` each: with ``relift``, the state
        is clipped to them before it is re-lifted, and returned clipped.
    :return: ``(n, H + 1, 2)`` scaled states; diverging runs give inf/nan, silently.
    """
    n, h = u_s.shape
    per_run = np.ndim(a_s) == 3
    at = np.swapaxes(a_s, -1, -2).copy()
    b = np.asarray(b_s)
    out = np.empty((n, h + 1, 2))
    psi = lifting.lift_scaled(xs0)
    out[:, 0] = xs0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(h):
            lin = np.matmul(psi[:, None, :], at)[:, 0] if per_run else psi @ at
            psi = lin + u_s[:, k, None] * b
            if relift:
                x = psi[:, :2] if clip is None else np.clip(psi[:, :2], clip[0], clip[1])
                psi = lifting.lift_scaled(x)
            out[:, k + 1] = psi[:, :2]
    return out


def horizon_windows(t: int, horizon_s: float, dt: float, preview_steps: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The windows of a prediction re-initialised every ``horizon_s``
    (:meth:`KoopmanDriverModel.simulate_horizons`, and the GRU's).

    :param t: samples of the trajectory
    :param horizon_s: prediction horizon [s]; ``inf``: one window from sample 0
    :param dt: sample time [s]
    :param preview_steps: input look-ahead [samples]
    :return: the windows' start samples ``s_j = j * H`` (``H = round(horizon_s / dt)``) and
        ``(n_windows, H - 1)`` indices of the input of each predicted step, read
        ``preview_steps`` ahead and held at the last sample
    """
    h = t if not np.isfinite(horizon_s) else max(1, int(round(horizon_s / dt)))
    starts = np.arange(0, t, h)
    k = np.arange(h - 1)
    return starts, np.minimum(starts[:, None] + k[None, :] + preview_steps, t - 1)


class KoopmanDriverModel:
    """EDMD Koopman model of a driver following a speed advisory (see the module docstring).

    Estimator contract: constructor arguments are hyper-parameters, :meth:`fit` returns
    ``self``, fitted attributes end in ``_``.

    :param degree: highest degree of the polynomial observables (paper: 3).
    :param preview_s: input look-ahead [s], or ``"auto"`` to choose it from ``preview_grid_s``.
    :param dt: sample time [s] (the study's 40 Hz).
    :param include_constant: append the constant observable 1.
    :param speed_scale: ``s_v`` [m/s] of the scaled regression (1.0 fits in raw SI).
    :param force_scale: ``s_F`` [N] of the scaled regression (1.0 fits in raw SI).
    :param preview_grid_s: candidate look-aheads [s] for ``preview_s="auto"``.
    :param auto_horizon_s: horizon [s] of the re-initialised open-loop runs that score the
        candidates of ``preview_s="auto"``.
    :param validation_fraction: share of every trajectory's end held out for ``"auto"`` when
        no ``validation`` data is passed to :meth:`fit`.
    :param rcond: None: normal equations when ``cond([X; U]) <= 1e4``, else
        :func:`numpy.linalg.lstsq` with its default cut-off; a number: always lstsq with it.

    Fitted attributes: ``A_`` (N, N), ``B_`` (N, 1), ``C_`` (2, N) in SI lifted coordinates;
    ``A_scaled_``, ``B_scaled_`` (scaled coordinates); ``spectral_radius_``; ``rank_``,
    ``n_regressors_``, ``condition_number_``, ``singular_values_`` of the scaled ``[X; U]``;
    ``n_samples_`` (pairs), ``n_trajectories_``; ``one_step_rmse_`` ([m/s, N]);
    ``preview_s_``, ``preview_steps_`` (resolved look-ahead); ``preview_scores_`` (dict
    look-ahead -> validation score, only for ``"auto"``); ``fit_time_s_``.

    ``fidelity_``: a JSON-able dict of closed-loop fidelity figures a workflow attached to
    the model (e.g. ``scripts/personalise.py``); saved and loaded with it.

    ``advice_map_``: the advice the person takes (:class:`koopenv.drivers.advice_map.AdviceMap`),
    set by :func:`koopenv.data.fitting.fit_advice_map`; the operator's input ``u`` is then
    ``advice_map_(v_ref, cap)`` instead of the displayed ``v_ref``. None (the paper's model):
    ``u = v_ref``. Saved and loaded with the model.
    """

    advice_map_: AdviceMap | None = None

    def __init__(self, degree: int = 3, preview_s: float | str = 0.0, dt: float = 0.025, *,
                 include_constant: bool = False,
                 speed_scale: float = DEFAULT_SPEED_SCALE_MPS,
                 force_scale: float = DEFAULT_FORCE_SCALE_N,
                 preview_grid_s: Sequence[float] = DEFAULT_PREVIEW_GRID_S,
                 auto_horizon_s: float = 20.0,
                 validation_fraction: float = 0.2,
                 rcond: float | None = None) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if isinstance(preview_s, str):
            if preview_s != "auto":
                raise ValueError(f"preview_s must be seconds >= 0 or 'auto', got {preview_s!r}")
        elif not (np.isfinite(preview_s) and preview_s >= 0):
            raise ValueError(f"preview_s must be seconds >= 0 or 'auto', got {preview_s!r}")
        if not 0 < validation_fraction < 1:
            raise ValueError(f"validation_fraction must be in (0, 1), got {validation_fraction}")
        if len(preview_grid_s) == 0 or min(preview_grid_s) < 0:
            raise ValueError("preview_grid_s must be a non-empty sequence of seconds >= 0")
        self.lifting = PolynomialLifting(degree, include_constant, speed_scale, force_scale)
        self.degree = degree
        self.preview_s = preview_s
        self.dt = float(dt)
        self.include_constant = include_constant
        self.speed_scale = float(speed_scale)
        self.force_scale = float(force_scale)
        self.preview_grid_s = tuple(float(p) for p in preview_grid_s)
        self.auto_horizon_s = float(auto_horizon_s)
        self.validation_fraction = float(validation_fraction)
        self.rcond = rcond

    # ------------------------------------------------------------------ hyper-parameters
    def get_params(self) -> dict:
        """Constructor arguments, so that ``KoopmanDriverModel(**m.get_params())`` clones."""
        return {"degree": self.degree, "preview_s": self.preview_s, "dt": self.dt,
                "include_constant": self.include_constant, "speed_scale": self.speed_scale,
                "force_scale": self.force_scale, "preview_grid_s": self.preview_grid_s,
                "auto_horizon_s": self.auto_horizon_s,
                "validation_fraction": self.validation_fraction, "rcond": self.rcond}

    def __repr__(self) -> str:
        fitted = f", preview_s_={self.preview_s_:g}" if self.is_fitted else ""
        return (f"KoopmanDriverModel(degree={self.degree}, preview_s={self.preview_s!r}, "
                f"dt={self.dt:g}, include_constant={self.include_constant}{fitted})")

    @property
    def n_obs(self) -> int:
        """Number of observables N."""
        return self.lifting.n_obs

    @property
    def is_fitted(self) -> bool:
        """Whether an operator is set (by :meth:`fit`, :meth:`load` or RLS)."""
        return hasattr(self, "_theta")

    def _steps(self, preview_s: float) -> int:
        return int(round(float(preview_s) / self.dt))

    # ------------------------------------------------------------------ fitting
    def regression_data(self, x, u, preview_steps: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Scaled regressors and targets of all one-step pairs.

        :param x: ``(T, 2)`` or a list of them (SI).
        :param u: ``(T,)`` or a list of them (SI), aligned with ``x``.
        :param preview_steps: input look-ahead in samples.
        :return: ``Z`` ``(M, N + 1)`` rows ``[psi_s(x_k), u_s]`` and ``Y`` ``(M, n_poly)``
            rows ``psi_s(x_{k+1})`` (polynomial observables only), ``M = sum(T_i - 1)``.
        """
        xs, us = _as_trajectories(x, u)
        n, n_poly = self.n_obs, self.lifting.n_poly
        m = sum(len(xi) - 1 for xi in xs)
        z = np.empty((m, n + 1))
        y = np.empty((m, n_poly))
        o = 0
        for xi, ui in zip(xs, us, strict=True):  # pairs inside each trajectory only
            k = len(xi) - 1
            psi = self.lifting.lift(xi, scaled=True)
            z[o: o + k, :n] = psi[:-1]
            z[o: o + k, n] = preview_input(ui, preview_steps)[:-1] / self.speed_scale
            y[o: o + k] = psi[1:, :n_poly]
            o += k
        return z, y

    def fit(self, x, u, *, validation: tuple | None = None) -> KoopmanDriverModel:
        """Identify ``[A B]`` by EDMD.

        :param x: states ``(T, 2)`` [v m/s, F_tr N], or a list of them, one per trajectory.
        :param u: advisory speeds ``(T,)`` [m/s] aligned with ``x``, or a list of them.
        :param validation: ``(x_val, u_val)`` (same forms) used only by ``preview_s="auto"``:
            every look-ahead of ``preview_grid_s`` is fitted on ``(x, u)`` and scored on the
            validation data by open-loop runs re-initialised every ``auto_horizon_s``
            (score: ``RMSE(v) / s_v + RMSE(F) / s_F``, inf if the run diverges); the best
            is kept. Without ``validation``, the last ``validation_fraction`` of each
            trajectory is held out for the choice and the chosen look-ahead is then refitted
            on all data.
        :return: ``self``.
        """
        t0 = time.perf_counter()
        xs, us = _as_trajectories(x, u)
        if self.preview_s == "auto":
            steps = self._choose_preview(xs, us, validation)
        else:
            steps = self._steps(self.preview_s)
        self._fit_steps(xs, us, steps)
        self.fit_time_s_ = time.perf_counter() - t0
        self._warn_if_bad()
        return self

    def _fit_steps(self, xs, us, steps: int) -> None:
        z, y = self.regression_data(xs, us, steps)
        if len(z) < z.shape[1]:
            raise ValueError(f"{len(z)} sample pairs cannot determine {z.shape[1]} regressors")
        theta, rank, sv = _least_squares(z, y, self.rcond)  # (p, n_poly)
        self._set_theta(theta.T, steps)
        self.rank_ = int(rank)
        self.n_regressors_ = z.shape[1]
        self.singular_values_ = sv
        self.condition_number_ = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
        self.n_samples_ = len(z)
        self.n_trajectories_ = len(xs)
        resid = y[:, :2] - z @ theta[:, :2]
        self.one_step_rmse_ = np.sqrt(np.mean(resid**2, axis=0)) * self.lifting.state_scale

    def _choose_preview(self, xs, us, validation) -> int:
        if validation is not None:
            fit_x, fit_u = xs, us
            val_x, val_u = _as_trajectories(*validation)
        else:
            cut = [int(round(len(xi) * (1 - self.validation_fraction))) for xi in xs]
            keep = [i for i, c in enumerate(cut) if c >= 2 and len(xs[i]) - c >= 2]
            if not keep:
                raise ValueError("trajectories too short to hold out validation data")
            fit_x = [xs[i][: cut[i]] for i in keep]
            fit_u = [us[i][: cut[i]] for i in keep]
            val_x = [xs[i][cut[i]:] for i in keep]
            val_u = [us[i][cut[i]:] for i in keep]
        scores = {}
        for p_s in self.preview_grid_s:
            steps = self._steps(p_s)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", KoopmanFitWarning)
                self._fit_steps(fit_x, fit_u, steps)
            scores[p_s] = self._validation_score(val_x, val_u, steps)
        best = min(scores, key=lambda k: (scores[k], k))
        self.preview_scores_ = scores
        return self._steps(best)

    def _validation_score(self, xs, us, steps: int) -> float:
        sq_v = sq_f = n = 0.0
        with np.errstate(all="ignore"):
            for xi, ui in zip(xs, us, strict=True):
                pred = self.simulate_horizons(xi, ui, self.auto_horizon_s)
                err = pred - xi
                sq_v += float(np.sum(err[:, 0] ** 2))
                sq_f += float(np.sum(err[:, 1] ** 2))
                n += len(xi)
            score = np.sqrt(sq_v / n) / self.speed_scale + np.sqrt(sq_f / n) / self.force_scale
        return float(score) if np.isfinite(score) else np.inf

    def _warn_if_bad(self) -> None:
        if hasattr(self, "rank_") and self.rank_ < self.n_regressors_:
            warnings.warn(f"EDMD regression is rank-deficient: rank {self.rank_} of "
                          f"{self.n_regressors_} regressors (condition number "
                          f"{self.condition_number_:.3g}); directions were dropped",
                          KoopmanFitWarning, stacklevel=3)
        if self.spectral_radius_ > 1.0 + STABILITY_TOL:
            warnings.warn(f"fitted Koopman operator is unstable: spectral radius "
                          f"{self.spectral_radius_:.6f} > 1", KoopmanFitWarning, stacklevel=3)

    # ------------------------------------------------------------------ operator
    def _set_theta(self, theta: np.ndarray, preview_steps: int) -> None:
        """Set the scaled operator rows ``theta = [A_s B_s]`` of the polynomial observables."""
        n, n_poly = self.n_obs, self.lifting.n_poly
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (n_poly, n + 1):
            raise ValueError(f"operator must have shape {(n_poly, n + 1)}, got {theta.shape}")
        self._theta = theta.copy()
        a_s = np.zeros((n, n))
        b_s = np.zeros((n, 1))
        a_s[:n_poly] = theta[:, :n]
        b_s[:n_poly, 0] = theta[:, n]
        if self.include_constant:
            a_s[n - 1, n - 1] = 1.0
        d = self.lifting.scale
        self.A_scaled_ = a_s
        self.B_scaled_ = b_s
        self.A_ = d[:, None] * a_s / d[None, :]
        self.B_ = d[:, None] * b_s / self.speed_scale
        self.C_ = np.eye(2, n)
        self.preview_steps_ = int(preview_steps)
        self.preview_s_ = self.preview_steps_ * self.dt
        self.spectral_radius_ = float(spectral_radius(a_s[:n_poly, :n_poly]))

    @classmethod
    def from_operator(cls, theta_scaled: np.ndarray, preview_steps: int = 0,
                      **params) -> KoopmanDriverModel:
        """A model with a given scaled operator (used by RLS).

        :param theta_scaled: ``(n_poly, N + 1)`` rows ``[A_s B_s]`` of the polynomial
            observables in scaled coordinates.
        :param preview_steps: input look-ahead in samples.
        :param params: constructor arguments (see :meth:`get_params`).
        """
        model = cls(**params)
        model._set_theta(theta_scaled, preview_steps)
        return model

    def stabilized(self, rho_max: float = 1.0) -> KoopmanDriverModel:
        """This model with its unstable modes' eigenvalues scaled onto ``rho_max``
        (:func:`clip_spectrum`); ``self`` if it is already within it.

        :param rho_max: largest admissible spectral radius of ``A`` (polynomial part).
        """
        self._require_fitted()
        n_poly = self.lifting.n_poly
        if self.spectral_radius_ <= rho_max:
            return self
        a_poly, ok = clip_spectrum(self._theta[:, :n_poly], rho_max)
        if not ok:
            raise ValueError(f"cannot stabilise the operator (spectral radius "
                             f"{self.spectral_radius_:.6f}): ill-conditioned eigenvectors")
        theta = self._theta.copy()
        theta[:, :n_poly] = a_poly
        model = type(self).from_operator(theta, self.preview_steps_, **self.get_params())
        for name, value in vars(self).items():  # keep the fit's diagnostics and advice map
            if name.endswith("_") and name not in vars(model):
                setattr(model, name, value)
        model.stabilized_from_ = self.spectral_radius_
        return model

    def period_plan(self, k_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The closed form of ``k_steps`` samples with the input held: rows ``C_F A^(k+1)``
        and gains ``C_F sum_{i<=k} A^i B`` (scaled), ``k = 0..K-1``.

        With them the force predicted for sample ``k + 1`` from the lifted state ``psi_0``
        under the held (scaled) input ``u`` is ``rows[k] @ psi_0 + gains[k] u`` (scaled
        units): how the environment's Koopman seat commands a decision period.

        :param k_steps: samples per period ``K``
        :return: ``rows`` (K, n_obs), ``gains`` (K,)
        """
        self._require_fitted()
        a = np.asarray(self.A_scaled_, dtype=float)
        b = np.asarray(self.B_scaled_, dtype=float).reshape(-1)
        n = a.shape[0]
        rows = np.empty((k_steps, n))
        gains = np.empty(k_steps)
        power = np.eye(n)
        acc_b = np.zeros(n)
        for k in range(k_steps):
            acc_b = a @ acc_b + b      # sum_{i<=k} A^i B
            power = a @ power          # A^(k+1)
            rows[k] = power[1]
            gains[k] = acc_b[1]
        return rows, gains

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("KoopmanDriverModel is not fitted; call fit() or load() first")

    # ------------------------------------------------------------------ prediction
    def simulate(self, x0, u_seq, *, relift: bool = False) -> np.ndarray:
        """Open-loop run from ``x0`` driven by the advisory ``u_seq``.

        ``u_seq[k]`` is the advisory at sample ``k``; with a look-ahead ``p`` the step
        ``k -> k+1`` uses ``u_seq[min(k + p, H - 1)]``.

        :param x0: ``(2,)`` or ``(n, 2)`` initial states [v m/s, F_tr N].
        :param u_seq: ``(H,)`` (shared) or ``(n, H)`` advisory speeds [m/s].
        :param relift: re-lift the predicted state each step instead of evolving ``psi``.
        :return: ``(H + 1, 2)``, or ``(n, H + 1, 2)`` for batched ``x0``; ``[0] == x0``.
        """
        self._require_fitted()
        x0 = np.asarray(x0, dtype=float)
        u_seq = np.asarray(u_seq, dtype=float)
        single = x0.ndim == 1
        x0b = np.atleast_2d(x0)
        if x0b.ndim != 2 or x0b.shape[1] != 2:
            raise ValueError(f"x0 must have shape (2,) or (n, 2), got {x0.shape}")
        if u_seq.ndim == 1:
            u_seq = np.broadcast_to(u_seq, (len(x0b), len(u_seq)))
        if u_seq.ndim != 2 or len(u_seq) != len(x0b):
            raise ValueError(f"u_seq must have shape (H,) or ({len(x0b)}, H), got {u_seq.shape}")
        if not (np.all(np.isfinite(x0b)) and np.all(np.isfinite(u_seq))):
            raise ValueError("x0 and u_seq must be finite")
        u_in = preview_input(u_seq, self.preview_steps_) / self.speed_scale
        xs = self._rollout_scaled(x0b / self.lifting.state_scale, u_in, relift)
        xs = xs * self.lifting.state_scale
        xs[:, 0] = x0b  # exact, not rescaled
        return xs[0] if single else xs

    def _rollout_scaled(self, xs0: np.ndarray, u_s: np.ndarray, relift: bool) -> np.ndarray:
        """Scaled rollout: ``xs0`` (n, 2), ``u_s`` (n, H) -> (n, H + 1, 2)."""
        return rollout_scaled(self.A_scaled_, self.B_scaled_[:, 0], self.lifting, xs0, u_s,
                              relift=relift)

    def simulate_horizons(self, x, u, horizon_s: float, *, relift: bool = False) -> np.ndarray:
        """Open-loop prediction re-initialised from the measurement every ``horizon_s``.

        Window ``j`` starts at sample ``s_j = j * H`` (``H = round(horizon_s / dt)``) from the
        measured ``x[s_j]`` and predicts samples ``s_j + 1 ... s_j + H - 1``; the input reads
        ahead in the whole ``u`` (the advisory ahead is known), held at ``u[-1]``.

        :param x: ``(T, 2)`` measured states (SI).
        :param u: ``(T,)`` advisory speeds [m/s].
        :param horizon_s: prediction horizon [s]; ``inf`` runs open loop from ``x[0]``.
        :param relift: see :meth:`simulate`.
        :return: ``(T, 2)`` predictions; equal to ``x`` at every window start.
        """
        self._require_fitted()
        (x,), (u,) = _as_trajectories(x, u)
        t = len(x)
        starts, idx = horizon_windows(t, horizon_s, self.dt, self.preview_steps_)
        u_in = u[idx] / self.speed_scale
        sim = self._rollout_scaled(x[starts] / self.lifting.state_scale, u_in, relift)
        sim = sim.reshape(-1, 2)[: t] * self.lifting.state_scale  # windows tile [0, T)
        sim[starts] = x[starts]
        return sim

    def rmse(self, x, u, horizon_s: float = np.inf, *, relift: bool = False) -> np.ndarray:
        """``[RMSE(v) m/s, RMSE(F) N]`` of :meth:`simulate_horizons` over one or more trajectories.

        :param x: ``(T, 2)`` or list of them.
        :param u: ``(T,)`` or list of them.
        :param horizon_s: re-initialisation period [s] (inf: one open-loop run per trajectory).
        :param relift: see :meth:`simulate`.
        """
        xs, us = _as_trajectories(x, u)
        sq = np.zeros(2)
        n = 0
        with np.errstate(all="ignore"):
            for xi, ui in zip(xs, us, strict=True):
                sq += np.sum((self.simulate_horizons(xi, ui, horizon_s, relift=relift) - xi) ** 2,
                             axis=0)
                n += len(xi)
        return np.sqrt(sq / n)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as ``.npz`` (arrays) with JSON metadata inside (no pickle).

        The file is written to a temporary name and moved into place, so a failure never
        leaves a half-written model.

        :param path: target file (written exactly there).
        :return: the path.
        """
        self._require_fitted()
        path = Path(path)
        meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                "params": {**self.get_params(), "preview_grid_s": list(self.preview_grid_s)},
                "preview_steps": self.preview_steps_,
                "observables": self.lifting.names,
                "advice_map": None if self.advice_map_ is None else self.advice_map_.to_dict(),
                "diagnostics": self._diagnostics()}
        arrays = {"theta_scaled": self._theta, "A": self.A_, "B": self.B_, "C": self.C_,
                  "metadata_json": np.array(json.dumps(meta))}
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return write_atomic(path, buf.getvalue())

    def _diagnostics(self) -> dict:
        keys = ("spectral_radius_", "rank_", "n_regressors_", "condition_number_", "n_samples_",
                "n_trajectories_", "fit_time_s_", "advice_map_rmse_", "advice_map_rmse_start_")
        diag = {k: getattr(self, k) for k in keys if hasattr(self, k)}
        if hasattr(self, "one_step_rmse_"):
            diag["one_step_rmse_"] = [float(v) for v in self.one_step_rmse_]
        if hasattr(self, "preview_scores_"):
            diag["preview_scores_"] = {str(k): v for k, v in self.preview_scores_.items()}
        if hasattr(self, "fidelity_"):
            diag["fidelity_"] = self.fidelity_
        return {k: (float(v) if isinstance(v, float | np.floating) else v)
                for k, v in diag.items()}

    @classmethod
    def load(cls, path: str | os.PathLike) -> KoopmanDriverModel:
        """Read a model written by :meth:`save` (never unpickles).

        :param path: the ``.npz`` file.
        :raises FileNotFoundError: no such file.
        :raises ValueError: naming the file and what is wrong: not an ``.npz`` archive (an
            ``.npy`` array, text, empty, truncated or damaged:
            :func:`koopenv.fileio.read_model_npz`), missing arrays or metadata keys (named),
            unreadable metadata, another format or format version, non-finite arrays or
            parameters (a NaN operator would drive NaN steps), or metadata that do not make a
            model (e.g. an operator of the wrong shape for its degree).
        """
        data, meta = read_model_npz(path, FORMAT_NAME, FORMAT_VERSION)
        params = meta.get("params")
        params = dict(params) if isinstance(params, dict) else {}
        missing = [k for k in _MODEL_ARRAYS if k not in data]
        missing_meta = [k for k in _MODEL_META_KEYS
                        if k not in meta or (k == "params" and not params)]
        missing_params = [k for k in _MODEL_PARAM_KEYS if params and k not in params]
        gaps = [f"{what} missing: {names}" for what, names in
                (("arrays", missing), ("metadata keys", missing_meta),
                 ("params", missing_params)) if names]
        if gaps:
            raise ValueError(f"{path}: {FORMAT_NAME} file incomplete: {'; '.join(gaps)}")
        bad = sorted(k for k, v in data.items()
                     if v.dtype.kind in "biufc" and not np.all(np.isfinite(v)))
        bad += [f"params.{k}" for k, v in params.items()
                if isinstance(v, float) and not np.isfinite(v)]
        if bad:
            raise ValueError(f"{path}: non-finite values (NaN or inf) in {bad}; the file is "
                             "damaged or was saved from a diverged fit")
        try:
            params["preview_grid_s"] = tuple(params["preview_grid_s"])
            model = cls.from_operator(data["theta_scaled"], meta["preview_steps"], **params)
            if meta.get("advice_map") is not None:
                model.advice_map_ = AdviceMap.from_dict(meta["advice_map"])
            for k, v in meta.get("diagnostics", {}).items():
                if k == "one_step_rmse_":
                    v = np.asarray(v)
                elif k == "preview_scores_":
                    v = {float(s): sc for s, sc in v.items()}
                setattr(model, k, v)
        except (TypeError, ValueError, KeyError, AttributeError) as e:
            raise ValueError(f"{path}: {FORMAT_NAME} metadata do not make a model "
                             f"({type(e).__name__}: {e})") from e
        return model


_MODEL_ARRAYS = ("metadata_json", "theta_scaled")
"""Arrays :meth:`KoopmanDriverModel.load` reads (``A``, ``B``, ``C`` are saved for other
readers and recomputed from ``theta_scaled``)."""
_MODEL_META_KEYS = ("format", "format_version", "params", "preview_steps")
"""Metadata keys :meth:`KoopmanDriverModel.load` needs."""
_MODEL_PARAM_KEYS = ("degree", "preview_grid_s")
"""Constructor parameters a saved model must name: the degree fixes the operator's shape (a
default would misread it), the grid is read as it is; the others have defaults."""
