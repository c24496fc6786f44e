"""The SB3 adapter with SB3's own tools: episode statistics, evaluation, video, attributes."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecMonitor, VecVideoRecorder

from koopenv.envs.registration import ENV_ID
from koopenv.envs.render import HEIGHT, WIDTH
from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv

SHORT = dict(driver="idm", max_time_s=30.0)
"""30 steps an episode: several episodes end in a few hundred steps."""


class ObsPolicy:
    """A fixed deterministic policy in SB3's ``predict`` form (the action depends on the
    observation, so a wrong observation would change the returns)."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.tanh(3.0 * (np.asarray(obs)[:, :1] - 0.02)).astype(np.float32), state


def manual_returns(venv, policy, episodes_per_env: int = 1):
    """Step ``venv`` until each env finished ``episodes_per_env`` episodes; returns and lengths
    summed here from the step's rewards, and the ``episode`` infos the adapter wrote."""
    obs = venv.reset()
    n = venv.num_envs
    acc, steps = np.zeros(n), np.zeros(n, dtype=int)
    mine: list[list[tuple[float, int]]] = [[] for _ in range(n)]
    theirs: list[list[dict]] = [[] for _ in range(n)]
    while min(len(m) for m in mine) < episodes_per_env:
        obs, rew, done, infos = venv.step(policy.predict(obs)[0])
        for i in range(n):
            acc[i] += float(rew[i])
            steps[i] += 1
            assert done[i] == ("episode" in infos[i])
            if done[i]:
                mine[i].append((acc[i], int(steps[i])))
                theirs[i].append(infos[i]["episode"])
                acc[i], steps[i] = 0.0, 0
    return mine, theirs


def test_episode_info_is_the_undiscounted_sum_of_the_env_rewards():
    venv = SB3SpeedAdvisoryVecEnv(3, **SHORT)
    venv.seed(1)
    mine, theirs = manual_returns(venv, ObsPolicy(), episodes_per_env=2)
    for m, t in zip(mine, theirs, strict=True):
        assert [e["l"] for e in t] == [s for _, s in m] == [30, 30]
        assert [e["r"] for e in t] == pytest.approx([r for r, _ in m], rel=1e-12)
        assert all(set(e) == {"r", "l", "t"} and e["t"] >= 0.0 for e in t)


def test_ppo_logs_ep_rew_mean_from_the_adapter_infos(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    class SumRewards(BaseCallback):
        """Sums each env's rewards of PPO's own rollouts, episode by episode."""

        def _on_training_start(self) -> None:
            self.acc = np.zeros(self.training_env.num_envs)
            self.returns: list[float] = []

        def _on_step(self) -> bool:
            self.acc += self.locals["rewards"]
            for i in np.flatnonzero(self.locals["dones"]):
                self.returns.append(float(self.acc[i]))
                self.acc[i] = 0.0
            return True

    venv = SB3SpeedAdvisoryVecEnv(2, **SHORT)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0,
                device="cpu")
    model.set_logger(configure(str(tmp_path), ["csv"]))
    cb = SumRewards()
    model.learn(256, callback=cb)  # 2 envs x 128 steps: 8 episodes of 30 steps
    buffer = list(model.ep_info_buffer)
    assert len(buffer) == len(cb.returns) == 8
    assert [e["r"] for e in buffer] == pytest.approx(cb.returns, rel=1e-6)
    assert all(e["l"] == 30 for e in buffer)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert "rollout/ep_rew_mean" in header and "rollout/ep_len_mean" in header


def test_evaluate_policy_sees_the_monitor_and_reports_the_env_returns():
    from stable_baselines3.common.evaluation import evaluate_policy

    venv = SB3SpeedAdvisoryVecEnv(2, **SHORT)
    assert venv.env_is_wrapped(Monitor) == [True, True]
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit) == [False, False]
    venv.seed(7)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rewards, lengths = evaluate_policy(ObsPolicy(), venv, n_eval_episodes=4,
                                           return_episode_rewards=True)
    assert not [w for w in caught if "Monitor" in str(w.message)]
    manual = SB3SpeedAdvisoryVecEnv(2, **SHORT)
    manual.seed(7)
    mine, _ = manual_returns(manual, ObsPolicy(), episodes_per_env=2)
    expected = [r for m in mine for r, _ in m]
    assert sorted(rewards) == pytest.approx(sorted(expected), rel=1e-12)
    assert lengths == [30] * 4
    assert np.mean(rewards) == pytest.approx(np.mean(expected), rel=1e-12)


def test_vec_monitor_on_top_warns_and_reports_the_same_statistics():
    venv = SB3SpeedAdvisoryVecEnv(2, **SHORT)
    with pytest.warns(UserWarning, match="already wrapped with a `Monitor`"):
        wrapped = VecMonitor(venv)
    obs = wrapped.reset()
    acc = np.zeros(2)
    for _ in range(30):
        obs, rew, done, infos = wrapped.step(ObsPolicy().predict(obs)[0])
        acc += rew
    assert done.all()
    assert [i["episode"]["l"] for i in infos] == [30, 30]
    # VecMonitor sums in float32, the adapter in float64
    assert [i["episode"]["r"] for i in infos] == pytest.approx(acc, rel=1e-5)


