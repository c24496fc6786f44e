"""Config fields with valid and bad values (out of range, NaN, inf, negative, wrong type):
``gym.make`` either raises ValueError/TypeError naming the key, or the env resets and runs
with finite rewards and observations inside its observation space; a good env can be made
after an error."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import koopenv  # noqa: F401  (registers the env)
from koopenv.envs import config, models

ENV_ID = "koopenv/SpeedAdvisory-v0"
MAX_TIME_S = 20.0
"""Episode limit used unless the example draws ``max_time_s``."""
N_STEPS = 20

NON_FINITE = [math.nan, math.inf, -math.inf]
NOT_NUMBERS = ["1.0", None, True, np.bool_(False), [1.0], 1 + 0j]
"""Values of the wrong type for a number field."""


@pytest.fixture(scope="module")
def profile():
    """The default DP profile, passed explicitly so that drawing ``soc0`` or ``gamma`` does
    not start a DP solve per example (the config is checked all the same)."""
    return models.dp_profile(models.resolve_route(None))


def ok(strategy):
    """Values the config accepts."""
    return strategy.map(lambda v: (v, True))


def bad(strategy):
    """Values the config refuses."""
    return strategy.map(lambda v: (v, False))


def _number_field(low: float, high: float | None = None, *, low_open: bool = False,
                  high_open: bool = False, above_is_bad: bool = True, inside=None):
    """(value, valid) for a number field valid on [low, high] (ends open as asked; no high:
    any finite number from low). With ``above_is_bad=False`` nothing above ``high`` is drawn
    (the field is valid there, but the run is not meant to go there); ``inside`` replaces the
    valid values drawn."""
    if inside is None and high is None:
        inside = st.floats(min_value=low, exclude_min=low_open, allow_nan=False,
                           allow_infinity=False)
    elif inside is None:
        inside = st.floats(low, high, exclude_min=low_open, exclude_max=high_open)
    below = st.floats(max_value=low, exclude_max=not low_open, allow_nan=False,
                      allow_infinity=False)
    below = below.filter(lambda x: x <= low if low_open else x < low)  # -0.0 is not below 0
    options = [ok(inside), ok(inside.map(np.float64)), bad(below),
               bad(st.sampled_from(NON_FINITE)), bad(st.sampled_from(NOT_NUMBERS))]
    if high is not None and above_is_bad:
        above = st.floats(min_value=high, exclude_min=not high_open, allow_nan=False,
                          allow_infinity=False)
        options.append(bad(above.filter(lambda x: x >= high if high_open else x > high)))
    if low == 0.0 and not low_open:
        options.append(ok(st.just(0)))
    return st.one_of(*options)


def _pair_field():
    """(value, valid) for a (low, high) range of seconds."""
    lo = st.floats(0.0, 40.0)
    pairs = st.tuples(lo, st.floats(0.0, 40.0)).map(lambda p: (p[0], p[0] + p[1]))
    return st.one_of(
        ok(pairs), ok(pairs.map(list)), ok(st.tuples(lo, st.just(1e308))),
        bad(st.tuples(st.floats(1.0, 40.0), st.floats(0.01, 1.0)).map(
            lambda p: (p[0], p[0] - p[1]))),  # low > high
        bad(st.tuples(st.floats(max_value=-1e-9, allow_infinity=False), st.just(10.0))),
        bad(st.tuples(st.sampled_from(NON_FINITE), st.just(10.0))),
        bad(st.tuples(st.just(1.0), st.sampled_from(NON_FINITE))),
        bad(st.sampled_from([(1.0,), (1.0, 2.0, 3.0), "ab", 5.0, None, ("a", 1.0)])),
    )


def _seed_field(*, none_ok: bool):
    valid = [ok(st.integers(0, 2**63 - 1))]
    if none_ok:
        valid.append(ok(st.none()))
    valid.append(ok(st.integers(0, 2**31).map(np.int64)))  # numpy integers seed too
    return st.one_of(*valid, bad(st.integers(max_value=-1)), bad(st.integers(min_value=2**63)),
                     bad(st.sampled_from([0.0, 3.0, "1", True, np.bool_(True)]
                                         + ([] if none_ok else [None]))))


FIELDS = {
    "decision_period_s": st.one_of(
        ok(st.integers(1, 80).map(lambda k: k * 0.025)), ok(st.sampled_from([1, 2, 0.5])),
        bad(st.sampled_from([0, 0.0, -0.025, -1.0, 0.03, 0.0125, 0.0375, 1.01])),
        bad(st.sampled_from(NON_FINITE)), bad(st.sampled_from(NOT_NUMBERS))),
    "offset_range_mps": _number_field(0.0),
    "preview_s": _number_field(0.0),
    "gamma": _number_field(0.0, 1.0),
    # short episodes mostly (resets within the run); 0 breaks the one-period rule
    "max_time_s": st.one_of(_number_field(0.0, config.MAX_TIME_S), ok(st.floats(0.0, 30.0))),
    "soc0": _number_field(0.0, 1.0, low_open=True, high_open=True),
    "rls_forgetting": _number_field(config.MIN_RLS_FORGETTING, 1.0),
    "obs_noise_mps": _number_field(0.0),
    "speeding_tolerance_mps": _number_field(0.0),
    "red_light_penalty": _number_field(0.0, config.MAX_PENALTY),
    "stop_sign_penalty": _number_field(0.0, config.MAX_PENALTY),
    "speeding_penalty": _number_field(0.0, config.MAX_PENALTY),
    "drift_start_s": _pair_field(),
    "drift_duration_s": _pair_field(),
    "study_seed": _seed_field(none_ok=False),
    "seed": _seed_field(none_ok=True),
    "action_mode": st.one_of(ok(st.sampled_from(["offset", "absolute"])),
                             bad(st.sampled_from(["Offset", "", "abs", None, 1, True]))),
    "random_signal_phase": st.one_of(ok(st.sampled_from([True, False, np.bool_(True)])),
                                     bad(st.sampled_from([0, 1, 1.0, "yes", None]))),
}
"""Per config key: a strategy of ``(value, valid)``, valid as documented in
:class:`koopenv.envs.config.EnvConfig`."""


@st.composite
def configs(draw) -> tuple[dict, set[str], str]:
    """A few drawn config keys, the keys whose values are bad, and the seat."""
    keys = draw(st.lists(st.sampled_from(sorted(FIELDS)), min_size=1, max_size=3, unique=True))
    drawn = {key: draw(FIELDS[key]) for key in keys}
    kwargs = {key: value for key, (value, _) in drawn.items()}
    wrong = {key for key, (_, valid) in drawn.items() if not valid}
    if not wrong & {"decision_period_s", "max_time_s"}:
        period = kwargs.get("decision_period_s", 1.0)
        if kwargs.get("max_time_s", MAX_TIME_S) < period:
            wrong.add("max_time_s")  # the episode must hold at least one decision period
    study_seed = kwargs.get("study_seed", 0)
    # another study's Koopman models would be fitted first (minutes): IDM needs no study
    driver = draw(st.sampled_from(["idm", "koopman:17"])) if study_seed == 0 else "idm"
    if "drift_start_s" in kwargs or "drift_duration_s" in kwargs:
        kwargs["drift"] = True
    if "rls_forgetting" in kwargs and study_seed == 0:
        kwargs["online_model"] = True
    event(f"{'error' if wrong else 'runs'}: {driver}")
    return kwargs, wrong, driver


def _names_a_key(error: Exception, keys: set[str]) -> bool:
    """The error's subject is one of ``keys`` (a TypeError also lists every valid key)."""
    message = str(error)
    return any(f"EnvConfig.{k}:" in message or f"argument {k}=" in message for k in keys)


