"""Figure of an eco-driving profile, like the paper's Fig. 3.

Panels: (1) advisory speed [mph] against distance [km] with the speed cap (limits and turn
caps), stop signs and traffic-light positions; (2) engine and traction-motor power [kW];
(3) battery SoC [%]. matplotlib is imported on first use, with the Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from koopenv.units import MPS_PER_MPH

MPH_PER_MPS = 1.0 / MPS_PER_MPH
"""mph per m/s."""


def plot_profile(profile, route, path: str | Path) -> Path:
    """Draw the three-panel figure of ``profile`` on ``route`` to ``path``.

    :param profile: an :class:`koopenv.advisory.EcoProfile`
    :param route: the route it was solved for
    :param path: output image
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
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
