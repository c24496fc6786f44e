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

:class:`RoadSensor` fills a ``RoadAhead`` for N positions at once from a :class:`Route`. All
look-ups are ``searchsorted`` on arrays prepared once per route (limits, turn zones, stop and
light positions, signal timings) plus the route's fixed-time signal clock
(:func:`koopenv.route.signals.fixed_time_phase`), so the cost per step is a handful
of numpy calls whatever N is; an environment with thousands of vehicles calls it once per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopenv.route import GREEN, TURN_ZONE_HALF_M, Route
from koopenv.route.signals import fixed_time_phase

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


class RoadSensor:
    """Fills :class:`RoadAhead` for N vehicles on one route (prepared once, cheap per call).

    :param route: the route every vehicle drives
    """

    def __init__(self, route: Route) -> None:
        self.route = route
        self._cap_breaks, self._cap_values = _piecewise_cap(route)
        self._stop_pos = np.append(np.asarray(route.stop_positions_m, dtype=float), np.inf)
        self._light_pos = np.append(np.asarray(route.light_positions_m, dtype=float), np.inf)
        self._n_lights = len(route.traffic_lights)
        lights = route.traffic_lights
        # signal timing per light index; a last dummy column stands for "no light" (-1)
        self._timing = np.array([[x.cycle_s for x in lights] + [1.0],
                                 [x.green_s for x in lights] + [1.0],
                                 [x.yellow_s for x in lights] + [0.0],
                                 [x.offset_s for x in lights] + [0.0]])
        self._grade_pos = np.array([g.position_m for g in route.grade])
        self._grade_val = np.array([g.grade for g in route.grade])
        self._limit_starts = np.array([seg.start_m for seg in route.speed_limits])
        self._limit_values = np.array([seg.limit_mps for seg in route.speed_limits])

    def _cap_interval(self, s: FloatArray) -> IntArray:
        idx = np.searchsorted(self._cap_breaks, s, side="right") - 1
        return np.minimum(np.maximum(idx, 0), self._cap_values.size - 1)

    def sense(self, t_s: ArrayLike, s_m: ArrayLike, v_mps: ArrayLike) -> RoadAhead:
        """What each of N drivers perceives now.

        :param t_s: time since the start of each drive [s], scalar or (N,)
        :param s_m: positions along the route [m], (N,)
        :param v_mps: own speeds [m/s], (N,)
        """
        s = np.atleast_1d(np.asarray(s_m, dtype=float))
        t = np.full(s.shape, t_s, dtype=float) if np.ndim(t_s) == 0 else \
            np.asarray(t_s, dtype=float)
        v = np.asarray(v_mps, dtype=float) + np.zeros(s.shape)
        i_cap = self._cap_interval(s)
        # the route's own query, so that closed turn-zone edges agree exactly
        cap = np.asarray(self.route.speed_cap_at(s), dtype=float)
        n_caps = self._cap_values.size
        i_next = np.minimum(i_cap + 1, n_caps - 1)
        has_next = i_cap + 1 < n_caps
        next_break = np.where(has_next, self._cap_breaks[i_next], np.inf)
        stop_pos = self._stop_pos[np.searchsorted(self._stop_pos, s, side="left")]
        i_light = np.searchsorted(self._light_pos, s, side="left")
        light_pos = self._light_pos[i_light]
        none = i_light >= self._n_lights
        cycle, green, yellow, offset = self._timing[:, i_light]
        phase, ttc = fixed_time_phase(t, cycle, green, yellow, offset)
        i_limit = np.maximum(np.searchsorted(self._limit_starts, s, side="right") - 1, 0)
        grade = (np.interp(s, self._grade_pos, self._grade_val) if self._grade_pos.size
                 else np.zeros(s.shape))
        return RoadAhead(
            t_s=t, s_m=s, v_mps=v, grade=grade, limit_mps=self._limit_values[i_limit],
            cap_mps=cap, next_cap_dist_m=next_break - s,
            next_cap_mps=np.where(has_next, self._cap_values[i_next], cap),
            stop_pos_m=stop_pos, stop_dist_m=stop_pos - s,
            light_index=np.where(none, -1, i_light), light_dist_m=light_pos - s,
            light_phase=np.where(none, GREEN, phase),
            light_time_to_change_s=np.where(none, np.inf, ttc),
        )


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
