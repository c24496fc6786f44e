"""The elements a route is made of, in SI units, and the mph <-> m/s conversion at its edge.

Every element is a frozen dataclass holding plain floats, so a whole ``Route`` is hashable and
compares by value. Checks that need the element's place in the route (ordering, lying on the
route, tiling) live in :mod:`koopenv.route.route`, where the index can be named in the error.

Speeds are authored in mph (``limit_mph``, ``max_speed_mph``) and held in m/s. To make
``Route.from_json(route.to_json(p)) == route`` hold *exactly*, a speed is snapped on
construction to the nearest float that is ``mph * MPS_PER_MPH`` for some float ``mph``
(a change of at most a few ulp, and none at all for speeds that came from mph). Writing then
finds the shortest decimal mph that maps back to the very same float.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from koopenv.units import MPS_PER_MPH

_NEIGHBOUR_ULPS = 4
"""How many floats either side of ``v / MPS_PER_MPH`` to try when inverting the conversion."""


def mph_to_mps(mph: float) -> float:
    """Convert a speed from mph to m/s.

    :param mph: speed [mph]
    :return: speed [m/s]
    """
    return float(mph) * MPS_PER_MPH


def _mph_candidates(v_mps: float) -> list[float]:
    """Floats near ``v / MPS_PER_MPH`` whose image under :func:`mph_to_mps` may be ``v``."""
    guess = v_mps / MPS_PER_MPH
    out = [guess]
    up = down = guess
    for _ in range(_NEIGHBOUR_ULPS):
        up = math.nextafter(up, math.inf)
        down = math.nextafter(down, -math.inf)
        out += [up, down]
    return out


def snap_mps(v_mps: float) -> float:
    """Snap a speed to the nearest float reachable as ``mph * MPS_PER_MPH``.

    Idempotent, and the identity on every speed that was built from mph.

    :param v_mps: speed [m/s]
    :return: the snapped speed [m/s] (non-finite input is returned unchanged for the
        validator to report)
    """
    v_mps = float(v_mps)
    if not math.isfinite(v_mps):
        return v_mps
    best = min(_mph_candidates(v_mps), key=lambda c: abs(c * MPS_PER_MPH - v_mps))
    return best * MPS_PER_MPH


def mps_to_mph(v_mps: float) -> float:
    """Convert a (snapped) speed to the shortest decimal mph that converts back exactly.

    :param v_mps: speed [m/s], as held by a route element
    :return: speed [mph] with ``mph_to_mps(result) == v_mps`` whenever ``v_mps`` is snapped
    """
    v_mps = float(v_mps)
    guess = v_mps / MPS_PER_MPH
    if not math.isfinite(guess):
        return guess
    for digits in range(16):
        c = round(guess, digits)
        if c * MPS_PER_MPH == v_mps:
            return c
    for c in _mph_candidates(v_mps):
        if c * MPS_PER_MPH == v_mps:
            return c
    return guess


def _set_float(obj: object, name: str, value: float) -> None:
    """Store ``float(value)`` on a frozen dataclass (ints from JSON become floats)."""
    object.__setattr__(obj, name, float(value))


@dataclass(frozen=True)
class SpeedLimit:
    """A posted speed limit over the half-open stretch ``[start_m, end_m)``."""

    start_m: float
    """Where the limit begins [m along the route]."""
    end_m: float
    """Where the limit ends [m along the route]; the next segment starts here."""
    limit_mps: float
    """Posted limit [m/s] (authored as ``limit_mph``)."""

    def __post_init__(self) -> None:
        _set_float(self, "start_m", self.start_m)
        _set_float(self, "end_m", self.end_m)
        _set_float(self, "limit_mps", snap_mps(self.limit_mps))


@dataclass(frozen=True)
class StopSign:
    """A stop sign: every vehicle must come to rest at ``position_m``."""

    position_m: float
    """Stop line [m along the route]."""

    def __post_init__(self) -> None:
        _set_float(self, "position_m", self.position_m)


@dataclass(frozen=True)
class TrafficLight:
    """A fixed-time signal. Each cycle is green, then yellow, then red.

    The cycle starts (green comes on) at ``t = offset_s + k * cycle_s`` for every integer k;
    red lasts ``cycle_s - green_s - yellow_s`` (zero is allowed: a light that never turns red).
    """

    position_m: float
    """Stop line [m along the route]."""
    cycle_s: float
    """Full cycle length [s]."""
    green_s: float
    """Green duration at the start of each cycle [s]."""
    yellow_s: float
    """Yellow duration right after green [s]."""
    offset_s: float
    """Time at which a cycle (its green) starts [s of episode time]; any real, taken mod cycle."""

    def __post_init__(self) -> None:
        for name in ("position_m", "cycle_s", "green_s", "yellow_s", "offset_s"):
            _set_float(self, name, getattr(self, name))

    @property
    def red_s(self) -> float:
        """Red duration [s]."""
        return self.cycle_s - self.green_s - self.yellow_s


@dataclass(frozen=True)
class Turn:
    """A turn: speed is capped at ``max_speed_mps`` within the route's turn zone around it."""

    position_m: float
    """Centre of the turn [m along the route]."""
    max_speed_mps: float
    """Highest comfortable speed through the turn [m/s] (authored as ``max_speed_mph``)."""

    def __post_init__(self) -> None:
        _set_float(self, "position_m", self.position_m)
        _set_float(self, "max_speed_mps", snap_mps(self.max_speed_mps))


@dataclass(frozen=True)
class GradePoint:
    """Road grade at one point; the grade between points is interpolated linearly."""

    position_m: float
    """Where this grade holds [m along the route]."""
    grade: float
    """Road grade [rise/run, dimensionless]; positive uphill in the direction of travel."""

    def __post_init__(self) -> None:
        _set_float(self, "position_m", self.position_m)
        _set_float(self, "grade", self.grade)
