"""Benchmark the eco-driving DP on the default route and compare it with hand-made profiles.

Prints the grid, the cold solve time (no cache; median of ``--runs``), the peak traced memory
of one solve (tracemalloc, numpy buffers included) and the process's peak resident set size,
then the cost ``J`` of the DP profile against hand-made profiles priced with the same cost
(written to ``results/dp_vs_handmade.{md,csv}``), then a gamma sweep (trip time and
equivalent fuel for gamma = 0.9, 0.5, 0.1).

With ``--tile-km KM`` it instead solves the default route repeated end to end and cut to
``KM`` kilometres (a long-route memory check), once, and prints the grid, the solve time, the
policy storage and the process's peak resident set size (no tracemalloc: it would slow the
solve several-fold and its own bookkeeping would count). Run it in a fresh process so that
the peak RSS is that of this one solve.

Usage::

    .venv/bin/python scripts/bench_dp.py [--runs 3] [--no-sweep]
    .venv/bin/python scripts/bench_dp.py --tile-km 200
"""

from __future__ import annotations

import argparse
import csv
import resource
import statistics
import sys
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

from koopenv.advisory import (
    evaluate_profile_cost,
    kinematic_profile,
    profile_summary,
    solve_eco_driving,
)
from koopenv.route import GradePoint, Route, SpeedLimit
from koopenv.units import MPS_PER_MPH


