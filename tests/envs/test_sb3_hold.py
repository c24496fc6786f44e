"""The SB3 adapter's action hold: one step spans ``hold_periods`` decision periods."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv

SHORT = dict(driver="koopman:18", max_time_s=40.0)
"""Short episodes (40 periods) of a closed-form seat."""


def actions_for(obs: np.ndarray) -> np.ndarray:
    """An observation-dependent action, so a wrong observation shows in the trajectory."""
    return np.tanh(3.0 * (obs[:, :1] - 0.3)).astype(np.float32)


@pytest.mark.parametrize("hold", [3, 7])
def test_a_held_step_is_the_unheld_steps_with_the_action_repeated(hold):
    n = 3
    held = SB3SpeedAdvisoryVecEnv(n, hold_periods=hold, seed=11, **SHORT)
    plain = SB3SpeedAdvisoryVecEnv(n, seed=11, **SHORT)
    obs_h, obs_p = held.reset(), plain.reset()
    assert np.array_equal(obs_h, obs_p)
    ended = np.zeros(n, dtype=bool)
    while not ended.all():
        act = actions_for(obs_h)
        obs_h, rew_h, done_h, infos_h = held.step(act)
        # the plain env shows the same action for the same periods; a row that ends inside
        # the hold ends the held step for that row
        total, done_p = np.zeros(n), np.zeros(n, dtype=bool)
        terminal = obs_p.copy()
        for _ in range(hold):
            obs_p, rew_p, d, infos_p = plain.step(act)
            total += np.where(done_p, 0.0, rew_p)
            for i in np.flatnonzero(d & ~done_p):
                terminal[i] = infos_p[i]["terminal_observation"]
            done_p |= d
            if done_p.all():
                break
        live = ~ended
        assert np.array_equal(done_h[live], done_p[live])
        assert np.allclose(rew_h[live], total[live], rtol=1e-5, atol=1e-4)
        for i in np.flatnonzero(live & done_h):
            assert np.allclose(infos_h[i]["terminal_observation"], terminal[i])
            assert infos_h[i]["episode"]["l"] == -(-40 // hold)
        # rows that ended were reset by both envs: the rows still running must agree
        run = live & ~done_h
        assert np.allclose(obs_h[run], obs_p[run])
        ended |= done_h
        if ended.any():  # once a row restarted the two envs' episodes differ in time
            break


def test_every_episode_end_is_reported_once_with_the_episode_return():
    venv = SB3SpeedAdvisoryVecEnv(2, hold_periods=8, seed=3, **SHORT)
    obs = venv.reset()
    returns, acc = [], np.zeros(2)
    for _ in range(12):
        obs, rew, done, infos = venv.step(actions_for(obs))
        acc += rew
        for i in np.flatnonzero(done):
            assert infos[i]["episode"]["r"] == pytest.approx(acc[i], rel=1e-5)
            assert infos[i]["episode"]["l"] == 5  # 40 periods in holds of 8
            returns.append(acc[i])
            acc[i] = 0.0
    assert len(returns) == 4  # 12 steps of 8 periods: two 40-period episodes per env


def test_hold_of_one_is_the_adapter_as_before():
    a = SB3SpeedAdvisoryVecEnv(2, hold_periods=1, seed=5, **SHORT)
    b = SB3SpeedAdvisoryVecEnv(2, seed=5, **SHORT)
    oa, ob = a.reset(), b.reset()
    for _ in range(45):
        act = actions_for(oa)
        oa, ra, da, _ = a.step(act)
        ob, rb, db, _ = b.step(act)
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb) and np.array_equal(da, db)


@pytest.mark.parametrize("hold", [0, -1, 2.0, True, "8"])
def test_a_hold_that_is_not_a_positive_int_is_refused(hold):
    with pytest.raises(ValueError, match="hold_periods must be an int >= 1"):
        SB3SpeedAdvisoryVecEnv(1, hold_periods=hold, **SHORT)


def test_the_one_period_step_equals_the_held_loop_over_one_period():
    # step_wait's bookkeeping (rewards, ends, time limits, infos, the fresh rows after an
    # end) against the raw periods of _held_periods, one period a step
    fast = SB3SpeedAdvisoryVecEnv(3, seed=7, **SHORT)
    loop = SB3SpeedAdvisoryVecEnv(3, seed=7, **SHORT)
    loop.hold_periods = 2  # routes step_wait through the loop; one period per step below
    of, ol = fast.reset(), loop.reset()
    assert np.array_equal(of, ol)

    def one_period(venv, act):
        infos = [None] * venv.num_envs
        venv._actions = act[:, 0].astype(float)
        venv.hold_periods = 1
        try:
            return venv._held_periods(infos), infos
        finally:
            venv.hold_periods = 2

    ends = 0
    for _ in range(45):
        act = actions_for(of)
        (rl, dl, tl, res), infos_l = one_period(loop, act)
        of, rf, df, infos_f = fast.step(act)
        assert np.array_equal(rf, rl.astype(np.float32)) and np.array_equal(df, dl)
        assert np.array_equal(of[~df], res.obs[~df])  # the ended rows start anew in `fast`
        for i in np.flatnonzero(df):
            ends += 1
            assert infos_f[i]["TimeLimit.truncated"] == bool(tl[i])
            assert infos_f[i]["rewards"] == infos_l[i]["rewards"]
        for i in np.flatnonzero(~df):
            assert infos_f[i] == {"driver": "koopman:18"}
        for i in np.flatnonzero(dl):
            loop.fleet.reset(i, loop.fleet.rngs[i])
    assert ends == 3  # every env ended its 40-period episode once
