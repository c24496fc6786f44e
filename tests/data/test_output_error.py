"""The operator fitted by output error of seat-like runs (koopenv.data.output_error)."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.data.output_error import (
    OutputErrorSettings,
    fit_output_error,
    output_error_windows,
)
from koopenv.drivers.advice_map import AdviceMap
from koopenv.drivers.koopman import KoopmanDriverModel

DT = 0.025
MASS_KG = 2000.0
"""Mass of the synthetic follower's car [kg]."""
TRACKING_GAIN_PER_S = 0.8
"""Its speed controller's gain [1/s] (a study person's order of magnitude)."""
PEDAL_TAU_S = 0.25
"""Its pedal lag [s]."""
DRAG_N_PER_MPS = 30.0
"""Linear road load [N/(m/s)], so that the follower is linear in ``[v, F, u]``."""
PEDAL = 1.0 - np.exp(-DT / PEDAL_TAU_S)
SETTINGS = OutputErrorSettings(horizon_s=5.0)


def _follower(seed: int, sigma_mps: float, minutes: float = 12.0):
    """A closed-loop follower, exactly linear in the degree-1 observables: a pedal lag on a
    proportional controller of the speed error ``u + n - v`` with an Ornstein-Uhlenbeck
    perception noise ``n`` (std ``sigma_mps``, 3 s), advice held 8-20 s."""
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 / DT)
    holds = rng.integers(int(8 / DT), int(20 / DT), size=n // 320 + 1)
    u = np.repeat(rng.uniform(4.0, 18.0, size=holds.size), holds)[:n]
    a = np.exp(-DT / 3.0)
    xi = rng.normal(size=n)
    noise = np.zeros(n)
    v, f = np.empty(n), np.empty(n)
    v[0], f[0] = u[0], DRAG_N_PER_MPS * u[0]
    for k in range(n - 1):
        noise[k + 1] = a * noise[k] + sigma_mps * np.sqrt(1 - a * a) * xi[k]
        err = u[k] + noise[k] - v[k]
        f[k + 1] = f[k] + PEDAL * (MASS_KG * TRACKING_GAIN_PER_S * err
                                   + DRAG_N_PER_MPS * v[k] - f[k])
        v[k + 1] = v[k] + DT / MASS_KG * (f[k] - DRAG_N_PER_MPS * v[k])
    return np.column_stack([v, f]), u


def _true_force_step(steps: int = 40, step_mps: float = 2.0) -> float:
    """The follower's noise-free force change ``steps`` samples after an advice step [N]."""
    v = 10.0  # at rest on the advice 10 m/s, which then steps up
    f = f0 = DRAG_N_PER_MPS * v
    for _ in range(steps):
        err = 10.0 + step_mps - v
        f, v = (f + PEDAL * (MASS_KG * TRACKING_GAIN_PER_S * err + DRAG_N_PER_MPS * v - f),
                v + DT / MASS_KG * (f - DRAG_N_PER_MPS * v))
    return f - f0


def _force_step(model: KoopmanDriverModel, steps: int = 40, step_mps: float = 2.0) -> float:
    _, gains = model.period_plan(steps)
    return float(gains[-1] * model.force_scale / model.speed_scale * step_mps)


@pytest.fixture(scope="module")
def noisy():
    x, u = _follower(0, sigma_mps=1.5)
    ls = KoopmanDriverModel(degree=1, preview_s=0.0).fit([x], [u])
    return x, u, ls, fit_output_error(ls, [x], [u], settings=SETTINGS)


def test_noise_free_data_of_a_model_in_the_span_keep_the_exact_least_squares_operator():
    x, u = _follower(1, sigma_mps=0.0, minutes=6.0)
    ls = KoopmanDriverModel(degree=1, preview_s=0.0).fit([x], [u])
    oe = fit_output_error(ls, [x], [u], settings=SETTINGS)
    assert oe.output_error_loss_start_ < 1e-12
    np.testing.assert_allclose(oe.A_scaled_, ls.A_scaled_, atol=1e-8)
    np.testing.assert_allclose(oe.B_scaled_, ls.B_scaled_, atol=1e-8)
    assert _force_step(oe) == pytest.approx(_true_force_step(), rel=1e-6)


def test_output_error_undoes_most_of_the_closed_loop_bias_of_least_squares(noisy):
    _, _, ls, oe = noisy
    truth = _true_force_step()
    # the perception noise moves the speed, so one-step least squares credits the state
    # with what the advice did and answers a step too weakly
    assert _force_step(ls) < 0.92 * truth
    assert abs(_force_step(oe) - truth) < 0.5 * abs(_force_step(ls) - truth)
    assert oe.output_error_loss_ < 0.8 * oe.output_error_loss_start_
    assert oe.spectral_radius_ <= 1.0


def test_the_fit_is_deterministic_and_leaves_torch_threads_as_they_were(noisy):
    import torch

    x, u, ls, oe = noisy
    before = torch.get_num_threads()
    again = fit_output_error(ls, [x], [u], settings=SETTINGS)
    assert torch.get_num_threads() == before
    np.testing.assert_array_equal(again.A_scaled_, oe.A_scaled_)
    np.testing.assert_array_equal(again.B_scaled_, oe.B_scaled_)


def test_a_template_with_an_advice_map_keeps_it_and_needs_the_caps():
    x, u = _follower(2, sigma_mps=0.5, minutes=3.0)
    template = KoopmanDriverModel(degree=1, preview_s=0.0).fit([x], [u])
    template.advice_map_ = AdviceMap(1.0, 20.0, 1.0, 1.0)  # the identity below 20 m/s of cut
    with pytest.raises(ValueError, match="caps"):
        fit_output_error(template, [x], [u])
    quick = OutputErrorSettings(horizon_s=2.0, max_iter=3)
    oe = fit_output_error(template, [x], [u], [np.full(len(u), 30.0)], settings=quick)
    assert oe.advice_map_ == template.advice_map_
    assert oe.output_error_settings_ == quick


@pytest.mark.parametrize("field, value", [("horizon_s", 0.0), ("period_s", np.nan),
                                          ("stride_s", -1.0), ("preview_s", -0.5),
                                          ("speed_weight", np.inf), ("max_iter", 0),
                                          ("max_iter", 2.5)])
def test_bad_settings_are_named_errors(field, value):
    with pytest.raises(ValueError, match=field):
        OutputErrorSettings(**{field: value})


def test_pieces_shorter_than_one_run_are_an_error():
    x, u = _follower(3, sigma_mps=0.0, minutes=0.1)  # 6 s
    with pytest.raises(ValueError, match="no piece is longer"):
        output_error_windows([x], [u], steps=400, stride=40)
    x0, xt, ut = output_error_windows([x], [u], steps=40, stride=40)
    assert xt.shape == (len(x0), 40, 2) and ut.shape == (len(x0), 40)
    np.testing.assert_array_equal(xt[1, 0], x[41])  # the state after the run's first sample
    np.testing.assert_array_equal(ut[1], u[40:80])
