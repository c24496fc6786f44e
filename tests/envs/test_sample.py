"""The sample rules (koopenv/envs/sample.py): compiled equals interpreted, physics, threads.

The rules are written once and compiled with numba; ``NUMBA_DISABLE_JIT=1`` runs the same
functions as plain Python. The reference drives run in a subprocess with the JIT off and are
compared with the compiled ones bit for bit: Koopman seats to the finish line (arrival in
the middle of a period), other decision periods, the battery window's edges, people, IDM, a
custom driver object, and a vector env with staggered arrivals.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

from koopenv.envs import SpeedAdvisoryEnv, SpeedAdvisoryVectorEnv, sample
from koopenv.vehicle import PACIFICA_HYBRID as V
from koopenv.vehicle import grade_force_n, step_speed

SCENARIOS = {
    # name: (env kwargs, action, steps (None: to the end), vector size (0: single env))
    "koopman_to_finish": (dict(driver="koopman:17"), 0.0, None, 0),
    "population_to_finish": (dict(driver="koopman:population"), 0.4, None, 0),
    "half_second_period": (dict(driver="koopman:18", decision_period_s=0.5), -0.3, 120, 0),
    "low_soc": (dict(driver="koopman:17", soc0=0.152), 0.5, 150, 0),
    "high_soc": (dict(driver="koopman:17", soc0=0.9499), 0.5, 150, 0),
    "drift_online_noise": (dict(driver="koopman:18", drift=True, online_model=True,
                                obs_noise_mps=0.2), 0.1, 80, 0),
    "absolute_cap": (dict(driver="koopman:population", action_mode="absolute"), 1.0, 250, 0),
    "person": (dict(driver="human:18"), 0.2, 60, 0),
    "idm": (dict(driver="idm"), -0.5, 150, 0),
    "vector_staggered": (dict(driver="koopman:population", max_time_s=300.0), None, 330, 4),
    "vector_people": (dict(driver="human:3"), None, 40, 3),
}


def drive(name: str) -> dict[str, list]:
    """One scenario's observations, rewards and bookkeeping (JSON-able, floats exact)."""
    kw, action, steps, n = SCENARIOS[name]
    if "soc0" in kw:  # the DP's own plan starts from 40 %; the car starts at the edge
        from koopenv.envs import models
        from koopenv.route import Route

        kw = dict(kw, profile=models.dp_profile(Route.default(), 0.40, 0.5))
    out: dict[str, list] = {"obs": [], "reward": [], "book": []}
    if n == 0:
        env = SpeedAdvisoryEnv(**kw)
        obs, _ = env.reset(seed=5)
        out["obs"].append(obs.tolist())
        k = 0
        while steps is None or k < steps:
            obs, r, te, tr, info = env.step(np.array([action], np.float32))
            out["obs"].append(obs.tolist())
            out["reward"].append([r, te, tr])
            out["book"].append([info["fuel_g"], info["soc"], info["eqf_g"], info["cost"],
                                info["compliance_mps"], info["position_m"]])
            k += 1
            if te or tr:
                break
        return out
    venv = SpeedAdvisoryVectorEnv(n, **kw)
    obs, _ = venv.reset(seed=11)
    act = np.linspace(-0.2, 0.8, n, dtype=np.float32)[:, None]  # different trip times
    for _ in range(steps):
        obs, r, te, tr, info = venv.step(act)
        out["obs"].append(obs.tolist())
        out["reward"].append([r.tolist(), te.tolist(), tr.tolist()])
        out["book"].append([info["fuel_g"].tolist(), info["soc"].tolist()])
    return out


