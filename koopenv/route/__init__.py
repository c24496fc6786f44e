"""koopenv.route: a driving route as data (limits, stop signs, lights, turns, grade).

``Route.default()`` is the shipped synthetic 7.4 km Columbus-like commute; see
:mod:`koopenv.route.route` for the query conventions and :mod:`koopenv.route.schema` for the
JSON format.
"""

from koopenv.route.elements import (
    MPS_PER_MPH,
    GradePoint,
    SpeedLimit,
    StopSign,
    TrafficLight,
    Turn,
    mph_to_mps,
    mps_to_mph,
)
from koopenv.route.route import MAX_ABS_GRADE, TURN_ZONE_HALF_M, Route
from koopenv.route.signals import GREEN, RED, YELLOW

__all__ = [
    "GREEN",
    "MAX_ABS_GRADE",
    "MPS_PER_MPH",
    "RED",
    "TURN_ZONE_HALF_M",
    "YELLOW",
    "GradePoint",
    "Route",
    "SpeedLimit",
    "StopSign",
    "TrafficLight",
    "Turn",
    "mph_to_mps",
    "mps_to_mph",
]
