"""A small hand-made route whose query answers are computed by hand in the tests."""

import copy

import pytest

HAND_DOC = {
    "name": "hand-made test route",
    "length_m": 1000,
    "speed_limits": [
        {"start_m": 0, "end_m": 300, "limit_mph": 25},
        {"start_m": 300, "end_m": 700, "limit_mph": 45},
        {"start_m": 700, "end_m": 1000, "limit_mph": 35},
    ],
    "stop_signs": [{"position_m": 200}, {"position_m": 1000}],
    "traffic_lights": [
        {"position_m": 500, "cycle_s": 60, "green_s": 30, "yellow_s": 5, "offset_s": 10},
        {"position_m": 800, "cycle_s": 90, "green_s": 40, "yellow_s": 4, "offset_s": -20},
    ],
    "turns": [
        {"position_m": 300, "max_speed_mph": 10},
        {"position_m": 305, "max_speed_mph": 15},
        {"position_m": 995, "max_speed_mph": 12},
    ],
    "grade": [
        {"position_m": 100, "grade": 0.0},
        {"position_m": 200, "grade": 0.02},
        {"position_m": 400, "grade": -0.01},
    ],
}


@pytest.fixture
def hand_doc():
    """A fresh deep copy of the hand route's JSON document (tests may mutate it)."""
    return copy.deepcopy(HAND_DOC)


@pytest.fixture
def hand_route(hand_doc):
    from koopenv.route import Route

    return Route.from_dict(hand_doc)
