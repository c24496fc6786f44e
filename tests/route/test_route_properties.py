"""Route documents, valid or with one field broken: construction either gives a route whose
queries are finite and within the plausibility bounds, or raises a ValueError naming the field;
valid routes survive the JSON round trip unchanged."""

from __future__ import annotations

import copy
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from koopenv.route import MAX_ABS_GRADE, TURN_ZONE_HALF_M, Route
from koopenv.route.route import MAX_LENGTH_M, MAX_SPEED_MPS

MAX_MPH = 100.0
"""``MAX_SPEED_MPS`` in the document's unit (mph)."""

NOT_NUMBERS = ["12", None, True, [1.0], {"v": 1.0}]
"""Values of the wrong JSON type for a number field."""

LIST_KEYS = ("stop_signs", "traffic_lights", "turns", "grade")

KINDS = ("length", "limit", "limit_bounds", "limits_order", "no_limits", "top_missing",
         "top_type", "unknown_key", "element_off_route", "list_type", "version", "item_missing",
         "item_type", "item_number", "unsorted", "grade_value", "light_timing", "turn_cap")
"""The ways a document is broken (one per example)."""


# ------------------------------------------------------------------------- valid documents
def _number(x: float) -> int | float:
    """Integral values as JSON integers, as a person writes them."""
    return int(x) if float(x).is_integer() and abs(x) < 2**53 else x


@st.composite
def _positions(draw, length: float, max_size: int, min_size: int = 0) -> list[float]:
    """Strictly increasing positions in [0, length]."""
    fracs = draw(st.lists(st.floats(0.0, 1.0), min_size=min_size, max_size=max_size,
                          unique=True))
    out = {f * length for f in fracs}
    k = 0
    while len(out) < min_size:  # products of distinct fractions may coincide
        k += 1
        out.add(length * k / (min_size + k))
    return sorted(out)


