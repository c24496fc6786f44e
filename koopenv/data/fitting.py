"""From logs to Koopman driver models: the data a fit sees, the paper's split, the fit.

What the model is fitted on
    The Koopman model explains the driver's response to the *advisory*
    (``psi(x_{k+1}) = A psi(x_k) + B u_k`` with ``u`` the advisory speed). The advisory is a
    function of distance that knows no signal phases, so while a red light holds a driver
    (braking for it, waiting, pulling away) the speed is set by the light, not by the
    advisory. Those stretches (:func:`koopenv.data.signal_stop_mask`) are cut out and the
    rest of each log is kept as separate trajectories, so no transition spans a cut. Fitted
    on whole logs instead, the operator learns that a 35 mph advisory sometimes means
    standing still: on the default study its open-loop speed error on drivers 17 and 18
    outside the signal stops was about twice as large, and its step response overshot the
    advisory by about 80 %. The cut is on by default and is a keyword. Likewise, a log that
    records the gap to a vehicle ahead (``lead_gap_m``) has the samples spent following it
    cut out (:func:`koopenv.data.following_mask`, always): there the leader set the speed.

The paper's split
    Drivers 1..16 are cascaded in order and the cascade is split 80 / 10 / 10 % in time into
    training, validation and test data (each part a list of trajectories, cut at driver
    boundaries); drivers 17 and 18 are held out.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from koopenv.data.study import following_mask, signal_stop_mask, stop_sign_mask
from koopenv.drivers.advice_map import PARAM_BOUNDS, AdviceMap, perceived_cap, take_advice
from koopenv.drivers.koopman import (
    KoopmanDriverModel,
    KoopmanFitWarning,
    preview_input,
    rollout_scaled,
)
from koopenv.route import Route

MIN_SEGMENT_S = 5.0
"""Shortest piece of a log kept as a training trajectory [s]: shorter pieces between two
signal stops carry a transient the model cannot learn from."""

STABLE_RADIUS = 0.99999
"""Spectral radius that :func:`fit_study_model` gives an unstable fit's modes [-]: per 25 ms
sample, a time constant of 40 min, so the model is stable over any route. Fits of one
driver's ~11 min of data land a mode just outside the unit circle now and then (radius
1.00005-1.0001 on the default study); a model seated in the environment must not grow."""

Trajectories = tuple[list[np.ndarray], list[np.ndarray]]
"""``(xs, us)``: states ``(T_i, 2)`` [v m/s, F_tr N] and advisories ``(T_i,)`` [m/s]."""


def log_arrays(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The model's data of one log: ``x = [v_mps, f_tr_n]`` ``(T, 2)`` and ``u = v_ref_mps``."""
    return df[["v_mps", "f_tr_n"]].to_numpy(dtype=float), df["v_ref_mps"].to_numpy(dtype=float)


def advisory_segments(df: pd.DataFrame, route: Route | None, *, exclude_signal_stops: bool = True,
                      keep_departures: bool = False, exclude_stop_signs: bool = False,
                      min_segment_s: float = MIN_SEGMENT_S,
                      dt_s: float = 0.025) -> Trajectories:
    """The pieces of one log in which the driver responds to the advisory.

    :param df: a log in the schema of :mod:`koopenv.data.schema`
    :param route: the route it was driven on (needed to find the signal stops)
    :param exclude_signal_stops: cut out the stretches where a red light held the driver
    :param keep_departures: keep the pull-away from a red light (braking and waiting are
        still cut; :func:`koopenv.data.signal_stop_mask`)
    :param exclude_stop_signs: also cut the approaches to stop signs
        (:func:`koopenv.data.stop_sign_mask`; needs the route)
    :param min_segment_s: drop pieces shorter than this [s]
    :param dt_s: sample time [s]
    """
    x, u = log_arrays(df)
    pieces = _advisory_pieces(df, route, exclude_signal_stops, keep_departures,
                              exclude_stop_signs, min_segment_s, dt_s)
    return [x[a:b] for a, b in pieces], [u[a:b] for a, b in pieces]


