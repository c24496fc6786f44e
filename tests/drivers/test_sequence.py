"""The GRU driver model: deterministic fit, early stopping, files, errors, the seat."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from synthetic_driver import advisory, follow

from koopenv.drivers.evaluation import predict_horizons
from koopenv.drivers.sequence import (
    FORMAT_VERSION,
    AdaptSettings,
    GradientAdapter,
    SequenceDriverModel,
    SequenceSettings,
)
from koopenv.envs import SpeedAdvisoryEnv
from koopenv.envs.registration import ENV_ID, register_envs

TINY = SequenceSettings(hidden=8, window_s=2.0, batch_size=16, max_epochs=2, patience=2,
                        learning_rate=1e-2, val_horizon_s=5.0, seed=3)
"""Settings of a fit that takes about a second."""


@pytest.fixture(scope="module")
def data():
    u = advisory(3, 40.0, seed=1)
    x = follow(u, seed=2)
    return [x[0], x[1]], [u[0], u[1]], ([x[2]], [u[2]])


@pytest.fixture(scope="module")
def fitted(data):
    xs, us, val = data
    return SequenceDriverModel(TINY, device="cpu").fit(xs, us, validation=val)


def test_fit_is_deterministic_under_its_seed(data, fitted):
    xs, us, val = data
    again = SequenceDriverModel(TINY, device="cpu").fit(xs, us, validation=val)
    for k, w in fitted.weights_.items():
        np.testing.assert_array_equal(again.weights_[k], w)
    other = SequenceDriverModel(dataclasses.replace(TINY, seed=4), device="cpu").fit(
        xs, us, validation=val)
    assert not np.array_equal(other.weights_["w_hh"], fitted.weights_["w_hh"])
    assert fitted.n_parameters_ == sum(w.size for w in fitted.weights_.values())
    assert fitted.n_samples_ == sum(len(x) - 1 for x in xs)
    assert [h["epoch"] for h in fitted.history_] == list(range(fitted.n_epochs_ + 1))


def test_fit_leaves_the_global_torch_rng_alone(data):
    xs, us, val = data
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    SequenceDriverModel(TINY, device="cpu").fit(xs, us, validation=val)
    np.testing.assert_array_equal(torch.rand(3), expected)


def test_early_stopping_stops_and_keeps_the_best_epoch(data):
    xs, us, val = data
    st = dataclasses.replace(TINY, max_epochs=20, patience=2, min_improvement=0.9)
    m = SequenceDriverModel(st, device="cpu").fit(xs, us, validation=val)
    assert m.stopped_early_ and m.n_epochs_ == 2 < st.max_epochs
    scores = [h["val_score"] for h in m.history_]
    assert m.best_score_ == scores[m.best_epoch_]
    # the kept weights score what the history says their epoch scored
    assert m._score(*val) == pytest.approx(m.best_score_, rel=1e-12)


def test_numpy_inference_equals_the_torch_network(data, fitted):
    x, u = data[2][0][0], data[2][1][0]
    net = fitted.torch_module()
    scale = np.array([fitted.settings.speed_scale, fitted.settings.force_scale])
    with torch.no_grad():
        out = net.rollout(torch.tensor(x[:1] / scale, dtype=torch.float32),
                          torch.tensor(u[None, :-1] / scale[0], dtype=torch.float32),
                          torch.tensor(fitted.delta_scale_, dtype=torch.float32))
    np.testing.assert_allclose(out.numpy()[0] * scale, fitted.simulate(x[0], u[:-1]),
                               rtol=1e-4, atol=1e-2)


def test_prediction_contracts(data, fitted):
    x, u = data[2][0][0], data[2][1][0]
    one = fitted.predict_one_step(x, u)
    assert one.shape == (len(x) - 1, 2)
    np.testing.assert_array_equal(one[0], fitted.simulate(x[0], u[:2])[1])
    sim = fitted.simulate_horizons(x, u, 5.0)
    h = 200
    np.testing.assert_array_equal(sim[::h], x[::h])
    np.testing.assert_allclose(sim[:h], fitted.simulate(x[0], u)[:h], rtol=1e-12)
    # the project's horizon protocol accepts the model's predictor
    res = predict_horizons(fitted.predictor(u), x, start=0, stop=len(x), horizon_s=5.0)
    np.testing.assert_allclose(res.predicted, sim, rtol=1e-12)
    batch = fitted.simulate(np.stack([x[0], x[10]]), u[:50])
    np.testing.assert_array_equal(batch[1], fitted.simulate(x[10], u[:50]))


def test_save_load_round_trip_gives_identical_predictions(tmp_path, data, fitted):
    path = fitted.save(tmp_path / "gru.npz")
    back = SequenceDriverModel.load(path)
    x, u = data[2][0][0], data[2][1][0]
    np.testing.assert_array_equal(back.simulate(x[0], u), fitted.simulate(x[0], u))
    np.testing.assert_array_equal(back.predict_one_step(x, u), fitted.predict_one_step(x, u))
    assert back.settings == fitted.settings
    assert back.best_epoch_ == fitted.best_epoch_ and back.history_ == fitted.history_


def test_damaged_or_foreign_files_are_named(tmp_path, fitted, damage):
    path = fitted.save(tmp_path / "gru.npz")
    damage(path, "truncated")
    with pytest.raises(ValueError, match="gru.npz"):
        SequenceDriverModel.load(path)
    bad = tmp_path / "v2.npz"
    fitted.save(bad)
    data = dict(np.load(bad))
    data["metadata_json"] = np.array(str(data["metadata_json"]).replace(
        f'"format_version": {FORMAT_VERSION}', '"format_version": 99'))
    np.savez(bad, **data)
    with pytest.raises(ValueError, match="format version 99"):
        SequenceDriverModel.load(bad)
    nan = tmp_path / "nan.npz"
    fitted.save(nan)
    data = dict(np.load(nan))
    data["w_hh"] = data["w_hh"] * np.nan
    np.savez(nan, **data)
    with pytest.raises(ValueError, match="non-finite"):
        SequenceDriverModel.load(nan)


def test_bad_input_gives_clear_errors(data, fitted):
    xs, us, val = data
    model = SequenceDriverModel(TINY, device="cpu")
    with pytest.raises(RuntimeError, match="not fitted"):
        model.simulate(np.zeros(2), np.zeros(5))
    with pytest.raises(ValueError, match=r"shape \(T, 2\)"):
        model.fit([np.zeros((50, 3))], [np.zeros(50)], validation=val)
    with pytest.raises(ValueError, match=r"u must have shape \(50,\)"):
        model.fit([np.zeros((50, 2))], [np.zeros(49)], validation=val)
    nan = xs[0].copy()
    nan[5, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        model.fit([nan], [us[0]], validation=val)
    with pytest.raises(ValueError, match="validation: trajectory 0"):
        model.fit(xs, us, validation=([np.zeros((1, 2))], [np.zeros(1)]))
    with pytest.raises(ValueError, match="x0 must have shape"):
        fitted.simulate(np.zeros(3), np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        fitted.simulate(np.zeros(2), np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="hidden"):
        SequenceSettings(hidden=0)
    with pytest.raises(ValueError, match="hidden units"):
        SequenceDriverModel(dataclasses.replace(TINY, hidden=4), device="cpu").fit(
            xs, us, validation=val, init_from=fitted)


def test_fine_tuning_starts_from_the_given_model(data, fitted):
    xs, us, val = data
    st = dataclasses.replace(TINY, max_epochs=1, learning_rate=1e-9)
    tuned = SequenceDriverModel(st, device="cpu").fit(xs, us, validation=val, init_from=fitted)
    np.testing.assert_allclose(tuned.weights_["w_hh"], fitted.weights_["w_hh"], atol=1e-6)
    np.testing.assert_array_equal(tuned.delta_scale_, fitted.delta_scale_)


def test_gradient_adapter_refreshes_once_per_block_and_is_deterministic(data, fitted):
    x, u = data[2][0][0], data[2][1][0]

    def run():
        ad = GradientAdapter(fitted, AdaptSettings(steps=2, memory_s=2.0))
        ad.update_trajectory(x[:121], u[:121])
        ad.update_trajectory(x[120:241], u[120:241])
        return ad

    a, b = run(), run()
    assert a.n_refreshes == 240 // 40
    for k, w in a.model.weights_.items():
        np.testing.assert_array_equal(b.model.weights_[k], w)
    assert not np.array_equal(a.model.weights_["w_hh"], fitted.weights_["w_hh"])
    np.testing.assert_array_equal(a.offline.weights_["w_hh"], fitted.weights_["w_hh"])


def _episode(env, seed):
    obs, _ = env.reset(seed=seed)
    rewards = []
    while True:
        obs, r, term, trunc, info = env.step(np.full(1, 0.3, np.float32))
        rewards.append(r)
        if term or trunc:
            return np.array(rewards), obs, info


def test_the_seat_runs_an_episode_deterministically(fitted):
    register_envs()
    env = gym.make(ENV_ID, driver=fitted.seat(), max_time_s=40.0)
    r1, o1, info = _episode(env, 5)
    r2, o2, _ = _episode(env, 5)
    assert len(r1) == 40 and np.all(np.isfinite(r1)) and np.all(np.isfinite(o1))
    assert info["driver"] == "gru"
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(o1, o2)


def test_the_seat_in_a_vector_env_equals_single_envs(fitted):
    register_envs()
    n = 3
    kw = dict(driver=fitted.seat(), max_time_s=20.0)
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    envs = [SpeedAdvisoryEnv(**kw) for _ in range(n)]
    obs, _ = venv.reset(seed=11)
    np.testing.assert_array_equal(obs, np.array([e.reset(seed=11 + i)[0]
                                                 for i, e in enumerate(envs)]))
    rng = np.random.default_rng(0)
    pending = np.zeros(n, dtype=bool)
    for _ in range(45):  # past the first autoreset
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs, rew, term, trunc, _ = venv.step(act)
        for i, env in enumerate(envs):
            if pending[i]:
                o, r = env.reset()[0], 0.0
            else:
                o, r, *_ = env.step(act[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r
        pending = term | trunc


@pytest.mark.slow
def test_the_baseline_script_writes_its_tables(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    import sequence_baseline as sb

    sb.main(sb.parse_args(["--out", str(tmp_path), "--max-epochs", "1",
                           "--fidelity-drivers", "18"]))
    for name in ("sequence_baseline.md", "sequence_models.csv", "sequence_accuracy.csv",
                 "sequence_online.csv", "sequence_fidelity.csv",
                 "sequence_fidelity_summary.csv", "fig_sequence_baseline.png"):
        assert (tmp_path / name).stat().st_size > 0