@st.composite
def route_docs(draw, at_least: tuple[str, ...] = ()) -> dict:
    """A valid route document (mph speeds, SI otherwise) with a few of every element; the
    lists named in ``at_least`` get at least two entries."""

    def need(key: str) -> int:
        return 2 if key in at_least else 0

    length = draw(st.one_of(st.integers(1, 20_000).map(float),
                            st.floats(0.5, 20_000.0),
                            st.sampled_from([MAX_LENGTH_M, 123_456.789])))
    cuts = draw(_positions(length, 4, need("speed_limits")))
    bounds = [0.0] + [c for c in cuts if 0.0 < c < length] + [length]
    mph = st.one_of(st.integers(1, 100).map(float), st.floats(0.5, MAX_MPH))
    limits = [{"start_m": _number(a), "end_m": _number(b), "limit_mph": _number(draw(mph))}
              for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    doc = {"name": draw(st.text(min_size=1, max_size=12)), "length_m": _number(length),
           "speed_limits": limits}
    if draw(st.booleans()):
        doc["description"] = draw(st.text(max_size=20))
    if draw(st.booleans()):
        doc["format_version"] = 1
    doc["stop_signs"] = [{"position_m": _number(p)}
                         for p in draw(_positions(length, 3, need("stop_signs")))]
    lights = []
    for p in draw(_positions(length, 3, need("traffic_lights"))):
        cycle = draw(st.floats(10.0, 200.0))
        yellow = draw(st.floats(0.0, 0.2)) * cycle
        green = draw(st.floats(0.05, 0.75)) * cycle
        lights.append({"position_m": _number(p), "cycle_s": cycle, "green_s": green,
                       "yellow_s": yellow, "offset_s": draw(st.floats(-1e3, 1e3))})
    doc["traffic_lights"] = lights
    doc["turns"] = [{"position_m": _number(p), "max_speed_mph": _number(draw(mph))}
                    for p in draw(_positions(length, 3, need("turns")))]
    doc["grade"] = [{"position_m": _number(p),
                     "grade": draw(st.floats(-MAX_ABS_GRADE, MAX_ABS_GRADE))}
                    for p in draw(_positions(length, 4, need("grade")))]
    for key in LIST_KEYS:  # optional keys may be left out
        if not doc[key] and draw(st.booleans()):
            del doc[key]
    return doc


# ------------------------------------------------------------------------ broken documents
def _bad_numbers(low: float | None = None, high: float | None = None):
    """Numbers outside ``[low, high]`` (NaN and infinities always), and non-numbers."""
    options = [st.sampled_from([math.nan, math.inf, -math.inf]), st.sampled_from(NOT_NUMBERS)]
    if low is not None:
        options.append(st.floats(max_value=low, exclude_max=True, allow_nan=False,
                                 allow_infinity=False))
    if high is not None:
        options.append(st.floats(min_value=high, exclude_min=True, allow_nan=False,
                                 allow_infinity=False))
    return st.one_of(*options)


@st.composite
def broken_docs(draw) -> tuple[dict, str]:
    """A valid document with one field broken, and the field the error must name."""
    kind = draw(st.sampled_from(KINDS))
    event(kind)
    needs = {"grade_value": ("grade",), "light_timing": ("traffic_lights",),
             "turn_cap": ("turns",)}.get(kind, ())
    if kind in ("item_missing", "item_type", "item_number", "unsorted"):
        needs = (draw(st.sampled_from(LIST_KEYS)),)
    doc = draw(route_docs(at_least=needs))
    length = float(doc["length_m"])
    limits = doc["speed_limits"]
    present = list(needs)

    if kind == "length":
        doc["length_m"] = draw(st.one_of(_bad_numbers(low=0.0, high=MAX_LENGTH_M),
                                         st.just(0), st.just(-0.0)))
        return doc, "length_m"
    if kind == "limit":
        i = draw(st.integers(0, len(limits) - 1))
        limits[i]["limit_mph"] = draw(st.one_of(_bad_numbers(low=0.0, high=MAX_MPH),
                                                st.sampled_from([0, 130, 1000, 1e308]),
                                                st.floats(1e-3, 1e3).map(lambda x: -x)))
        return doc, f"speed_limits[{i}].limit_mph"
    if kind == "limit_bounds":
        # one segment boundary moved: a gap, an overlap, a start before 0 or an end off length
        i = draw(st.integers(0, len(limits) - 1))
        field = draw(st.sampled_from(["start_m", "end_m"]))
        value = float(limits[i][field])
        shift = draw(st.one_of(st.floats(1e-3, 1e4), st.floats(1e-3, 1e4).map(lambda x: -x)))
        if value + shift == value:
            shift = math.copysign(max(1.0, abs(value)), shift)
        limits[i][field] = draw(st.one_of(st.just(value + shift), _bad_numbers()))
        return doc, "speed_limits["
    if kind == "limits_order":
        if len(limits) >= 2:
            doc["speed_limits"] = limits[::-1]
        else:  # one segment: split it into two that overlap
            doc["speed_limits"] = [dict(limits[0]), dict(limits[0])]
        return doc, "speed_limits["
    if kind == "no_limits":
        doc["speed_limits"] = []
        return doc, "speed_limits"
    if kind == "top_missing":
        key = draw(st.sampled_from(["name", "length_m", "speed_limits"]))
        del doc[key]
        return doc, repr(key)
    if kind == "top_type":
        key = draw(st.sampled_from(["name", "description"]))
        doc[key] = draw(st.sampled_from([None, 3, 1.5, ["x"], b"x"] + ([""] if key == "name"
                                                                        else [])))
        return doc, key
    if kind == "unknown_key":
        key = draw(st.sampled_from(["colour", "length_km", "limit_mps", "speed_limit"]))
        doc[key] = 1
        return doc, repr(key)
    if kind == "element_off_route":
        key = draw(st.sampled_from(LIST_KEYS))
        items = doc.setdefault(key, [])
        item = {"stop_signs": {"position_m": 0.0},
                "traffic_lights": {"position_m": 0.0, "cycle_s": 60, "green_s": 30,
                                   "yellow_s": 4, "offset_s": 0},
                "turns": {"position_m": 0.0, "max_speed_mph": 10},
                "grade": {"position_m": 0.0, "grade": 0.0}}[key]
        beyond = draw(st.one_of(st.floats(length, 1e300, exclude_min=True),
                                st.floats(1e-6, 1e6).map(lambda x: -x)))
        if beyond == length:
            beyond = length + 1.0
        where = draw(st.integers(0, len(items)))
        item["position_m"] = draw(st.one_of(st.just(beyond), _bad_numbers()))
        items.insert(where, item)
        return doc, f"{key}["
    if kind == "list_type":
        key = draw(st.sampled_from(("speed_limits",) + LIST_KEYS))
        doc[key] = draw(st.sampled_from([None, "x", 3, {"position_m": 1.0}]))
        return doc, key
    if kind == "version":
        doc["format_version"] = draw(st.sampled_from([0, 2, "1", None, True, [1]]))
        return doc, "format_version"
    if kind in ("item_missing", "item_type", "item_number"):
        key = draw(st.sampled_from(present))
        i = draw(st.integers(0, len(doc[key]) - 1))
        field = draw(st.sampled_from(sorted(doc[key][i])))
        if kind == "item_missing":
            del doc[key][i][field]
            return doc, f"{key}[{i}]"
        if kind == "item_type":
            doc[key][i] = draw(st.sampled_from([None, 3.0, "x", [1.0, 2.0]]))
            return doc, f"{key}[{i}]"
        doc[key][i][field] = draw(_bad_numbers())
        return doc, f"{key}[{i}].{field}"
    if kind == "unsorted":
        key = present[0]
        items = doc[key]
        i = draw(st.integers(0, len(items) - 2))
        if draw(st.booleans()):
            items[i], items[i + 1] = items[i + 1], items[i]  # out of order
        else:
            items[i + 1]["position_m"] = items[i]["position_m"]  # duplicate
        return doc, f"{key}[{i + 1}].position_m"
    if kind == "grade_value":
        i = draw(st.integers(0, len(doc["grade"]) - 1))
        doc["grade"][i]["grade"] = draw(st.one_of(
            _bad_numbers(low=-MAX_ABS_GRADE, high=MAX_ABS_GRADE),
            st.sampled_from([0.31, -0.31, 5.0, -12.0])))
        return doc, f"grade[{i}].grade"
    if kind == "light_timing":
        i = draw(st.integers(0, len(doc["traffic_lights"]) - 1))
        light = doc["traffic_lights"][i]
        how = draw(st.sampled_from(["cycle", "green", "yellow", "too_long"]))
        if how == "cycle":
            light["cycle_s"] = draw(st.one_of(st.just(0), st.floats(1e-3, 1e3).map(lambda x: -x)))
        elif how == "green":
            light["green_s"] = draw(st.one_of(st.just(0), st.floats(1e-3, 1e3).map(lambda x: -x)))
        elif how == "yellow":
            light["yellow_s"] = -draw(st.floats(1e-3, 1e3))
        else:
            light["green_s"] = light["cycle_s"] - light["yellow_s"] + draw(st.floats(1e-3, 1e3))
        return doc, f"traffic_lights[{i}]"
    # turn_cap
    i = draw(st.integers(0, len(doc["turns"]) - 1))
    doc["turns"][i]["max_speed_mph"] = draw(st.one_of(
        _bad_numbers(low=0.0, high=MAX_MPH), st.sampled_from([0, 101, 1e308])))
    return doc, f"turns[{i}].max_speed_mph"


# ------------------------------------------------------------------------------ properties
def _check_queries(route: Route, s: np.ndarray) -> None:
    """Queries at positions in [0, length] are finite and inside the route's bounds."""
    limit = np.asarray(route.speed_limit_at(s))
    cap = np.asarray(route.speed_cap_at(s))
    grade = np.asarray(route.grade_at(s))
    assert limit.shape == cap.shape == grade.shape == s.shape
    assert np.all(np.isfinite(limit)) and np.all(np.isfinite(cap)) and np.all(np.isfinite(grade))
    assert np.all(limit > 0.0) and np.all(limit <= MAX_SPEED_MPS)
    assert np.all(cap > 0.0) and np.all(cap <= limit)
    assert np.all(np.abs(grade) <= MAX_ABS_GRADE)
    for x, lim, c in zip(s, limit, cap, strict=True):
        seg = next((g for g in route.speed_limits if g.start_m <= x < g.end_m),
                   route.speed_limits[-1])
        assert lim == seg.limit_mps  # half-open segments, the last one holds at length_m
        caps = [t.max_speed_mps for t in route.turns if abs(x - t.position_m) <= TURN_ZONE_HALF_M]
        assert c == min([lim, *caps])
    for x in s[:3]:  # scalar queries give 0-d answers equal to the vectorised ones
        assert np.ndim(route.speed_cap_at(float(x))) == 0
        assert route.grade_at(float(x)) == route.grade_at(np.array([x]))[0]


_positions_on = st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20)