def _run(env, actions) -> None:
    obs, info = env.reset()  # seeds from the config's ``seed`` when it has one
    assert env.observation_space.contains(obs), obs
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(np.array([a], np.float32))
        assert np.isfinite(reward), (reward, info.get("rewards"))
        assert env.observation_space.contains(obs), obs
        assert np.isfinite(info["cost"])
        if terminated or truncated:
            obs, info = env.reset()
            assert env.observation_space.contains(obs), obs


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(configs(), st.lists(st.floats(-1.0, 1.0, width=32), min_size=N_STEPS, max_size=N_STEPS))
def test_a_config_runs_finite_or_is_refused_by_key(profile, case, actions):
    """Bad values raise ValueError/TypeError naming the key; otherwise the env resets and runs
    with finite rewards, observations in the observation space and a finite cost."""
    kwargs, wrong, driver = case
    make = {"driver": driver, "profile": profile, "max_time_s": MAX_TIME_S, **kwargs}
    if wrong:
        with pytest.raises((ValueError, TypeError)) as info:
            gym.make(ENV_ID, **make)
        assert _names_a_key(info.value, wrong), f"{sorted(wrong)} not named: {info.value}"
        env = gym.make(ENV_ID, driver=driver, profile=profile, max_time_s=MAX_TIME_S)
        _run(env, actions[:2])  # nothing left half-built: a good env still works
    else:
        env = gym.make(ENV_ID, **make)
        _run(env, actions)
    env.close()


