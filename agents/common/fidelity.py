r"""Closed-loop fidelity of the Koopman surrogate: ``koopman:<id>`` against ``human:<id>``.

A policy trained against the surrogate of study driver ``<id>`` transfers to the person only
as far as the two respond alike to the *same advice in the loop*, not only to the DP profile
they were fitted on. :func:`compare_seats` runs both seats under the same constant-offset
advisors (offset ``a`` shows ``v_dp + a * offset_range_mps``; ``a = 0`` is the DP advisor) and
the same episode seeds (hence signal phases), and reports per driver and offset

* ``J``, trip time and equivalent fuel of each seat, and their differences;
* ``speed_rmse_mph`` -- RMS difference of the two speed traces *along the route*
  (:func:`speed_rmse_along_route`: on a common distance grid, so a red-light wait that one
  car meets and the other misses counts where it happens, not as a time shift of the rest);
* ``dJ_koopman``, ``dJ_human`` -- the effect of the advice: ``J(a) - J(0)`` of each seat.
  An advisor learns from the surrogate's ``dJ``; ``same_sign`` says whether the person's goes
  the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from agents.baselines import ConstantActionAdvisor
from agents.common import MPS_PER_MPH, make_env, run_episode

GRID_STEP_M = 5.0
"""Distance step of the grid on which two speed traces are compared [m]."""


def speed_rmse_along_route(a: dict[str, np.ndarray], b: dict[str, np.ndarray],
                           step_m: float = GRID_STEP_M) -> float:
    """RMS difference [m/s] of two recorded traces' speeds along the distance both covered.

    Each trace (``s_m``, ``v_mps`` of :func:`agents.common.run_episode`) is read at the
    first time it reaches each grid point (positions never decrease; at rest the car's
    first arrival counts).

    :param a: trace with ``s_m`` and ``v_mps``
    :param b: trace with ``s_m`` and ``v_mps``
    :param step_m: grid step [m]
    :raises ValueError: if the traces cover less than one grid step
    """
    end = min(float(np.max(a["s_m"])), float(np.max(b["s_m"])))
    if not end >= step_m:
        raise ValueError(f"traces cover {end:.1f} m, less than one grid step of {step_m} m")
    grid = np.arange(0.0, end, step_m)
    va = _speed_on_grid(a, grid)
    vb = _speed_on_grid(b, grid)
    return float(np.sqrt(np.mean((va - vb) ** 2)))


def _speed_on_grid(trace: dict[str, np.ndarray], grid: np.ndarray) -> np.ndarray:
    s = np.maximum.accumulate(np.asarray(trace["s_m"], dtype=float))
    first = np.concatenate(([True], np.diff(s) > 0.0))  # drop the samples at rest
    return np.interp(grid, s[first], np.asarray(trace["v_mps"], dtype=float)[first])


def compare_seats(driver_ids: Sequence[int], offsets: Sequence[float], seeds: Sequence[int],
                  *, record_driver: int | None = None, progress: Any = None,
                  **config: Any) -> tuple[pd.DataFrame, dict]:
    """Both seats of every driver under every constant offset and seed (see module doc).

    :param driver_ids: study driver ids
    :param offsets: actions in [-1, 1] of the constant-offset advisors; 0 is added if absent
        (the reference of ``dJ``)
    :param seeds: episode seeds
    :param record_driver: keep this driver's traces of the first seed
    :param progress: optional callable taking the number of finished pairs (e.g. a tqdm
        bar's ``update``)
    :param config: further env configuration
    :return: one row per driver, offset and seed; the traces ``{(seat, offset): trace}`` of
        ``record_driver``
    """
    offsets = sorted({0.0, *map(float, offsets)})
    rows, traces = [], {}
    for i in driver_ids:
        for a in offsets:
            advisor = ConstantActionAdvisor(a, "offset")
            envs = {seat: make_env(advisor, f"{seat}:{i}", **config)
                    for seat in ("koopman", "human")}
            for seed in seeds:
                eps = {seat: run_episode(advisor, env, seed, record=True)
                       for seat, env in envs.items()}
                if i == record_driver and seed == seeds[0]:
                    traces.update({(seat, a): ep.trace for seat, ep in eps.items()})
                k, h = eps["koopman"].metrics, eps["human"].metrics
                rows.append({
                    "driver": i, "offset": a, "seed": seed,
                    "J_koopman": k["J"], "J_human": h["J"],
                    "trip_time_koopman_s": k["trip_time_s"],
                    "trip_time_human_s": h["trip_time_s"],
                    "eq_fuel_koopman_g": k["eq_fuel_g"], "eq_fuel_human_g": h["eq_fuel_g"],
                    "finished_koopman": k["finished"], "finished_human": h["finished"],
                    "speed_rmse_mph": speed_rmse_along_route(
                        eps["koopman"].trace, eps["human"].trace) / MPS_PER_MPH,
                })
                if progress is not None:
                    progress(1)
            for env in envs.values():
                env.close()
    table = pd.DataFrame(rows)
    table["J_diff"] = table["J_koopman"] - table["J_human"]
    ref = table[table.offset == 0.0].set_index(["driver", "seed"])
    key = pd.MultiIndex.from_frame(table[["driver", "seed"]])
    table["dJ_koopman"] = table["J_koopman"].to_numpy() - ref["J_koopman"].loc[key].to_numpy()
    table["dJ_human"] = table["J_human"].to_numpy() - ref["J_human"].loc[key].to_numpy()
    table["same_sign"] = np.where(table.offset == 0.0, np.nan,
                                  (np.sign(table.dJ_koopman) == np.sign(table.dJ_human)) * 1.0)
    return table, traces
