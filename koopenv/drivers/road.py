"""What a driver perceives of the road each step, batched over N drivers.

Every batched driver model receives, at each 40 Hz step, the advisory speed shown to it and a
:class:`RoadAhead`: one array of length N per quantity, for N vehicles on the same route. It is
what a person in the seat can read off the instrument cluster and the road:

==========================  =====  ======================================================
field                       unit   meaning
==========================  =====  ======================================================
``t_s``                     s      time since the start of the drive (signal clocks)
``s_m``                     m      distance travelled along the route
``v_mps``                   m/s    own speed (speedometer)
``grade``                   -      road grade here, rise/run
``limit_mps``               m/s    posted speed limit here
``cap_mps``                 m/s    speed cap here: the limit lowered inside turn zones
``next_cap_dist_m``         m      distance to the next change of the cap (``inf``: none)
``next_cap_mps``            m/s    the cap after that change (current cap if none)
``stop_pos_m``              m      position of the first stop sign at or ahead (``inf``)
``stop_dist_m``             m      ``stop_pos_m - s_m``
``light_index``             -      index of the first light at or ahead (-1: none)
``light_dist_m``            m      distance to that light (``inf`` if none)
``light_phase``             -      its phase: 0 green, 1 yellow, 2 red (none: green)
``light_time_to_change_s``  s      time until its phase changes (``inf`` if none)
==========================  =====  ======================================================

"At or ahead" follows :mod:`koopenv.route.route`: a car standing on a stop line still sees that
line; a driver model remembers which stop it has served.

:class:`RoadSensor` fills a ``RoadAhead`` for N positions at once from a :class:`Route`. Its one
implementation is :func:`sense_row`, compiled with numba: what one car perceives, as a tuple of
scalars in the order of the ``RoadAhead`` fields, from the route's arrays prepared once
(:class:`RoadTables`, :attr:`RoadSensor.tables`): binary searches on the limits, turn zones,
cap changes, stop and light positions, the signal clock of
:func:`koopenv.route.signals.signal_phase_row` and the grade interpolated as ``np.interp``
does. Other compiled code (a decision period stepping cars sample by sample) calls it car by
car; :meth:`RoadSensor.sense` loops it over N cars. Its numbers are those of the numpy version
it replaced, bit for bit (the cap is the route's own :meth:`~koopenv.route.Route.speed_cap_at`,
turn zones closed at their edges). ``NUMBA_DISABLE_JIT=1`` runs it as plain Python.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from koopenv.jit import INLINE, JIT
from koopenv.npscalar import (
    np_interp,
    np_minimum,
    searchsorted_left,
    searchsorted_right,
)
from koopenv.route import GREEN, TURN_ZONE_HALF_M, Route
from koopenv.route.signals import signal_phase_row

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class RoadAhead:
    """The road as N drivers perceive it at one instant (all fields are arrays of shape (N,))."""

    t_s: FloatArray
    """Time since the start of the drive [s]; the traffic-signal clocks run on it."""
    s_m: FloatArray
    """Distance travelled along the route [m]."""
    v_mps: FloatArray
    """Own speed [m/s] (the speedometer)."""
    grade: FloatArray
    """Road grade at ``s_m`` [rise/run]."""
    limit_mps: FloatArray
    """Posted speed limit at ``s_m`` [m/s]."""
    cap_mps: FloatArray
    """Speed cap at ``s_m`` [m/s]: the limit, lowered inside turn zones."""
    next_cap_dist_m: FloatArray
    """Distance to the next change of the speed cap [m] (``inf`` if none is left)."""
    next_cap_mps: FloatArray
    """Speed cap after that change [m/s] (the current cap if none is left)."""
    stop_pos_m: FloatArray
    """Position of the first stop sign at or ahead [m] (``inf`` if none)."""
    stop_dist_m: FloatArray
    """Distance to that stop sign [m] (``inf`` if none)."""
    light_index: IntArray
    """Index of the first traffic light at or ahead (-1 if none)."""
    light_dist_m: FloatArray
    """Distance to that light [m] (``inf`` if none)."""
    light_phase: IntArray
    """Phase of that light now: 0 green, 1 yellow, 2 red (green if there is none)."""
    light_time_to_change_s: FloatArray
    """Time until that light's phase changes [s] (``inf`` if none)."""

    @property
    def n(self) -> int:
        """Number of drivers in the batch."""
        return int(self.s_m.shape[0])