@pytest.mark.parametrize(("key", "value"), [
    ("decision_period_s", float("nan")), ("gamma", 1.5), ("soc0", 0.0), ("soc0", 1.0),
    ("rls_forgetting", 0.0), ("obs_noise_mps", -0.1), ("max_time_s", float("inf")),
    ("drift_start_s", (5.0, 1.0)), ("action_mode", "Absolute"), ("random_signal_phase", 1),
    ("offset_range_mps", "5"), ("study_seed", 1.0), ("seed", 2**63),
])
def test_each_documented_rule_names_its_key(profile, key, value):
    """One bad value per rule of EnvConfig: the error names that key."""
    with pytest.raises((ValueError, TypeError)) as info:
        gym.make(ENV_ID, driver="idm", profile=profile, **{key: value})
    assert _names_a_key(info.value, {key}), str(info.value)


def test_a_huge_decision_period_is_refused_by_name(profile):
    """An absurd but finite decision period is a ValueError naming decision_period_s."""
    with pytest.raises(ValueError, match="decision_period_s"):
        gym.make(ENV_ID, driver="idm", profile=profile, decision_period_s=1e300,
                 max_time_s=1e300)


def test_a_numpy_integer_seed_resets_or_is_refused_by_name(profile):
    """A seed the config accepts seeds the first reset."""
    try:
        env = gym.make(ENV_ID, driver="koopman:17", profile=profile, seed=np.int64(3))
    except (ValueError, TypeError) as e:
        assert _names_a_key(e, {"seed"})
        return
    obs, _ = env.reset()
    assert env.observation_space.contains(obs)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_a_tiny_forgetting_factor_is_refused_by_name_or_runs(profile):
    """Every forgetting factor the config accepts gives an online model that resets."""
    try:
        env = gym.make(ENV_ID, driver="koopman:17", profile=profile, online_model=True,
                       rls_forgetting=5e-324)
    except ValueError as e:
        assert "rls_forgetting" in str(e)
        return
    env.reset(seed=0)
    _, reward, *_ = env.step(np.zeros(1, np.float32))
    assert np.isfinite(reward)


@pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore:.*reward is an inf value")
@pytest.mark.parametrize(("key", "value"), [("speeding_penalty", 1e308),
                                            ("mdot_norm_gps", 1e-308)])
def test_finite_weights_give_finite_rewards(profile, key, value):
    """Any accepted weight gives finite rewards (or is refused by name)."""
    try:
        env = gym.make(ENV_ID, driver="koopman:17", profile=profile, action_mode="absolute",
                       decision_period_s=30.0, max_time_s=300.0, **{key: value})
    except ValueError as e:
        assert key in str(e)
        return
    env.reset(seed=0)
    for _ in range(10):
        _, reward, terminated, truncated, _ = env.step(np.ones(1, np.float32))
        assert np.isfinite(reward)
        if terminated or truncated:
            break
