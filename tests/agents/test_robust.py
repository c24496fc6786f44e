"""Soft worst-driver weighting of a population's training rewards (agents.robust)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from agents.robust import DriverWeighting, dp_baselines


class Scripted(VecEnv):
    """A VecEnv that returns reward 1 everywhere and ends the episodes it is told to, with the
    trip cost it is told."""

    def __init__(self, n: int) -> None:
        super().__init__(n, spaces.Box(0, 1, (2,), np.float32), spaces.Box(-1, 1, (1,)))
        self.next_done = np.zeros(n, dtype=bool)
        self.next_cost = np.zeros(n)

    def reset(self):
        return np.zeros((self.num_envs, 2), np.float32)

    def step_async(self, actions):
        pass

    def step_wait(self):
        infos = [{"cost": float(c)} for c in self.next_cost]
        done = self.next_done.copy()
        self.next_done[:] = False
        return self.reset(), np.ones(self.num_envs, np.float32), done, infos

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [None] * self.num_envs

    def set_attr(self, attr_name, value, indices=None):
        pass

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [None] * self.num_envs

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


def step(venv, done, cost):
    venv.venv.next_done[:] = done
    venv.venv.next_cost[:] = cost
    venv.step_async(np.zeros((venv.num_envs, 1)))
    return venv.step_wait()


def test_the_driver_costing_more_than_the_dp_advice_gets_the_larger_weight():
    inner = Scripted(4)
    venv = DriverWeighting(inner, [3, 3, 5, 7], {3: 600.0, 5: 620.0, 7: 640.0}, step=0.1)
    _, rew, _, _ = step(venv, [False] * 4, 0.0)
    assert np.allclose(rew, 1.0)  # no trip finished: equal weights
    # driver 3 ends a trip 20 above its DP baseline, driver 5 one 10 below, 7 none yet
    _, rew, _, _ = step(venv, [True, False, True, False], [620.0, 0.0, 610.0, 0.0])
    w = venv.weights
    assert w.mean() == pytest.approx(1.0)
    assert w[0] > w[2] > w[1]  # 3 (+20) > 7 (nothing yet, 0) > 5 (-10)
    assert w[0] / w[2] == pytest.approx(np.exp(0.1 * 20.0))
    assert np.allclose(rew, w[[0, 0, 1, 2]])
    # a later trip is blended in with the memory
    step(venv, [True, False, False, False], [600.0, 0.0, 0.0, 0.0])
    assert venv.excess[0] == pytest.approx(0.8 * 20.0)
    assert venv.summary()["3"]["trips"] == 2


@pytest.mark.parametrize("kwargs,match", [
    ({"step": 0.0}, "step must be > 0"),
    ({"step": 0.1, "memory": 1.0}, "memory"),
    ({"step": 0.1, "drivers": [3, 3]}, "2 drivers for 4 envs"),
    ({"step": 0.1, "drivers": [3, 3, 5, 9]}, r"no DP baseline for drivers \[9\]"),
])
def test_bad_weighting_settings_are_refused(kwargs, match):
    args = {"drivers": [3, 3, 5, 7], "baseline": {3: 1.0, 5: 1.0, 7: 1.0}, **kwargs}
    with pytest.raises(ValueError, match=match):
        DriverWeighting(Scripted(4), **args)


def test_the_baseline_is_the_dp_advice_on_each_surrogate():
    from agents.common.fidelity import rollout_rows

    got = dp_baselines([17], seeds=[900, 901], max_time_s=60.0)
    tab, _ = rollout_rows("koopman:17", [0.0, 0.0], [900, 901], max_time_s=60.0)
    assert got == {17: pytest.approx(float(tab.J.mean()))}


def test_an_oracle_run_weights_by_the_people_baselines():
    from agents.common.fidelity import rollout_rows

    got = dp_baselines([17], seeds=[900], seat="human", max_time_s=60.0)
    tab, _ = rollout_rows("human:17", [0.0], [900], max_time_s=60.0)
    assert got == {17: pytest.approx(float(tab.J.iloc[0]))}


def test_the_settings_refuse_weighting_a_single_seat():
    from agents.training import TrainSettings

    with pytest.raises(ValueError, match="needs several"):
        TrainSettings(driver="18", dro_step=0.1)
    with pytest.raises(ValueError, match="dro_step: must be >= 0"):
        TrainSettings(driver="population", dro_step=-1.0)
    assert TrainSettings(driver="population", dro_step=0.1).dro_step == 0.1


def test_a_weighted_population_run_writes_its_driver_weights(tmp_path):
    import json

    from agents.training import TrainSettings, train

    st = TrainSettings(driver="1,2", timesteps=64, n_envs=4, n_steps=16, batch_size=32,
                       n_epochs=1, checkpoint_every=64, out=str(tmp_path), progress=False,
                       warm_start="none", dro_step=0.1)
    train(st, max_time_s=40.0)
    got = json.loads((tmp_path / "driver_weights.json").read_text())["drivers"]
    assert set(got) == {"1", "2"}
    assert sum(d["weight"] for d in got.values()) == pytest.approx(2.0)
    assert all(d["trips"] >= 1 for d in got.values())  # 16 decisions of 8 s > a 40 s trip
