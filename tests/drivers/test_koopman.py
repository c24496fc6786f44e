"""EDMD Koopman driver model: regression, scaling, simulation, preview, persistence."""

import json
import warnings

import numpy as np
import pytest
from synthetic_driver import dataset

from koopenv.drivers.koopman import (
    FORMAT_VERSION,
    KoopmanDriverModel,
    KoopmanFitWarning,
    preview_input,
    rollout_scaled,
)
from koopenv.drivers.lifting import PolynomialLifting

TRUE_LOOKAHEAD_S = 0.9  # synthetic follower: preview 1.5 s minus reaction delay 0.6 s


@pytest.fixture(scope="module")
def data():
    return dataset(n_drivers=3, duration_s=200.0, seed=0, noise_n=20.0)


@pytest.fixture(scope="module")
def val_data():
    return dataset(n_drivers=1, duration_s=200.0, seed=11, noise_n=20.0)


@pytest.fixture(scope="module")
def model(data):
    x, u = data
    return KoopmanDriverModel(preview_s=TRUE_LOOKAHEAD_S).fit(x, u)


def hand_regression(xs, us, steps, lift):
    """Lifted pairs built the slow, obvious way, trajectory by trajectory."""
    z, y = [], []
    for x, u in zip(xs, us, strict=True):
        psi = lift.lift(x, scaled=True)
        for k in range(len(x) - 1):
            u_in = u[min(k + steps, len(u) - 1)] / lift.speed_scale
            z.append(np.append(psi[k], u_in))
            y.append(psi[k + 1, : lift.n_poly])
    return np.array(z), np.array(y)


@pytest.mark.filterwarnings("ignore::koopenv.drivers.koopman.KoopmanFitWarning")
@pytest.mark.parametrize("include_constant", [False, True])
def test_edmd_equals_lstsq_on_lifted_data(data, include_constant):
    x, u = data
    x, u = [xi[:1500] for xi in x], [ui[:1500] for ui in u]
    m = KoopmanDriverModel(degree=3, preview_s=0.9, include_constant=include_constant).fit(x, u)
    z, y = hand_regression(x, u, 36, m.lifting)
    theta = np.linalg.lstsq(z, y, rcond=None)[0].T
    n = m.n_obs
    np.testing.assert_allclose(m.A_scaled_[: m.lifting.n_poly], theta[:, :n], atol=1e-10)
    np.testing.assert_allclose(m.B_scaled_[: m.lifting.n_poly, 0], theta[:, n], atol=1e-10)
    assert m.n_samples_ == sum(len(xi) - 1 for xi in x) and m.n_trajectories_ == 3
    np.testing.assert_array_equal(m.C_, np.eye(2, n))
    if include_constant:  # constant observable is carried exactly, not fitted
        np.testing.assert_array_equal(m.A_[-1], np.eye(n)[-1])
        assert m.B_[-1, 0] == 0.0


@pytest.mark.filterwarnings("ignore::koopenv.drivers.koopman.KoopmanFitWarning")
def test_no_transition_across_trajectory_boundaries(data):
    x, u = data
    split = KoopmanDriverModel(preview_s=0.0).fit([x[0], x[1]], [u[0], u[1]])
    joined = KoopmanDriverModel(preview_s=0.0).fit(np.concatenate(x[:2]), np.concatenate(u[:2]))
    assert split.n_samples_ == joined.n_samples_ - 1
    assert not np.allclose(split.A_scaled_, joined.A_scaled_)


def test_si_operator_predicts_like_scaled(model, data):
    x, u = data
    lift = model.lifting
    psi = lift.lift(x[0][:200])
    u_in = preview_input(u[0], model.preview_steps_)[:199]
    nxt_si = psi[:-1] @ model.A_.T + u_in[:, None] * model.B_.T
    psi_s = lift.lift(x[0][:200], scaled=True)
    nxt_s = psi_s[:-1] @ model.A_scaled_.T + u_in[:, None] / lift.speed_scale * model.B_scaled_.T
    np.testing.assert_allclose(nxt_si, nxt_s * lift.scale, rtol=1e-9, atol=1e-9)
    # A_SI = D A_s D^-1 is a similarity: same spectrum
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(model.A_))),
                               np.sort(np.abs(np.linalg.eigvals(model.A_scaled_))), rtol=1e-6)


