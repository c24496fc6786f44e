"""The main job on the built-in defaults (what `make demo` runs).

Stages, each printing what it measured and writing its figure or table under ``results/``:

1. the eco-driving advisory: the paper's dynamic program on the default 7.4 km route
   (trip time, fuel, battery energy, MPGe, final SoC; ``results/dp_profile.png``);
2. the synthetic human-subject study: 18 people follow that advisory at 40 Hz
   (``scripts/generate_study.py``: ``results/study_*``);
3. the paper's results on that study: Koopman fits, open-loop tests on drivers 17 and 18,
   offline against online (RLS) on driver 18, computation time
   (``scripts/reproduce_paper.py``: ``results/paper/``).

Usage::

    .venv/bin/python scripts/demo.py [--out results]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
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


def run_script(name: str, *args: str) -> None:
    """Run one stage's own script (each stage stays a documented command of its own)."""
    print(f"\n== {name} {' '.join(args)}", flush=True)
    script = Path(__file__).resolve().parent / name
    subprocess.run([sys.executable, str(script), *args], check=True)


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results"),
                        help="folder for figures and tables (default: results)")
    args = parser.parse_args()
    route = Route.default()
    advisory_stage(route, args.out)
    run_script("generate_study.py")
    run_script("reproduce_paper.py", "--out", str(args.out / "paper"))


if __name__ == "__main__":
    main()
