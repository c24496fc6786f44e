"""Bad input to the envs: every case runs with finite rewards and observations or raises the
documented error, and the env stays usable after an error."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from koopenv.envs.actions import InvalidActionError, check_actions
from koopenv.envs.fleet import RUNAWAY_MARGIN_MPS, DriverFaultWarning, RunawayWarning
from koopenv.envs.speed_advisory import SpeedAdvisoryEnv
from koopenv.envs.vector import SpeedAdvisoryVectorEnv

ENV_ID = "koopenv/SpeedAdvisory-v0"
BAD_SCALARS = [np.nan, np.inf, -np.inf]


class FloorItDriver:
    """Pedal to the metal whatever the advice: a model outside its domain."""

    def reset(self, v0_mps, f0_n, *, rng=None):
        pass

    def step(self, v_adv_mps, road):
        return np.full(np.shape(road.v_mps), 20_000.0)


class NanAfterDriver:
    """A driver of one's own with a bug: a lag tracker whose force turns NaN in row 1 (or the
    only row) past ``after_m``."""

    batched = True

    def __init__(self, after_m: float = 100.0):
        self.after_m = after_m

    def reset(self, v0_mps, f0_n, *, rng=None):
        pass

    def step(self, v_adv_mps, road):
        f = 1500.0 * (np.asarray(v_adv_mps) - road.v_mps)
        row = min(1, f.size - 1)
        if road.s_m[row] >= self.after_m:
            f[row] = np.nan
        return f


@pytest.fixture(scope="module")
def env():
    e = SpeedAdvisoryEnv(driver="koopman:17", max_time_s=60.0)
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("action", [None, "fast", np.array([np.nan]), np.array([np.inf]),
                                    np.array([1.0, 2.0]), np.zeros((2, 1)), [1 + 2j]],
                         ids=["None", "str", "nan", "inf", "two", "shape-2x1", "complex"])
def test_a_bad_action_raises_before_anything_changes(env, action):
    before = env.fleet.observe()[0].copy(), float(env.fleet.t[0])
    with pytest.raises(InvalidActionError):
        env.step(action)
    assert np.array_equal(env.fleet.observe()[0], before[0]) and env.fleet.t[0] == before[1]
    obs, reward, *_ = env.step(np.zeros(1, np.float32))  # still usable
    assert np.isfinite(reward) and np.all(np.isfinite(obs))


def test_invalid_action_is_a_value_error_that_names_the_env():
    with pytest.raises(ValueError, match=r"env\(s\) \[2\]"):
        check_actions(np.array([0.0, 0.1, np.nan]), 3)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                 st.integers(-10, 10), st.booleans(),
                 st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0,
                          max_size=3)),
       st.sampled_from([np.float32, np.float64, np.int64, None]))
def test_any_action_runs_finite_or_raises(env, value, dtype):
    try:
        action = np.asarray(value, dtype=dtype)
    except (ValueError, TypeError, OverflowError):
        return  # numpy itself refuses to build it
    try:
        obs, reward, terminated, truncated, info = env.step(action)
    except InvalidActionError:
        pass
    else:
        assert np.isfinite(reward) and np.all(np.isfinite(obs)) and np.isfinite(info["cost"])
        if terminated or truncated:
            env.reset(seed=1)
    obs, reward, *_ = env.step(np.zeros(1, np.float32))
    assert np.isfinite(reward)


def test_vector_env_rejects_batches_of_the_wrong_shape_and_nan_rows():
    venv = SpeedAdvisoryVectorEnv(num_envs=4, driver="koopman:17", max_time_s=30.0)
    venv.reset(seed=0)
    for bad in (np.zeros(8, np.float32), np.zeros((4, 2), np.float32), np.zeros(3),
                np.array([[0.0], [np.nan], [0.0], [0.0]])):
        with pytest.raises(InvalidActionError):
            venv.step(bad)
    obs, reward, *_ = venv.step(np.zeros((4, 1), np.float32))
    assert np.all(np.isfinite(reward)) and np.all(np.isfinite(obs))
    obs, reward, *_ = venv.step(np.zeros(4))  # (N,) is accepted too
    assert np.all(np.isfinite(reward))


@pytest.mark.parametrize(("key", "value"), [("decision_period_s", float("inf")),
                                            ("decision_period_s", float("nan")),
                                            ("drift_start_s", (60.0, float("inf"))),
                                            ("drift_duration_s", (float("nan"), 1.0)),
                                            ("study_seed", -1), ("seed", -1),
                                            ("mdot_norm_gps", float("inf"))])
def test_implausible_config_values_are_value_errors_naming_the_field(key, value):
    with pytest.raises(ValueError, match=key):
        gym.make(ENV_ID, **{key: value})


def test_the_env_owns_its_time_limit_whatever_the_decision_period():
    env = gym.make(ENV_ID, driver="koopman:17", decision_period_s=0.5, max_time_s=20.0)
    assert env.spec.max_episode_steps is None
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.full(1, -1.0, np.float32))
        assert not terminated
        steps += 1
    assert steps == 40 and info["elapsed_s"] == pytest.approx(20.0)


@pytest.mark.parametrize("n", [1, 3])
def test_a_runaway_driver_is_truncated_and_flagged(n):
    venv = SpeedAdvisoryVectorEnv(num_envs=n, driver=FloorItDriver(), max_time_s=300.0)
    venv.reset(seed=0)
    with pytest.warns(RunawayWarning, match="runaway"):
        for _ in range(300):
            _, reward, terminated, truncated, info = venv.step(np.zeros(n, np.float32))
            assert np.all(np.isfinite(reward))
            if truncated.any():
                break
    assert truncated.all() and not terminated.any() and info["runaway"].all()
    # within one period of the margin, not a silent 150 mph trip
    limit = np.asarray(venv.fleet.route.speed_limit_at(venv.fleet.s))
    assert np.all(venv.fleet.v - limit < RUNAWAY_MARGIN_MPS + 6.0)
    venv.step(np.zeros(n, np.float32))  # autoreset clears the flag
    assert not venv.fleet.runaway.any()


def test_a_runaway_in_the_single_env_is_flagged_in_info():
    env = SpeedAdvisoryEnv(driver=FloorItDriver(), max_time_s=300.0)
    env.reset(seed=0)
    with pytest.warns(RunawayWarning):
        for _ in range(300):
            *_, truncated, info = env.step(np.zeros(1, np.float32))
            if truncated:
                break
    assert info["runaway"] and info["elapsed_s"] < 300.0


@pytest.mark.parametrize("n", [1, 3])
def test_a_driver_object_that_returns_nan_ends_its_episode_flagged(n):
    venv = SpeedAdvisoryVectorEnv(num_envs=n, driver=NanAfterDriver(), max_time_s=300.0)
    venv.reset(seed=0)
    faulty = min(1, n - 1)
    with pytest.warns(DriverFaultWarning, match="driver_fault"):
        for _ in range(60):
            obs, reward, terminated, truncated, info = venv.step(np.zeros(n, np.float32))
            assert np.all(np.isfinite(reward)) and np.all(np.isfinite(obs))
            assert np.all(np.isfinite(info["cost"]))
            if truncated.any():
                break
    assert truncated[faulty] and info["driver_fault"][faulty]
    assert 100.0 <= info["position_m"][faulty] < 130.0  # ended in the period the NaN came
    others = np.arange(n) != faulty
    assert not truncated[others].any() and not info["driver_fault"][others].any()
    venv.step(np.zeros(n, np.float32))  # autoreset clears the flag
    assert not venv.fleet.driver_fault.any()


def test_a_model_with_a_non_finite_operator_is_refused_as_a_driver():
    from koopenv.drivers.koopman import KoopmanDriverModel

    theta = np.array([[0.95, 0.02, 0.03], [-0.01, np.nan, 0.05]])
    model = KoopmanDriverModel.from_operator(theta, degree=1)
    with pytest.raises(ValueError, match="non-finite"):
        SpeedAdvisoryEnv(driver=model)


def test_a_normal_trip_is_not_flagged():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    env.reset(seed=0)
    terminated = truncated = False
    while not (terminated or truncated):
        *_, terminated, truncated, info = env.step(np.ones(1, np.float32))
    assert terminated and not info["runaway"] and not info["driver_fault"]