def test_vec_video_recorder_writes_an_mp4_of_env_0(tmp_path):
    venv = SB3SpeedAdvisoryVecEnv(2, render_mode="rgb_array", **SHORT)
    assert venv.metadata["render_fps"] == 10 and "rgb_array" in venv.metadata["render_modes"]
    venv.reset()
    frame = venv.render()
    assert frame.shape == (HEIGHT, WIDTH, 3) and frame.dtype == np.uint8
    images = venv.get_images()
    assert len(images) == 2 and np.array_equal(images[0], frame)
    assert len(venv.env_method("render", indices=[1])) == 1
    rec = VecVideoRecorder(venv, str(tmp_path), record_video_trigger=lambda step: step == 0,
                           video_length=12, name_prefix="hud")
    rec.reset()
    for _ in range(35):  # past an autoreset: the trace starts again with the new episode
        rec.step(np.zeros((2, 1), np.float32))
    rec.close()
    videos = list(tmp_path.glob("hud-*.mp4"))
    assert len(videos) == 1
    from moviepy import VideoFileClip

    with VideoFileClip(str(videos[0])) as clip:
        assert tuple(clip.size) == (WIDTH, HEIGHT) and clip.fps == 10
    assert len(venv._histories[0]) == 6  # the first state and five steps of episode 2


def test_render_mode_is_checked_and_rendering_without_one_warns():
    with pytest.raises(ValueError, match="render_mode"):
        SB3SpeedAdvisoryVecEnv(1, render_mode="human", **SHORT)
    venv = SB3SpeedAdvisoryVecEnv(2, **SHORT)
    venv.reset()
    with pytest.warns(UserWarning):
        assert venv.render() is None
    with pytest.warns(UserWarning):
        assert venv.get_images() == [None, None]


def test_get_attr_spec_and_the_vecenv_attribute_api():
    venv = SB3SpeedAdvisoryVecEnv(3, **SHORT)
    specs = venv.get_attr("spec")
    assert len(specs) == 3 and all(s.id == ENV_ID for s in specs)
    assert specs[0].entry_point == gym.spec(ENV_ID).entry_point
    assert specs[0].kwargs == SHORT
    single = gym.make(specs[0])  # the spec builds the single env of the same config
    assert single.unwrapped.config == venv.config
    assert venv.get_attr("spec", indices=[2]) == [specs[0]]
    assert venv.has_attr("spec") and not venv.has_attr("no_such_attribute")
    assert venv.get_attr("render_mode") == [None] * 3
    assert venv.get_attr("config", indices=1) == [venv.config]
    with pytest.raises(IndexError):
        venv.get_attr("config", indices=[3])
    with pytest.raises(AttributeError):
        venv.get_attr("no_such_attribute")

    venv.reset()
    rngs = venv.get_attr("np_random")
    assert len({id(r) for r in rngs}) == 3
    fresh = np.random.default_rng(0)
    venv.set_attr("np_random", fresh, indices=[1])
    assert venv.get_attr("np_random", indices=1) == [fresh]

    venv.set_attr("tag", "all")  # a shared attribute: all envs at once
    assert venv.get_attr("tag") == ["all"] * 3
    with pytest.raises(ValueError, match="shared"):
        venv.set_attr("tag", "one", indices=[0])

    calls = []
    venv.set_attr("probe", lambda x: calls.append(x) or x)
    assert venv.env_method("probe", 5, indices=[0, 2]) == [5, 5]
    assert calls == [5]  # a shared method runs once, not once per env
    assert venv.env_is_wrapped(Monitor, indices=[0]) == [True]


def test_a_config_seed_gives_env_i_seed_plus_i():
    from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv

    a = SB3SpeedAdvisoryVecEnv(3, driver="idm", seed=5, max_time_s=30.0)
    b = SB3SpeedAdvisoryVecEnv(3, driver="idm", max_time_s=30.0)
    b.seed(5)
    oa, ob = a.reset(), b.reset()
    assert np.array_equal(oa, ob)
    assert not np.array_equal(oa[0], oa[1])  # not three copies of one episode


def test_full_infos_at_episode_ends_and_a_cheap_one_between():
    import numpy as np

    from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv

    for full in (False, True):
        venv = SB3SpeedAdvisoryVecEnv(3, driver="koopman:17", max_time_s=20.0, seed=0,
                                      full_infos=full)
        venv.reset()
        steps = 0
        while steps < 20:
            _, _, done, infos = venv.step(np.zeros((3, 1), np.float32))
            steps += 1
            for i, info in enumerate(infos):
                assert info["driver"] == "koopman:17"
                if done[i] or full:
                    assert "fuel_g" in info and "violations" in info
                else:
                    assert set(info) == {"driver"}
        assert done.all()  # the 20 s time limit, at the 20th step
