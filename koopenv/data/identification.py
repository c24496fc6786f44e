"""Can these logs identify how a person answers *changed* advice? Checked before a fit.

A surrogate fitted to trips that all showed the same advice learns nothing about how the
person answers other advice, and an advisor trained against it learns the surrogate's errors
(the motivation of the identification protocol, ``docs/identification_protocol.md``). So a
personalisation workflow first asks of one person's logs:

* enough data: at least :data:`MIN_FIT_MINUTES` of advisory-response samples (signal stops
  cut out, :func:`koopenv.data.fitting.study_trajectories`);
* more than one advice: at least two trips whose advice along the route differs by
  :data:`MIN_ADVICE_SPREAD_MPS` RMS or more (one trip of perturbed advice against the
  DP trip is the smallest design that passes);
* one person: every trip carries the same ``driver_id``.

:func:`check_identification` raises :class:`IdentificationError` naming what is missing and
what to record; otherwise it returns the figures it checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from koopenv.route import Route

MIN_FIT_MINUTES = 20.0
"""Least advisory-response data for a personal fit [min]. The operator has 10 x 9 numbers and
the advice map four; the study's people drive about 70 min each (DP trip plus protocol), and
fits on a quarter of that were still stable on the default study."""

MIN_ADVICE_SPREAD_MPS = 1.0
"""Least RMS difference [m/s] along the route between the advice of two trips for them to
count as different advisories (the protocol's offsets are up to 5 m/s)."""

GRID_STEP_M = 10.0
"""Position grid on which the trips' advice is compared [m]."""


class IdentificationError(ValueError):
    """The logs cannot identify the person's answer to changed advice (see the message)."""


@dataclass(frozen=True)
class IdentificationCheck:
    """What :func:`check_identification` found."""

    driver_id: int
    """The person's id in the logs."""
    n_trips: int
    """Trips in the logs."""
    fit_minutes: float
    """Advisory-response data after the signal-stop cut [min]."""
    advice_spread_mps: float
    """Largest RMS difference of advice between two trips along the route [m/s]."""


def check_identification(study, route: Route) -> IdentificationCheck:
    """Check one person's logs before a personal fit (see the module docstring).

    :param study: a :class:`koopenv.data.Study` (e.g. from :func:`koopenv.data.load_logs`)
    :param route: the route the logs were driven on
    :raises IdentificationError: more than one person, too little data, or one advisory only
    """
    from koopenv.data.fitting import study_trajectories

    ids = sorted({int(df["driver_id"].iloc[0]) for df in study.values()})
    if len(ids) != 1:
        raise IdentificationError(f"the logs hold {len(ids)} people (driver_id {ids}); "
                                  "personalise one person at a time")
    person = ids[0]
    xs, _ = study_trajectories(study, [person], route=route, keep_departures=True)
    minutes = sum(len(x) for x in xs) * 0.025 / 60.0
    trips = list(study.values())
    spread = _advice_spread(trips, route)
    if minutes < MIN_FIT_MINUTES:
        raise IdentificationError(
            f"driver {person}: {minutes:.1f} min of advisory-response data (signal stops cut "
            f"out) in {len(trips)} trip(s); a personal fit needs at least "
            f"{MIN_FIT_MINUTES:g} min. Record more trips (docs/identification_protocol.md: "
            "about 70 min per person)")
    if spread < MIN_ADVICE_SPREAD_MPS:
        raise IdentificationError(
            f"driver {person}: all {len(trips)} trip(s) showed the same advice (largest RMS "
            f"difference between two trips {spread:.2f} m/s < {MIN_ADVICE_SPREAD_MPS:g} m/s), "
            "so nothing tells how the person answers changed advice, and an advisor trained "
            "on the fit would learn the fit's guesses. Record trips under perturbed advice "
            "(docs/identification_protocol.md)")
    return IdentificationCheck(person, len(trips), float(minutes), float(spread))


def _advice_spread(trips: list, route: Route) -> float:
    """Largest RMS difference of the advice between two trips, on a common position grid."""
    if len(trips) < 2:
        return 0.0
    grid = np.arange(0.0, route.length_m, GRID_STEP_M)
    curves = []
    for df in trips:
        s = np.maximum.accumulate(df["s_m"].to_numpy(dtype=float))
        first = np.concatenate(([True], np.diff(s) > 0.0))
        curves.append(np.interp(grid, s[first], df["v_ref_mps"].to_numpy(dtype=float)[first]))
    c = np.array(curves)
    gaps = [np.sqrt(np.mean((c[i] - c[j]) ** 2)) for i in range(len(c))
            for j in range(i + 1, len(c))]
    return float(max(gaps))