def segment_caps(df: pd.DataFrame, route: Route, *, exclude_signal_stops: bool = True,
                 keep_departures: bool = False, exclude_stop_signs: bool = False,
                 min_segment_s: float = MIN_SEGMENT_S,
                 dt_s: float = 0.025) -> list[np.ndarray]:
    """The perceived cap [m/s] (:func:`koopenv.drivers.advice_map.perceived_cap`) along the
    pieces of :func:`advisory_segments` (same arguments, same pieces)."""
    cap = perceived_cap(route, df["s_m"].to_numpy(dtype=float))
    pieces = _advisory_pieces(df, route, exclude_signal_stops, keep_departures,
                              exclude_stop_signs, min_segment_s, dt_s)
    return [cap[a:b] for a, b in pieces]


def _advisory_pieces(df: pd.DataFrame, route: Route | None, exclude_signal_stops: bool,
                     keep_departures: bool, exclude_stop_signs: bool, min_segment_s: float,
                     dt_s: float) -> list[tuple[int, int]]:
    following = following_mask(df)
    if not exclude_signal_stops and not exclude_stop_signs and not following.any():
        return [(0, len(df))]
    keep = ~following
    if (exclude_signal_stops or exclude_stop_signs) and route is None:
        raise ValueError("excluding signal stops or stop signs needs the route the log was "
                         "driven on")
    if exclude_signal_stops:
        keep &= ~signal_stop_mask(df, route, keep_departures=keep_departures)
    if exclude_stop_signs:
        keep &= ~stop_sign_mask(df, route)
    edges = np.flatnonzero(np.diff(np.r_[False, keep, False]))
    min_len = max(2, int(round(min_segment_s / dt_s)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)
            if b - a >= min_len]


def study_trajectories(study: Mapping[int, pd.DataFrame], driver_ids: Sequence[int], *,
                       route: Route | None = None, exclude_signal_stops: bool = True,
                       keep_departures: bool = False, exclude_stop_signs: bool = False,
                       include_protocol: bool = True) -> Trajectories:
    """All advisory-response pieces of the given drivers' trips, in driver order.

    :param study: a :class:`koopenv.data.Study` (or any mapping id -> log)
    :param driver_ids: the drivers to take
    :param route: the route; default the study's own ``route`` attribute
    :param exclude_signal_stops: see :func:`advisory_segments`
    :param keep_departures: see :func:`advisory_segments`
    :param exclude_stop_signs: see :func:`advisory_segments`
    :param include_protocol: also take each driver's identification trips
        (:attr:`koopenv.data.Study.protocol`, if the study has them) after their own
    """
    route = route if route is not None else getattr(study, "route", None)
    xs: list[np.ndarray] = []
    us: list[np.ndarray] = []
    for df in _study_logs(study, driver_ids, include_protocol):
        x, u = advisory_segments(df, route, exclude_signal_stops=exclude_signal_stops,
                                 keep_departures=keep_departures,
                                 exclude_stop_signs=exclude_stop_signs)
        xs += x
        us += u
    return xs, us


def study_caps(study: Mapping[int, pd.DataFrame], driver_ids: Sequence[int], *,
               route: Route | None = None, exclude_signal_stops: bool = True,
               keep_departures: bool = False, exclude_stop_signs: bool = False,
               include_protocol: bool = True) -> list[np.ndarray]:
    """The perceived caps (:func:`segment_caps`) along the pieces of
    :func:`study_trajectories` (same arguments)."""
    route = route if route is not None else getattr(study, "route", None)
    if route is None:
        raise ValueError("the perceived cap needs the route the logs were driven on")
    caps: list[np.ndarray] = []
    for df in _study_logs(study, driver_ids, include_protocol):
        caps += segment_caps(df, route, exclude_signal_stops=exclude_signal_stops,
                             keep_departures=keep_departures,
                             exclude_stop_signs=exclude_stop_signs)
    return caps


