"""Exact unit conversions shared by the route, the vehicle, the advisory and the reports.

Everything inside koopenv computes in SI; these factors turn the imperial figures of the
sources (speed limits, EPA road-load coefficients, mpg) into SI and back for reports.
"""

MPS_PER_MPH = 0.44704
"""Metres per second in one mile per hour [m/s per mph]; exact by definition
(1 mile = 1609.344 m, international yard and pound agreement, 1959; 1 h = 3600 s)."""

METRES_PER_MILE = 1609.344
"""Metres per international mile [m/mi] (exact)."""
