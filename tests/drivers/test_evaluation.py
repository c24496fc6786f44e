"""The paper's evaluation protocol: re-initialised horizons, causal online model, retraining."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_driver as sd

from koopenv.drivers import KoopmanDriverModel, RLSKoopman
from koopenv.drivers.evaluation import (
    koopman_one_step,
    koopman_predictor,
    predict_horizons,
    predict_horizons_online,
    time_retraining,
)


@pytest.fixture(scope="module")
def offline_and_changed():
    """A model fitted on 4 followers, and a log of a driver who is slower and more sluggish."""
    xs, us = sd.dataset(n_drivers=4, duration_s=300, seed=3)
    model = KoopmanDriverModel(preview_s=0.9).fit(xs, us)
    u = sd.advisory(1, 300, 11)[0]
    x = sd.follow(u[None], gain_per_s=0.25, tau_f_s=0.8, seed=5)[0]
    return model, xs, us, x, u


def test_windows_restart_from_measurement():
    x = np.cumsum(np.ones((100, 2)), axis=0)
    calls = []

    def frozen(x0, k0, k1):  # predicts "nothing changes"
        calls.append((k0, k1))
        return np.repeat(x0[None], k1 - k0 + 1, axis=0)

    res = predict_horizons(frozen, x, start=10, stop=95, horizon_s=0.5, dt=0.025)  # 20 samples
    assert calls == [(10, 29), (30, 49), (50, 69), (70, 89), (90, 94)]
    np.testing.assert_array_equal(res.predicted[[0, 20, 40, 60, 80]], x[[10, 30, 50, 70, 90]])
    assert res.predicted.shape == (85, 2)


def test_perfect_predictor_has_zero_error():
    x = np.random.default_rng(0).normal(size=(400, 2))
    res = predict_horizons(lambda x0, k0, k1: x[k0: k1 + 1], x, start=0, stop=400, horizon_s=2)
    np.testing.assert_array_equal(res.rmse, [0.0, 0.0])


def test_first_online_window_is_the_offline_forecast(offline_and_changed):
    model, _, _, x, u = offline_and_changed
    off = predict_horizons(koopman_predictor(model, u), x, start=4000, stop=6000, horizon_s=10)
    on = predict_horizons_online(RLSKoopman(model), x, u, start=4000, stop=6000, horizon_s=10)
    np.testing.assert_allclose(on.predicted[:400], off.predicted[:400], rtol=0, atol=1e-9)
    assert on.n_refreshes == 40  # the 10 s before the last window start, one per second
    assert not np.allclose(on.predicted[400:], off.predicted[400:])


def test_online_beats_offline_on_a_changed_driver(offline_and_changed):
    model, _, _, x, u = offline_and_changed
    for horizon in (20.0, 5.0):
        off = predict_horizons(koopman_predictor(model, u), x, start=4000, stop=8600,
                               horizon_s=horizon)
        on = predict_horizons_online(RLSKoopman(model, forgetting=0.9), x, u, start=4000,
                                     stop=8600, horizon_s=horizon)
        assert np.all(on.rmse < 0.8 * off.rmse), (horizon, on.rmse, off.rmse)


def test_retraining_refits_once_per_refresh(offline_and_changed):
    model, xs, us, x, u = offline_and_changed
    seconds, n = time_retraining(model, xs[:1], us[:1], x, u, start=4000, stop=4210)
    assert n == 5 and seconds > 0


@pytest.mark.parametrize("kw", [dict(start=5, stop=5), dict(start=-1, stop=10),
                                dict(start=0, stop=10**6)])
def test_bad_segment_is_an_error(kw):
    with pytest.raises(ValueError, match="segment"):
        predict_horizons(lambda x0, k0, k1: None, np.zeros((100, 2)), horizon_s=1.0, **kw)


def test_bad_horizon_is_an_error():
    with pytest.raises(ValueError, match="horizon_s"):
        predict_horizons(lambda x0, k0, k1: None, np.zeros((100, 2)), start=0, stop=50,
                         horizon_s=0.0)


def test_koopman_one_step_is_the_fit_s_one_step_residual(offline_and_changed):
    model, xs, us, _, _ = offline_and_changed
    err = np.concatenate([koopman_one_step(model, x, u) - x[1:]
                          for x, u in zip(xs, us, strict=True)])
    np.testing.assert_allclose(np.sqrt(np.mean(err**2, axis=0)), model.one_step_rmse_,
                               rtol=1e-6)
