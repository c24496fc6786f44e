"""The head-up display frame (koopenv.envs.render)."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from koopenv.envs.render import HEIGHT, WIDTH, HistoryRow, record_history
from koopenv.envs.speed_advisory import SpeedAdvisoryEnv


def _env(steps: int, **kw) -> SpeedAdvisoryEnv:
    env = SpeedAdvisoryEnv(driver="idm", render_mode="rgb_array", **kw)
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.zeros(1, np.float32))
    return env


def _texts_fit(renderer) -> None:
    """Every text of the last frame lies inside the frame, unshortened where it is a label,
    and no two overlap."""
    frame = renderer.pg.Rect(0, 0, WIDTH, HEIGHT)
    rects = renderer.text_rects
    assert len(rects) > 40
    for text, rect in rects:
        assert frame.contains(rect), (text, rect)
    for (ta, ra), (tb, rb) in itertools.combinations(rects, 2):
        assert not ra.colliderect(rb), (ta, ra, tb, rb)


def test_frame_is_an_rgb_array_of_the_documented_size_and_deterministic():
    env = _env(30)
    frame = env.render()
    assert frame.shape == (HEIGHT, WIDTH, 3) == (400, 640, 3) and frame.dtype == np.uint8
    assert frame.flags.writeable and frame.flags.c_contiguous
    np.testing.assert_array_equal(env.render(), frame)
    np.testing.assert_array_equal(_env(30).render(), frame)  # a fresh renderer, same state
    env.step(np.zeros(1, np.float32))
    assert not np.array_equal(env.render(), frame)


def test_labels_and_legends_fit_and_do_not_overlap():
    env = _env(130)
    env.render()
    renderer = env._renderer
    _texts_fit(renderer)
    texts = [t for t, _ in renderer.text_rects]
    for label in ("limit", "DP profile", "stop sign", "light", "speed", "advised",
                  "speed [mph]", "distance ahead [m]", "elapsed time [s]", "fuel", "battery",
                  "SoC", "step reward", "episode cost", "violations", "SPEED LIMIT"):
        assert label in texts
    assert not any(t.endswith("...") for t in texts)
    assert "driver idm" in texts
    assert {"0", "100", "500", "120", "20", "60"} <= set(texts)  # axis ticks


def test_extreme_values_still_fit(monkeypatch):
    env = _env(5)
    f = env.fleet
    f.t[0], f.s[0], f.v[0], f.v_adv[0] = 1499.9, f.length - 0.5, 44.0, 0.0
    f.fuel_g[0], f.eqf_g[0], f.batt_j[0], f.soc[0] = 12345.6, 23456.7, -9.876e6, 1.0
    f.cost[0], f.n_red[0], f.n_stop[0] = 12345.67, 123, 45
    f.arrived[0] = True
    info = f.info

    def long_name(i, terms=None):
        return {**info(i, terms), "driver": "a-lab's-own-driver-model-" * 4}

    monkeypatch.setattr(f, "info", long_name)
    record_history(env._history, f)
    frame = env.render()
    assert frame.shape == (HEIGHT, WIDTH, 3)
    _texts_fit(env._renderer)
    texts = [t for t, _ in env._renderer.text_rects]
    assert any(t.startswith("driver a-lab") and t.endswith("...") for t in texts)
    assert "red light 123" in texts and "arrived" in texts and "98" in texts  # mph


def test_frame_shows_cost_and_reward():
    env = _env(40)
    frame = env.render()
    env.fleet.cost[0] += 10.0
    changed = np.argwhere(np.any(env.render() != frame, axis=2))
    assert changed.size
    assert changed[:, 0].min() >= 300 and changed[:, 1].max() < 250  # the trip panel only
    before = env.render()
    env._history[-1] = env._history[-1]._replace(reward=-7.25)
    assert not np.array_equal(env.render(), before)
    assert "-7.250" in [t for t, _ in env._renderer.text_rects]


def test_history_reward_is_the_step_reward():
    env = SpeedAdvisoryEnv(driver="idm", render_mode="rgb_array", speeding_penalty=3.0)
    env.reset(seed=1)
    assert env._history[-1].reward == 0.0
    for k in range(60):
        _, reward, *_ = env.step(np.array([1.0 if k % 20 < 10 else -1.0], np.float32))
        assert env._history[-1].reward == pytest.approx(reward, rel=1e-9, abs=1e-9)


def test_history_starts_anew_when_time_goes_back():
    fleet = SimpleNamespace(t=[0.0], s=[0.0], v=[0.0], v_adv=[5.0], cost=[0.0], n_red=[0],
                            n_stop=[0], speeding_s=[0.0], length=100.0,
                            limit_at=lambda s: 11.0)
    history: list = []
    record_history(history, fleet)
    fleet.t, fleet.cost, fleet.n_red = [1.0], [0.5], [1]
    record_history(history, fleet, 0, -20.5)
    assert history[-1].reward == -20.5 and len(history) == 2
    fleet.t, fleet.cost, fleet.n_red = [0.0], [0.0], [0]  # e.g. a vector env's autoreset
    record_history(history, fleet)
    assert history == [HistoryRow(0.0, 0.0, 5.0, 11.0, 0.0, 0.0, 0.0, 0, 0, 0.0)]


def test_vector_env_renders_env_zero():
    from koopenv.envs.vector import SpeedAdvisoryVectorEnv

    venv = SpeedAdvisoryVectorEnv(num_envs=2, driver="idm", render_mode="rgb_array",
                                  max_time_s=3.0)
    venv.reset(seed=0)
    for _ in range(6):  # past an autoreset
        venv.step(np.zeros((2, 1), np.float32))
        frame = venv.render()
        assert frame.shape == (HEIGHT, WIDTH, 3)
        _texts_fit(venv._renderer)


