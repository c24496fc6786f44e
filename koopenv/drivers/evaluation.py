r"""How well a driver model predicts a logged drive: the paper's evaluation protocol.

Horizon prediction (the paper's section IV.B, Tables I-II)
    A segment ``[start, stop)`` of a log (sample indices at ``dt``) is cut into windows of
    ``H = round(horizon_s / dt)`` samples. At the start ``k0`` of every window the model is
    re-initialised from the *measured* state ``x[k0]`` and run open loop on the advisory until
    the next window starts; the RMSE of speed and tractive force is taken over all samples of
    the segment. A shorter horizon re-initialises more often, so errors are smaller for every
    model; what the paper compares is the offline and the online model at equal horizon.

Online model (Algorithm 1 at work)
    The offline operator is the RLS prior; the RLS estimator then consumes the measurements
    of the segment as they arrive (one operator refresh per ``update_every_s``). The prediction
    made at ``k0`` uses the operator adopted from the data *before* ``k0`` only, so it is a
    causal forecast, never a fit of the window it predicts.

Retraining (Table III)
    The alternative to RLS: refit the offline model by batch least squares on its training
    data plus the measurements seen so far, at every refresh instant. Timed over the same
    refreshes.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from koopenv.drivers.koopman import KoopmanDriverModel, KoopmanFitWarning, preview_input
from koopenv.drivers.rls import RLSKoopman

Predictor = Callable[[np.ndarray, int, int], np.ndarray]
"""``predict(x0, k0, k1) -> (k1 - k0 + 1, 2)``: open-loop states from ``x0`` at sample ``k0``
to ``k1`` (row 0 is ``x0``); the predictor knows the log's advisory and grade."""


@dataclass(frozen=True)
class HorizonPrediction:
    """Predictions of one model over one segment at one horizon."""

    horizon_s: float
    """Prediction horizon [s]."""
    predicted: np.ndarray
    """``(stop - start, 2)`` predicted ``[v m/s, F_tr N]`` over the segment."""
    measured: np.ndarray
    """``(stop - start, 2)`` measured states over the segment."""
    update_time_s: float = 0.0
    """Wall time spent in online updates during the segment [s] (0 for offline models)."""
    n_refreshes: int = 0
    """Operator refreshes during the segment (0 for offline models)."""
    n_rejected: int = 0
    """Refreshes whose operator was refused as unstable."""

    @property
    def rmse(self) -> np.ndarray:
        """RMSE of ``[speed m/s, force N]`` over the segment."""
        return np.sqrt(np.mean((self.predicted - self.measured) ** 2, axis=0))


def _windows(start: int, stop: int, horizon_steps: int) -> list[tuple[int, int]]:
    return [(k0, min(k0 + horizon_steps, stop)) for k0 in range(start, stop, horizon_steps)]


def _check_segment(x: np.ndarray, start: int, stop: int, horizon_s: float, dt: float) -> int:
    if not 0 <= start < stop <= len(x):
        raise ValueError(f"segment [{start}, {stop}) is not inside a log of {len(x)} samples")
    if not (np.isfinite(horizon_s) and horizon_s > 0):
        raise ValueError(f"horizon_s must be finite and > 0, got {horizon_s!r}")
    return max(1, int(round(horizon_s / dt)))


def predict_horizons(predict: Predictor, x: np.ndarray, *, start: int, stop: int,
                     horizon_s: float, dt: float = 0.025) -> HorizonPrediction:
    """Re-initialised open-loop prediction of a fixed model over ``x[start:stop]``.

    :param predict: the model, see :data:`Predictor`.
    :param x: ``(T, 2)`` measured ``[v, F_tr]`` of the whole log.
    :param start: first sample of the segment.
    :param stop: one past its last sample.
    :param horizon_s: prediction horizon [s].
    :param dt: sample time [s].
    """
    x = np.asarray(x, dtype=float)
    h = _check_segment(x, start, stop, horizon_s, dt)
    pred = np.empty((stop - start, 2))
    for k0, k1 in _windows(start, stop, h):
        pred[k0 - start: k1 - start] = predict(x[k0], k0, k1 - 1)[: k1 - k0]
    return HorizonPrediction(horizon_s, pred, x[start:stop].copy())


def koopman_predictor(model: KoopmanDriverModel, u: np.ndarray) -> Predictor:
    """:data:`Predictor` of a Koopman model on a log's advisory ``u`` (read ahead past ``k1``
    as far as the model's look-ahead needs, as a driver who sees the advisory coming would)."""
    u = np.asarray(u, dtype=float)

    def predict(x0: np.ndarray, k0: int, k1: int) -> np.ndarray:
        p = model.preview_steps_
        return model.simulate(x0, u[k0: k1 + p])[: k1 - k0 + 1]

    return predict


