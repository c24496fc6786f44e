"""Route JSON: exact round-trips, atomic writing, and a clear error for every bad input."""

import json
import math

import pytest

from koopenv.route import (
    MPS_PER_MPH,
    GradePoint,
    Route,
    SpeedLimit,
    StopSign,
    TrafficLight,
    Turn,
    mph_to_mps,
    mps_to_mph,
)


def test_json_round_trip_is_exact(hand_route, tmp_path):
    path = hand_route.to_json(tmp_path / "r.json")
    back = Route.from_json(path)
    assert back == hand_route
    assert hash(back) == hash(hand_route)
    assert back.fingerprint() == hand_route.fingerprint()
    # a second round-trip writes the identical file
    assert Route.from_json(back.to_json(tmp_path / "r2.json")) == back
    assert (tmp_path / "r.json").read_text() == (tmp_path / "r2.json").read_text()


def test_written_file_keeps_human_units(hand_route, tmp_path):
    doc = json.loads(hand_route.to_json(tmp_path / "r.json").read_text())
    assert doc["speed_limits"][1] == {"start_m": 300, "end_m": 700, "limit_mph": 45}
    assert doc["turns"][0] == {"position_m": 300, "max_speed_mph": 10}
    assert doc["traffic_lights"][0]["yellow_s"] == 5


def test_limits_are_held_in_si(hand_route):
    assert hand_route.speed_limits[0].limit_mps == 25 * 0.44704
    assert hand_route.turns[2].max_speed_mps == 12 * 0.44704


@pytest.mark.parametrize("v_mps", [10.0, 13.4, 1 / 3, 27.77777777777778, 0.1 + 0.2, 33.3333])
def test_si_built_route_round_trips_exactly(tmp_path, v_mps):
    """Speeds not born in mph are snapped (a few ulp at most) so the file round-trips."""
    r = Route("si", 100.0, (SpeedLimit(0, 100, v_mps),), turns=(Turn(50, v_mps / 2),))
    assert math.isclose(r.speed_limits[0].limit_mps, v_mps, rel_tol=1e-15)
    assert Route.from_json(r.to_json(tmp_path / "si.json")) == r


def test_mph_conversion_inverts_exactly():
    for mph in [0.5, 10, 12.5, 25, 35, 45, 65, 0.1, 1e-3, 123.456]:
        assert mps_to_mph(mph_to_mps(mph)) == mph
    assert MPS_PER_MPH == 1609.344 / 3600