class RoadTables(NamedTuple):
    """A route's arrays for :func:`sense_row` (float64, 1-D, prepared once per route)."""

    limit_starts: FloatArray
    """Start of each speed-limit segment [m], increasing."""
    limit_values: FloatArray
    """Posted limit of each segment [m/s]."""
    turn_pos: FloatArray
    """Position of each turn [m], in the route's order."""
    turn_cap: FloatArray
    """Speed cap of each turn within ``TURN_ZONE_HALF_M`` of it [m/s]."""
    cap_breaks: FloatArray
    """Start of each interval of constant speed cap [m] (:func:`_piecewise_cap`)."""
    cap_values: FloatArray
    """Speed cap on each of those intervals [m/s]."""
    stop_pos: FloatArray
    """Stop-sign positions [m], increasing, then ``inf``."""
    light_pos: FloatArray
    """Traffic-light positions [m], increasing, then ``inf`` (``size - 1`` lights)."""
    light_cycle: FloatArray
    """Cycle length of each light [s], then 1 for "no light"."""
    light_green: FloatArray
    """Green duration of each light [s], then 1."""
    light_yellow: FloatArray
    """Yellow duration of each light [s], then 0."""
    light_offset: FloatArray
    """Start of a green of each light [s], then 0."""
    grade_pos: FloatArray
    """Positions of the grade points [m] (may be empty: a level road)."""
    grade_val: FloatArray
    """Grade at those points [rise/run]."""


@njit(**INLINE)
def limit_and_cap(tables: RoadTables, s: float) -> tuple[float, float]:
    """Posted limit and speed cap at ``s`` [m/s] (``Route.speed_limit_at`` and
    ``Route.speed_cap_at``, the same numbers).

    :param tables: the route's arrays (:attr:`RoadSensor.tables`)
    :param s: position along the route [m]
    """
    # posted limit: at a boundary the new limit holds
    i_limit = max(searchsorted_right(tables.limit_starts, s) - 1, 0)
    limit = tables.limit_values[i_limit]
    # the cap as Route.speed_cap_at computes it: the limit, then every turn whose closed
    # zone holds s, in the route's order
    cap = limit
    for j in range(tables.turn_pos.size):
        if abs(s - tables.turn_pos[j]) <= TURN_ZONE_HALF_M:
            cap = np_minimum(cap, tables.turn_cap[j])
    return limit, cap


@njit(**INLINE)
def sense_row(tables: RoadTables, t: float, s: float, v: float) -> tuple:
    """What one car perceives of the road: the :class:`RoadAhead` fields as scalars.

    :param tables: the route's arrays (:attr:`RoadSensor.tables`)
    :param t: time since the start of the drive [s] (the signal clocks)
    :param s: position along the route [m] (not NaN)
    :param v: own speed [m/s]
    :return: ``(t_s, s_m, v_mps, grade, limit_mps, cap_mps, next_cap_dist_m, next_cap_mps,
        stop_pos_m, stop_dist_m, light_index, light_dist_m, light_phase,
        light_time_to_change_s)``, floats except ``light_index`` and ``light_phase`` (ints);
        units and meaning as in :class:`RoadAhead`
    """
    limit, cap = limit_and_cap(tables, s)
    # the next change of the piecewise-constant cap
    n_caps = tables.cap_values.size
    i_cap = min(max(searchsorted_right(tables.cap_breaks, s) - 1, 0), n_caps - 1)
    if i_cap + 1 < n_caps:
        next_cap_dist = tables.cap_breaks[i_cap + 1] - s
        next_cap = tables.cap_values[i_cap + 1]
    else:
        next_cap_dist = np.inf - s
        next_cap = cap
    # "at or ahead": a car on a stop line or light still sees it
    stop_pos = tables.stop_pos[searchsorted_left(tables.stop_pos, s)]
    i_light = searchsorted_left(tables.light_pos, s)
    light_dist = tables.light_pos[i_light] - s
    if i_light >= tables.light_pos.size - 1:
        light_index, light_phase, ttc = -1, GREEN, np.inf
    else:
        light_index = i_light
        light_phase, ttc = signal_phase_row(t, tables.light_cycle[i_light],
                                            tables.light_green[i_light],
                                            tables.light_yellow[i_light],
                                            tables.light_offset[i_light])
    grade = np_interp(s, tables.grade_pos, tables.grade_val) if tables.grade_pos.size else 0.0
    return (t, s, v, grade, limit, cap, next_cap_dist, next_cap, stop_pos, stop_pos - s,
            light_index, light_dist, light_phase, ttc)