def test_simulate_in_si_coordinates_by_hand(model, data):
    x, u = data
    h = 400
    xs = model.simulate(x[1][0], u[1][:h])
    psi = model.lifting.lift(x[1][0])
    u_in = preview_input(u[1][:h], model.preview_steps_)
    for k in range(h):
        psi = model.A_ @ psi + model.B_[:, 0] * u_in[k]
        np.testing.assert_allclose(xs[k + 1], model.C_ @ psi, rtol=1e-7, atol=1e-6)


def test_fits_in_si_and_scaled_units_give_same_predictions(data):
    x, u = data
    scaled = KoopmanDriverModel(preview_s=TRUE_LOOKAHEAD_S).fit(x, u)
    raw = KoopmanDriverModel(preview_s=TRUE_LOOKAHEAD_S, speed_scale=1.0, force_scale=1.0,
                             rcond=1e-30).fit(x, u)
    assert raw.condition_number_ > 1e9 > 1e4 > scaled.condition_number_
    a = scaled.simulate(x[0][0], u[0][:2000])
    b = raw.simulate(x[0][0], u[0][:2000])
    np.testing.assert_allclose(a[:, 0], b[:, 0], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(a[:, 1], b[:, 1], rtol=1e-4, atol=0.1)


def test_si_fit_with_default_cutoff_warns_rank_deficient(data):
    x, u = data
    with pytest.warns(KoopmanFitWarning) as rec:
        m = KoopmanDriverModel(preview_s=0.9, speed_scale=1.0, force_scale=1.0).fit(x, u)
    assert m.rank_ < m.n_regressors_
    assert any("rank-deficient" in str(w.message) for w in rec)


def test_current_advisory_input_is_unstable_and_warns(data):
    """A previewing driver fitted with the current advisory: spectral radius > 1."""
    x, u = data
    with pytest.warns(KoopmanFitWarning, match="unstable"):
        m = KoopmanDriverModel(preview_s=0.0).fit(x, u)
    assert m.spectral_radius_ > 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error", KoopmanFitWarning)
        good = KoopmanDriverModel(preview_s=TRUE_LOOKAHEAD_S).fit(x, u)
    assert good.spectral_radius_ <= 1.0 and good.rank_ == good.n_regressors_


def test_preview_model_predicts_well_open_loop(model, val_data):
    rmse_v, rmse_f = model.rmse(*val_data, horizon_s=50.0)
    assert rmse_v < 0.2 and rmse_f < 300.0  # m/s, N (speeds ~ 20 m/s, forces ~ 5 kN)


@pytest.mark.parametrize("use_validation", [True, False])
def test_auto_preview_finds_the_lookahead(data, val_data, use_validation):
    x, u = data
    kw = {"validation": val_data} if use_validation else {}
    m = KoopmanDriverModel(preview_s="auto").fit(x, u, **kw)
    assert abs(m.preview_s_ - TRUE_LOOKAHEAD_S) <= 0.25
    assert set(m.preview_scores_) == set(m.preview_grid_s)
    assert m.preview_scores_[0.0] > m.preview_scores_[m.preview_s_]


def test_simulate_shapes_batch_and_initial_state(model, data):
    x, u = data
    x0 = np.array([x[i][0] for i in range(3)])
    useq = np.array([u[i][:300] for i in range(3)])
    batch = model.simulate(x0, useq)
    assert batch.shape == (3, 301, 2)
    np.testing.assert_array_equal(batch[:, 0], x0)
    for i in range(3):
        np.testing.assert_allclose(batch[i], model.simulate(x0[i], useq[i]), rtol=1e-12)
    assert model.simulate(x0[0], np.array([])).shape == (1, 2)


def test_preview_reads_ahead_holding_last_value(model):
    h = 100
    u = np.linspace(5.0, 15.0, h)
    x0 = np.array([5.0, 300.0])
    got = model.simulate(x0, u)
    p = model.preview_steps_
    psi = model.lifting.lift(x0, scaled=True)
    for k in range(h):
        u_k = u[min(k + p, h - 1)] / model.speed_scale
        psi = model.A_scaled_ @ psi + model.B_scaled_[:, 0] * u_k
        np.testing.assert_allclose(got[k + 1], psi[:2] * [35.0, 1e4], rtol=1e-10)


def test_relift(data):
    x, u = data
    m3 = KoopmanDriverModel(preview_s=0.9).fit(x, u)
    lin, rel = m3.simulate(x[0][0], u[0][:400]), m3.simulate(x[0][0], u[0][:400], relift=True)
    assert rel[0].tolist() == x[0][0].tolist() and not np.allclose(lin, rel)
    m1 = KoopmanDriverModel(degree=1, preview_s=0.9).fit(x, u)  # lift = identity
    np.testing.assert_allclose(m1.simulate(x[0][0], u[0][:400]),
                               m1.simulate(x[0][0], u[0][:400], relift=True), rtol=1e-12)


def test_simulate_horizons_reinitialises(model, data):
    x, u = data
    pred = model.simulate_horizons(x[0], u[0], horizon_s=5.0)
    h = 200
    assert pred.shape == x[0].shape
    np.testing.assert_array_equal(pred[::h], x[0][::h])
    # window 2 equals a plain simulation from the measurement, reading ahead in the whole u
    win = model.simulate(x[0][2 * h], u[0][2 * h:])[:h]
    np.testing.assert_allclose(pred[2 * h: 3 * h], win, rtol=1e-10)
    whole = model.simulate_horizons(x[0], u[0], horizon_s=np.inf)
    np.testing.assert_allclose(whole, model.simulate(x[0][0], u[0])[:-1], rtol=1e-10)


def test_fit_is_deterministic(data):
    x, u = data
    a = KoopmanDriverModel(preview_s=0.9).fit(x, u)
    b = KoopmanDriverModel(preview_s=0.9).fit(x, u)
    np.testing.assert_array_equal(a.A_, b.A_)


def test_save_load_roundtrip_exact(model, data, tmp_path):
    x, u = data
    path = model.save(tmp_path / "m.npz")
    back = KoopmanDriverModel.load(path)
    np.testing.assert_array_equal(back.simulate(x[2][0], u[2][:500]),
                                  model.simulate(x[2][0], u[2][:500]))
    np.testing.assert_array_equal(back.A_, model.A_)
    assert back.preview_steps_ == model.preview_steps_
    assert back.spectral_radius_ == model.spectral_radius_
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


def test_load_rejects_other_format_version(model, tmp_path):
    path = model.save(tmp_path / "m.npz")
    with np.load(path) as f:
        arrays = dict(f)
    meta = json.loads(str(arrays["metadata_json"]))
    meta["format_version"] = FORMAT_VERSION + 1
    arrays["metadata_json"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(ValueError, match="format version"):
        KoopmanDriverModel.load(tmp_path / "v2.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a"):
        KoopmanDriverModel.load(tmp_path / "other.npz")


@pytest.mark.parametrize("x, u, match", [
    (np.zeros((10, 3)), np.zeros(10), "shape"),
    (np.zeros((10, 2)), np.zeros(9), "shape"),
    (np.zeros(10), np.zeros(10), "shape"),
    (np.zeros((1, 2)), np.zeros(1), "at least 2"),
    (np.full((10, 2), np.nan), np.zeros(10), "finite"),
    ([np.zeros((10, 2))], [np.zeros(10), np.zeros(10)], "same length"),
])
def test_bad_input_raises(x, u, match):
    with pytest.raises(ValueError, match=match):
        KoopmanDriverModel().fit(x, u)


def test_bad_hyperparameters_and_unfitted():
    with pytest.raises(ValueError, match="preview_s"):
        KoopmanDriverModel(preview_s="soon")
    with pytest.raises(ValueError, match="preview_s"):
        KoopmanDriverModel(preview_s=-1.0)
    with pytest.raises(RuntimeError, match="not fitted"):
        KoopmanDriverModel().simulate(np.zeros(2), np.zeros(3))


def test_simulate_rejects_bad_shapes(model):
    with pytest.raises(ValueError, match="x0"):
        model.simulate(np.zeros(3), np.zeros(5))
    with pytest.raises(ValueError, match="u_seq"):
        model.simulate(np.zeros((2, 2)), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="finite"):
        model.simulate(np.array([np.nan, 0.0]), np.zeros(5))


def test_lifting_is_consistent(model):
    assert model.lifting == PolynomialLifting(3, False, 35.0, 1e4)


def test_clip_spectrum_moves_only_the_unstable_modes():
    from koopenv.drivers.koopman import clip_spectrum

    rng = np.random.default_rng(4)
    v = rng.normal(size=(4, 4))
    w = np.array([1.02, 0.5, 0.9, -1.1])
    a = v @ np.diag(w) @ np.linalg.inv(v)
    clipped, ok = clip_spectrum(a, 0.99)
    assert ok
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(clipped).real),
                               np.sort([0.99, 0.5, 0.9, -0.99]), atol=1e-9)
    same, ok = clip_spectrum(a, 2.0)
    assert ok and np.array_equal(same, a)


