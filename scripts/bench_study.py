"""Benchmark: time to generate the 18-driver synthetic study (DP advisory timed separately).

    .venv/bin/python scripts/bench_study.py [--repeat 2]

Prints the DP solve time (uncached and from the cache) and the study generation time (all 18
drivers stepped together at 40 Hz, energy accounting included), best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import os
import time

from koopenv.advisory import solve_eco_driving
from koopenv.data import generate_study
from koopenv.route import Route


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--uncached-dp", action="store_true",
                        help="also time a DP solve that bypasses the cache")
    args = parser.parse_args()
    route = Route.default()
    if args.uncached_dp:
        t0 = time.perf_counter()
        solve_eco_driving(route, cache=False)
        print(f"DP advisory, uncached solve:   {time.perf_counter() - t0:7.2f} s")
    t0 = time.perf_counter()
    profile = solve_eco_driving(route)
    print(f"DP advisory, via the cache:    {time.perf_counter() - t0:7.2f} s "
          f"(recorded solve time {profile.meta.get('solve_time_s', float('nan')):.2f} s)")
    times = []
    for _ in range(max(args.repeat, 1)):
        t0 = time.perf_counter()
        study = generate_study(18, seed=0, route=route, profile=profile)
        times.append(time.perf_counter() - t0)
    steps = max(len(log) for log in study.values())
    print(f"18-driver study generation:    {min(times):7.2f} s best of {len(times)} "
          f"({', '.join(f'{t:.2f}' for t in times)}); {steps} batched 40 Hz steps, "
          f"{study.total_duration_s / 3600:.2f} h of driving; cpus={os.cpu_count()}")


if __name__ == "__main__":
    main()