def _study_logs(study: Mapping[int, pd.DataFrame], driver_ids: Sequence[int],
                include_protocol: bool) -> list[pd.DataFrame]:
    ident = getattr(study, "protocol", None) if include_protocol else None
    logs = []
    for i in driver_ids:
        keys = trip_keys(study, i)
        if not keys:
            raise ValueError(f"driver {i} is not in the study (drivers: "
                             f"{getattr(study, 'driver_ids', sorted(study))})")
        logs += [study[key] for key in keys]
        logs += [] if ident is None else [ident[k] for k in trip_keys(ident, i)]
    return logs


def trip_keys(study: Mapping[int, pd.DataFrame], driver_id: int) -> list[int]:
    """The keys of driver ``driver_id``'s trips in ``study`` (a :class:`Study` or a plain
    mapping driver id -> log)."""
    if hasattr(study, "trip_keys"):
        return study.trip_keys(driver_id)
    return [driver_id] if driver_id in study else []


@dataclass(frozen=True)
class CascadeSplit:
    """The paper's split of cascaded drivers into training, validation and test data."""

    train: Trajectories
    """First 80 % (by samples) of the cascade."""
    validation: Trajectories
    """Next 10 %."""
    test: Trajectories
    """Last 10 %."""

    @staticmethod
    def n_samples(part: Trajectories) -> int:
        """Samples in a part."""
        return sum(len(x) for x in part[0])


def cascade_split(study: Mapping[int, pd.DataFrame], driver_ids: Sequence[int],
                  fractions: tuple[float, float, float] = (0.8, 0.1, 0.1), *,
                  route: Route | None = None, exclude_signal_stops: bool = True
                  ) -> CascadeSplit:
    """Cascade the drivers' advisory-response pieces and split them in time.

    :param study: the study
    :param driver_ids: drivers to cascade, in this order (the paper: 1..16)
    :param fractions: training / validation / test shares of the samples (sum 1)
    :param route: see :func:`study_trajectories`
    :param exclude_signal_stops: see :func:`advisory_segments`
    """
    if len(fractions) != 3 or min(fractions) <= 0 or not np.isclose(sum(fractions), 1.0):
        raise ValueError(f"fractions must be three positive shares summing to 1, got {fractions}")
    xs, us = study_trajectories(study, driver_ids, route=route,
                                exclude_signal_stops=exclude_signal_stops)
    total = sum(len(x) for x in xs)
    cuts = np.round(np.cumsum(fractions)[:2] * total).astype(int)
    parts: list[Trajectories] = [([], []), ([], []), ([], [])]
    offset = 0
    for x, u in zip(xs, us, strict=True):
        bounds = np.clip(np.r_[0, cuts - offset, len(x)], 0, len(x))
        for j in range(3):
            a, b = bounds[j], bounds[j + 1]
            if b - a >= 2:  # a piece needs a transition
                parts[j][0].append(x[a:b])
                parts[j][1].append(u[a:b])
        offset += len(x)
    return CascadeSplit(*parts)


def fit_study_model(study: Mapping[int, pd.DataFrame], driver_ids: Sequence[int], *,
                    degree: int = 3, preview_s: float | str = "auto",
                    include_constant: bool = False, route: Route | None = None,
                    exclude_signal_stops: bool = True, keep_departures: bool = False,
                    exclude_stop_signs: bool = False, stabilize: bool = True,
                    advice_map: bool = False) -> KoopmanDriverModel:
    """A Koopman model of the given drivers (one driver: personal; several: population).

    With ``preview_s="auto"`` the look-ahead is chosen on the last 20 % of every trajectory
    (:meth:`KoopmanDriverModel.fit`) and then refitted on all the data.

    :param study: the study
    :param driver_ids: whose logs to fit
    :param degree: polynomial degree of the observables (the paper's 3)
    :param preview_s: input look-ahead [s] or ``"auto"``
    :param include_constant: add the constant observable
    :param route: see :func:`study_trajectories`
    :param exclude_signal_stops: see :func:`advisory_segments`
    :param keep_departures: see :func:`advisory_segments`
    :param exclude_stop_signs: see :func:`advisory_segments`
    :param stabilize: if the fitted ``A`` has spectral radius above 1, scale its unstable
        eigenvalues onto :data:`STABLE_RADIUS` (:meth:`KoopmanDriverModel.stabilized`; the
        fitted radius is kept in ``stabilized_from_``)
    :param advice_map: also fit the advice the person takes (:func:`fit_advice_map`, at the
        look-ahead chosen without it; needs the route). Off: the paper's model, driven by
        the displayed advice.
    """
    cut = {"route": route, "exclude_signal_stops": exclude_signal_stops,
           "keep_departures": keep_departures, "exclude_stop_signs": exclude_stop_signs}
    xs, us = study_trajectories(study, driver_ids, **cut)
    model = _fit_stable(KoopmanDriverModel(degree=degree, preview_s=preview_s,
                                           include_constant=include_constant),
                        xs, us, stabilize)
    if not advice_map:
        return model
    caps = study_caps(study, driver_ids, **cut)
    return fit_advice_map(xs, us, caps, template=model, stabilize=stabilize)