@njit(**JIT)
def _sense_rows(tables: RoadTables, t: FloatArray, s: FloatArray, v: FloatArray) -> tuple:
    """:func:`sense_row` for every car; the eleven fields after ``v_mps`` as arrays."""
    n = s.size
    floats = np.empty((9, n))
    ints = np.empty((2, n), dtype=np.int64)
    for i in range(n):
        (_, _, _, grade, limit, cap, next_dist, next_cap, stop_pos, stop_dist, light_index,
         light_dist, light_phase, ttc) = sense_row(tables, t[i], s[i], v[i])
        floats[0, i], floats[1, i], floats[2, i] = grade, limit, cap
        floats[3, i], floats[4, i], floats[5, i] = next_dist, next_cap, stop_pos
        floats[6, i], floats[7, i], floats[8, i] = stop_dist, light_dist, ttc
        ints[0, i], ints[1, i] = light_index, light_phase
    return floats, ints


class RoadSensor:
    """Fills :class:`RoadAhead` for N vehicles on one route (prepared once, cheap per call).

    :param route: the route every vehicle drives
    """

    def __init__(self, route: Route) -> None:
        self.route = route
        cap_breaks, cap_values = _piecewise_cap(route)
        lights = route.traffic_lights
        self.tables = RoadTables(
            limit_starts=_floats(seg.start_m for seg in route.speed_limits),
            limit_values=_floats(seg.limit_mps for seg in route.speed_limits),
            turn_pos=_floats(x.position_m for x in route.turns),
            turn_cap=_floats(x.max_speed_mps for x in route.turns),
            cap_breaks=cap_breaks, cap_values=cap_values,
            stop_pos=np.append(_floats(route.stop_positions_m), np.inf),
            light_pos=np.append(_floats(route.light_positions_m), np.inf),
            # a last entry stands for "no light"
            light_cycle=_floats([x.cycle_s for x in lights] + [1.0]),
            light_green=_floats([x.green_s for x in lights] + [1.0]),
            light_yellow=_floats([x.yellow_s for x in lights] + [0.0]),
            light_offset=_floats([x.offset_s for x in lights] + [0.0]),
            grade_pos=_floats(g.position_m for g in route.grade),
            grade_val=_floats(g.grade for g in route.grade),
        )
        """The route's arrays for :func:`sense_row` (:class:`RoadTables`)."""

    def sense(self, t_s: ArrayLike, s_m: ArrayLike, v_mps: ArrayLike) -> RoadAhead:
        """What each of N drivers perceives now.

        :param t_s: time since the start of each drive [s], scalar or (N,)
        :param s_m: positions along the route [m], (N,)
        :param v_mps: own speeds [m/s], (N,)
        :raises ValueError: if a position is NaN
        """
        s = np.atleast_1d(np.asarray(s_m, dtype=float))
        t = np.full(s.shape, t_s, dtype=float) if np.ndim(t_s) == 0 else \
            np.asarray(t_s, dtype=float)
        v = np.asarray(v_mps, dtype=float) + np.zeros(s.shape)
        if np.isnan(s).any():
            raise ValueError("RoadSensor.sense: s_m contains NaN")
        flat = [np.ascontiguousarray(np.broadcast_to(x, s.shape)).reshape(-1) for x in (t, s, v)]
        floats, ints = _sense_rows(self.tables, *flat)
        f = [x.reshape(s.shape) for x in floats]
        light_index, light_phase = (x.reshape(s.shape) for x in ints)
        return RoadAhead(
            t_s=t, s_m=s, v_mps=v, grade=f[0], limit_mps=f[1], cap_mps=f[2],
            next_cap_dist_m=f[3], next_cap_mps=f[4], stop_pos_m=f[5], stop_dist_m=f[6],
            light_index=light_index, light_dist_m=f[7], light_phase=light_phase,
            light_time_to_change_s=f[8],
        )


def _floats(values) -> FloatArray:
    """A float64 1-D array of ``values`` (empty allowed)."""
    return np.array(list(values), dtype=np.float64).reshape(-1)


def _piecewise_cap(route: Route) -> tuple[FloatArray, FloatArray]:
    """Break points and values of the speed cap as a piecewise-constant function.

    The cap changes only at speed-limit boundaries and turn-zone edges; evaluating the route's
    own ``speed_cap_at`` at each interval's midpoint gives its value there. Neighbouring
    intervals with equal caps are merged, so every break is a real change.

    :return: ``(breaks, values)``: interval ``i`` is ``[breaks[i], breaks[i + 1])``
    """
    points = {0.0, route.length_m}
    points.update(seg.start_m for seg in route.speed_limits)
    for turn in route.turns:
        points.update((turn.position_m - TURN_ZONE_HALF_M, turn.position_m + TURN_ZONE_HALF_M))
    breaks = np.array(sorted(p for p in points if 0.0 <= p <= route.length_m))
    mids = 0.5 * (breaks[:-1] + breaks[1:])
    values = np.asarray(route.speed_cap_at(mids), dtype=float)
    keep = np.concatenate([[True], values[1:] != values[:-1]])
    return breaks[:-1][keep], values[keep]
