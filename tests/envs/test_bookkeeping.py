"""The compiled display, advice map, reward and observation (koopenv/envs/bookkeeping.py)
against the plain numpy formulas of their docstrings, and the compiled-code cache."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv import jit
from koopenv.drivers.advice_map import perceived_cap, take_advice
from koopenv.drivers.road import RoadTables
from koopenv.envs import SpeedAdvisoryEnv, SpeedAdvisoryVectorEnv, bookkeeping


def _moved_fleet(n=6, **kw):
    venv = SpeedAdvisoryVectorEnv(n, driver="koopman:population", **kw)
    venv.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(rng.integers(50, 150)):
        venv.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
    return venv.fleet


@pytest.mark.parametrize("mode", ["offset", "absolute"])
def test_display_is_the_documented_formula(mode):
    fleet = _moved_fleet(action_mode=mode)
    route, cfg = fleet.route, fleet.cfg
    a = np.array([-3.0, -1.0, -0.4, 0.0, 0.7, 2.0])
    cap = np.asarray(route.speed_cap_at(fleet.s), dtype=float)
    if mode == "absolute":
        want = 0.5 * (np.clip(a, -1, 1) + 1.0) * cap
    else:
        base = fleet.profile.speed_at(fleet.s + np.maximum(fleet.v, 3.0) * cfg.preview_s)
        want = np.clip(base + np.clip(a, -1, 1) * cfg.offset_range_mps, 0.0, cap)
    np.testing.assert_array_equal(fleet.advisory(a), want)


def test_advice_taken_is_the_fitted_map_at_the_perceived_cap():
    fleet = _moved_fleet()
    u = np.linspace(0.0, 25.0, fleet.n)
    params = np.tile([1.05, 2.0, 0.3, 0.5], (fleet.n, 1))
    params[::2, 0] = 0.9
    mapped = np.array([True, True, False, True, True, True])
    tables = RoadTables(*fleet._sensor_tables)
    out = np.array([bookkeeping.taken_row(tables, u[i], fleet.s[i], mapped[i], params[i])
                    for i in range(fleet.n)])
    cap = perceived_cap(fleet.route, fleet.s)
    wish = params[:, 0] * cap
    cut = wish - u
    plain = np.where(u < wish, wish - np.minimum(cut, params[:, 1])
                     - params[:, 2] * np.maximum(cut - params[:, 1], 0.0),
                     wish + params[:, 3] * (u - wish))
    np.testing.assert_array_equal(out, np.where(mapped, plain, u))
    np.testing.assert_array_equal(take_advice(u, cap, params), plain)
    assert np.ndim(take_advice(10.0, 12.0, params[0])) == 0


def test_reward_is_the_sum_of_its_terms_and_the_totals_add_up():
    env = SpeedAdvisoryEnv(driver="koopman:17")
    env.reset(seed=1)
    cost = fuel = 0.0
    for _ in range(300):
        _, r, te, tr, info = env.step(np.array([0.3], np.float32))
        terms = info["rewards"]
        assert r == pytest.approx(sum(terms.values()), abs=1e-12)
        cost -= terms["stage_cost"]
        fuel = info["fuel_g"]
        if te or tr:
            break
    assert info["cost"] == pytest.approx(cost, rel=1e-12)
    assert fuel >= 0.0 and 0.0 <= info["soc"] <= 1.0


def test_observation_columns_are_the_documented_quantities():
    fleet = _moved_fleet()
    obs = fleet.observe()
    names = bookkeeping.OBS_NAMES
    s = fleet.s
    np.testing.assert_array_equal(obs[:, names.index("position")],
                                  np.float32(np.clip(s / fleet.length, 0, 1)))
    np.testing.assert_array_equal(obs[:, names.index("speed")],
                                  np.float32(np.clip(fleet.v / bookkeeping.V_SCALE_MPS, 0, 1)))
    nxt_pos, nxt_lim = fleet.route.next_speed_limit(s)
    np.testing.assert_array_equal(obs[:, names.index("next_limit")],
                                  np.float32(nxt_lim / bookkeeping.V_SCALE_MPS))
    np.testing.assert_array_equal(
        obs[:, names.index("next_limit_distance")],
        np.float32(np.clip(np.nan_to_num((nxt_pos - s) / bookkeeping.D_SCALE_M, posinf=1.0),
                           0, 1)))
    dp = fleet.profile.speed_at(s[:, None] + np.array(bookkeeping.PREVIEW_DISTANCES_M))
    np.testing.assert_array_equal(obs[:, names.index("dp_0m"):names.index("dp_400m") + 1],
                                  np.float32(np.clip(dp / bookkeeping.V_SCALE_MPS, 0, 1)))
    phases = obs[:, names.index("light_green"):names.index("light_red") + 1]
    assert (phases.sum(axis=1) == 1.0).all()
    assert obs.dtype == np.float32
    assert (obs >= fleet.obs_low).all() and (obs <= fleet.obs_high).all()


def test_compiled_code_is_cached_under_a_digest_of_all_compiled_sources(monkeypatch, tmp_path):
    from numba.core import config

    digest = jit.source_digest()
    assert digest == jit.source_digest() and len(digest) == 64
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)  # restored afterwards
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("KOOPENV_CACHE_DIR", str(tmp_path))
    folder = jit.configure_cache()
    assert folder == tmp_path / "numba" / digest[:16] and config.CACHE_DIR == str(folder)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert jit.configure_cache() is None  # the user's folder is used as it is
    root = jit.Path(jit.__file__).resolve().parent
    assert all((root / rel).is_file() for rel in jit.JIT_SOURCES)
    listed = {str(p.relative_to(root)) for p in root.rglob("*.py")
              if "@njit(" in p.read_text() and p.name != "jit.py"}
    assert listed <= set(jit.JIT_SOURCES), "a module with compiled code is missing"