def _fit_stable(model: KoopmanDriverModel, xs, us, stabilize: bool) -> KoopmanDriverModel:
    if not stabilize:
        return model.fit(xs, us)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="fitted Koopman operator is unstable",
                                category=KoopmanFitWarning)
        model.fit(xs, us)
    return model.stabilized(STABLE_RADIUS)


MAP_HORIZON_S = 30.0
"""Horizon of the open-loop runs whose speed error :func:`fit_advice_map` minimises [s]: long
enough that the settled speed under a held advice counts (the protocol holds advice 8-20 s),
short enough that one unlucky window does not dominate."""

MAP_START = AdviceMap(wish_ratio=1.2, full_cut_mps=3.0, far_share=0.7, above_share=1.0)
"""Where the search of :func:`fit_advice_map` starts: close to taking the advice as shown."""

MAP_MAX_EVALS = 120
"""Objective evaluations of the Nelder-Mead search of :func:`fit_advice_map` (a few seconds
for one person's 1.3 h of trips on one core)."""


def fit_advice_map(xs: list[np.ndarray], us: list[np.ndarray], caps: list[np.ndarray], *,
                   template: KoopmanDriverModel, stabilize: bool = True,
                   horizon_s: float = MAP_HORIZON_S, max_evals: int = MAP_MAX_EVALS
                   ) -> KoopmanDriverModel:
    """The Koopman model driven by the advice the person *takes*
    (:mod:`koopenv.drivers.advice_map`), operator and map fitted together.

    For a candidate map the operator is the EDMD least-squares fit on the mapped input; the
    map's four numbers minimise the speed RMSE of runs of that operator, re-initialised from
    the measurement every ``horizon_s`` (Nelder-Mead within
    :data:`~koopenv.drivers.advice_map.PARAM_BOUNDS`). One-step error cannot choose them:
    it barely depends on the input, while how far a held advice moves the speed is what an
    advisor learns from. The look-ahead is the template's.

    The runs **re-lift** the predicted state every sample (its state clipped to the logged
    domain, :data:`DOMAIN_SPEED_FACTOR`), because that is how the environment's seat uses
    the model: it lifts the measured state at every decision period, and re-lifting every
    1 s or every sample gave runs within 0.4 m/s of each other (driver 18, held inputs of
    9.7 and 15 m/s for 120 s; within 0.06 m/s for driver 17). Evolving the
    lifted state instead (``psi <- A psi + B u`` for 30 s) is a *linear* system in the
    input, while the re-lifted polynomial model is not: on study driver 18 under a held
    9.7 m/s the evolved run settles at 8.6 m/s and the re-lifted one at 5.7 m/s, which is
    what the seat drove. Choosing the map on evolved runs left the seated surrogates driving
    25 mph zones far slower than their people under slow advice.

    Measured with the acceptance of ``scripts/closed_loop_fidelity.py`` (18 drivers, offsets
    +-0.3 / +-0.6, held-out seeds 2000-2003; sign agreement / correlation of ``dJ`` / DP-cost
    ratio median), seated models with the map:

    ==============================================  =========  ===========  =====
    model and map objective                         same sign  correlation  DP
    ==============================================  =========  ===========  =====
    degree 3, evolved runs (the earlier seats)      87 %       0.75         2.0 %
    degree 3, re-lifted runs                        90 %       0.77         2.2 %
    degree 1 (linear), re-lifted runs               64 %       -0.02        5.9 %
    degree 2, re-lifted runs                        92 %       0.82         1.2 %
    degree 2, re-lifted runs clipped to the domain  90 %       0.86         1.2 %
    the same, perceived cap under a braking         92 %       0.87         1.1 %
    envelope instead of 3 s ahead
    ==============================================  =========  ===========  =====

    The seats take the last row (:data:`koopenv.envs.models.SEAT_DEGREE`,
    :func:`koopenv.drivers.advice_map.perceived_cap_row`); without the domain clip the
    searches of two or three drivers could not leave their start. Also tried
    and not kept: choosing the map and the look-ahead by *seat replays* (the model driving the
    logged road through the vehicle model): correlation 0.70.

    :param xs: states of the pieces (:func:`study_trajectories`)
    :param us: displayed advice of the pieces
    :param caps: perceived caps along the pieces (:func:`study_caps`)
    :param template: a fitted model whose hyper-parameters and look-ahead are kept
    :param stabilize: stabilise the operator (:func:`fit_study_model`)
    :param horizon_s: see :data:`MAP_HORIZON_S`
    :param max_evals: see :data:`MAP_MAX_EVALS`
    :return: a fitted model with ``advice_map_`` set, ``advice_map_rmse_`` (speed RMSE
        [m/s] of the runs with the map) and ``advice_map_rmse_start_`` (without it)
    """
    from scipy.optimize import minimize

    if not (len(xs) == len(us) == len(caps)) or any(
            len(x) != len(u) or len(x) != len(c) for x, u, c in zip(xs, us, caps, strict=True)):
        raise ValueError("fit_advice_map: xs, us and caps must be aligned pieces")
    objective = _MapObjective(xs, us, caps, template, horizon_s, stabilize)
    res = minimize(objective, MAP_START.as_array(), method="Nelder-Mead",
                   bounds=PARAM_BOUNDS,
                   options={"maxfev": int(max_evals), "xatol": 1e-3, "fatol": 1e-5})
    amap = AdviceMap.from_array(np.clip(res.x, *np.array(PARAM_BOUNDS).T))
    params = {**template.get_params(), "preview_s": template.preview_s_}
    model = _fit_stable(KoopmanDriverModel(**params), xs,
                        [amap(u, c) for u, c in zip(us, caps, strict=True)], stabilize)
    model.advice_map_ = amap
    model.advice_map_rmse_ = objective(amap.as_array())
    model.advice_map_rmse_start_ = objective.without_map()
    return model