def test_to_json_is_atomic_and_leaves_no_temp_on_failure(hand_route, tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    path.write_text("old contents")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr("koopenv.route.route.os.replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        hand_route.to_json(path)
    assert path.read_text() == "old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_optional_keys_default_to_empty():
    r = Route.from_dict({"name": "bare", "length_m": 50,
                         "speed_limits": [{"start_m": 0, "end_m": 50, "limit_mph": 25}]})
    assert r.stop_signs == r.traffic_lights == r.turns == r.grade == ()
    assert r.description == ""
    assert r.grade_at(20.0) == 0.0


def test_route_is_hashable_and_fingerprint_tracks_content(hand_route, hand_doc):
    hand_doc["turns"][0]["max_speed_mph"] = 11
    other = Route.from_dict(hand_doc)
    assert {hand_route: 1}[Route.from_dict(hand_route.to_dict())] == 1
    assert other != hand_route
    assert other.fingerprint() != hand_route.fingerprint()
    assert len(hand_route.fingerprint()) == 64


def test_python_construction_is_validated_too():
    with pytest.raises(ValueError, match=r"stop_signs\[0\]\.position_m.*beyond the end"):
        Route("x", 100, (SpeedLimit(0, 100, 10.0),), stop_signs=(StopSign(150),))
    with pytest.raises(ValueError, match=r"grade\[0\]: expected a GradePoint"):
        Route("x", 100, (SpeedLimit(0, 100, 10.0),), grade=(StopSign(10),))
    light = TrafficLight(50, 60, 30, 5, 0)
    assert Route("x", 100, [SpeedLimit(0, 100, 10.0)], traffic_lights=[light],
                 grade=[GradePoint(0, 0.0)]).traffic_lights == (light,)


def _set(doc, path, value):
    """Set ``doc[path[0]][path[1]]... = value``; value ``...`` deletes the key."""
    *head, last = path
    for key in head:
        doc = doc[key]
    if value is ...:
        del doc[last]
    else:
        doc[last] = value


BAD_CASES = [
    # (id, path into the document, new value, regex the error must match)
    ("unknown top key", ("colour",), "red", r"unknown key\(s\) 'colour'; valid keys: name"),
    ("unknown item key", ("stop_signs", 0, "kind"), "4-way",
     r"stop_signs\[0\]: unknown key\(s\) 'kind'; valid keys: position_m"),
    ("mph given as m/s key", ("speed_limits", 0, "limit_mps"), 11.0,
     r"speed_limits\[0\]: unknown key\(s\) 'limit_mps'; valid keys: start_m, end_m, limit_mph"),
    ("missing top key", ("length_m",), ..., r"missing required key\(s\) 'length_m'"),
    ("missing name", ("name",), ..., r"missing required key\(s\) 'name'"),
    ("missing item key", ("traffic_lights", 1, "yellow_s"), ...,
     r"traffic_lights\[1\]: missing required key\(s\) 'yellow_s'"),
    ("string number", ("length_m",), "1000", r"length_m: must be a number"),
    ("bool number", ("turns", 0, "max_speed_mph"), True,
     r"turns\[0\]\.max_speed_mph: must be a number"),
    ("nan", ("traffic_lights", 0, "offset_s"), float("nan"),
     r"traffic_lights\[0\]\.offset_s: must be finite"),
    ("inf", ("grade", 1, "grade"), float("inf"), r"grade\[1\]\.grade: must be finite"),
    ("list not list", ("stop_signs",), {"position_m": 3}, r"stop_signs: expected a JSON list"),
    ("item not object", ("stop_signs", 0), 200, r"stop_signs\[0\]: expected a JSON object"),
    ("bad version", ("format_version",), 2, r"format_version: unsupported version 2"),
    ("empty name", ("name",), "", r"name: must be a non-empty string"),
    ("zero length", ("length_m",), 0, r"length_m: must be > 0"),
    ("overlap", ("speed_limits", 1, "start_m"), 250,
     r"speed_limits\[1\]\.start_m: 250\.0 overlaps speed_limits\[0\]"),
    ("gap", ("speed_limits", 2, "start_m"), 750,
     r"speed_limits\[2\]\.start_m: 750\.0 leaves a gap after speed_limits\[1\]"),
    ("first segment late", ("speed_limits", 0, "start_m"), 10,
     r"speed_limits\[0\]\.start_m: 10\.0 leaves \[0, start\) uncovered"),
    ("first segment early", ("speed_limits", 0, "start_m"), -10,
     r"speed_limits\[0\]\.start_m: -10\.0 starts before 0"),
    ("short of the end", ("speed_limits", 2, "end_m"), 990,
     r"speed_limits\[2\]\.end_m: 990\.0 m does not reach length_m=1000\.0"),
    ("past the end", ("speed_limits", 2, "end_m"), 1010,
     r"speed_limits\[2\]\.end_m: 1010\.0 m runs past length_m=1000\.0"),
    ("empty segment", ("speed_limits", 1, "end_m"), 300,
     r"speed_limits\[1\]\.end_m: 300\.0 must be > start_m=300\.0"),
    ("negative limit", ("speed_limits", 1, "limit_mph"), -45,
     r"speed_limits\[1\]\.limit_mph: must be > 0, got -45\.0 mph"),
    ("zero limit", ("speed_limits", 0, "limit_mph"), 0,
     r"speed_limits\[0\]\.limit_mph: must be > 0"),
    ("zero turn cap", ("turns", 1, "max_speed_mph"), 0, r"turns\[1\]\.max_speed_mph: must be > 0"),
    ("stop beyond end", ("stop_signs", 1, "position_m"), 1000.5,
     r"stop_signs\[1\]\.position_m: 1000\.5 m lies beyond the end"),
    ("stop negative", ("stop_signs", 0, "position_m"), -1,
     r"stop_signs\[0\]\.position_m: is negative"),
    ("light beyond end", ("traffic_lights", 1, "position_m"), 2000,
     r"traffic_lights\[1\]\.position_m: 2000\.0 m lies beyond the end"),
    ("turn beyond end", ("turns", 2, "position_m"), 1001,
     r"turns\[2\]\.position_m: 1001\.0 m lies beyond the end"),
    ("turn negative", ("turns", 0, "position_m"), -5, r"turns\[0\]\.position_m: is negative"),
    ("grade beyond end", ("grade", 2, "position_m"), 1200,
     r"grade\[2\]\.position_m: 1200\.0 m lies beyond the end"),
    ("green+yellow>cycle", ("traffic_lights", 0, "green_s"), 56,
     r"traffic_lights\[0\]: green_s \+ yellow_s = 61\.0 s exceeds cycle_s = 60\.0 s"),
    ("zero cycle", ("traffic_lights", 0, "cycle_s"), 0,
     r"traffic_lights\[0\]\.cycle_s: must be > 0"),
    ("zero green", ("traffic_lights", 1, "green_s"), 0,
     r"traffic_lights\[1\]\.green_s: must be > 0"),
    ("negative yellow", ("traffic_lights", 1, "yellow_s"), -1,
     r"traffic_lights\[1\]\.yellow_s: must be >= 0"),
    ("duplicate stop", ("stop_signs", 1, "position_m"), 200,
     r"stop_signs\[1\]\.position_m: duplicate position 200\.0"),
    ("duplicate light", ("traffic_lights", 1, "position_m"), 500,
     r"traffic_lights\[1\]\.position_m: duplicate position"),
    ("turns out of order", ("turns", 1, "position_m"), 100,
     r"turns\[1\]\.position_m: 100\.0 m is not increasing"),
    ("grade not increasing", ("grade", 2, "position_m"), 150,
     r"grade\[2\]\.position_m: 150\.0 m is not increasing"),
    ("duplicate grade point", ("grade", 1, "position_m"), 100,
     r"grade\[1\]\.position_m: duplicate position"),
    ("absurd grade", ("grade", 1, "grade"), 2.0, r"grade\[1\]\.grade: 2\.0 is absurd"),
    ("absurd downhill", ("grade", 0, "grade"), -0.31, r"grade\[0\]\.grade: -0\.31 is absurd"),
    ("1000 mph limit", ("speed_limits", 1, "limit_mph"), 1000,
     r"speed_limits\[1\]\.limit_mph: 1000\.0 mph is implausible; must be in \(0, 100\] mph"),
    ("km/h as mph", ("speed_limits", 2, "limit_mph"), 130,
     r"speed_limits\[2\]\.limit_mph: 130\.0 mph is implausible"),
    ("1000 mph turn", ("turns", 0, "max_speed_mph"), 1000,
     r"turns\[0\]\.max_speed_mph: 1000\.0 mph is implausible; must be in \(0, 100\] mph"),
    ("absurd length", ("length_m",), 1e308,
     r"length_m: 1e\+308 m is implausible; must be in \(0, 1000000\] m"),
    ("length just past the bound", ("length_m",), 1_000_001,
     r"length_m: 1000001\.0 m is implausible; must be in \(0, 1000000\] m \(MAX_LENGTH_M"),
]


@pytest.mark.parametrize(("path", "value", "pattern"), [c[1:] for c in BAD_CASES],
                         ids=[c[0] for c in BAD_CASES])
def test_bad_input_names_field_and_problem(hand_doc, path, value, pattern):
    _set(hand_doc, path, value)
    with pytest.raises(ValueError, match=pattern):
        Route.from_dict(hand_doc)


def test_no_speed_limits_is_an_error(hand_doc):
    hand_doc["speed_limits"] = []
    with pytest.raises(ValueError, match=r"speed_limits: must have at least one segment"):
        Route.from_dict(hand_doc)


def test_boundary_values_are_accepted(hand_doc):
    """Limits of the checks: things at 0 and at length_m, green + yellow == cycle, |grade| 0.3."""
    hand_doc["traffic_lights"][0].update(green_s=55, yellow_s=5)
    hand_doc["turns"][0]["position_m"] = 0
    hand_doc["grade"][1]["grade"] = 0.3
    hand_doc["traffic_lights"][1]["position_m"] = 1000
    r = Route.from_dict(hand_doc)
    assert r.traffic_lights[0].red_s == 0.0


def test_plausibility_bounds_are_inclusive_and_apply_to_python_routes(hand_doc):
    from koopenv.route.route import MAX_LENGTH_M, MAX_SPEED_MPS

    assert MAX_SPEED_MPS == mph_to_mps(100.0) and MAX_LENGTH_M == 1.0e6
    hand_doc["length_m"] = hand_doc["speed_limits"][2]["end_m"] = MAX_LENGTH_M
    hand_doc["speed_limits"][2]["limit_mph"] = 100
    hand_doc["turns"][2]["max_speed_mph"] = 100
    r = Route.from_dict(hand_doc)
    assert r.length_m == MAX_LENGTH_M and r.speed_limits[2].limit_mps == MAX_SPEED_MPS
    # a route built in SI gets the same checks (50 m/s = 112 mph)
    with pytest.raises(ValueError, match=r"speed_limits\[0\]\.limit_mph: 111\.8.* mph is "
                                         r"implausible"):
        Route("x", 100, (SpeedLimit(0, 100, 50.0),))
    with pytest.raises(ValueError, match=r"length_m: .* m is implausible"):
        Route("x", 2e6, (SpeedLimit(0, 2e6, 10.0),))


def test_file_errors_name_the_file(tmp_path, hand_doc):
    bad = tmp_path / "bad.json"
    hand_doc["stop_signs"][0]["position_m"] = -3
    bad.write_text(json.dumps(hand_doc))
    with pytest.raises(ValueError, match=r"bad\.json: Route stop_signs\[0\]\.position_m"):
        Route.from_json(bad)
    broken = tmp_path / "broken.json"
    broken.write_text('{"name": "x",')
    with pytest.raises(ValueError, match=r"broken\.json: "):
        Route.from_json(broken)


def test_route_survives_pickling_for_subprocess_envs(hand_route):
    """Vector envs ship their constructor arguments to workers by pickling."""
    import pickle

    hand_route.next_stop_sign(0.0)  # populate the cached query arrays first
    back = pickle.loads(pickle.dumps(hand_route))
    assert back == hand_route and back.next_stop_sign(0.0) == 200.0
