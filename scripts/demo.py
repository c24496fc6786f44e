"""The main job on the built-in defaults (what `make demo` runs).

Stages, each printing what it measured and writing its figure or table under ``results/``:

1. the eco-driving advisory: the paper's dynamic program on the default 7.4 km route
   (trip time, fuel, battery energy, MPGe, final SoC; ``results/dp_profile.png``).

Usage::

    .venv/bin/python scripts/demo.py [--out results]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from koopenv.advisory import format_summary, profile_summary, solve_eco_driving
from koopenv.advisory.plot import plot_profile
from koopenv.route import Route


def advisory_stage(route: Route, out: Path) -> None:
    """Solve (or load from the cache) the DP advisory, print its summary, draw it."""
    t0 = time.perf_counter()
    profile = solve_eco_driving(route, progress=True)
    elapsed = time.perf_counter() - t0
    print(f"\n== eco-driving advisory on '{route.name}' ({elapsed:.1f} s)")
    print(format_summary(profile_summary(profile)))
    print(f"figure: {plot_profile(profile, route, out / 'dp_profile.png')}")


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results"),
                        help="folder for figures and tables (default: results)")
    args = parser.parse_args()
    route = Route.default()
    advisory_stage(route, args.out)


if __name__ == "__main__":
    main()
