r"""The Koopman operator fitted by *output error* of seat-like runs, not by one-step least squares.

Why
    EDMD (:meth:`koopenv.drivers.koopman.KoopmanDriverModel.fit`) regresses ``psi(x_{k+1})``
    on ``[psi(x_k), u_k]``. A person is a closed loop: their perception noise (the synthetic
    people's Ornstein-Uhlenbeck noise on the speed error, :mod:`koopenv.drivers.human`) moves
    the speed, so the regressor ``v_k`` is correlated with the unobserved input that drives
    the next force. One-step least squares then credits the state with what the advice did
    (the errors-in-variables / closed-loop bias of system identification; L. Ljung, *System
    Identification: Theory for the User*, 2nd ed., 1999, sec. 13.4), and the fitted force
    answers a change of the advice far too weakly: on study driver 17 the seat's force 1 s
    after a 2 m/s step of the taken advice rose by 0.33 kN, where the person's pedal
    controller asks for about 3.9 kN (tracking gain 0.8 /s times the effective mass) within
    half a second of their reaction time. That is why the surrogates do not pay for advice
    that changes every period and their people do (``docs/identification_protocol.md``).

    An output-error fit compares runs driven by the *advice alone* with the log, so the
    noise no longer leaks into the regressors and the input's share of the response is
    identified (Ljung, sec. 7.4: output-error models are consistent for the input-output
    part when the input is independent of the noise, as the advice is).

The runs
    Each run starts from a measured state, lasts ``horizon_s`` and is driven the way the
    environment's Koopman seat drives (:func:`koopenv.envs.closed_form.closed_form_step`): at
    the start of every ``period_s`` the state is lifted (clipped to the logged domain,
    :func:`koopenv.data.fitting.run_domain`), inside the period the lifted state is
    evolved linearly under the logged input (the trips were driven in the environment, so
    the display already changes only at its decision instants). The loss is the
    mean squared scaled error of speed and force over all samples of all runs,
    ``speed_weight (v - v_log)^2 / s_v^2 + (F - F_log)^2 / s_F^2``. It is minimised over the
    operator ``[A_s B_s]`` by L-BFGS (torch autograd, one thread: the result does not depend
    on the machine's core count), started from the least-squares fit.

The input
    The seat feeds the advice shown *now*, so the runs do too: ``preview_s = 0`` by default
    (the one-step fit chose 4-5 s look-aheads, which the seat cannot give). A template's
    advice map is kept and applied to the displayed advice before the operator's input.

Measured
    On a linear follower with perception noise (``tests/data/test_output_error.py``) the
    least-squares force 1 s after a 2 m/s step is 11 % short of the truth, this fit's 4 %.
    On the 18 study people (``scripts/output_error_fidelity.py``,
    ``results/fidelity/output_error/``) the force step grows from 0.19-0.70 kN to
    0.76-2.0 kN (the people's controllers ask for 2.1-4.4 kN). Under advice alternating
    every 3 periods the surrogates' J then rises by 61 on average, where their people's
    rises by 93 and the least-squares seats' falls by 0.7. Under constant offsets the agreement
    falls (same sign 83 % against 94 %, correlation 0.71 against 0.86), so the env's
    seats keep the least-squares operator (``docs/identification_protocol.md``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from koopenv.data.fitting import STABLE_RADIUS, run_domain
from koopenv.drivers.koopman import KoopmanDriverModel, preview_input

__all__ = ["OutputErrorSettings", "fit_output_error", "output_error_windows"]


@dataclass(frozen=True)
class OutputErrorSettings:
    """How :func:`fit_output_error` fits (module docstring)."""

    horizon_s: float = 10.0
    """Length of each run [s]. Longer runs identify more of the input's share (on study
    drivers 4 and 17 the force gain 1 s after a step: 1.2-1.3 kN for 5 s runs, 1.5-1.8 kN
    for 10 s, 1.7-2.0 kN for 20 s) at a cost linear in it."""
    period_s: float = 1.0
    """Re-lift interval of the runs [s]: the environment's decision period (its default)."""
    stride_s: float = 1.0
    """Time between the starts of two runs [s]."""
    preview_s: float = 0.0
    """Input look-ahead [s] (module docstring: the seat feeds the advice shown now)."""
    speed_weight: float = 1.0
    """Weight of the scaled speed error against the scaled force error [-]."""
    max_iter: int = 100
    """L-BFGS iterations."""

    def __post_init__(self) -> None:
        for name in ("horizon_s", "period_s", "stride_s"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"OutputErrorSettings.{name} must be a positive number of "
                                 f"seconds, got {val!r}")
        if not (np.isfinite(self.preview_s) and self.preview_s >= 0):
            raise ValueError(f"OutputErrorSettings.preview_s must be seconds >= 0, got "
                             f"{self.preview_s!r}")
        if not (np.isfinite(self.speed_weight) and self.speed_weight >= 0):
            raise ValueError("OutputErrorSettings.speed_weight must be a number >= 0")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ValueError("OutputErrorSettings.max_iter must be an integer >= 1")


