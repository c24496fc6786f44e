"""Fitting the advice a person takes (koopenv.data.fitting.fit_advice_map) and the data cut
that keeps pull-aways."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from koopenv.data import signal_stop_mask
from koopenv.data.fitting import fit_advice_map
from koopenv.data.study import SIGNAL_HELD_MPS
from koopenv.drivers.advice_map import AdviceMap
from koopenv.drivers.koopman import KoopmanDriverModel

TRUE = AdviceMap(wish_ratio=1.05, full_cut_mps=1.5, far_share=0.2, above_share=0.6)
CAP = 18.0
DT = 0.025
TAU_S = 2.5
"""Time constant of the synthetic follower's speed [s]."""


def _follower(seed: int, minutes: float = 12.0):
    """A linear follower of the advice it takes: v' = (TRUE(u) - v) / tau, F = m v'."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 / DT)
    holds = rng.integers(int(8 / DT), int(20 / DT), size=n // 320 + 1)
    levels = rng.uniform(4.0, CAP, size=holds.size)
    u = np.repeat(levels, holds)[:n]
    taken = TRUE(u, CAP)
    v = np.empty(n)
    v[0] = taken[0]
    for k in range(n - 1):
        v[k + 1] = v[k] + DT / TAU_S * (taken[k] - v[k])
    f = 2000.0 * np.r_[np.diff(v) / DT, 0.0] + rng.normal(0.0, 5.0, n)
    return np.column_stack([v, f]), u


@pytest.mark.filterwarnings("ignore::koopenv.drivers.koopman.KoopmanFitWarning")
def test_fit_advice_map_recovers_how_much_of_the_advice_is_taken():
    x, u = _follower(0)
    cap = np.full(len(u), CAP)
    # the force at k + 1 answers the advice taken at k + 1: a look-ahead of one sample
    template = KoopmanDriverModel(degree=1, preview_s=DT).fit([x], [u])
    model = fit_advice_map([x], [u], [cap], template=template, max_evals=200)
    assert model.advice_map_rmse_ < 0.5 * model.advice_map_rmse_start_
    # the fitted operator with its map answers held advice like the follower (steady state)
    grid = np.linspace(5.0, 0.95 * CAP, 13)  # advice at the cap itself is rare in the data
    gain = np.linalg.solve(np.eye(2) - model.A_, model.B_[:, 0])[0]
    steady = gain * model.advice_map_(grid, CAP)
    np.testing.assert_allclose(steady, TRUE(grid, CAP), atol=0.15)


@pytest.mark.filterwarnings("ignore::koopenv.drivers.koopman.KoopmanFitWarning")
def test_fit_advice_map_rejects_misaligned_pieces():
    x, u = _follower(1, minutes=1.0)
    template = KoopmanDriverModel(degree=1, preview_s=DT).fit([x], [u])
    with pytest.raises(ValueError, match="aligned"):
        fit_advice_map([x], [u], [np.zeros(3)], template=template)


def test_keep_departures_unmarks_the_pull_away_only(route):
    light = float(route.light_positions_m[0])
    # approach, stand at the line for 20 s, pull away
    s_in = np.linspace(light - 100.0, light - 2.0, 400)
    s_wait = np.full(800, light - 2.0)
    s_out = np.linspace(light - 2.0, light + 100.0, 400)
    s = np.concatenate([s_in, s_wait, s_out])
    v = np.concatenate([np.linspace(10.0, 0.0, 400), np.zeros(800), np.linspace(0.0, 10.0, 400)])
    df = pd.DataFrame({"s_m": s, "v_mps": v})
    full = signal_stop_mask(df, route)
    kept = signal_stop_mask(df, route, keep_departures=True)
    assert np.all(full >= kept)  # only ever fewer marks
    last_stopped = np.flatnonzero((v < SIGNAL_HELD_MPS) & (s <= light))[-1]
    assert kept[last_stopped] and not kept[last_stopped + 1:].any()
    assert full[last_stopped + 1:].any()  # the plain mask cuts the pull-away too
