"""First-order-lag follower: closed-form response, force, fit, limits, batching."""

import numpy as np
import pytest

from koopenv.drivers.lag import FirstOrderLagDriver, LagParams, lag_speed_step

MASS = 2400.0


def force_double(v, a, grade):
    """m a + A + B v + C v^2 + m g grade: a stand-in vehicle with known numbers."""
    v, a = np.asarray(v), np.asarray(a)
    return MASS * a + 140.0 + 4.8 * v + 0.5 * v**2 + MASS * 9.81 * np.asarray(grade)


def test_step_response_is_the_exponential():
    tau, dt = 2.5, 0.025
    drv = FirstOrderLagDriver(LagParams(tau_s=tau), dt=dt, force_fn=force_double)
    xs = drv.simulate(np.array([4.0, 0.0]), np.full(400, 14.0))
    t = np.arange(401) * dt
    np.testing.assert_allclose(xs[:, 0], 14.0 + (4.0 - 14.0) * np.exp(-t / tau), rtol=1e-12)
    # tau dv/dt = v_ref - v, checked by central differences
    dvdt = (xs[2:, 0] - xs[:-2, 0]) / (2 * dt)
    np.testing.assert_allclose(tau * dvdt, 14.0 - xs[1:-1, 0], rtol=2e-4)


def test_force_is_the_vehicle_force_for_the_acceleration():
    drv = FirstOrderLagDriver(LagParams(tau_s=1.0), force_fn=force_double)
    u = np.linspace(10.0, 2.0, 50)
    xs = drv.simulate(np.array([12.0, 99.0]), u, grade=0.02)
    a = np.diff(xs[:, 0]) / drv.dt
    want = force_double(xs[:-1, 0], a, 0.02)
    assert xs[0, 1] == 99.0
    np.testing.assert_allclose(xs[1:-1, 1], want[1:], rtol=1e-12)
    assert xs[-1, 1] == xs[-2, 1]


def test_force_from_the_koopenv_vehicle_model():
    vehicle = pytest.importorskip("koopenv.vehicle")
    if not hasattr(vehicle, "tractive_force_n"):
        pytest.skip("koopenv.vehicle.tractive_force_n not available yet")
    drv = FirstOrderLagDriver(LagParams(tau_s=1.5))
    drv.reset(np.array([5.0, 20.0]), np.zeros(2))
    v = drv.v_mps.copy()
    f = drv.step(np.array([10.0, 10.0]))
    a = (drv.v_mps - v) / drv.dt
    np.testing.assert_allclose(f, vehicle.tractive_force_n(v, a, 0.0))


def test_batched_step_equals_simulate():
    drv = FirstOrderLagDriver(LagParams(tau_s=0.7, acc_min_mps2=-2.0, acc_max_mps2=1.0),
                              force_fn=force_double)
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 20, (3, 120))
    x0 = np.array([[0.0, 0.0], [10.0, 500.0], [25.0, -300.0]])
    drv.reset(x0[:, 0], x0[:, 1])
    v = [drv.v_mps.copy()]
    for k in range(120):
        drv.step(u[:, k])
        v.append(drv.v_mps.copy())
    v = np.array(v).T
    for i in range(3):
        np.testing.assert_allclose(v[i], drv.simulate(x0[i], u[i])[:, 0], rtol=1e-12)


def test_acceleration_limits_and_no_reversing():
    p = LagParams(tau_s=0.1, acc_min_mps2=-3.0, acc_max_mps2=1.5)
    v_next, a = lag_speed_step(np.array([0.0, 20.0, 0.01]), np.array([30.0, 0.0, 0.0]), 0.025, p)
    np.testing.assert_allclose(a[:2], [1.5, -3.0])
    assert np.all(v_next >= 0.0)


@pytest.mark.parametrize("tau", [0.8, 3.0])
def test_fit_recovers_tau(tau):
    rng = np.random.default_rng(1)
    u = np.repeat(rng.uniform(0.0, 25.0, 40), 200)
    gen = FirstOrderLagDriver(LagParams(tau_s=tau), force_fn=force_double)
    xs = gen.simulate(np.array([0.0, 0.0]), u[:-1])
    fitted = FirstOrderLagDriver(force_fn=force_double).fit(xs, u)
    assert fitted.params.tau_s == pytest.approx(tau, rel=1e-9)
    fitted_list = FirstOrderLagDriver(force_fn=force_double).fit([xs[:4000], xs[4000:]],
                                                                 [u[:4000], u[4000:]])
    assert fitted_list.params.tau_s == pytest.approx(tau, rel=1e-9)


def test_bad_input():
    with pytest.raises(ValueError, match="tau_s"):
        LagParams(tau_s=0.0)
    with pytest.raises(ValueError, match="acc_min"):
        LagParams(acc_min_mps2=1.0, acc_max_mps2=0.0)
    with pytest.raises(ValueError, match="finite"):
        FirstOrderLagDriver().fit(np.full((5, 2), np.nan), np.zeros(5))
