"""The compiled decision period (koopenv/envs/_kernel.c) against the numpy reference path.

The per-configuration equivalence over stops and lights is in test_fast_paths.py; here: the
install built it, whole drives to the finish line (arrival mid-period), staggered arrivals in
a vector env, pickling, and clear errors on bad arrays.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from koopenv.envs import SpeedAdvisoryEnv, SpeedAdvisoryVectorEnv, kernel


def test_the_install_built_the_kernel():
    assert kernel.available(), "koopenv.envs._kernel is missing: reinstall with pip install -e ."
    assert SpeedAdvisoryEnv(driver="koopman:17").fleet.use_kernel
    assert not SpeedAdvisoryEnv(driver="idm").fleet.use_kernel  # a driver stepped per sample


def _drive(env, seed, action):
    obs, info = env.reset(seed=seed)
    rows = [np.concatenate([obs, [0.0, 0.0, 0.0, info["fuel_g"], info["soc"]]])]
    while True:
        obs, r, te, tr, info = env.step(np.array([action], np.float32))
        rows.append(np.concatenate([obs, [r, te, tr, info["fuel_g"], info["soc"]]]))
        if te or tr:
            return np.array(rows), info


@pytest.mark.parametrize("driver,action", [("koopman:17", 0.0), ("koopman:population", 0.4)])
def test_whole_drive_to_the_finish_equals_the_reference(driver, action):
    fast = SpeedAdvisoryEnv(driver=driver)
    ref = SpeedAdvisoryEnv(driver=driver)
    ref.fleet.use_kernel = False
    a, info_a = _drive(fast, 5, action)
    b, info_b = _drive(ref, 5, action)
    np.testing.assert_array_equal(a, b)
    assert a[-1, -4] == 1.0, "the drive should end at the finish line, not the time limit"
    assert info_a == info_b
    assert info_a["position_m"] >= fast.fleet.length - 5.0


@pytest.mark.parametrize("period_s", [0.5, 2.0])
def test_other_decision_periods_equal_the_reference(period_s):
    kw = dict(driver="koopman:18", decision_period_s=period_s, max_time_s=300.0)
    fast, ref = SpeedAdvisoryEnv(**kw), SpeedAdvisoryEnv(**kw)
    ref.fleet.use_kernel = False
    assert fast.fleet.k == round(period_s / 0.025)
    a, _ = _drive(fast, 1, -0.3)
    b, _ = _drive(ref, 1, -0.3)
    np.testing.assert_array_equal(a, b)


def test_vector_env_with_staggered_arrivals_equals_the_reference():
    n = 4
    kw = dict(driver="koopman:population")
    venv, vref = SpeedAdvisoryVectorEnv(n, **kw), SpeedAdvisoryVectorEnv(n, **kw)
    vref.fleet.use_kernel = False
    venv.reset(seed=11)
    vref.reset(seed=11)
    act = np.linspace(-0.2, 0.8, n, dtype=np.float32)[:, None]  # different trip times
    ended = np.zeros(n, dtype=int)
    for _ in range(1400):
        r1, r2 = venv.step(act), vref.step(act)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        for key in ("fuel_g", "soc", "eqf_g", "cost", "position_m"):
            np.testing.assert_array_equal(r1[4][key], r2[4][key])
        ended += r1[2]
        if (ended >= 1).all():
            break
    assert (ended >= 1).all(), "every car should have reached the finish once"


def test_own_fitted_koopman_model_sits_in_the_compiled_seat():
    from koopenv.drivers import KoopmanDriverModel
    from koopenv.envs import models

    own = SpeedAdvisoryEnv(driver=models.koopman_driver(17))
    study = SpeedAdvisoryEnv(driver="koopman:17")
    assert own.fleet.use_kernel and own.fleet.seats[0].name == "koopman:custom"
    a, _ = _drive(own, 2, 0.1)
    b, _ = _drive(study, 2, 0.1)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="not fitted"):
        SpeedAdvisoryEnv(driver=KoopmanDriverModel())


def test_a_batch_split_over_threads_equals_the_reference():
    n = 80  # above the kernel's PARALLEL_MIN_CARS
    kw = dict(driver="koopman:population", max_time_s=120.0)
    venv, vref = SpeedAdvisoryVectorEnv(n, **kw), SpeedAdvisoryVectorEnv(n, **kw)
    vref.fleet.use_kernel = False
    venv.reset(seed=21)
    vref.reset(seed=21)
    rng = np.random.default_rng(0)
    for _ in range(130):  # through the time limit's autoreset
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        r1, r2 = venv.step(act), vref.step(act)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)


def test_pickled_env_keeps_the_kernel_and_continues_identically():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    env.reset(seed=3)
    for _ in range(40):
        env.step(np.array([0.2], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.fleet.use_kernel
    for _ in range(40):
        a = env.step(np.array([-0.3], np.float32))
        b = clone.step(np.array([-0.3], np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]


def _step_args(fleet):
    n, k = fleet.n, fleet.k
    g = fleet.guard
    return [np.ones(n, dtype=bool), fleet.v_adv, fleet.v_adv, fleet.rows, fleet.gains,
            fleet.s, fleet.v, fleet.f, fleet.t, fleet.clock, fleet.soc, fleet.arrived,
            g.stop_idx, g.light_idx, g.dwell, g.dwell_required, g.decision, fleet.guarded,
            np.empty((n, k + 1)), np.empty((n, k + 1)), np.empty((n, k)),
            np.empty((n, len(kernel.SUM_FIELDS)))]


def test_bad_arrays_are_clear_errors():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    env.reset(seed=0)
    fleet = env.fleet
    road = fleet._road
    road.step(*_step_args(fleet))  # the right arrays work
    args = _step_args(fleet)
    args[5] = fleet.s.astype(np.float32)
    with pytest.raises(TypeError, match="s has format 'f', expected float64"):
        road.step(*args)
    args = _step_args(fleet)
    args[12] = g_idx = fleet.guard.stop_idx.astype(np.int32)
    assert g_idx.dtype == np.int32
    with pytest.raises(TypeError, match="stop_idx .* expected int64"):
        road.step(*args)
    args = _step_args(fleet)
    args[18] = np.empty((1, fleet.k))
    with pytest.raises(ValueError, match="vs has 40 items, expected 41"):
        road.step(*args)
    args = _step_args(fleet)
    args[6] = np.zeros(1)
    args[6].setflags(write=False)
    with pytest.raises(TypeError, match="v must be a C-contiguous writable array"):
        road.step(*args)
    with pytest.raises(TypeError, match="takes 22 arrays"):
        road.step(*args[:-1])
    args = _step_args(fleet)
    args[12] = np.array([99], dtype=np.int64)
    with pytest.raises(ValueError, match="stop_idx 99 .* outside the route"):
        road.step(*args)


def test_without_the_kernel_the_env_warns_and_runs_the_reference(monkeypatch):
    monkeypatch.setattr(kernel, "_kernel", None)
    monkeypatch.setattr(kernel, "_warned", False)
    with pytest.warns(RuntimeWarning, match="numpy reference path"):
        env = SpeedAdvisoryEnv(driver="koopman:17")
    assert not env.fleet.use_kernel
    env.reset(seed=0)
    obs, reward, *_ = env.step(np.zeros(1, np.float32))
    assert np.isfinite(reward) and env.observation_space.contains(obs)


@pytest.mark.parametrize("soc0", [0.152, 0.9499])
def test_battery_window_edges_equal_the_reference(soc0):
    """Near soc_min the engine must run (motoring is infeasible), at soc_max regeneration is:
    the kernel's feasibility branches against the numpy reference (the advisory is the
    default one; the DP itself plans from 40 %)."""
    from koopenv.envs import models
    from koopenv.route import Route

    profile = models.dp_profile(Route.default(), 0.40, 0.5)
    kw = dict(driver="koopman:17", soc0=soc0, profile=profile, max_time_s=400.0)
    fast, ref = SpeedAdvisoryEnv(**kw), SpeedAdvisoryEnv(**kw)
    ref.fleet.use_kernel = False
    a, info = _drive(fast, 4, 0.5)
    b, _ = _drive(ref, 4, 0.5)
    np.testing.assert_array_equal(a, b)
    if soc0 < 0.2:
        assert info["fuel_g"] > 0.0  # the engine ran
