"""Behaviour of the advisors, the evaluation rollouts and the training pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from agents.baselines import DPAdvisor, SpeedLimitAdvisor
from agents.common import PerfectFollower, evaluate, make_env, run_episode, summarise
from agents.mpc import MPCAdvisor
from agents.training import (
    SHIPPED_POLICIES,
    PolicyAdvisor,
    TrainSettings,
    latest_checkpoint,
    make_vec_env,
    seat_ids,
    train,
)

SHORT = {"max_time_s": 40.0}


def test_dp_advisor_shows_the_dp_profile():
    adv = DPAdvisor()
    env = make_env(adv, "koopman:18", **SHORT)
    fleet = env.unwrapped.fleet
    obs, _ = env.reset(seed=3)
    for _ in range(30):
        s, v = fleet.s.copy(), fleet.v.copy()
        expected = float(fleet.profile.speed_at(s + np.maximum(v, 3.0) * 1.0)[0])
        cap = float(fleet.route.speed_cap_at(s)[0])
        action, _ = adv.predict(obs)
        assert action.shape == (1,) and action[0] == 0.0
        obs, _, term, trunc, info = env.step(action)
        assert info["advisory_mps"] == pytest.approx(min(expected, cap), abs=1e-9)
        if term or trunc:
            break


def test_speed_limit_advisor_never_exceeds_the_limit():
    adv = SpeedLimitAdvisor()
    env = make_env(adv, "koopman:17", max_time_s=120.0)
    fleet = env.unwrapped.fleet
    obs, _ = env.reset(seed=0)
    shown = []
    for _ in range(120):
        limit = float(fleet.route.speed_limit_at(fleet.s)[0])
        obs, _, term, trunc, info = env.step(adv.predict(obs)[0])
        assert info["advisory_mps"] <= limit + 1e-9
        shown.append(info["advisory_mps"] / limit)
        if term or trunc:
            break
    assert max(shown) == pytest.approx(1.0)  # it does show the limit itself


def test_baselines_predict_batches():
    obs = np.zeros((5, 20), dtype=np.float32)
    assert DPAdvisor().predict(obs)[0].shape == (5, 1)
    assert np.all(SpeedLimitAdvisor().predict(obs)[0] == 1.0)


def test_mpc_advisor_acts_in_range_and_is_deterministic():
    adv = MPCAdvisor()
    env = make_env(adv, "koopman:18", online_model=False, **SHORT)
    obs, _ = env.reset(seed=1)
    acts = []
    for _ in range(20):
        a, _ = adv.predict(obs)
        assert -1.0 <= a[0] <= 1.0
        acts.append(a[0])
        obs, *_ = env.step(a)
    costs = adv.plan_costs(obs)
    assert costs.shape == (adv.settings.n_candidates,) and np.all(np.isfinite(costs))
    assert adv.decide(obs) == adv.decide(obs)
    with pytest.raises(RuntimeError):
        MPCAdvisor().predict(obs)


def test_perfect_follower_tracks_the_dp_profile():
    env = make_env(DPAdvisor(), PerfectFollower(), max_time_s=30.0)
    ep = run_episode(DPAdvisor(), env, seed=0, record=True)
    tr = ep.trace
    prof = env.unwrapped.fleet.profile
    moving = tr["s_m"] > 5.0
    err = tr["v_mps"][moving] - np.asarray(prof.speed_at(tr["s_m"][moving]))
    assert np.max(np.abs(err)) < 0.2
    assert ep.metrics["J"] > 0 and ep.metrics["violations"] == 0


def test_evaluation_rows_and_return_identity():
    per_ep, traces = evaluate({"dp": lambda d: DPAdvisor()}, ["koopman:17"], 2, seed=5,
                              perfect=False, record_driver="koopman:17", progress=False,
                              **SHORT)
    assert len(per_ep) == 2 and set(per_ep.seed) == {5, 6}
    assert np.allclose(per_ep["return"], -(per_ep.J + per_ep.penalties))
    table = summarise(per_ep)
    assert len(table) == 1 and table.episodes.iloc[0] == 2
    assert "dp" in traces


def test_evaluate_script_writes_table_and_figures(tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "evaluate_script", Path(__file__).resolve().parents[2] / "scripts" / "evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    import agents.common as common

    orig = common.evaluate

    def short(*a, **k):
        return orig(*a, progress=False, **SHORT, **k)

    mod.evaluate = short
    table = mod.main(["--advisors", "dp,speed_limit", "--drivers", "18", "--episodes", "1",
                      "--out", str(tmp_path)])
    assert set(table.advisor) == {"dp", "speed_limit", "perfect"}
    for name in ("results.csv", "results.md", "J_by_driver.png", "speed_driver18.png"):
        assert (tmp_path / name).exists()
    import pandas as pd

    csv = pd.read_csv(tmp_path / "results.csv")
    for col in ("advisor", "driver", "J", "fuel_g", "battery_kwh", "trip_time_s",
                "compliance_rmse_mph", "violations", "mpge", "eq_fuel_g"):
        assert col in csv


def test_seat_ids_hold_out_the_evaluation_drivers():
    ids = seat_ids("population")
    assert 17 not in ids and 18 not in ids and len(ids) == 16
    assert seat_ids("koopman:18") is None
    with pytest.raises(ValueError):
        seat_ids("3,40")
    with pytest.raises(ValueError):
        TrainSettings(algo="dqn")
    with pytest.raises(ValueError, match="warm_start"):
        TrainSettings(warm_start="bc")
    with pytest.raises(ValueError, match="algo='ppo'"):
        TrainSettings(algo="sac", warm_start="mpc")


def test_multi_driver_env_steps_all_seats():
    venv = make_vec_env("1,2,3", 4, seed=0, **SHORT)
    obs = venv.reset()
    assert obs.shape == (4, 20)
    obs, rew, done, infos = venv.step(np.zeros((4, 1), dtype=np.float32))
    assert rew.shape == (4,) and len(infos) == 4
    assert [i["driver"] for i in infos] == ["koopman:1", "koopman:1", "koopman:2", "koopman:3"]


def test_an_oracle_population_seats_the_people():
    venv = make_vec_env("1,2", 2, seed=0, population_seat="human", **SHORT)
    venv.reset()
    _, _, _, infos = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert [i["driver"] for i in infos] == ["human:1", "human:2"]


@pytest.mark.parametrize("kwargs, match", [
    ({"population_seat": "ghost"}, "population_seat: 'ghost' is not one of"),
    ({"driver": "18", "population_seat": "human"}, "driver='human:<id>'"),
])
def test_bad_population_seats_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainSettings(**{"driver": "population", **kwargs})


def test_training_checkpoints_and_resume(tmp_path):
    st = TrainSettings(driver="18", timesteps=256, n_envs=4, n_steps=32, batch_size=64,
                       n_epochs=1, checkpoint_every=128, out=str(tmp_path), progress=False,
                       warm_start="none")
    first = train(st, **SHORT)
    assert first.timesteps == 256 and first.policy_path.exists()
    ckpt = latest_checkpoint(tmp_path, "ppo")
    assert ckpt is not None and ckpt.name == "ppo_256_steps.zip"
    again = train(TrainSettings(**{**st.__dict__, "timesteps": 384, "resume": True}), **SHORT)
    assert again.resumed_from == ckpt and again.timesteps == 384
    assert (tmp_path / "logs" / "progress.csv").exists()
    adv = PolicyAdvisor(again.policy_path)
    a, _ = adv.predict(np.zeros(20, dtype=np.float32))
    assert a.shape == (1,)


@pytest.mark.parametrize("kind", sorted(SHIPPED_POLICIES))
def test_shipped_policies_load_and_run(kind):
    from agents.training import shipped_policy

    adv = shipped_policy(kind)
    env = make_env(adv, "koopman:18", **SHORT)
    ep = run_episode(adv, env, seed=0)
    assert np.isfinite(ep.metrics["J"])


def test_sac_trains_and_resumes(tmp_path):
    st = TrainSettings(driver="17", algo="sac", timesteps=64, n_envs=2, batch_size=32,
                       checkpoint_every=32, out=str(tmp_path), progress=False,
                       warm_start="none")
    assert train(st, **SHORT).timesteps == 64
    again = train(TrainSettings(**{**st.__dict__, "timesteps": 96, "resume": True}), **SHORT)
    assert again.timesteps == 96 and again.resumed_from is not None


def test_dagger_labels_are_the_mpc_teachers_actions():
    from agents.warmstart import label, mpc_teacher

    teacher = mpc_teacher(SHORT)
    adv = MPCAdvisor()
    env = make_env(adv, "koopman:18", online_model=False, **SHORT)
    obs, _ = env.reset(seed=2)
    rows = []
    for _ in range(5):
        rows.append(obs)
        obs, *_ = env.step(adv.predict(obs)[0])
    y = label(teacher, np.asarray(rows))
    assert y.shape == (5, 1)
    assert np.allclose(y[:, 0], [adv.decide(r) for r in rows])


def test_warm_start_clones_the_teacher_and_saves_it(tmp_path):
    import json

    st = TrainSettings(driver="18", timesteps=64, n_envs=2, n_steps=32, batch_size=64,
                       n_epochs=1, checkpoint_every=64, out=str(tmp_path), progress=False,
                       bc_rounds=2, bc_steps=40, bc_epochs=40, bc_learning_rate=3e-3)
    res = train(st, **SHORT)
    assert res.warm_start.samples == 2 * 40 * 2
    assert (tmp_path / "bc_init.zip").exists()
    assert json.loads((tmp_path / "warm_start.json").read_text())["samples"] == 160
    # the clone fits the teacher's labels far better than always showing the DP advice; on
    # states of its own its 160 samples do not generalise (about as far from the MPC as
    # action 0 is), so that is not asked of it
    w = res.warm_start
    assert w.action_mse < 0.5 * w.label_mean_square
    assert json.loads((tmp_path / "warm_start.json").read_text())["label_mean_square"] == \
        pytest.approx(w.label_mean_square)
    # the saved zip loads as an advisor and advises within the action range
    adv = PolicyAdvisor(tmp_path / "bc_init.zip")
    env = make_env(adv, "koopman:18", **SHORT)
    obs, _ = env.reset(seed=0)
    action = adv.predict(obs)[0]
    assert action.shape == (1,) and -1.0 <= float(action[0]) <= 1.0


def test_a_held_policy_saves_its_hold_and_is_held_where_it_is_loaded(tmp_path):
    from agents.training import HOLD_ATTR

    st = TrainSettings(driver="18", timesteps=64, n_envs=2, n_steps=32, batch_size=64,
                       n_epochs=1, checkpoint_every=64, out=str(tmp_path), progress=False,
                       warm_start="none", hold_periods=4, gamma=0.99)
    res = train(st, **SHORT)
    adv = PolicyAdvisor(res.policy_path)
    assert adv.hold_periods == 4
    assert getattr(adv.model, HOLD_ATTR) == 4
    assert adv.model.gamma == pytest.approx(0.99 ** 4)
    # 64 decisions of 4 periods: each 40-period episode is 10 decisions
    assert res.timesteps == 64
    obs = np.random.default_rng(0).uniform(0, 1, (6, 20)).astype(np.float32)
    adv.bind(None)
    got = [adv.predict(obs * (k + 1) % 1.0)[0][:, 0] for k in range(8)]
    for k in range(8):
        assert np.array_equal(got[k], got[k - k % 4])  # held for 4 calls
    assert not np.array_equal(got[0], got[4])
    unheld = adv.model.predict(obs * 5 % 1.0, deterministic=True)[0][:, 0]
    assert np.array_equal(got[4], unheld)  # the 5th call asked the policy


def test_a_hold_that_is_not_a_positive_int_is_refused_by_the_settings():
    with pytest.raises(ValueError, match="hold_periods"):
        TrainSettings(hold_periods=0)
