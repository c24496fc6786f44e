"""The committed evaluation tables regenerate from the code: a few of their episodes, re-run.

``results/agents`` and ``results/agents_human`` are written by ``scripts/evaluate.py``; an
episode re-run here must give the committed numbers, so a change to the env, the drivers or
the shipped policies that moves them fails until the tables are regenerated (the commands
are in the README). The tolerance (1e-6 relative) leaves room for another CPU's BLAS rounding
in the fitted models and the policy network, not for a changed result. The episodes of a
row run together, as the script ran them (one vector env over its seeds).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from agents.common import evaluate
from agents.common.advisors import make_advisor

RESULTS = Path(__file__).resolve().parents[2] / "results"


@pytest.mark.parametrize("table,advisor,driver", [
    ("agents", "dp", "koopman:18"),
    ("agents", "ppo", "koopman:18"),
    ("agents", "ppo_pop", "koopman:17"),
    ("agents_human", "dp", "human:18"),
    ("agents_human", "perfect", "human:18"),
])
def test_committed_episode_regenerates(table, advisor, driver):
    committed = pd.read_csv(RESULTS / table / "episodes.csv")
    rows = committed[(committed.advisor == advisor) & (committed.driver == driver)]
    row = rows[rows.episode == 0].iloc[0]
    perfect = advisor == "perfect"  # the perfect follower, run by evaluate itself
    factory = {} if perfect else {advisor: lambda spec: make_advisor(advisor, spec)}
    # all its episodes at once, as the script ran them: a policy network on a batch of three
    # observations differs from one on a single row in the last bits
    got, _ = evaluate(factory, [driver], len(rows), seed=int(row.seed), perfect=perfect,
                      progress=False)
    for key in ("J", "penalties", "eq_fuel_g", "trip_time_s", "violations"):
        assert got[key].iloc[0] == pytest.approx(row[key], rel=1e-6, abs=1e-6), (
            f"results/{table}: {advisor} @ {driver} {key} is {got[key].iloc[0]!r} now, "
            f"{row[key]!r} committed; regenerate the table (README, 'Results')")