@settings(max_examples=150, deadline=None)
@given(route_docs(), _positions_on)
def test_a_valid_document_gives_a_route_with_finite_bounded_queries(doc, fracs):
    """Every valid document builds, and its queries on [0, length] are finite and bounded."""
    route = Route.from_dict(doc)
    assert route.length_m == float(doc["length_m"]) and route.name == doc["name"]
    s = np.array([f * route.length_m for f in fracs] + [0.0, route.length_m])
    _check_queries(route, s)


@settings(max_examples=300, deadline=None)
@given(broken_docs(), _positions_on)
def test_a_broken_field_is_a_value_error_naming_it(case, fracs):
    """A document with one field broken raises ValueError naming the field; construction is
    pure, so building a valid route afterwards still works."""
    doc, field = case
    before = copy.deepcopy(doc)
    try:
        route = Route.from_dict(doc)
    except ValueError as e:
        assert field in str(e), f"{field!r} not named in: {e}"
    else:
        # a broken document must not pass; if it does, it must at least be a sane route
        _check_queries(route, np.array([f * route.length_m for f in fracs]))
        pytest.fail(f"broken document accepted (expected an error naming {field!r}): {doc}")
    assert _same(doc, before)  # the caller's document is left as it was
    Route.from_dict({"name": "ok", "length_m": 10,
                     "speed_limits": [{"start_m": 0, "end_m": 10, "limit_mph": 25}]})