@pytest.fixture(scope="module")
def interpreted() -> dict[str, dict]:
    """Every scenario with numba's JIT off (the plain-Python reference), in a subprocess."""
    code = ("import json, sys; from tests.envs.test_sample import SCENARIOS, drive; "
            "json.dump({k: drive(k) for k in SCENARIOS}, sys.stdout)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_compiled_rules_equal_the_interpreted_reference(name, interpreted):
    got = json.loads(json.dumps(drive(name)))  # the same float round trip
    ref = interpreted[name]
    assert got["reward"] == ref["reward"]
    assert got["book"] == ref["book"]
    assert got["obs"] == ref["obs"]
    if SCENARIOS[name][2] is None:  # the whole drive ended at the finish, not the time limit
        assert got["reward"][-1][1] is True


def test_a_batch_split_over_threads_equals_one_thread(monkeypatch):
    n = 40
    kw = dict(driver="koopman:population", max_time_s=120.0)
    runs = []
    for threshold in (1, 10 ** 9):  # every batch parallel, then none
        monkeypatch.setattr(sample, "PARALLEL_MIN_CARS", threshold)
        venv = SpeedAdvisoryVectorEnv(n, **kw)
        venv.reset(seed=21)
        rng = np.random.default_rng(0)
        rows = []
        for _ in range(130):  # through the time limit's autoreset
            obs, r, te, tr, _ = venv.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
            rows.append(np.concatenate([obs.ravel(), r, te, tr]))
        runs.append(np.array(rows))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_vector_env_equals_single_envs_for_every_seat_kind():
    for driver in ("koopman:17", "idm", "human:5"):
        n = 3
        venv = SpeedAdvisoryVectorEnv(n, driver=driver, max_time_s=60.0)
        singles = [SpeedAdvisoryEnv(driver=driver, max_time_s=60.0) for _ in range(n)]
        o1, _ = venv.reset(seed=4)
        o2 = np.array([e.reset(seed=4 + i)[0] for i, e in enumerate(singles)])
        np.testing.assert_array_equal(o1, o2)
        act = np.array([[-0.6], [0.0], [0.7]], np.float32)
        for _ in range(50):
            obs, r, *_ = venv.step(act)
            for i, env in enumerate(singles):
                o, ri, *_ = env.step(act[i])
                np.testing.assert_array_equal(obs[i], o, err_msg=driver)
                assert r[i] == ri


def test_pickled_env_continues_identically():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    env.reset(seed=3)
    for _ in range(40):
        env.step(np.array([0.2], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(40):
        a = env.step(np.array([-0.3], np.float32))
        b = clone.step(np.array([-0.3], np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]


def test_own_fitted_koopman_model_sits_in_the_closed_form_seat():
    from koopenv.drivers import KoopmanDriverModel
    from koopenv.envs import models

    own = SpeedAdvisoryEnv(driver=models.koopman_driver(17), max_time_s=100.0)
    study = SpeedAdvisoryEnv(driver="koopman:17", max_time_s=100.0)
    assert own.fleet.closed_form and own.fleet.seats[0].name == "koopman:custom"
    for env in (own, study):
        env.reset(seed=2)
    for _ in range(100):
        a = own.step(np.array([0.1], np.float32))
        b = study.step(np.array([0.1], np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]
    with pytest.raises(ValueError, match="not fitted"):
        SpeedAdvisoryEnv(driver=KoopmanDriverModel())


# ------------------------------------------------------------------------- single rules
def _default_road():
    return SpeedAdvisoryEnv(driver="idm").fleet.road


def test_rk4_speed_equals_step_speed_bit_for_bit():
    c = _default_road().c
    rng = np.random.default_rng(4)
    v = np.where(rng.random(3000) < 0.2, 0.0, rng.uniform(0, 35, 3000))
    f = np.where(rng.random(3000) < 0.2, rng.uniform(0, 200, 3000),
                 rng.uniform(-9000, 9000, 3000))
    grade = rng.uniform(-0.06, 0.06, 3000)
    net = f - grade_force_n(grade)
    got = np.array([sample.rk4_speed(c, vi, ni) for vi, ni in zip(v, net, strict=True)])
    np.testing.assert_array_equal(got, step_speed(v, f, grade, 0.025))
    assert (got >= 0.0).all()


def test_rk4_speed_of_a_coasting_car_follows_the_closed_form_on_the_flat():
    # drag alone: m dv/dt = -(A + B v + C v^2); RK4 over 25 ms agrees with a fine Euler
    c = _default_road().c
    v, v_ref = 20.0, 20.0
    for _ in range(400):  # 10 s
        v = sample.rk4_speed(c, v, 0.0)
        for _ in range(100):
            a = -(V.road_load_a_n + v_ref * (V.road_load_b_n_per_mps
                                            + V.road_load_c_n_per_mps2 * v_ref)) / V.m_eff_kg
            v_ref += a * 0.025 / 100
    assert v == pytest.approx(v_ref, abs=1e-3)


def test_guard_creeps_a_slow_car_on_unless_a_stop_holds_it():
    from koopenv.envs.seats import CREEP_SPEED_MPS, GuardParams

    road = _default_road()
    line = float(road.stop_pos[0])
    standoff = GuardParams().standoff_m
    # at rest 10 m short of the first stop line, at rest at the line (in the stop zone),
    # rolling at 3 m/s 10 m short, and at rest 200 m short; a seat commanding no force
    cases = [(10.0, 0.0), (0.3, 0.0), (10.0, 3.0), (200.0, 0.0)]
    applied = [sample.car_sample(road, 0.0, line - standoff - d, v, 0.0, 0.0, 0, 0, 0.0, 0,
                                 True, 1.2)[2] for d, v in cases]
    assert applied[0] > 0.0 and applied[3] > 0.0  # creeps on
    assert applied[1] == 0.0  # the stop holds it: the cap wins
    assert applied[2] == 0.0 and 3.0 > CREEP_SPEED_MPS  # fast enough: no floor
    unguarded = sample.car_sample(road, 0.0, line - standoff - 10.0, 0.0, 0.0, 0.0, 0, 0, 0.0,
                                  0, False, 0.0)
    assert unguarded[2] == 0.0  # people are not pushed


def test_a_car_served_at_a_stop_sign_moves_on_and_one_that_runs_it_is_counted():
    road = _default_road()
    line = float(road.stop_pos[0])
    # at rest in the stop zone with the dwell done: served, the next sign becomes the target
    out = sample.car_sample(road, 500.0, line - 1.0, 0.0, 0.0, 0.0, 0, 0, 1.2, 0, True, 1.2)
    assert out[3] == 1 and not out[7]
    # 14 m/s, 0.2 m before the line, unguarded: passes it unserved
    out = sample.car_sample(road, 0.0, line - 0.2, 14.0, 0.0, 0.0, 0, 0, 0.0, 0, False, 0.0)
    assert out[3] == 1 and out[7]


def test_lift_equals_the_monomials():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    seat, road = env.fleet.template, env.fleet.road
    rng = np.random.default_rng(5)
    psi = np.empty(road.expo.shape[0])
    for _ in range(300):
        v, f = rng.uniform(0, 35), rng.uniform(-9000, 9000)
        sample.lift_scaled(road, v, f, psi)
        vs, fs = v * seat.inv_sv, f * seat.inv_sf
        cols = [vs ** a * fs ** b for a, b in seat.exponents]
        if seat.include_constant:
            cols.append(1.0)
        # repeated products against pow(): within rounding
        np.testing.assert_array_max_ulp(psi, np.array(cols), maxulp=4)


def test_pairwise_sum_is_numpys():
    rng = np.random.default_rng(6)
    stack = np.zeros((4, sample.PAIRWISE_DEPTH))
    for n in (0, 1, 7, 8, 9, 40, 128, 129, 300, 1000, 2400):
        a = rng.normal(size=n) * 10.0 ** rng.integers(-3, 6, n)
        assert sample.row_sum(a, stack) == a.sum()


def test_speed_bound_is_the_cap_plus_margin_approached_under_the_braking_envelope():
    from koopenv.envs.seats import speed_bound_table

    caps = np.full(400, 20.0)
    caps[300:320] = 6.7  # a turn
    caps[350:] = 15.0    # a lower limit
    runaway = np.full(400, 20.0 + 6.7)
    runaway[350:] = 20.0 + 6.7  # the runaway guard still reads the higher limit behind
    bound = speed_bound_table(caps, runaway, margin_mps=6.7, decel_mps2=2.0)
    assert np.all(bound[300:320] == 6.7 + 6.7) and np.all(bound[350:] == 15.0 + 6.7)
    m = np.arange(250, 300)
    np.testing.assert_allclose(bound[m], np.sqrt(13.4 ** 2 + 4.0 * (300 - m)))
    # wherever the envelope is not below the runaway guard's bound: nothing (open road;
    # the envelope reaches 26.7 m/s (26.7^2 - 13.4^2) / 4 = 133 m before the turn)
    assert np.all(np.isinf(bound[:166])) and np.all(np.isfinite(bound[168:300]))


class _TurnBlindDriver:
    """Tracks the posted limit + 5 m/s and never slows for a turn (within the runaway
    guard's 15 mph on the open road, far above it in a turn zone)."""

    batched = True

    def reset(self, v0_mps, f0_n, *, rng=None):
        pass

    def step(self, v_adv_mps, road):
        from koopenv.vehicle import tractive_force_n

        a = np.clip(1.0 * (road.limit_mps + 5.0 - road.v_mps), -3.0, 2.0)
        return tractive_force_n(road.v_mps, a, road.grade)


def test_guarded_seats_take_turns_within_the_cap_plus_the_margin():
    from koopenv.envs.fleet import RUNAWAY_MARGIN_MPS

    env = SpeedAdvisoryEnv(driver=_TurnBlindDriver(), max_time_s=900.0)
    env.reset(seed=0)
    route = env.fleet.route
    worst_turn, fastest_open = -np.inf, -np.inf
    done = False
    while not done:
        s0 = env.fleet.s[0]
        *_, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        done = terminated or truncated
        vs, _, dts = (x[0] for x in env.fleet.last_period)
        s = s0 + np.cumsum(0.5 * (vs[:-1] + vs[1:]) * dts)  # each sample's end
        cap = np.asarray(route.speed_cap_at(s), dtype=float)
        limit = np.asarray(route.speed_limit_at(s), dtype=float)
        turn = cap < limit
        if turn.any():
            worst_turn = max(worst_turn, float(np.max(vs[1:][turn] - cap[turn])))
        fastest_open = max(fastest_open, float(np.max(vs[1:][~turn] - limit[~turn],
                                                      initial=-np.inf)))
    assert terminated and not info["runaway"]
    assert worst_turn <= RUNAWAY_MARGIN_MPS + 0.3  # held at the bound (it would go faster)
    assert worst_turn > RUNAWAY_MARGIN_MPS - 1.0
    assert fastest_open > 4.0  # the open road is not clipped


def test_a_light_phase_read_once_holds_until_its_bound_and_no_further():
    """The closed-form period reads a light's phase once and keeps it up to the bound of
    light_phase_until: at every later signal time before the bound light_phase gives the same
    phase, and just past the phase's end another one."""
    road = SpeedAdvisoryEnv(driver="idm").fleet.road
    n_lights = road.light_pos.shape[0] - 1  # the last row is the sentinel
    rng = np.random.default_rng(11)
    for _ in range(300):
        li = int(rng.integers(0, n_lights))
        t0 = float(rng.uniform(0.0, 2000.0))
        phase, until = sample.light_phase_until.py_func(road, li, t0)
        assert phase == sample.light_phase.py_func(road, li, t0)[0]
        assert t0 < until < t0 + road.cycle[li]
        for t in np.linspace(t0, until, 50):
            assert sample.light_phase.py_func(road, li, float(t))[0] == phase
        after = until + 2.0 * sample.PHASE_HOLD_EPS_S
        assert sample.light_phase.py_func(road, li, after)[0] != phase
    assert sample.light_phase_until.py_func(road, n_lights, 5.0) == (0, np.inf)