def tiled_route(route: Route, length_m: float) -> Route:
    """``route`` repeated end to end and cut at ``length_m``.

    Copy ``c`` has every position shifted by ``c * route.length_m``; an element of a later copy
    that falls on the previous copy's last element of the same kind (a stop at both ends, a
    grade point at 0 and at the end) is dropped, because positions must increase strictly.
    Elements beyond ``length_m`` are dropped and the last speed-limit segment is cut there.

    :param route: the route to repeat
    :param length_m: length of the result [m]
    """
    copies = max(1, int(-(-length_m // route.length_m)))   # ceil
    out: dict[str, list] = {"speed_limits": [], "stop_signs": [], "traffic_lights": [],
                            "turns": [], "grade": []}
    for c in range(copies):
        off = c * route.length_m
        for seg in route.speed_limits:
            if seg.start_m + off < length_m:
                out["speed_limits"].append(SpeedLimit(seg.start_m + off,
                                                      min(seg.end_m + off, length_m),
                                                      seg.limit_mps))
        for key in ("stop_signs", "traffic_lights", "turns", "grade"):
            items = out[key]
            for x in getattr(route, key):
                pos = x.position_m + off
                if pos > length_m or (items and pos <= items[-1].position_m):
                    continue
                items.append(replace(x, position_m=pos))
    if not out["grade"]:
        out["grade"] = [GradePoint(0.0, 0.0)]
    return Route(f"{route.name} tiled to {length_m / 1000:g} km", length_m,
                 description=f"{route.name} repeated {copies} times, cut at {length_m:g} m",
                 **{k: tuple(v) for k, v in out.items()})


def time_solves(route, runs: int) -> tuple[list[float], object]:
    """Cold solves (cache off). Returns the wall times [s] and the last profile."""
    times, prof = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        prof = solve_eco_driving(route, cache=False)
        times.append(time.perf_counter() - t0)
    return times, prof


def peak_traced_mb(route) -> float:
    """Peak memory allocated during one cold solve [MB] (tracemalloc)."""
    tracemalloc.start()
    solve_eco_driving(route, cache=False)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6


def max_rss_mb() -> float:
    """Peak resident set size of this process so far [MB] (Linux reports KiB)."""
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kib / 1024.0 if sys.platform != "darwin" else kib / 1e6


def compare_hand_made(route, prof) -> list[dict[str, object]]:
    """DP profile and hand-made ones priced by :func:`evaluate_profile_cost` (gamma 0.5)."""
    hand = {
        "limit-following (a = +1.0/-1.5 m/s^2)": kinematic_profile(route, prof.s),
        "90 % of limit": kinematic_profile(route, prof.s, fraction=0.9),
        "constant 25 mph (capped)": kinematic_profile(route, prof.s, v_const_mps=25 * MPS_PER_MPH),
    }
    rows = [{"profile": "eco-driving DP", "J": prof.J, "trip_time_s": prof.t[-1],
             "eq_fuel_g": profile_summary(prof)["eq_fuel_g"], "final_soc": prof.soc[-1]}]
    for name, v in hand.items():
        c = evaluate_profile_cost(route, prof.s, v)
        rows.append({"profile": name, "J": c.J, "trip_time_s": c.trip_time_s,
                     "eq_fuel_g": c.eq_fuel_g, "final_soc": c.final_soc})
    return rows


def write_table(rows: list[dict[str, object]], stem: Path) -> None:
    """Write ``rows`` as Markdown and CSV next to ``stem``."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    with stem.with_suffix(".csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["| profile | J | trip time [s] | equiv. fuel [g] | final SoC [%] |",
             "| --- | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['profile']} | {r['J']:.2f} | {r['trip_time_s']:.1f} | {r['eq_fuel_g']:.1f} "
              f"| {100 * r['final_soc']:.2f} |" for r in rows]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")


def print_grid(route: Route, prof) -> None:
    """The route, its grid and the policy storage of the solve that gave ``prof``."""
    g = prof.meta["grid"]
    print(f"route: {route.name}, {route.length_m:.0f} m")
    print(f"grid: {g['n_steps']} distance steps of {g['ds_m']:g} m, {g['n_v']} speed nodes "
          f"(dE = {g['dE_m2ps2']:.4f} m^2/s^2, acceleration quantum "
          f"{g['a_quantum_mps2']:.3f} m/s^2, {len(g['shifts'])} shifts), {g['n_soc']} SoC "
          f"nodes [{g['soc_lo']:.3f}, {g['soc_hi']:.3f}], {g['n_grades']} distinct grades")
    print(f"policy storage: {g['policy_bytes'] / 1e6:.1f} MB, "
          f"{g['recomputed_steps']} of {g['n_steps']} steps recomputed")


def bench_tiled(tile_km: float) -> None:
    """Solve the default route tiled to ``tile_km`` once; print time and peak RSS."""
    route = tiled_route(Route.default(), tile_km * 1000.0)
    rss_before = max_rss_mb()
    t0 = time.perf_counter()
    prof = solve_eco_driving(route, cache=False)
    elapsed = time.perf_counter() - t0
    print_grid(route, prof)
    print(f"cold solve time: {elapsed:.1f} s")
    print(f"process peak RSS: {max_rss_mb():.0f} MB (before the solve: {rss_before:.0f} MB)")
    print(f"trip: {prof.t[-1]:.0f} s, J = {prof.J:.2f}, final SoC {100 * prof.soc[-1]:.2f} %")


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--no-sweep", action="store_true")
    parser.add_argument("--tile-km", type=float, default=None,
                        help="solve the default route tiled to this length [km] instead")
    parser.add_argument("--out", type=Path, default=Path("results/dp_vs_handmade"))
    args = parser.parse_args()
    if args.tile_km is not None:
        bench_tiled(args.tile_km)
        return
    route = Route.default()
    times, prof = time_solves(route, args.runs)
    print_grid(route, prof)
    print(f"cold solve time: median {statistics.median(times):.2f} s over {len(times)} runs "
          f"({', '.join(f'{t:.2f}' for t in times)})")
    print(f"peak traced memory of one solve: {peak_traced_mb(route):.0f} MB; "
          f"process peak RSS: {max_rss_mb():.0f} MB")
    rows = compare_hand_made(route, prof)
    write_table(rows, args.out)
    print("\nJ against hand-made profiles (gamma = 0.5, same cost and vehicle model):")
    print(args.out.with_suffix(".md").read_text(), end="")
    if not args.no_sweep:
        print("\ngamma sweep (trip time should fall, equivalent fuel rise as gamma falls):")
        for gamma in (0.9, 0.5, 0.1):
            s = profile_summary(solve_eco_driving(route, gamma=gamma, cache=False))
            print(f"  gamma {gamma:.1f}: trip {s['trip_time_s']:6.1f} s, equiv. fuel "
                  f"{s['eq_fuel_g']:6.1f} g, fuel {s['fuel_g']:6.1f} g, battery "
                  f"{s['battery_kwh']:.3f} kWh, MPGe {s['mpge']:5.1f}")


if __name__ == "__main__":
    main()