def output_error_windows(xs: Sequence[np.ndarray], us: Sequence[np.ndarray], *,
                         steps: int, stride: int, preview: int = 0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The runs of :func:`fit_output_error`: starts, logged states and logged inputs.

    :param xs: states ``(T_i, 2)`` [v m/s, F N] of the pieces
    :param us: the model's input along them [m/s] (the advice taken)
    :param steps: samples per run
    :param stride: samples between two starts
    :param preview: input look-ahead [samples]
    :return: ``x0`` ``(M, 2)``, the logged states after each sample ``(M, steps, 2)`` and the
        logged input of each sample ``(M, steps)``; pieces shorter than a run give none
    """
    k = np.arange(steps)
    x0, xt, ut = [], [], []
    for x, u in zip(xs, us, strict=True):
        up = preview_input(np.asarray(u, dtype=float), preview)
        starts = np.arange(0, len(x) - steps, stride)
        if not starts.size:
            continue
        x0.append(x[starts])
        xt.append(x[starts[:, None] + 1 + k])
        ut.append(up[starts[:, None] + k])
    if not x0:
        raise ValueError(f"no piece is longer than one run ({steps} samples): shorten "
                         "horizon_s or give longer trajectories")
    return np.concatenate(x0), np.concatenate(xt), np.concatenate(ut)


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def fit_output_error(template: KoopmanDriverModel, xs: Sequence[np.ndarray],
                     us: Sequence[np.ndarray], caps: Sequence[np.ndarray] | None = None, *,
                     settings: OutputErrorSettings = OutputErrorSettings(),
                     stabilize: bool = True) -> KoopmanDriverModel:
    """A model with the template's hyper-parameters and advice map whose operator minimises
    the output error of seat-like runs (module docstring).

    :param template: a model giving degree, scales and (if it has one) the advice map; its
        operator is not used
    :param xs: states of the pieces (:func:`koopenv.data.fitting.study_trajectories`)
    :param us: the displayed advice along them [m/s]
    :param caps: the perceived caps along them (:func:`koopenv.data.fitting.study_caps`);
        needed when the template has an advice map
    :param settings: horizon, period, stride, look-ahead, weights
    :param stabilize: scale unstable modes onto
        :data:`koopenv.data.fitting.STABLE_RADIUS` afterwards
    :return: a fitted model with ``output_error_loss_start_`` (the least-squares start's
        loss), ``output_error_loss_`` and ``output_error_settings_``
    """
    import torch

    amap = getattr(template, "advice_map_", None)
    if amap is not None:
        if caps is None:
            raise ValueError("the template has an advice map: fit_output_error needs the caps")
        us = [amap(u, c) for u, c in zip(us, caps, strict=True)]
    t0 = time.perf_counter()
    params = {**template.get_params(), "preview_s": settings.preview_s}
    start = KoopmanDriverModel(**params).fit(list(xs), list(us))
    dt = template.dt
    p = start.preview_steps_
    x0, xt, ut = output_error_windows(
        xs, us, steps=max(1, int(round(settings.horizon_s / dt))),
        stride=max(1, int(round(settings.stride_s / dt))), preview=p)
    scale = start.lifting.state_scale
    n_poly = start.lifting.n_poly
    theta_start = np.hstack([start.A_scaled_[:n_poly], start.B_scaled_[:n_poly]])
    lo, hi = run_domain(xs, scale)
    expo = [tuple(int(e) for e in row) for row in start.lifting.exponents]
    period = max(1, int(round(settings.period_s / dt)))
    with _one_thread():
        d = torch.float64
        x0_t = torch.tensor(x0 / scale, dtype=d)
        xt_t = torch.tensor(xt / scale, dtype=d)
        ut_t = torch.tensor(ut / start.speed_scale, dtype=d)
        lo_t, hi_t = torch.tensor(lo, dtype=d), torch.tensor(hi, dtype=d)
        wts = torch.tensor([settings.speed_weight, 1.0], dtype=d)
        theta = torch.tensor(theta_start, dtype=d, requires_grad=True)
        n = start.n_obs
        const = start.include_constant

        def lift(x):
            v = torch.clamp(x[:, 0], lo_t[0], hi_t[0])
            f = torch.clamp(x[:, 1], lo_t[1], hi_t[1])
            cols = [v ** a * f ** b for a, b in expo]
            if const:
                cols.append(torch.ones_like(v))
            return torch.stack(cols, dim=1)

        def loss():
            a = theta[:, :n]
            b = theta[:, n]
            x = x0_t
            total = torch.zeros((), dtype=d)
            for j in range(ut_t.shape[1]):
                if j % period == 0:
                    psi = lift(x)
                poly = psi @ a.T + ut_t[:, j:j + 1] * b
                psi = torch.cat([poly, psi[:, poly.shape[1]:]], dim=1) if const else poly
                x = psi[:, :2]
                err = x - xt_t[:, j]
                total = total + (err * err * wts).mean()
            return total / ut_t.shape[1]

        with torch.no_grad():
            loss_start = float(loss())
        opt = torch.optim.LBFGS([theta], lr=1.0, max_iter=int(settings.max_iter),
                                line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            val = loss()
            val.backward()
            return val

        opt.step(closure)
        with torch.no_grad():
            loss_end = float(loss())
        fitted = theta.detach().numpy().copy()
    if not (np.all(np.isfinite(fitted)) and np.isfinite(loss_end)) or loss_end > loss_start:
        fitted, loss_end = theta_start, loss_start  # never worse than the start
    model = KoopmanDriverModel.from_operator(fitted, p, **params)
    if stabilize and model.spectral_radius_ > STABLE_RADIUS:
        model = model.stabilized(STABLE_RADIUS)
    model.advice_map_ = amap
    model.output_error_loss_start_ = loss_start
    model.output_error_loss_ = loss_end
    model.output_error_settings_ = settings
    model.fit_time_s_ = time.perf_counter() - t0
    return model