def test_stabilized_model_keeps_stable_modes_and_predictions_stay_bounded():
    a = np.array([[1.001, 0.0], [0.0, 0.9]])
    b = np.array([0.0, 1.0])
    theta = np.c_[a, b]  # degree 1: observables [v, F], rows [A_s B_s]
    model = KoopmanDriverModel.from_operator(theta, degree=1)
    assert model.spectral_radius_ > 1
    stable = model.stabilized(0.999)
    assert stable.spectral_radius_ == pytest.approx(0.999)
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(stable.A_scaled_))),
                               [0.9, 0.999])
    run = stable.simulate(np.array([1.0, 0.0]), np.zeros(20000))
    assert np.abs(run).max() <= 1.0 + 1e-12
    assert stable.stabilized_from_ == pytest.approx(1.001)
    assert model.stabilized(1.5) is model


def test_advice_map_and_fidelity_survive_save_load_and_stabilisation(model, tmp_path):
    import copy

    from koopenv.drivers.advice_map import AdviceMap

    m = copy.deepcopy(model)
    m.advice_map_ = AdviceMap(wish_ratio=1.1, full_cut_mps=2.0, far_share=0.3, above_share=0.8)
    m.fidelity_ = {"runaway_ok": True, "replay_rmse_mps": 1.5}
    back = KoopmanDriverModel.load(m.save(tmp_path / "m.npz"))
    assert back.advice_map_ == m.advice_map_
    assert back.fidelity_ == m.fidelity_
    assert KoopmanDriverModel.load(model.save(tmp_path / "plain.npz")).advice_map_ is None
    unstable = KoopmanDriverModel.from_operator(np.c_[np.diag([1.001, 0.9]), [0.0, 1.0]],
                                                degree=1)
    unstable.advice_map_ = m.advice_map_
    assert unstable.stabilized(0.999).advice_map_ == m.advice_map_


