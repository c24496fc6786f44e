"""RLS update of the Koopman operator: exactness, batching, tracking, wind-up guards."""

import numpy as np
import pytest
from synthetic_driver import dataset

from koopenv.drivers.koopman import KoopmanDriverModel, preview_input, spectral_radius
from koopenv.drivers.rls import RLSKoopman

pytestmark = pytest.mark.filterwarnings("ignore::koopenv.drivers.koopman.KoopmanFitWarning")


@pytest.fixture(scope="module")
def data():
    return dataset(n_drivers=4, duration_s=120.0, seed=3, noise_n=20.0)


@pytest.fixture(scope="module")
def offline(data):
    x, u = data
    return KoopmanDriverModel(preview_s=0.9).fit(x[:2], u[:2])


def rel_err(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("mode", ["block", "sample"])
def test_lambda_one_large_p0_is_batch_least_squares(offline, data, mode):
    x, u = data
    batch = KoopmanDriverModel(preview_s=0.9).fit(x[2], u[2])
    rls = RLSKoopman(offline, forgetting=1.0, p0=1e8, mode=mode)
    rls.update_trajectory(x[2], u[2])
    rls.flush()  # the last, partial second
    assert rel_err(rls.theta[0], batch._theta.T) < 1e-6


@pytest.mark.parametrize("mode", ["block", "sample"])
def test_sample_by_sample_equals_trajectory_call(offline, data, mode):
    x, u = data[0][3][:1001], data[1][3][:1001]
    u_in = preview_input(u, offline.preview_steps_)
    one = RLSKoopman(offline, mode=mode)
    refreshed = [one.update(x[k], u_in[k], x[k + 1]) for k in range(1000)]
    assert sum(refreshed) == 1000 // 40 == one.n_refreshes
    two = RLSKoopman(offline, mode=mode)
    two.update_trajectory(x[:357], u_in[:357], input_is_previewed=True)
    two.update_trajectory(x[356:], u_in[356:], input_is_previewed=True)
    np.testing.assert_allclose(two.theta, one.theta, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(two.adopted_theta, one.adopted_theta, rtol=1e-9, atol=1e-11)
    assert two.n_samples == one.n_samples == 1000


def test_block_of_one_sample_is_the_papers_update(offline, data):
    """Block recursion with b = 1 and no regularisation is Algorithm 1 (inversion lemma)."""
    x, u = data[0][2][:2001], data[1][2][:2001]
    kw = {"forgetting": 0.995, "update_every_s": 0.025, "p_max": np.inf}
    blk = RLSKoopman(offline, mode="block", **kw)
    smp = RLSKoopman(offline, mode="sample", **kw)
    blk.update_trajectory(x, u)
    smp.update_trajectory(x, u)
    assert rel_err(blk.theta, smp.theta) < 1e-7
    assert rel_err(blk.P, smp.P) < 1e-7


@pytest.mark.parametrize("mode", ["block", "sample"])
def test_batched_equals_loop_over_drivers(data, mode):
    x, u = data
    models = [KoopmanDriverModel(preview_s=0.9).fit(x[i], u[i]) for i in range(4)]
    seg_x = np.stack([xi[1000:2300] for xi in x[::-1]])
    seg_u = np.stack([ui[1000:2300] for ui in u[::-1]])
    batched = RLSKoopman(models, forgetting=0.9, mode=mode)
    assert batched.batched and batched.n_drivers == 4
    batched.update_trajectory(seg_x, seg_u)
    for i in range(4):
        single = RLSKoopman(models[i], forgetting=0.9, mode=mode)
        single.update_trajectory(seg_x[i], seg_u[i])
        np.testing.assert_allclose(batched.theta[i], single.theta[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batched.A_[i], single.A_, rtol=1e-10, atol=1e-12)
        assert batched.n_rejected[i] == single.n_rejected[0]
    x0 = seg_x[:, -1]
    sims = batched.simulate(x0, seg_u[:, :200])
    for i in range(4):
        np.testing.assert_allclose(sims[i], batched.model_of(i).simulate(x0[i], seg_u[i, :200]))


def linear_system(a, b, u, x0):
    """x_{k+1} = a x_k + b u_k (SI): representable exactly by a degree-1 Koopman model."""
    x = np.empty((len(u), 2))
    x[0] = x0
    for k in range(len(u) - 1):
        x[k + 1] = a @ x[k] + b * u[k]
    return x


@pytest.mark.parametrize("mode", ["block", "sample"])
def test_tracks_a_switching_operator(mode):
    rng = np.random.default_rng(5)
    u = np.repeat(rng.uniform(0.0, 25.0, 900), 20)  # new level every 0.5 s; 75 s + 375 s
    b = np.array([0.02, 120.0])
    a1 = np.array([[0.98, 1e-5], [-40.0, 0.9]])
    a2 = np.array([[0.95, 2e-5], [-80.0, 0.8]])
    x1 = linear_system(a1, b, u[:3000], [5.0, 0.0])
    x2 = linear_system(a2, b, u[3000:], x1[-1])
    off = KoopmanDriverModel(degree=1).fit(x1, u[:3000])
    np.testing.assert_allclose(off.A_, a1, rtol=1e-8, atol=1e-12)
    rls = RLSKoopman(off, forgetting=0.9, mode=mode)
    hist = rls.update_trajectory(x2, u[3000:], return_history=True)
    if mode == "block":  # memory ~10 s: the first regime still weighs 0.9^5 ~ 0.6 at 5 s
        assert rel_err(hist.theta_scaled[4, 0], rls.theta[0]) > 1e-3
    # block mode's regularised forgetting biases towards the offline operator by ~1e-5
    tol = 1e-4 if mode == "block" else 1e-6
    np.testing.assert_allclose(rls.A_, a2, rtol=tol, atol=1e-10)
    np.testing.assert_allclose(rls.B_[:, 0], b, rtol=tol)
    assert isinstance(rls.model, KoopmanDriverModel)
    np.testing.assert_allclose(rls.model.A_, rls.A_)


def test_tracks_a_driver_who_changes(data):
    """Nonlinear case: the driver's gain and lag change; RLS follows, the offline model not."""
    x, u = data
    from synthetic_driver import advisory, follow

    u_new = advisory(1, 120.0, seed=21)
    x_new = follow(u_new, gain_per_s=1.5, tau_f_s=0.15, noise_n=20.0, seed=22)[0]
    u_new = u_new[0]
    off = KoopmanDriverModel(preview_s=0.9).fit(x, u)
    rls = RLSKoopman(off, forgetting=0.9)
    rls.update_trajectory(x_new[:3600], u_new[:3600])
    test = (x_new[3600:], u_new[3600:])
    err_off = off.rmse(*test, horizon_s=5.0)
    err_rls = rls.model.rmse(*test, horizon_s=5.0)
    assert np.all(err_rls < 0.7 * err_off)


def constant_cruise(n_drivers, n_samples, seed):
    """Poorly exciting data: steady cruising at a constant advisory, tiny sensor noise."""
    rng = np.random.default_rng(seed)
    x = np.empty((n_drivers, n_samples, 2))
    x[..., 0] = 15.0 + 1e-4 * rng.standard_normal((n_drivers, n_samples))
    x[..., 1] = 330.0 + 1e-2 * rng.standard_normal((n_drivers, n_samples))
    return x, np.full((n_drivers, n_samples), 15.0)


@pytest.mark.parametrize("mode, n_drivers, n_samples", [
    ("block", 10, 100_000),  # 2500 blocks each
    ("sample", 1000, 1000),  # 0.9^-1000 ~ 1e46 without a guard
])
def test_million_poorly_exciting_samples_stay_finite_and_stable(offline, mode, n_drivers,
                                                                n_samples):
    x, u = constant_cruise(n_drivers, n_samples, seed=1)
    rls = RLSKoopman(offline, forgetting=0.9, mode=mode, n_drivers=n_drivers)
    rls.update_trajectory(x, u)
    assert rls.n_samples == n_samples - 1
    assert np.all(np.isfinite(rls.theta)) and np.all(np.isfinite(rls.P))
    assert np.max(np.linalg.eigvalsh(rls.P)) <= rls.p_max * (1 + 1e-9)
    assert np.all(spectral_radius(rls.A_) <= 1 + 1e-9)
    assert np.all(np.isfinite(rls.simulate(x[:, 0], u[:, :400])))


def test_without_guard_per_sample_rls_winds_up(offline):
    x, u = constant_cruise(20, 1000, seed=2)
    rls = RLSKoopman(offline, forgetting=0.9, mode="sample", n_drivers=20, p_max=np.inf)
    rls.update_trajectory(x, u)
    assert not np.all(np.trace(rls.P, axis1=1, axis2=2) < 1e20)


def _unstable_case():
    rng = np.random.default_rng(0)
    u = np.repeat(rng.uniform(0.0, 1.0, 100), 40)
    b = np.array([0.01, 10.0])
    stable = linear_system(np.array([[0.99, 0.0], [0.0, 0.9]]), b, u, [1.0, 0.0])
    unstable = linear_system(np.array([[1.002, 0.0], [0.0, 0.9]]), b, u, [1.0, 0.0])
    return KoopmanDriverModel(degree=1).fit(stable, u), unstable, u


def test_unstable_candidates_are_not_adopted_when_rejecting():
    off, unstable, u = _unstable_case()
    rls = RLSKoopman(off, forgetting=0.9, stability="reject")
    hist = rls.update_trajectory(unstable, u, return_history=True)
    assert rls.n_rejected[0] > 0 and not np.all(hist.adopted)
    assert spectral_radius(rls.A_) <= 1.0
    assert spectral_radius(rls.theta[0][:2].T) > 1.0  # the estimate itself did go unstable
    np.testing.assert_array_equal(hist.theta_scaled[-1], rls.adopted_theta)
    np.testing.assert_array_equal(hist.sample_index, 40 * np.arange(1, len(hist.adopted) + 1))


def test_unstable_candidates_are_clipped_onto_the_prior_radius():
    off, unstable, u = _unstable_case()
    rls = RLSKoopman(off, forgetting=0.9)  # stability="clip" is the default
    hist = rls.update_trajectory(unstable, u, return_history=True)
    assert rls.n_rejected[0] > 0 and np.all(hist.adopted)
    assert spectral_radius(rls.theta[0][:2].T) > 1.0  # the estimate went unstable ...
    adopted = np.linalg.eigvals(rls.adopted_theta[0][:2].T)
    estimate = np.linalg.eigvals(rls.theta[0][:2].T)
    # ... the adopted operator has the estimate's stable eigenvalue and the unstable one
    # scaled onto the prior's radius (0.99 here)
    np.testing.assert_allclose(np.sort(np.abs(adopted)),
                               np.sort(np.minimum(np.abs(estimate), rls.rho_cap[0])), rtol=1e-9)
    assert rls.rho_cap[0] == pytest.approx(spectral_radius(off.A_), rel=1e-9)


def test_bad_arguments(offline):
    with pytest.raises(ValueError, match="forgetting"):
        RLSKoopman(offline, forgetting=1.5)
    with pytest.raises(ValueError, match="stability"):
        RLSKoopman(offline, stability="ignore")
    with pytest.raises(ValueError, match="update_every_s"):
        RLSKoopman(offline, update_every_s=0.03)
    with pytest.raises(ValueError, match="mode"):
        RLSKoopman(offline, mode="batch")
    with pytest.raises(ValueError, match="fitted"):
        RLSKoopman(KoopmanDriverModel())
    with pytest.raises(ValueError, match="share"):
        RLSKoopman([offline, KoopmanDriverModel(degree=2).fit(
            np.random.default_rng(0).normal(size=(50, 2)), np.zeros(50))])
    rls = RLSKoopman(offline)
    with pytest.raises(ValueError, match="shape"):
        rls.update(np.zeros(3), 1.0, np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        rls.update(np.array([np.nan, 0.0]), 1.0, np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        rls.update_trajectory(np.zeros((10, 2)), np.zeros(9))
    batched = RLSKoopman(offline, n_drivers=3)
    with pytest.raises(ValueError, match="shape"):
        batched.update(np.zeros(2), 1.0, np.zeros(2))
    with pytest.raises(ValueError, match="batched"):
        _ = batched.model


def test_a_piece_shorter_than_one_block_is_buffered(offline, data):
    """The end of a route feeds fewer samples than a block: they wait for the next one."""
    x, u = data
    rls = RLSKoopman(offline, forgetting=0.9)
    assert rls.update_trajectory(x[2][:11], u[2][:11]) is None  # 10 pairs < 40
    assert rls.n_refreshes == 0 and rls.n_samples == 10
    rls.update_trajectory(x[2][10:51], u[2][10:51])  # 40 more: one block complete
    assert rls.n_refreshes == 1


def test_scaled_operator_is_the_adopted_models(offline, data):
    x, u = data
    rls = RLSKoopman(offline, forgetting=0.9)
    rls.update_trajectory(x[3][:400], u[3][:400])
    a, b = rls.scaled_operator()
    np.testing.assert_array_equal(a, rls.model.A_scaled_)
    np.testing.assert_array_equal(b, rls.model.B_scaled_[:, 0])
    assert not np.array_equal(a, offline.A_scaled_)  # the update moved it
    both = RLSKoopman([offline, offline])
    both.update_trajectory(np.stack([x[3][:401], x[2][:401]]),
                           np.stack([u[3][:401], u[2][:401]]))
    a2, b2 = both.scaled_operator()
    assert a2.shape == (2, *a.shape) and b2.shape == (2, *b.shape)
    a1, _ = both.scaled_operator([1])
    np.testing.assert_array_equal(a1[0], a2[1])
    a_si, b_si = both.driver_operator(1)
    np.testing.assert_array_equal(a_si, both.A_[1])
    np.testing.assert_array_equal(b_si, both.B_[1])


def test_updating_some_drivers_equals_updating_them_alone(offline, data):
    x, u = data
    many = RLSKoopman([offline] * 3, forgetting=0.9)
    alone = RLSKoopman(offline, forgetting=0.9)
    for k in range(3):  # driver 1 gets three 1 s blocks, the others none
        seg = slice(40 * k, 40 * k + 41)
        many.update_trajectory(x[1][None, seg], u[1][None, seg], drivers=[1])
        alone.update_trajectory(x[1][seg], u[1][seg])
    np.testing.assert_array_equal(many.theta[1], alone.theta[0])
    np.testing.assert_array_equal(many.adopted_theta[1], alone.adopted_theta[0])
    np.testing.assert_array_equal(many.theta[[0, 2]], many.theta0[[0, 2]])
    many.reset_drivers([1])
    np.testing.assert_array_equal(many.theta[1], many.theta0[1])
    np.testing.assert_array_equal(many.P[1], RLSKoopman(offline, forgetting=0.9).P)
    with pytest.raises(ValueError, match="whole refresh periods"):
        many.update_trajectory(x[1][None, :30], u[1][None, :30], drivers=[1])
    with pytest.raises(ValueError, match="indices"):
        many.update_trajectory(x[1][None, :41], u[1][None, :41], drivers=[3])
