"""Helpers shared by the advisory tests: compact hand-made routes."""

from __future__ import annotations

from koopenv.route import Route

MPH = 0.44704
"""m/s per mph."""


def make_route(length_m, limits, *, stops=(), turns=(), grade=(), lights=(), name="test"):
    """Route from compact tuples: limits (start, end, mph), stops (m), turns (m, mph),
    grade (m, grade), lights (m, cycle, green, yellow, offset)."""
    return Route.from_dict({
        "name": name,
        "length_m": length_m,
        "speed_limits": [{"start_m": a, "end_m": b, "limit_mph": v} for a, b, v in limits],
        "stop_signs": [{"position_m": p} for p in stops],
        "turns": [{"position_m": p, "max_speed_mph": v} for p, v in turns],
        "grade": [{"position_m": p, "grade": g} for p, g in grade],
        "traffic_lights": [{"position_m": p, "cycle_s": c, "green_s": g, "yellow_s": y,
                            "offset_s": o} for p, c, g, y, o in lights],
    })