def test_period_plan_is_the_models_own_force_prediction(model, data):
    """rows[k] psi_0 + gains[k] u is the force the linear predictor gives k + 1 samples on."""
    x, _ = data
    k = 40
    rows, gains = model.period_plan(k)
    x0 = x[0][1000]
    u = 12.5
    u_s = u / model.speed_scale
    psi = model.lifting.lift(x0[None], scaled=True)[0]
    plan = (rows @ psi + gains * u_s) * model.force_scale
    # the same with the operator stepped sample by sample (input held, no look-ahead)
    p = psi.copy()
    expect = []
    for _ in range(k):
        p = model.A_scaled_ @ p + model.B_scaled_[:, 0] * u_s
        expect.append(p[1] * model.force_scale)
    np.testing.assert_allclose(plan, expect, rtol=1e-10, atol=1e-6)


def test_relifted_rollout_is_clipped_to_its_domain_before_each_lift():
    # an operator whose re-lifted run blows up (cubic growth of v): with the clip, each
    # predicted state is clipped before it is re-lifted, so the run stays in the domain
    lifting = PolynomialLifting(3, False, 35.0, 1e4)
    n = lifting.n_obs
    a = np.zeros((n, n))
    a[0, list(map(tuple, lifting.exponents)).index((3, 0))] = 2.0   # v_{k+1} = 2 v_k^3
    a[1, 1] = 1.0
    b = np.zeros(n)
    x0 = np.array([[1.0, 0.0]])
    u = np.zeros((1, 30))
    wild = rollout_scaled(a, b, lifting, x0, u, relift=True)
    assert not np.isfinite(wild[0, -1, 0])
    lo, hi = np.array([0.0, -1.0]), np.array([1.5, 1.0])
    tame = rollout_scaled(a, b, lifting, x0, u, relift=True, clip=(lo, hi))
    assert np.all(np.isfinite(tame))
    np.testing.assert_allclose(tame[0, 1:, 0], 1.5)  # 2 v^3 > 1.5: held at the bound
    np.testing.assert_array_equal(rollout_scaled(a, b, lifting, x0, u, relift=False),
                                  rollout_scaled(a, b, lifting, x0, u, relift=False,
                                                 clip=(lo, hi)))  # only re-lifts are clipped