DOMAIN_SPEED_FACTOR = 1.2
"""How far above the fastest logged speed a run of :func:`fit_advice_map` may go before its
state is clipped for the re-lift [-]. Without the clip a cubic model's re-lifted run from an
unusual state can diverge, the objective is infinite for every candidate and the search stays
at :data:`MAP_START` (study drivers 9 and 12 in the first measurement)."""


def run_domain(xs: Sequence[np.ndarray], state_scale: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Scaled bounds a fitting run's states are clipped to before they are re-lifted: speed
    in ``[0, DOMAIN_SPEED_FACTOR x the fastest logged]``, force within the logged range (the
    seat's car never goes backwards and cannot exceed its force limits).

    :param xs: the logged states ``(T_i, 2)`` [v m/s, F N]
    :param state_scale: ``(s_v, s_F)`` of the scaled coordinates
    :return: ``(lo, hi)``, ``(2,)`` each
    """
    x_all = np.concatenate(xs)
    return (np.array([0.0, x_all[:, 1].min()]) / state_scale,
            np.array([DOMAIN_SPEED_FACTOR * x_all[:, 0].max(), x_all[:, 1].max()]) / state_scale)


class _MapObjective:
    """Speed RMSE of re-initialised, re-lifted runs for a candidate map (fit_advice_map).

    The lifted regressors and the runs' windows are built once; a candidate changes only the
    input column of the regression and the runs' inputs.
    """

    def __init__(self, xs, us, caps, template: KoopmanDriverModel, horizon_s: float,
                 stabilize: bool) -> None:
        self.template = template
        self.stabilize = stabilize
        p = template.preview_steps_
        self.z, self.y = template.regression_data(xs, us, p)
        n = self.z.shape[1] - 1
        self.gram_x = self.z[:, :n].T @ self.z[:, :n]
        self.rhs_x = self.z[:, :n].T @ self.y
        self.u_fit = np.concatenate([preview_input(u, p)[:-1] for u in us])
        self.c_fit = np.concatenate([preview_input(c, p)[:-1] for c in caps])
        h = max(2, int(round(horizon_s / template.dt)))
        starts, u_idx, x_idx, valid = [], [], [], []
        offset = 0
        k = np.arange(h)
        for x in xs:
            length = len(x)
            for s0 in range(0, length - 1, h):
                starts.append(offset + s0)
                u_idx.append(offset + np.minimum(s0 + k[:-1] + p, length - 1))
                x_idx.append(offset + np.minimum(s0 + k, length - 1))
                valid.append(s0 + k < length)
            offset += length
        self.x_all = np.concatenate(xs)
        self.domain = run_domain(xs, template.lifting.state_scale)
        """Scaled bounds the runs' states are clipped to (:func:`run_domain`)."""
        self.u_all = np.concatenate(us)
        self.c_all = np.concatenate(caps)
        self.starts = np.array(starts)
        self.u_idx = np.array(u_idx)
        self.x_idx = np.array(x_idx)
        self.valid = np.array(valid)
        self.valid[:, 0] = False  # the measured start is not a prediction

    def __call__(self, theta: np.ndarray) -> float:
        u_col = take_advice(self.u_fit, self.c_fit, theta)
        return self._rmse(self._operator(u_col),
                          take_advice(self.u_all[self.u_idx], self.c_all[self.u_idx], theta))

    def without_map(self) -> float:
        """The same runs with the displayed advice as input (no map)."""
        return self._rmse(self._operator(self.u_fit), self.u_all[self.u_idx])

    def _operator(self, u_col: np.ndarray) -> KoopmanDriverModel | None:
        n = self.gram_x.shape[0]
        u_s = u_col / self.template.speed_scale
        gram = np.empty((n + 1, n + 1))
        gram[:n, :n] = self.gram_x
        gram[:n, n] = gram[n, :n] = self.z[:, :n].T @ u_s
        gram[n, n] = u_s @ u_s
        rhs = np.vstack([self.rhs_x, u_s @ self.y])
        theta = np.linalg.solve(gram, rhs).T
        params = {**self.template.get_params(), "preview_s": self.template.preview_s_}
        model = KoopmanDriverModel.from_operator(theta, self.template.preview_steps_, **params)
        if self.stabilize and model.spectral_radius_ > STABLE_RADIUS:
            try:
                model = model.stabilized(STABLE_RADIUS)
            except ValueError:
                return None
        return model

    def _rmse(self, model: KoopmanDriverModel | None, u_runs: np.ndarray) -> float:
        if model is None:
            return np.inf
        scale = model.lifting.state_scale
        sim = rollout_scaled(model.A_scaled_, model.B_scaled_[:, 0], model.lifting,
                             self.x_all[self.starts] / scale, u_runs / model.speed_scale,
                             relift=True, clip=self.domain)
        err = sim[:, :, 0] * scale[0] - self.x_all[self.x_idx, 0]
        with np.errstate(invalid="ignore", over="ignore"):
            val = float(np.sqrt(np.mean(err[self.valid] ** 2)))
        return val if np.isfinite(val) else np.inf
