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
    advisory by about 80 %. The cut is on by default and is a keyword.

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

from koopenv.data.study import signal_stop_mask
from koopenv.drivers.koopman import KoopmanDriverModel, KoopmanFitWarning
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
                      min_segment_s: float = MIN_SEGMENT_S, dt_s: float = 0.025) -> Trajectories:
    """The pieces of one log in which the driver responds to the advisory.

    :param df: a log in the schema of :mod:`koopenv.data.schema`
    :param route: the route it was driven on (needed to find the signal stops)
    :param exclude_signal_stops: cut out the stretches where a red light held the driver
    :param min_segment_s: drop pieces shorter than this [s]
    :param dt_s: sample time [s]
    """
    x, u = log_arrays(df)
    if not exclude_signal_stops:
        return [x], [u]
    if route is None:
        raise ValueError("excluding signal stops needs the route the log was driven on")
    keep = ~signal_stop_mask(df, route)
    edges = np.flatnonzero(np.diff(np.r_[False, keep, False]))
    min_len = max(2, int(round(min_segment_s / dt_s)))
    pieces = [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= min_len]
    return [x[a:b] for a, b in pieces], [u[a:b] for a, b in pieces]


def study_trajectories(study: Mapping[int, pd.DataFrame], driver_ids: Sequence[int], *,
                       route: Route | None = None, exclude_signal_stops: bool = True,
                       include_protocol: bool = True) -> Trajectories:
    """All advisory-response pieces of the given drivers' trips, in driver order.

    :param study: a :class:`koopenv.data.Study` (or any mapping id -> log)
    :param driver_ids: the drivers to take
    :param route: the route; default the study's own ``route`` attribute
    :param exclude_signal_stops: see :func:`advisory_segments`
    :param include_protocol: also take each driver's identification trips
        (:attr:`koopenv.data.Study.protocol`, if the study has them) after their own
    """
    route = route if route is not None else getattr(study, "route", None)
    ident = getattr(study, "protocol", None) if include_protocol else None
    xs: list[np.ndarray] = []
    us: list[np.ndarray] = []
    for i in driver_ids:
        keys = trip_keys(study, i)
        extra = [] if ident is None else [ident[k] for k in trip_keys(ident, i)]
        if not keys:
            raise ValueError(f"driver {i} is not in the study (drivers: "
                             f"{getattr(study, 'driver_ids', sorted(study))})")
        for df in [study[key] for key in keys] + extra:
            x, u = advisory_segments(df, route, exclude_signal_stops=exclude_signal_stops)
            xs += x
            us += u
    return xs, us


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
                    exclude_signal_stops: bool = True, stabilize: bool = True
                    ) -> KoopmanDriverModel:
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
    :param stabilize: if the fitted ``A`` has spectral radius above 1, scale its unstable
        eigenvalues onto :data:`STABLE_RADIUS` (:meth:`KoopmanDriverModel.stabilized`; the
        fitted radius is kept in ``stabilized_from_``)
    """
    xs, us = study_trajectories(study, driver_ids, route=route,
                                exclude_signal_stops=exclude_signal_stops)
    model = KoopmanDriverModel(degree=degree, preview_s=preview_s,
                               include_constant=include_constant)
    if not stabilize:
        return model.fit(xs, us)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="fitted Koopman operator is unstable",
                                category=KoopmanFitWarning)
        model.fit(xs, us)
    return model.stabilized(STABLE_RADIUS)
