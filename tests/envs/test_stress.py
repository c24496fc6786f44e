"""The stress harness in small: a few episodes of each seat kind, no bad case
(``scripts/stress.py`` is the full run)."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.envs.stress import ADVICE_KINDS, StressJob, advice_actions, default_jobs, run_job


def test_the_full_run_covers_every_seat_kind_and_ten_thousand_episodes():
    jobs = default_jobs()
    assert sum(j.episodes for j in jobs) >= 10_000
    drivers = {str(j.config.get("driver")) for j in jobs}
    assert {"koopman:population", "idm", "koopman:1", "koopman:18", "human:1",
            "human:18"} <= drivers
    assert any(j.config.get("drift") for j in jobs)
    assert any(j.config.get("online_model") for j in jobs)
    kinds = {type(j.config["driver"]).__name__ for j in jobs}
    assert {"str", "LagDriver", "Built"} == kinds  # specs, own objects, models and files
    assert any(":" in j.config["driver"] and not j.config["driver"].startswith(("koopman",
               "human")) for j in jobs if isinstance(j.config["driver"], str))  # module:Class


def test_advice_kinds_stay_in_the_action_range():
    rng = np.random.default_rng(0)
    kinds = np.arange(50) % len(ADVICE_KINDS)
    a = np.zeros(50)
    for step in range(200):
        a = advice_actions(kinds, a, step, rng)
        assert np.all(np.abs(a) <= 1.0)
    assert set(np.round(a[kinds == 1], 6)) == {-1.0} and set(a[kinds == 2]) == {1.0}


SMALL = default_jobs(0.0, driver_ids=(18,))


@pytest.mark.parametrize("job", SMALL, ids=[j.name for j in SMALL])
def test_each_seat_kind_runs_clean_on_a_short_route_time(job):
    short = StressJob(job.name, {**job.config, "max_time_s": 60.0}, episodes=10, num_envs=5)
    res = run_job(short, seed=3)
    assert res.episodes == 10 and res.steps == 10 * 60
    assert res.bad == 0, res.row()
    assert res.invalid_rejected >= 1 and res.time_limit == 10  # 60 s: nobody arrives
