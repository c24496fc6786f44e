"""A driving route as data, and the queries drivers, the advisory and the env ask of it.

A :class:`Route` is a frozen dataclass: length, speed-limit segments that tile
``[0, length_m]``, stop signs, fixed-time traffic lights, turns and a grade profile, all in SI
units. It is hashable and compares by value; :meth:`Route.fingerprint` is a stable SHA-256 of
its canonical JSON for caches that outlive a process. The human JSON format (speeds in mph,
units in the key names) is described in :mod:`koopenv.route.schema`.

Conventions of the queries (all vectorised over numpy arrays of ``s``; a 0-d input gives a
numpy scalar):

* **Speed limit** ``v_lim(s)``: segments are half-open ``[start_m, end_m)``, so at a boundary
  the *new* segment's limit holds (the sign applies from where it stands); at ``s = length_m``
  the last segment's. Positions outside the route are clamped to it (first/last segment).
* **Speed cap** ``v_cap(s) = min(v_lim(s), min_j {v_turn_j : |s - p_j| <= TURN_ZONE_HALF_M})``:
  each turn caps speed over the closed zone ``[p_j - 10 m, p_j + 10 m]``; caps combine by min.
* **Max-speed profile** on a grid: ``v_cap`` at the grid points, and 0 at the one grid point
  nearest each stop sign the grid covers (within half a step beyond its ends; ties go to the
  earlier point, so the
  vehicle stops at or before the line). Traffic lights do not appear here: a (v, SoC)
  programme cannot know their phase.
* **Grade** ``theta(s)``: linear interpolation between grade points, constant beyond the first
  and last; 0 everywhere when the route has none.
* **Next stop / light**: the first at or ahead of ``s`` (``position >= s``), so a vehicle standing
  on a stop line still sees that line; callers step past it once served. None left: ``inf``
  (and index ``-1`` for lights).
* **Light phase**: see :mod:`koopenv.route.signals`; the green of each cycle starts at
  ``offset_s + k * cycle_s``. Index ``-1`` ("no light ahead") reads as green forever.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from koopenv.atomic import write_atomic
from koopenv.route.elements import (
    GradePoint,
    SpeedLimit,
    StopSign,
    TrafficLight,
    Turn,
    mph_to_mps,
    mps_to_mph,
)
from koopenv.route.schema import route_kwargs_from_dict, route_to_dict
from koopenv.route.signals import GREEN, fixed_time_phase

TURN_ZONE_HALF_M = 10.0
"""Half-width of the zone around a turn's position where its speed cap holds [m]. About half a
lane-change of travel through a signalised urban intersection (curb-to-curb ~20 m);
a modelling choice of this package, not a measured value."""

MAX_ABS_GRADE = 0.3
"""Largest plausible road grade magnitude [rise/run]; steeper is taken as a units mistake
(percent written as a fraction). Steepest public streets are ~0.3 (e.g. Baldwin St., NZ: 0.35
is the record; US highway design maxima are <= 0.12, AASHTO Green Book)."""

MAX_SPEED_MPS = mph_to_mps(100.0)
"""Highest plausible speed limit or turn cap [m/s] (100 mph = 44.704 m/s = 161 km/h). Above
every posted limit in use (US: 85 mph on Texas SH 130; Europe: 140 km/h = 87 mph), so a larger
value is a slip such as km/h written as mph; the DP's speed grid grows with the cap squared
(1000 mph would need ~200,000 speed nodes and many GB)."""

MAX_LENGTH_M = 1.0e6
"""Longest plausible route [m] (1,000 km, a long day's drive: 10 h at 100 km/h). The DP's
time and the env's grids grow linearly with length (500,000 DP steps at the 2 m default);
a larger value is taken as a units slip (mm for m) or a placeholder such as 1e308."""

DEFAULT_ROUTE_FILE = "columbus_commute.json"
"""Name of the shipped default route in ``koopenv/route/data/``."""


def _fail(where: str, problem: str) -> None:
    raise ValueError(f"Route {where}: {problem}")


def _check_finite(where: str, value: float) -> None:
    if not math.isfinite(value):
        _fail(where, f"must be finite, got {value!r}")


def _check_on_route(where: str, position: float, length: float) -> None:
    _check_finite(where, position)
    if position < 0.0:
        _fail(where, f"is negative ({position!r} m); positions run from 0 to length_m")
    if position > length:
        _fail(where, f"{position!r} m lies beyond the end of the route (length_m={length!r})")


def _check_increasing(key: str, positions: Sequence[float]) -> None:
    for i in range(1, len(positions)):
        if positions[i] == positions[i - 1]:
            _fail(f"{key}[{i}].position_m", f"duplicate position {positions[i]!r} m "
                  f"(same as {key}[{i - 1}])")
        if positions[i] < positions[i - 1]:
            _fail(f"{key}[{i}].position_m", f"{positions[i]!r} m is not increasing "
                  f"(after {key}[{i - 1}] at {positions[i - 1]!r} m); list entries in route order")


def _as_tuple(value: Any, cls: type, key: str) -> tuple[Any, ...]:
    items = tuple(value)
    for i, item in enumerate(items):
        if not isinstance(item, cls):
            _fail(f"{key}[{i}]", f"expected a {cls.__name__}, got {type(item).__name__}")
    return items


def _scalar_or_array(x: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Return ``out`` as a numpy scalar when the query ``x`` was a scalar."""
    return out[()] if np.ndim(x) == 0 else out


def _read_only(a: Sequence[float]) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Route:
    """A route: geometry-free, distance-indexed description of what constrains the driving."""

    name: str
    """Short name of the route."""
    length_m: float
    """Route length [m]; positions run over ``[0, length_m]``."""
    speed_limits: tuple[SpeedLimit, ...]
    """Posted limits, in order, tiling ``[0, length_m]`` with neither gap nor overlap."""
    stop_signs: tuple[StopSign, ...] = ()
    """Stop signs in increasing position."""
    traffic_lights: tuple[TrafficLight, ...] = ()
    """Fixed-time signals in increasing position; their index here is the light's index."""
    turns: tuple[Turn, ...] = ()
    """Turns (speed caps over ``TURN_ZONE_HALF_M`` either side) in increasing position."""
    grade: tuple[GradePoint, ...] = ()
    """Grade profile points in strictly increasing position; empty means flat."""
    description: str = field(default="", compare=True)
    """Free text: where the route comes from, what is synthetic."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "length_m", float(self.length_m))
        for key, cls in (("speed_limits", SpeedLimit), ("stop_signs", StopSign),
                         ("traffic_lights", TrafficLight), ("turns", Turn),
                         ("grade", GradePoint)):
            object.__setattr__(self, key, _as_tuple(getattr(self, key), cls, key))
        self._validate()

    # ----------------------------------------------------------------------------- validation
    def _validate(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            _fail("name", f"must be a non-empty string, got {self.name!r}")
        _check_finite("length_m", self.length_m)
        if self.length_m <= 0.0:
            _fail("length_m", f"must be > 0, got {self.length_m!r}")
        if self.length_m > MAX_LENGTH_M:
            _fail("length_m", f"{self.length_m!r} m is implausible; must be in "
                  f"(0, {MAX_LENGTH_M:.0f}] m (MAX_LENGTH_M, {MAX_LENGTH_M / 1000:.0f} km)")
        self._validate_speed_limits()
        for key in ("stop_signs", "traffic_lights", "turns", "grade"):
            items = getattr(self, key)
            for i, item in enumerate(items):
                _check_on_route(f"{key}[{i}].position_m", item.position_m, self.length_m)
            _check_increasing(key, [item.position_m for item in items])
        self._validate_lights()
        for i, turn in enumerate(self.turns):
            _check_speed(f"turns[{i}].max_speed_mph", turn.max_speed_mps)
        for i, point in enumerate(self.grade):
            _check_finite(f"grade[{i}].grade", point.grade)
            if abs(point.grade) > MAX_ABS_GRADE:
                _fail(f"grade[{i}].grade", f"{point.grade!r} is absurd (|grade| > "
                      f"{MAX_ABS_GRADE}); grade is rise/run, not percent")

    def _validate_speed_limits(self) -> None:
        if not self.speed_limits:
            _fail("speed_limits", "must have at least one segment covering [0, length_m]")
        expected_start = 0.0
        for i, seg in enumerate(self.speed_limits):
            where = f"speed_limits[{i}]"
            _check_finite(f"{where}.start_m", seg.start_m)
            _check_finite(f"{where}.end_m", seg.end_m)
            _check_speed(f"{where}.limit_mph", seg.limit_mps)
            if seg.end_m <= seg.start_m:
                _fail(f"{where}.end_m", f"{seg.end_m!r} must be > start_m={seg.start_m!r}")
            if seg.start_m < expected_start:
                what = "starts before 0" if i == 0 else (
                    f"overlaps speed_limits[{i - 1}], which ends at {expected_start!r} m")
                _fail(f"{where}.start_m", f"{seg.start_m!r} {what}")
            if seg.start_m > expected_start:
                what = "leaves [0, start) uncovered; the first segment must start at 0" if i == 0 \
                    else f"leaves a gap after speed_limits[{i - 1}], which ends at " \
                         f"{expected_start!r} m"
                _fail(f"{where}.start_m", f"{seg.start_m!r} {what}")
            expected_start = seg.end_m
        if expected_start != self.length_m:
            how = "does not reach" if expected_start < self.length_m else "runs past"
            _fail(f"speed_limits[{len(self.speed_limits) - 1}].end_m",
                  f"{expected_start!r} m {how} length_m={self.length_m!r}; segments "
                  f"must cover exactly [0, length_m]")

    def _validate_lights(self) -> None:
        for i, light in enumerate(self.traffic_lights):
            where = f"traffic_lights[{i}]"
            for name in ("cycle_s", "green_s", "yellow_s", "offset_s"):
                _check_finite(f"{where}.{name}", getattr(light, name))
            if light.cycle_s <= 0.0:
                _fail(f"{where}.cycle_s", f"must be > 0, got {light.cycle_s!r}")
            if light.green_s <= 0.0:
                _fail(f"{where}.green_s", f"must be > 0, got {light.green_s!r}")
            if light.yellow_s < 0.0:
                _fail(f"{where}.yellow_s", f"must be >= 0, got {light.yellow_s!r}")
            if light.green_s + light.yellow_s > light.cycle_s:
                _fail(f"{where}", f"green_s + yellow_s = {light.green_s + light.yellow_s!r} s "
                      f"exceeds cycle_s = {light.cycle_s!r} s")

    # -------------------------------------------------------------------------------- I/O
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Route:
        """Build a route from its human JSON document (mph speeds, SI otherwise).

        :param d: parsed JSON; see :mod:`koopenv.route.schema` for the keys
        :raises ValueError: naming the field and the problem
        """
        return cls(**route_kwargs_from_dict(d))

    def to_dict(self) -> dict[str, Any]:
        """The human JSON document of this route; ``Route.from_dict(r.to_dict()) == r``."""
        return route_to_dict(self)

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> Route:
        """Read a route file.

        :param path: JSON file
        :raises ValueError: on malformed JSON or an invalid route, prefixed with the file name
        """
        path = Path(path)
        try:
            with path.open(encoding="utf-8") as f:
                doc = json.load(f)
            return cls.from_dict(doc)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from e

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write the route atomically (temp file in the same folder, then ``os.replace``).

        :param path: destination JSON file; its folder must exist
        :return: the path written
        """
        text = json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"
        return write_atomic(path, text)

    @classmethod
    def default(cls) -> Route:
        """The shipped synthetic 7.4 km Columbus-like urban commute (cached, immutable)."""
        return _load_default()

    def fingerprint(self) -> str:
        """Stable SHA-256 hex digest of the canonical JSON (sorted keys, no whitespace).

        Equal routes have equal fingerprints across processes and machines.
        """
        canon = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"),
                           allow_nan=False)
        return hashlib.sha256(canon.encode("utf-8")).hexdigest()

    # ------------------------------------------------------------- arrays behind the queries
    @functools.cached_property
    def _limit_starts(self) -> np.ndarray:
        return _read_only([seg.start_m for seg in self.speed_limits])

    @functools.cached_property
    def _limit_values(self) -> np.ndarray:
        return _read_only([seg.limit_mps for seg in self.speed_limits])

    @functools.cached_property
    def stop_positions_m(self) -> np.ndarray:
        """Stop-sign positions [m], increasing (read-only array)."""
        return _read_only([x.position_m for x in self.stop_signs])

    @functools.cached_property
    def light_positions_m(self) -> np.ndarray:
        """Traffic-light positions [m], increasing (read-only array)."""
        return _read_only([x.position_m for x in self.traffic_lights])

    @functools.cached_property
    def _light_timing(self) -> np.ndarray:
        """Rows cycle, green, yellow, offset [s]; column -1 is a never-changing green."""
        rows = [[x.cycle_s, x.green_s, x.yellow_s, x.offset_s] for x in self.traffic_lights]
        return _read_only(np.array(rows + [[np.inf, np.inf, 0.0, 0.0]]).T)

    # ------------------------------------------------------------------------------ queries
    def _segment_index(self, s: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(self._limit_starts, s, side="right") - 1
        return np.clip(idx, 0, len(self.speed_limits) - 1)

    def speed_limit_at(self, s_m: Any) -> np.ndarray:
        """Posted speed limit [m/s] at positions ``s_m`` [m]; at a boundary the new limit holds.

        :param s_m: position(s) [m]
        """
        s = np.asarray(s_m, dtype=float)
        return _scalar_or_array(s_m, self._limit_values[self._segment_index(s)])

    def speed_cap_at(self, s_m: Any) -> np.ndarray:
        """Highest allowed speed [m/s]: the limit, lowered to each turn's cap within
        ``TURN_ZONE_HALF_M`` of it (closed zone); caps combine by min.

        :param s_m: position(s) [m]
        """
        s = np.asarray(s_m, dtype=float)
        cap = self._limit_values[self._segment_index(s)]
        for turn in self.turns:
            in_zone = np.abs(s - turn.position_m) <= TURN_ZONE_HALF_M
            cap = np.where(in_zone, np.minimum(cap, turn.max_speed_mps), cap)
        return _scalar_or_array(s_m, cap)

    def max_speed_profile(self, s_grid_m: Any) -> np.ndarray:
        """Upper speed bound on a distance grid for the eco-driving programme [m/s].

        :param s_grid_m: strictly increasing 1-D grid [m]
        :return: ``speed_cap_at(s_grid_m)`` with 0 at the grid point nearest each stop sign
            the grid covers, i.e. within half a grid step beyond either end (ties: the
            earlier point)
        """
        grid = np.asarray(s_grid_m, dtype=float)
        if grid.ndim != 1 or grid.size == 0 or np.any(np.diff(grid) <= 0):
            raise ValueError("s_grid_m: must be a non-empty, strictly increasing 1-D array")
        vmax = np.array(self.speed_cap_at(grid), dtype=float)
        stops = self.stop_positions_m
        if grid.size == 1:
            if np.any(stops == grid[0]):
                vmax[0] = 0.0
            return vmax
        # a stop counts when it lies within half a step of the grid's ends
        lo = grid[0] - 0.5 * (grid[1] - grid[0])
        hi = grid[-1] + 0.5 * (grid[-1] - grid[-2])
        stops = stops[(stops >= lo) & (stops <= hi)]
        right = np.clip(np.searchsorted(grid, stops, side="left"), 1, grid.size - 1)
        left = right - 1
        nearest = np.where(stops - grid[left] <= grid[right] - stops, left, right)
        vmax[nearest] = 0.0
        return vmax

    def grade_at(self, s_m: Any) -> np.ndarray:
        """Road grade [rise/run]: linear between grade points, constant beyond them, 0 if none.

        :param s_m: position(s) [m]
        """
        s = np.asarray(s_m, dtype=float)
        if not self.grade:
            out = np.zeros_like(s)
        else:
            out = np.interp(s, [p.position_m for p in self.grade], [p.grade for p in self.grade])
        return _scalar_or_array(s_m, np.asarray(out, dtype=float))

    def next_stop_sign(self, s_m: Any) -> np.ndarray:
        """Position [m] of the first stop sign at or ahead of ``s_m`` (``inf`` if none).

        :param s_m: position(s) [m]
        """
        s = np.asarray(s_m, dtype=float)
        pos = self.stop_positions_m
        idx = np.searchsorted(pos, s, side="left")
        out = np.append(pos, np.inf)[idx]
        return _scalar_or_array(s_m, out)

    def next_traffic_light(self, s_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Index and position [m] of the first traffic light at or ahead of ``s_m``.

        :param s_m: position(s) [m]
        :return: ``(index, position_m)``; ``(-1, inf)`` where no light is left
        """
        s = np.asarray(s_m, dtype=float)
        pos = self.light_positions_m
        idx = np.searchsorted(pos, s, side="left")
        position = np.append(pos, np.inf)[idx]
        index = np.where(idx < pos.size, idx, -1).astype(np.int64)
        return _scalar_or_array(s_m, index), _scalar_or_array(s_m, position)

    def light_phase(self, index: Any, t_s: Any) -> tuple[np.ndarray, np.ndarray]:
        """Phase of traffic light(s) at time(s) ``t_s``, broadcast over ``index`` and ``t_s``.

        :param index: light index(es) into ``traffic_lights``; -1 means no light (green forever,
            time to change ``inf``)
        :param t_s: time(s) [s]
        :return: ``(phase, time_to_change_s)``: 0 green, 1 yellow, 2 red; seconds until the
            phase changes
        """
        idx = np.asarray(index)
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"index: must be integer, got dtype {idx.dtype}")
        n = len(self.traffic_lights)
        if np.any((idx < -1) | (idx >= n)):
            raise ValueError(f"index: must be in [-1, {n - 1}] for this route's {n} lights, "
                             f"got {idx.min()}..{idx.max()}")
        cycle, green, yellow, offset = self._light_timing[:, idx]
        t = np.asarray(t_s, dtype=float)
        none = np.broadcast_to(idx == -1, np.broadcast_shapes(idx.shape, t.shape))
        finite = np.where(np.isfinite(cycle), cycle, 1.0)
        with np.errstate(invalid="ignore"):
            phase, ttc = fixed_time_phase(t, finite, np.where(none, 1.0, green), yellow, offset)
        phase = np.where(none, GREEN, phase)
        ttc = np.where(none, np.inf, ttc)
        scalar = np.ndim(index) == 0 and np.ndim(t_s) == 0
        return (phase[()], ttc[()]) if scalar else (phase, ttc)

    def next_speed_limit(self, s_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Start [m] and limit [m/s] of the next speed-limit segment strictly ahead of ``s_m``.

        :param s_m: position(s) [m]
        :return: ``(position_m, limit_mps)``; ``(inf, last limit)`` past the last boundary
        """
        s = np.asarray(s_m, dtype=float)
        nxt = self._segment_index(s) + 1
        nxt = np.where(s < 0.0, 0, nxt)  # before the route, the first segment is "ahead"
        starts = np.append(self._limit_starts, np.inf)
        limits = np.append(self._limit_values, self._limit_values[-1])
        return _scalar_or_array(s_m, starts[nxt]), _scalar_or_array(s_m, limits[nxt])

    def travel_time_at_cap_s(self, ds_m: float = 1.0) -> float:
        """Time to drive the route at the speed cap everywhere, stops ignored [s].

        A lower bound on any legal trip time; useful to size episodes.

        :param ds_m: integration step [m]
        """
        s = np.arange(0.0, self.length_m, ds_m) + 0.5 * ds_m
        s = s[s < self.length_m]
        return float(np.sum(ds_m / np.asarray(self.speed_cap_at(s))))

    def min_travel_time_s(self, accel_mps2: float = 1.5, decel_mps2: float = 2.0,
                          ds_m: float = 1.0) -> float:
        """Quickest trip [s] from rest at 0 within the speed caps, stopping at every stop sign,
        with bounded acceleration and deceleration; traffic lights taken as green.

        The speed bound is found by the forward-backward pass on kinetic energy,
        ``v_{k+1}^2 <= v_k^2 + 2 a ds`` and ``v_k^2 <= v_{k+1}^2 + 2 d ds``, under
        :meth:`max_speed_profile`; time is ``sum 2 ds / (v_k + v_{k+1})``.

        :param accel_mps2: largest acceleration [m/s^2] (1.5: brisk but comfortable urban
            driving; comfortable range 1-2 m/s^2, e.g. Treiber & Kesting, *Traffic Flow
            Dynamics*, 2013, Table 11.2)
        :param decel_mps2: largest deceleration [m/s^2] (2.0: comfortable braking, same source)
        :param ds_m: grid step [m]
        """
        n = max(int(math.ceil(self.length_m / ds_m)), 1)
        grid = np.linspace(0.0, self.length_m, n + 1)
        step = np.diff(grid)
        v2 = np.asarray(self.max_speed_profile(grid)) ** 2
        v2[0] = 0.0
        for k in range(n):  # forward: acceleration bound
            v2[k + 1] = min(v2[k + 1], v2[k] + 2.0 * accel_mps2 * step[k])
        for k in range(n - 1, -1, -1):  # backward: deceleration bound
            v2[k] = min(v2[k], v2[k + 1] + 2.0 * decel_mps2 * step[k])
        v = np.sqrt(v2)
        v_sum = v[:-1] + v[1:]
        # rest-to-rest over one step (two stop signs on neighbouring grid points): accelerate,
        # then brake, peaking at v_p^2 = 2 ds a d / (a + d).
        v_peak = np.sqrt(2.0 * step * accel_mps2 * decel_mps2 / (accel_mps2 + decel_mps2))
        rest_to_rest = v_peak / accel_mps2 + v_peak / decel_mps2
        dt = np.where(v_sum > 0.0, 2.0 * step / np.where(v_sum > 0.0, v_sum, 1.0), rest_to_rest)
        return float(np.sum(dt))

    def summary(self) -> str:
        """A few lines describing the route in human units."""
        limits = ", ".join(f"{seg.start_m:.0f}-{seg.end_m:.0f} m: {mps_to_mph(seg.limit_mps):g} mph"
                           for seg in self.speed_limits)
        return "\n".join([
            f"{self.name} ({self.length_m / 1000:.2f} km)",
            f"  speed limits: {limits}",
            f"  stop signs:   {[x.position_m for x in self.stop_signs]}",
            f"  lights:       {[x.position_m for x in self.traffic_lights]}",
            f"  turns:        {[(x.position_m, mps_to_mph(x.max_speed_mps)) for x in self.turns]}",
            f"  grade points: {[(x.position_m, x.grade) for x in self.grade]}",
            f"  time at speed cap (no stops): {self.travel_time_at_cap_s():.0f} s",
            f"  quickest trip (1.5/2.0 m/s^2, stops, lights green): "
            f"{self.min_travel_time_s():.0f} s",
        ])


def _check_speed(where: str, v_mps: float) -> None:
    _check_finite(where, v_mps)
    if v_mps <= 0.0:
        _fail(where, f"must be > 0, got {mps_to_mph(v_mps)!r} mph")
    if v_mps > MAX_SPEED_MPS:
        _fail(where, f"{mps_to_mph(v_mps)!r} mph is implausible; must be in "
              f"(0, {mps_to_mph(MAX_SPEED_MPS):g}] mph (MAX_SPEED_MPS, {MAX_SPEED_MPS:g} m/s)")


@functools.lru_cache(maxsize=1)
def _load_default() -> Route:
    ref = resources.files("koopenv.route").joinpath("data", DEFAULT_ROUTE_FILE)
    with resources.as_file(ref) as path:
        return Route.from_json(path)
