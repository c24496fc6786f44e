"""Solve the eco-driving DP on the default route and draw it like the paper's Fig. 3.

Panels: (1) advisory speed [mph] against distance [km] with the speed cap (limits and turn
caps), stop signs and traffic-light positions; (2) engine and traction-motor power [kW];
(3) battery SoC [%]. Prints the trip summary.

Usage::

    .venv/bin/python scripts/plot_dp.py [--gamma 0.5] [--out results/dp_profile.png] [--no-cache]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from koopenv.advisory import format_summary, profile_summary, solve_eco_driving
from koopenv.advisory.plot import plot_profile
from koopenv.route import Route


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--gamma", type=float, default=0.5)
    parser.add_argument("--out", type=Path, default=Path("results/dp_profile.png"))
    parser.add_argument("--no-cache", action="store_true", help="solve even if cached")
    args = parser.parse_args()
    route = Route.default()
    profile = solve_eco_driving(route, gamma=args.gamma, progress=True,
                                cache=not args.no_cache)
    out = plot_profile(profile, route, args.out)
    print(format_summary(profile_summary(profile)))
    print(f"figure: {out}")


if __name__ == "__main__":
    main()
