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

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from koopenv.advisory import format_summary, profile_summary, solve_eco_driving  # noqa: E402
from koopenv.route import Route  # noqa: E402

MPH_PER_MPS = 1.0 / 0.44704
"""mph per m/s (exact inverse of 0.44704 m/s per mph)."""


def plot_profile(profile, route, path: Path) -> Path:
    """Draw the three-panel figure of ``profile`` on ``route`` to ``path``.

    :param profile: an :class:`koopenv.advisory.EcoProfile`
    :param route: the route it was solved for
    :param path: output image
    """
    km = profile.s / 1000.0
    mid_km = 0.5 * (km[:-1] + km[1:])
    fine = np.linspace(0.0, route.length_m, 4000)
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True, constrained_layout=True)
    ax[0].plot(fine / 1000, np.asarray(route.speed_cap_at(fine)) * MPH_PER_MPS, color="0.55",
               lw=1.2, label="speed cap (limit, turns)")
    ax[0].plot(km, profile.v * MPH_PER_MPS, color="tab:blue", lw=1.6, label="advisory (DP)")
    for i, x in enumerate(route.stop_positions_m):
        ax[0].axvline(x / 1000, color="tab:red", ls="--", lw=0.9,
                      label="stop sign" if i == 0 else None)
    for i, x in enumerate(route.light_positions_m):
        ax[0].axvline(x / 1000, color="tab:green", ls=":", lw=1.2,
                      label="traffic light (ignored by DP)" if i == 0 else None)
    ax[0].set_ylabel("speed [mph]")
    ax[0].legend(loc="upper left", fontsize=8, ncol=2)
    ax[1].plot(mid_km, profile.p_engine_w / 1000, color="tab:orange", lw=1.0, label="engine")
    ax[1].plot(mid_km, profile.p_motor_w / 1000, color="tab:purple", lw=1.0, label="motor")
    ax[1].axhline(0.0, color="0.3", lw=0.6)
    ax[1].set_ylabel("power [kW]")
    ax[1].legend(loc="upper left", fontsize=8)
    ax[2].plot(km, 100 * profile.soc, color="tab:green", lw=1.4)
    ax[2].axhline(100 * profile.meta["config"]["soc_final_min"], color="tab:red", ls="--",
                  lw=0.9, label="final SoC bound")
    ax[2].set_ylabel("SoC [%]")
    ax[2].set_xlabel("distance [km]")
    ax[2].legend(loc="upper right", fontsize=8)
    cfg = profile.meta["config"]
    fig.suptitle(f"Eco-driving advisory, {route.name}: gamma = {cfg['gamma']}, "
                 f"SoC0 = {100 * cfg['soc0']:.0f} %")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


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