def _same(a, b) -> bool:
    """Deep equality that treats NaN as equal to itself."""
    return json.dumps(a, default=repr, sort_keys=True) == json.dumps(b, default=repr,
                                                                     sort_keys=True)


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(route_docs())
def test_json_round_trip_keeps_the_route_and_its_fingerprint(doc):
    """``to_dict``/``from_dict`` and ``to_json``/``from_json`` give back an equal route with
    an equal fingerprint, and writing it again gives the same file."""
    route = Route.from_dict(doc)
    back = Route.from_dict(json.loads(json.dumps(route.to_dict(), allow_nan=False)))
    assert back == route and back.fingerprint() == route.fingerprint()
    with tempfile.TemporaryDirectory() as tmp:
        path = route.to_json(Path(tmp) / "r.json")
        again = Route.from_json(path)
        assert again == route and again.fingerprint() == route.fingerprint()
        assert again.to_json(Path(tmp) / "r2.json").read_text() == path.read_text()


@pytest.mark.parametrize("field", ["length_m", "limit_mph"])
def test_an_integer_beyond_float_range_is_a_value_error_naming_the_field(tmp_path, field):
    """A number too large for a float, as json.load reads it, is refused like any other."""
    doc = {"name": "r", "length_m": 100,
           "speed_limits": [{"start_m": 0, "end_m": 100, "limit_mph": 25}]}
    text = json.dumps(doc).replace(f'"{field}": {100 if field == "length_m" else 25}',
                                   f'"{field}": 1{"0" * 400}')
    path = tmp_path / "huge.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=field):
        Route.from_json(path)