def koopman_one_step(model: KoopmanDriverModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """One-step predictions of a Koopman model on a log: ``x_{k+1}`` predicted from every
    measured ``x_k`` and the advisory read ahead, ``C (A psi(x_k) + B u_{k+p})``.

    :param model: a fitted model
    :param x: ``(T, 2)`` measured states
    :param u: ``(T,)`` advisory [m/s]
    :return: ``(T - 1, 2)``: row ``k`` predicts ``x[k + 1]``
    """
    # one run of one step per sample; with H = 1, simulate() reads u_seq[min(k + p, 0)], the
    # given column itself, so the look-ahead is applied here
    u_in = preview_input(np.asarray(u, dtype=float), model.preview_steps_)[:-1, None]
    return model.simulate(np.asarray(x, dtype=float)[:-1], u_in)[:, 1]


def predict_horizons_online(rls: RLSKoopman, x: np.ndarray, u: np.ndarray, *, start: int,
                            stop: int, horizon_s: float) -> HorizonPrediction:
    """Like :func:`predict_horizons` for the RLS-updated model (the paper's online model).

    ``rls`` starts from its prior (the offline operator) at ``start`` and consumes the
    segment's measurements as they arrive; each window is predicted with the operator adopted
    from the data before the window's start.

    :param rls: a fresh single-driver :class:`RLSKoopman` (it is advanced in place).
    :param x: ``(T, 2)`` measured states of the whole log.
    :param u: ``(T,)`` advisory of the whole log [m/s].
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if rls.n_drivers != 1:
        raise ValueError(f"predict_horizons_online needs a single-driver RLS, got {rls.n_drivers}")
    dt = rls.dt
    h = _check_segment(x, start, stop, horizon_s, dt)
    u_model = preview_input(u, rls.model.preview_steps_)
    refreshes0, rejected0 = rls.n_refreshes, int(rls.n_rejected.sum())
    time0 = rls.update_time_s
    pred = np.empty((stop - start, 2))
    fed = start
    for k0, k1 in _windows(start, stop, h):
        if k0 > fed:  # pairs (k, k+1) with k+1 <= k0: the data seen before this forecast
            rls.update_trajectory(x[fed: k0 + 1], u_model[fed: k0 + 1], input_is_previewed=True)
            fed = k0
        pred[k0 - start: k1 - start] = koopman_predictor(rls.model, u)(x[k0], k0, k1 - 1)[
            : k1 - k0]
    return HorizonPrediction(horizon_s, pred, x[start:stop].copy(),
                             update_time_s=rls.update_time_s - time0,
                             n_refreshes=rls.n_refreshes - refreshes0,
                             n_rejected=int(rls.n_rejected.sum()) - rejected0)


def time_retraining(model: KoopmanDriverModel, x_train: Sequence[np.ndarray],
                    u_train: Sequence[np.ndarray], x: np.ndarray, u: np.ndarray, *, start: int,
                    stop: int, update_every_s: float = 1.0) -> tuple[float, int]:
    """Wall time of refitting ``model`` by batch least squares at every refresh instant.

    At every ``update_every_s`` within ``[start, stop)`` the model is refitted on the training
    trajectories plus the segment's measurements up to that instant (appended as one more
    trajectory), as an offline model would have to be to use the new data.

    :return: ``(total seconds, number of refits)``.
    """
    block = int(round(update_every_s / model.dt))
    ends = range(start + block, stop + 1, block)
    params = model.get_params() | {"preview_s": model.preview_s_}
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # the refits' own diagnostics are not what is timed
        warnings.simplefilter("ignore", KoopmanFitWarning)
        for end in ends:
            KoopmanDriverModel(**params).fit(list(x_train) + [x[start: end + 1]],
                                             list(u_train) + [u[start: end + 1]])
    return time.perf_counter() - t0, len(ends)


def simulated_predictor(model, u: np.ndarray, grade: np.ndarray | float = 0.0) -> Predictor:
    """:data:`Predictor` of a reference model with ``simulate(x0, u_seq, grade)`` (the IDM
    and first-order-lag drivers) on a log's advisory ``u`` and grade."""
    u = np.asarray(u, dtype=float)
    grade = np.broadcast_to(np.asarray(grade, dtype=float), u.shape)

    def predict(x0: np.ndarray, k0: int, k1: int) -> np.ndarray:
        return model.simulate(x0, u[k0:k1], grade[k0:k1])

    return predict
