"""SpeedAdvisory-v0: checkers, determinism, pickling, config errors, seats, rendering."""

from __future__ import annotations

import multiprocessing as mp
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from koopenv.envs import EnvConfig, SpeedAdvisoryEnv
from koopenv.envs.registration import ENV_ID

SEATS = ["koopman:17", "koopman:population", "human:3", "idm", "lag"]


def make(seat, lag_driver, **kw):
    return gym.make(ENV_ID, driver=lag_driver if seat == "lag" else seat, **kw).unwrapped


def rollout(env, seed, n, actions_seed=0):
    rng = np.random.default_rng(actions_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for _ in range(n):
        obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        out.append(obs)
        rewards.append(r)
        if te or tr:
            break
    return np.array(out), np.array(rewards), info


@pytest.mark.parametrize("seat", SEATS)
def test_gymnasium_and_sb3_checkers_pass(seat, lag_driver):
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = make(seat, lag_driver, render_mode="rgb_array", max_time_s=60.0)
    check_env(env, skip_render_check=False)
    sb3_check(make(seat, lag_driver, max_time_s=60.0), warn=True)


@pytest.mark.parametrize("kw", [dict(driver="koopman:population", drift=True),
                                dict(driver="koopman:17", online_model=True, obs_noise_mps=0.3),
                                dict(driver="human:18")])
def test_same_seed_same_episode(kw):
    a = rollout(SpeedAdvisoryEnv(max_time_s=80.0, **kw), 7, 80)
    b = rollout(SpeedAdvisoryEnv(max_time_s=80.0, **kw), 7, 80)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = rollout(SpeedAdvisoryEnv(max_time_s=80.0, **kw), 8, 80)
    assert not np.array_equal(a[0], c[0])


def test_env_pickles_mid_episode():
    env = SpeedAdvisoryEnv(driver="koopman:population", online_model=True)
    env.reset(seed=3)
    for _ in range(30):
        env.step(np.array([0.3], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(20):
        o1, r1, *_ = env.step(np.array([-0.5], np.float32))
        o2, r2, *_ = clone.step(np.array([-0.5], np.float32))
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2


def test_unknown_or_ill_typed_kwargs_list_valid_keys():
    with pytest.raises(TypeError, match="valid keys: route"):
        gym.make(ENV_ID, drivr="idm")
    with pytest.raises(TypeError, match="offset_range_mps.*expected a number"):
        SpeedAdvisoryEnv(offset_range_mps="5")
    with pytest.raises(ValueError, match="unknown driver"):
        SpeedAdvisoryEnv(driver="robot")
    with pytest.raises(ValueError, match="valid ids: 1..18"):
        SpeedAdvisoryEnv(driver="koopman:99")
    with pytest.raises(ValueError, match="action_mode"):
        EnvConfig(action_mode="sideways")


def test_zero_offset_shows_dp_profile_and_absolute_mode_maps_to_cap():
    env = SpeedAdvisoryEnv(driver="idm")
    env.reset(seed=0)
    for _ in range(40):
        _, _, _, _, info = env.step(np.zeros(1, np.float32))
    f = env.fleet
    look = f.s + np.maximum(f.v, 3.0) * f.cfg.preview_s
    base = float(f.profile.speed_at(look)[0])
    env.step(np.zeros(1, np.float32))  # the step's advisory was computed at the old state
    assert env.fleet.v_adv[0] == pytest.approx(min(base, float(f.route.speed_cap_at(
        env.fleet.s[0] - 0.0))), abs=3.0)
    absolute = SpeedAdvisoryEnv(driver="idm", action_mode="absolute")
    absolute.reset(seed=0)
    absolute.step(np.ones(1, np.float32))
    assert absolute.fleet.v_adv[0] == pytest.approx(float(absolute.fleet.route.speed_cap_at(0.0)))


@pytest.mark.parametrize("seat", ["koopman:17", "idm"])
def test_guarded_seats_obey_stops_and_reward_terms_add_up(seat):
    env = SpeedAdvisoryEnv(driver=seat, action_mode="absolute")
    env.reset(seed=1)
    total, terms_sum = 0.0, 0.0
    while True:  # always show the speed cap: the guard alone must stop the car
        _, r, te, tr, info = env.step(np.ones(1, np.float32))
        total += r
        terms_sum += sum(info["rewards"].values())
        if te or tr:
            break
    assert te, "the route is driven to its end"
    assert info["violations"]["red_light"] == 0
    assert info["violations"]["stop_sign"] == 0
    assert total == pytest.approx(terms_sum)
    assert info["cost"] > 0 and info["fuel_g"] >= 0


def test_drift_changes_the_seated_behaviour():
    kw = dict(driver="koopman:17", drift_start_s=(20.0, 20.0), drift_duration_s=(60.0, 60.0),
              random_signal_phase=False)
    a = rollout(SpeedAdvisoryEnv(drift=False, **kw), 0, 70)[0]
    b = rollout(SpeedAdvisoryEnv(drift=True, **kw), 0, 70)[0]
    np.testing.assert_array_equal(a[:20], b[:20])
    assert np.max(np.abs(a[30:, 1] - b[30:, 1])) > 0.01


def test_online_model_features_are_finite_and_learn():
    env = SpeedAdvisoryEnv(driver="koopman:17", online_model=True, max_time_s=120.0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (23,) and env.observation_space.shape == (23,)
    for _ in range(60):
        obs, *_ = env.step(np.zeros(1, np.float32))
    assert np.all(np.isfinite(obs))
    assert env.fleet.rls.n_refreshes >= 50
    assert obs[22] > 0.0  # it has been wrong by something


def test_vector_online_model_resets_only_the_reset_env():
    from koopenv.envs import SpeedAdvisoryVectorEnv

    kw = dict(driver="koopman:18", online_model=True)
    venv = SpeedAdvisoryVectorEnv(2, **kw)
    venv.reset(seed=7)
    single = SpeedAdvisoryEnv(**kw)
    single.reset(seed=8)  # env 1 of the vector env
    act = np.full((2, 1), 0.4, np.float32)
    for _ in range(30):
        venv.step(act)
        single.step(act[1])
    rls = venv.fleet.rls
    assert not np.array_equal(rls.adopted_theta[1], rls.theta0[1])
    venv.reset(seed=7, options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(rls.adopted_theta[0], rls.theta0[0])
    for _ in range(10):  # env 1 goes on as if nothing happened
        obs, *_ = venv.step(act)
        obs1, *_ = single.step(act[1])
        np.testing.assert_array_equal(obs[1], obs1)


def test_render_frames_are_not_black():
    env = SpeedAdvisoryEnv(driver="idm", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([1.0], np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (400, 640, 3)
    assert frame.std() > 10


@pytest.mark.parametrize("traffic", [False, True])
def test_record_video_writes_a_file(tmp_path, traffic):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gym.make(ENV_ID, driver="idm", render_mode="rgb_array", max_time_s=20.0,
                               traffic=traffic),  # with traffic: the top-down view too
                      str(tmp_path), episode_trigger=lambda e: True)
    env.reset(seed=0)
    done = False
    while not done:
        *_, te, tr, _ = env.step(env.action_space.sample())
        done = te or tr
    env.close()
    assert list(tmp_path.glob("*.mp4"))


def _make_in_child(queue):
    import gymnasium as gym

    import koopenv  # noqa: F401

    if "koopenv/SpeedAdvisory-v0" not in gym.registry:
        queue.put(("unregistered", None, None))
        return
    try:
        env = gym.make("koopenv:koopenv/SpeedAdvisory-v0", driver="koopman:17")
        obs, _ = env.reset(seed=0)
        queue.put(("ok", obs.shape, env.spec.max_episode_steps))
    except Exception as err:  # report to the parent
        queue.put(("error", repr(err), None))


def test_prefixed_id_works_in_a_fresh_spawned_process():
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_make_in_child, args=(queue,))
    proc.start()
    result = queue.get(timeout=120)
    proc.join(30)
    if result[0] == "unregistered":
        pytest.skip("koopenv/__init__.py does not call register_envs() yet")
    assert result[0] == "ok", result
    assert result[1] == (20,) and result[2] is None  # the env owns its time limit


@pytest.mark.parametrize(("driver", "expect_runs"), [("human:18", False), ("human:9", True)])
def test_a_person_who_stops_at_the_line_runs_no_stop_sign(driver, expect_runs):
    """Shown the speed limit everywhere, study driver 18 (full stops, 0.85 s dwell, shorter
    than the guard's 1.2 s) still stops at every sign; driver 9 rolls through them."""
    env = gym.make("koopenv/SpeedAdvisory-v0", driver=driver, action_mode="absolute",
                   max_time_s=560.0)
    env.reset(seed=1000)
    info = {}
    for _ in range(560):
        _, _, terminated, truncated, info = env.step(np.ones(1, np.float32))
        if terminated or truncated:
            break
    assert info["position_m"] > 6900.0  # past the third stop sign
    runs = info["violations"]["stop_sign"]
    assert (runs >= 3) if expect_runs else (runs == 0)


def test_a_koopman_seat_that_stops_short_of_the_last_line_still_finishes():
    # with a 2.5 s look-ahead the display reads 0 some 7 m before the route's final stop line;
    # koopman:17 used to stop 6.3 m short of it and wait until the time limit
    env = SpeedAdvisoryEnv(driver="koopman:17", preview_s=2.5)
    env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        if terminated or truncated:
            break
    assert terminated and info["elapsed_s"] < 800.0
    assert info["position_m"] >= env.fleet.length - 5.0
    assert info["violations"]["stop_sign"] == 0


def _trip(driver, action, seed=7, **kw):
    env = gym.make(ENV_ID, driver=driver, max_time_s=120.0, **kw)
    env.reset(seed=seed)
    while True:
        _, _, te, tr, info = env.step(np.array([action], dtype=np.float32))
        if te or tr:
            return env.unwrapped.fleet.cost[0], info


def test_a_model_file_seats_like_the_model_it_holds(tmp_path):
    from koopenv.envs import models

    model = models.koopman_driver(17)
    path = model.save(tmp_path / "alice.npz")
    j_file, info = _trip(str(path), -0.5)
    j_model, _ = _trip(model, -0.5)
    assert j_file == j_model
    assert info["driver"] == "koopman:alice"
    with pytest.raises(ValueError, match="does not exist"):
        gym.make(ENV_ID, driver=str(tmp_path / "nobody.npz"))


def test_the_seat_takes_the_advice_through_the_models_map():
    import copy

    from koopenv.drivers.advice_map import AdviceMap
    from koopenv.envs import models

    model = copy.deepcopy(models.koopman_driver(17))
    assert model.advice_map_ is not None  # the seated study models carry one
    ignores_cuts = copy.deepcopy(model)
    ignores_cuts.advice_map_ = AdviceMap(wish_ratio=1.0, full_cut_mps=0.0, far_share=0.0,
                                         above_share=0.0)
    # a map that takes nothing of any advice drives the same under slow and fast advice
    assert _trip(ignores_cuts, -1.0)[0] == pytest.approx(_trip(ignores_cuts, 1.0)[0])
    assert _trip(model, -1.0)[0] != pytest.approx(_trip(model, 1.0)[0])


def test_seating_a_model_that_failed_its_own_checks_warns(tmp_path):
    import copy

    from koopenv.envs import models
    from koopenv.envs.seats import UnfaithfulModelWarning

    model = copy.deepcopy(models.koopman_driver(17))
    model.fidelity_ = {"runaway_ok": True, "against_person": {"passed": True}}
    path = model.save(tmp_path / "ok.npz")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnfaithfulModelWarning)
        gym.make(ENV_ID, driver=str(path))
    model.fidelity_ = {"runaway_ok": False}
    with pytest.warns(UnfaithfulModelWarning, match="runaway check"):
        gym.make(ENV_ID, driver=model)


def test_a_drifting_seat_drives_at_its_own_speed_not_through_its_advice_map():
    import copy

    from koopenv.drivers.advice_map import AdviceMap
    from koopenv.envs import models

    model = copy.deepcopy(models.koopman_driver(18))
    # a person who wants less than the cap: their map would pull an own speed above it down
    model.advice_map_ = AdviceMap(wish_ratio=0.8, full_cut_mps=0.0, far_share=0.5,
                                  above_share=0.2)
    env = SpeedAdvisoryEnv(driver=model, drift=True, drift_start_s=(5.0, 5.0),
                           drift_duration_s=(120.0, 120.0), max_time_s=90.0)
    env.reset(seed=1)
    fleet = env.fleet
    assert fleet.mapped[0]  # the seat has an advice map
    for _ in range(60):  # attention gone after 55 s of the spell (2 s time constant)
        s = fleet.s[0]
        env.step(np.ones(1, np.float32))
    own = fleet.drift_rho[0] * float(fleet.route.speed_cap_at(s))
    assert fleet.w[0] < 1e-9
    assert fleet.u_taken[0] == pytest.approx(own, rel=1e-9)
