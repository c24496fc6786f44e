"""The human-authored JSON format of a route: key checking, unit conversion, writing.

Format (units in the key names; speeds in mph, everything else SI)::

    {"format_version": 1,                                  # optional, must be 1
     "name": "...",                                        # required
     "description": "...",                                 # optional, default ""
     "length_m": 7400,                                     # required
     "speed_limits": [{"start_m": 0, "end_m": 600, "limit_mph": 25}, ...],   # required
     "stop_signs": [{"position_m": 600}, ...],             # optional, default []
     "traffic_lights": [{"position_m": 1500, "cycle_s": 90, "green_s": 45,
                         "yellow_s": 4, "offset_s": 10}, ...],               # optional
     "turns": [{"position_m": 2400, "max_speed_mph": 10}, ...],             # optional
     "grade": [{"position_m": 0, "grade": 0.0}, ...]}      # optional, default [] = flat

Every object must carry exactly its keys: an unknown key is an error listing the valid ones,
a missing key is an error naming it. Numbers must be finite JSON numbers (not booleans or
strings). This module checks the *shape* of the document; what the numbers must satisfy
(tiling, ordering, lying on the route, plausible bounds, ...) is checked by ``Route`` itself,
so that a route built in Python gets the same checks. The bounds, with their reasons, are the
constants of :mod:`koopenv.route.route`: ``0 < length_m <= 1,000,000`` (``MAX_LENGTH_M``),
``0 < limit_mph, max_speed_mph <= 100`` (``MAX_SPEED_MPS``) and ``|grade| <= 0.3``
(``MAX_ABS_GRADE``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from koopenv.route.elements import (
    GradePoint,
    SpeedLimit,
    StopSign,
    TrafficLight,
    Turn,
    mph_to_mps,
    mps_to_mph,
)

FORMAT_VERSION = 1
"""Version of the route JSON format written by :func:`route_to_dict`."""

REQUIRED_TOP_KEYS = ("name", "length_m", "speed_limits")
"""Top-level keys every route file must have."""
OPTIONAL_TOP_KEYS = ("format_version", "description", "stop_signs", "traffic_lights", "turns",
                     "grade")
"""Top-level keys a route file may leave out (lists default to empty, description to "")."""

_ITEM_KEYS: dict[str, tuple[str, ...]] = {
    "speed_limits": ("start_m", "end_m", "limit_mph"),
    "stop_signs": ("position_m",),
    "traffic_lights": ("position_m", "cycle_s", "green_s", "yellow_s", "offset_s"),
    "turns": ("position_m", "max_speed_mph"),
    "grade": ("position_m", "grade"),
}
"""The exact keys of one entry of each list."""


def _check_keys(obj: Any, where: str, required: tuple[str, ...], optional: tuple[str, ...] = ()
                ) -> None:
    """Raise if ``obj`` is not a mapping with all ``required`` and no unknown keys."""
    if not isinstance(obj, Mapping):
        raise ValueError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    valid = required + optional
    unknown = [k for k in obj if k not in valid]
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                         f"valid keys: {', '.join(valid)}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise ValueError(f"{where}: missing required key(s) {', '.join(map(repr, missing))}")


def _number(obj: Mapping[str, Any], key: str, where: str) -> float:
    """Read ``obj[key]`` as a finite number, naming ``where.key`` if it is not one."""
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}.{key}: must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an int beyond float range (JSON '1' and 400 zeros)
        raise ValueError(f"{where}.{key}: must be finite, got an integer of "
                         f"{len(str(abs(value)))} digits") from None
    if not math.isfinite(number):
        raise ValueError(f"{where}.{key}: must be finite, got {value!r}")
    return number


def _parse_speed_limit(d: Mapping[str, Any], where: str) -> SpeedLimit:
    return SpeedLimit(_number(d, "start_m", where), _number(d, "end_m", where),
                      mph_to_mps(_number(d, "limit_mph", where)))


def _parse_stop_sign(d: Mapping[str, Any], where: str) -> StopSign:
    return StopSign(_number(d, "position_m", where))


def _parse_traffic_light(d: Mapping[str, Any], where: str) -> TrafficLight:
    return TrafficLight(*(_number(d, k, where) for k in _ITEM_KEYS["traffic_lights"]))


def _parse_turn(d: Mapping[str, Any], where: str) -> Turn:
    return Turn(_number(d, "position_m", where), mph_to_mps(_number(d, "max_speed_mph", where)))


def _parse_grade_point(d: Mapping[str, Any], where: str) -> GradePoint:
    return GradePoint(_number(d, "position_m", where), _number(d, "grade", where))


_PARSERS: dict[str, Callable[[Mapping[str, Any], str], Any]] = {
    "speed_limits": _parse_speed_limit,
    "stop_signs": _parse_stop_sign,
    "traffic_lights": _parse_traffic_light,
    "turns": _parse_turn,
    "grade": _parse_grade_point,
}


def _parse_list(d: Mapping[str, Any], key: str) -> tuple[Any, ...]:
    """Parse one of the element lists, each entry checked for exactly its keys."""
    items = d.get(key, [])
    if not isinstance(items, list):
        raise ValueError(f"{key}: expected a JSON list, got {type(items).__name__}")
    out = []
    for i, item in enumerate(items):
        where = f"{key}[{i}]"
        _check_keys(item, where, _ITEM_KEYS[key])
        out.append(_PARSERS[key](item, where))
    return tuple(out)


def _string(d: Mapping[str, Any], key: str, default: str | None = None) -> str:
    value = d.get(key, default)
    if not isinstance(value, str):
        raise ValueError(f"{key}: must be a string, got {value!r}")
    return value


def route_kwargs_from_dict(d: Mapping[str, Any]) -> dict[str, Any]:
    """Check a route document's shape and turn it into ``Route`` keyword arguments (SI).

    :param d: the parsed JSON document
    :return: keyword arguments for ``Route(...)``
    :raises ValueError: naming the key and the problem
    """
    _check_keys(d, "route", REQUIRED_TOP_KEYS, OPTIONAL_TOP_KEYS)
    version = d.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise ValueError(f"format_version: unsupported version {version!r}; "
                         f"this reader knows version {FORMAT_VERSION}")
    return {
        "name": _string(d, "name"),
        "description": _string(d, "description", ""),
        "length_m": _number(d, "length_m", "route"),
        **{key: _parse_list(d, key) for key in _ITEM_KEYS},
    }


def _json_number(x: float) -> int | float:
    """Integral floats are written as JSON integers, for files people read and edit."""
    return int(x) if x.is_integer() and abs(x) < 2**53 else x


def route_to_dict(route: Any) -> dict[str, Any]:
    """The human JSON document of a route (mph speeds, SI otherwise), ready for ``json.dump``.

    :param route: a ``Route``
    :return: a dict that :func:`route_kwargs_from_dict` turns back into the same route
    """
    n = _json_number
    return {
        "format_version": FORMAT_VERSION,
        "name": route.name,
        "description": route.description,
        "length_m": n(route.length_m),
        "speed_limits": [{"start_m": n(x.start_m), "end_m": n(x.end_m),
                          "limit_mph": n(mps_to_mph(x.limit_mps))} for x in route.speed_limits],
        "stop_signs": [{"position_m": n(x.position_m)} for x in route.stop_signs],
        "traffic_lights": [{"position_m": n(x.position_m), "cycle_s": n(x.cycle_s),
                            "green_s": n(x.green_s), "yellow_s": n(x.yellow_s),
                            "offset_s": n(x.offset_s)} for x in route.traffic_lights],
        "turns": [{"position_m": n(x.position_m), "max_speed_mph": n(mps_to_mph(x.max_speed_mps))}
                  for x in route.turns],
        "grade": [{"position_m": n(x.position_m), "grade": n(x.grade)} for x in route.grade],
    }
