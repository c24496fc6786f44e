"""Print a summary of a route and draw it: speed limits and caps, stops, lights, grade.

Usage::

    python scripts/show_route.py [route.json] [--out results/route_default.png]

Without a file the shipped default route is shown. The figure has three panels along
distance: posted limit and speed cap (turns) with stop signs and lights marked; grade; and a
time-space diagram of the fixed-time signals over the first ten minutes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from koopenv.route import MPS_PER_MPH, Route  # noqa: E402

PHASE_COLOURS = ("tab:green", "gold", "tab:red")
"""Bar colours for green, yellow and red in the signal panel."""


def _draw_speeds(ax: plt.Axes, route: Route, s: np.ndarray) -> None:
    ax.plot(s, np.asarray(route.speed_limit_at(s)) / MPS_PER_MPH, label="speed limit", lw=2)
    ax.plot(s, np.asarray(route.speed_cap_at(s)) / MPS_PER_MPH, label="cap (turns)", lw=1)
    stops = [x.position_m for x in route.stop_signs]
    ax.plot(stops, np.zeros(len(stops)), "rs", ms=8, label="stop sign")
    for i, light in enumerate(route.traffic_lights):
        ax.axvline(light.position_m, color="0.6", ls="--", lw=0.8)
        ax.text(light.position_m, 47, f"L{i}", ha="center", fontsize=8)
    ax.set_ylabel("speed [mph]")
    ax.set_ylim(-2, 50)
    ax.legend(loc="lower center", ncol=3, fontsize=8)


def _draw_grade(ax: plt.Axes, route: Route, s: np.ndarray) -> None:
    ax.plot(s, 100.0 * np.asarray(route.grade_at(s)), color="tab:brown")
    ax.set_ylabel("grade [%]")


def _draw_signals(ax: plt.Axes, route: Route, t_end_s: float = 600.0) -> None:
    t = np.arange(0.0, t_end_s, 0.5)
    for i, light in enumerate(route.traffic_lights):
        phase, _ = route.light_phase(i, t)
        ax.scatter(np.full(t.size, light.position_m), t, c=np.array(PHASE_COLOURS)[phase],
                   s=4, marker="s", linewidths=0)
    ax.set_ylabel("time [s]")
    ax.set_xlabel("distance along route [m]")


def draw(route: Route, out: Path) -> Path:
    """Draw the route's three panels to ``out`` (PNG).

    :param route: route to draw
    :param out: image path; its folder is created
    """
    s = np.linspace(0.0, route.length_m, int(route.length_m) + 1)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1, 2]})
    _draw_speeds(axes[0], route, s)
    _draw_grade(axes[1], route, s)
    _draw_signals(axes[2], route)
    axes[0].set_title(route.name)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("route", nargs="?", type=Path, help="route JSON (default: shipped)")
    parser.add_argument("--out", type=Path, default=Path("results/route_default.png"))
    args = parser.parse_args()
    route = Route.from_json(args.route) if args.route else Route.default()
    print(route.summary())
    print(f"  fingerprint: {route.fingerprint()}")
    print(f"wrote {draw(route, args.out)}")


if __name__ == "__main__":
    main()
