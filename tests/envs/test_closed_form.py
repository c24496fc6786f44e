"""The closed-form seats' fused step (koopenv/envs/closed_form.py).

The step is an order of calls to the row functions of bookkeeping and sample; that each of
them equals its plain-Python self is ``test_sample.py``'s (JIT off, bit for bit), and that
the fused step reproduces the committed results is ``test_committed_results.py``'s. Here:
the observation made inside the step equals the fleet's own observation after it, cars
outside the mask are left as they were, the parallel path equals the serial one under
masks, drift spells and advice maps, and cars driven side by side in a chunk
(``sample.chunk_period``) equal each car driven alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.envs import sample
from koopenv.envs.config import EnvConfig
from koopenv.envs.fleet import Fleet

STATE = ("s", "v", "f", "t", "soc", "fuel_g", "eqf_g", "cost", "v_adv", "arrived")


def _fleet(n: int, seed: int, **kw) -> Fleet:
    fleet = Fleet(EnvConfig.from_kwargs(None, **kw), n)
    for i in range(n):
        fleet.reset(i, np.random.default_rng(seed + i))
    return fleet


def _state(fleet: Fleet) -> np.ndarray:
    return np.concatenate([np.asarray(getattr(fleet, k), dtype=float) for k in STATE])


@pytest.mark.parametrize("kw", [dict(driver="koopman:population", drift=True),
                                dict(driver="koopman:18", action_mode="absolute")],
                         ids=["population_drift", "mapped_absolute"])
def test_observation_in_the_step_equals_the_fleets_observation_after_it(kw):
    a, b = _fleet(5, 3, **kw), _fleet(5, 3, **kw)
    assert a.closed_form
    rng = np.random.default_rng(1)
    for _ in range(120):
        act = rng.uniform(-1, 1, 5)
        mask = rng.random(5) < 0.8
        got = a.step(act, mask, observe=True)
        ref = b.step(act, mask)
        assert ref.obs is None
        np.testing.assert_array_equal(got.obs, b.observe())
        np.testing.assert_array_equal(got.reward, ref.reward)
        np.testing.assert_array_equal(_state(a), _state(b))


def test_cars_outside_the_mask_keep_their_state_and_earn_nothing():
    fleet = _fleet(4, 7, driver="koopman:17")
    ones = np.ones(4, dtype=bool)
    for _ in range(30):  # under way
        fleet.step(np.zeros(4), ones)
    mask = np.array([True, False, True, False])
    before = {k: np.array(getattr(fleet, k), dtype=float) for k in STATE}
    res = fleet.step(np.full(4, 0.5), mask, observe=True)
    for k, old in before.items():
        np.testing.assert_array_equal(np.asarray(getattr(fleet, k), dtype=float)[~mask],
                                      old[~mask], err_msg=k)
    assert np.all(res.reward[~mask] == 0.0)
    assert np.all(np.asarray(fleet.s)[mask] > before["s"][mask])
    vs, fs, dts = fleet.last_period  # their period: held at their speed and force, 0 s long
    np.testing.assert_array_equal(vs[~mask], np.repeat(before["v"][~mask, None], vs.shape[1], 1))
    np.testing.assert_array_equal(fs[~mask], np.repeat(before["f"][~mask, None], fs.shape[1], 1))
    assert np.all(dts[~mask] == 0.0)


# koopman:4 runs away under drift and random advice (flagged, truncated): part of the compared
# state, not a failure
@pytest.mark.filterwarnings("ignore::koopenv.envs.fleet.RunawayWarning")
@pytest.mark.parametrize("traffic", [False, True])
def test_parallel_step_equals_serial_step_under_masks_drift_and_maps(monkeypatch, traffic):
    n = 37  # two full chunks of 16 and a short one
    runs = []
    for threshold in (1, 10 ** 9):
        monkeypatch.setattr(sample, "PARALLEL_MIN_CARS", threshold)
        fleet = _fleet(n, 11, driver="koopman:population", drift=True, max_time_s=200.0,
                       traffic=traffic)
        rng = np.random.default_rng(5)
        rows = []
        for _ in range(150):
            res = fleet.step(rng.uniform(-1, 1, n), rng.random(n) < 0.9, observe=True)
            rows.append(np.concatenate([res.obs.ravel(), res.reward, _state(fleet)]))
        runs.append(np.array(rows))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.filterwarnings("ignore::koopenv.envs.fleet.RunawayWarning")
@pytest.mark.parametrize("traffic", [False, True])
def test_cars_driven_side_by_side_in_chunks_equal_each_car_driven_alone(traffic):
    # 19 cars: a full chunk of 16 and a short one (sample.chunk_period), against 19 fleets of
    # one car with the same seeds, actions and masks; arrivals and idle cars included
    n, kw = 19, dict(driver="koopman:population", max_time_s=100.0, traffic=traffic)
    fleet = _fleet(n, 21, **kw)
    alone = [Fleet(EnvConfig.from_kwargs(None, **kw), 1) for _ in range(n)]
    for i, one in enumerate(alone):
        one.reset(0, np.random.default_rng(21 + i))
    rng = np.random.default_rng(2)
    ended = np.zeros(n, dtype=bool)
    for _ in range(130):
        act, mask = rng.uniform(-1, 1, n), rng.random(n) < 0.85
        got = fleet.step(act, mask, observe=True)
        ended |= got.truncated | got.terminated
        for i, one in enumerate(alone):
            ref = one.step(act[i:i + 1], mask[i:i + 1], observe=True)
            np.testing.assert_array_equal(got.obs[i], ref.obs[0])
            assert got.reward[i] == ref.reward[0]
            np.testing.assert_array_equal(_state(fleet)[i::n], _state(one))
            for got_trace, ref_trace in zip(fleet.last_period, one.last_period, strict=True):
                np.testing.assert_array_equal(got_trace[i], ref_trace[0])
    assert ended.all()  # the time limit ended every episode inside the run
