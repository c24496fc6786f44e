r"""Warm start of a PPO advisor: behaviour cloning of the MPC advisor with DAgger.

PPO started from a random Gaussian policy explores by jittering the advisory by metres per
second every period; the driver answers the jitter with wasted acceleration, and the first
thing PPO learns is to show slow advice (cheap per second, paid back only hundreds of
seconds later). The driver-aware MPC advisor (:mod:`agents.mpc`) is a good advisor, and with
the offline population model it is a *function of the observation alone* (its prediction
uses ``v, F``, the light phase and clock, the position; nothing hidden), so it can label any
state the learner visits. That makes DAgger (Ross, Gordon and Bagnell, AISTATS 2011)
exact and cheap here:

* round 0 rolls out the teacher itself; round ``r >= 1`` rolls out the current student
  (the PPO policy, stochastic, with its initial ``log_std``), and every visited observation
  is labelled with the teacher's action;
* after every round the policy's mean action is fitted to all labels gathered so far
  (mean squared error), and its value head to the discounted shaped returns
  ``G_t = sum_k gamma^k r_{t+k}`` of the episodes that finished inside the round (so PPO's
  first advantages are not those of a random critic, which would pull the cloned policy off
  its start).

The result is the initial policy of PPO fine-tuning; the fine-tuning then improves on the
teacher for the seated driver(s), whom the teacher only knows through the population model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from agents.common import ADVICE_CHANGE_COST


@dataclass(frozen=True)
class WarmStartResult:
    """What the warm start did."""

    samples: int
    """Labelled observations gathered (= environment steps) [-]."""
    episodes: int
    """Episodes finished during the rollouts [-]."""
    action_mse: float
    """Final training error of the cloned mean action [action units^2]."""
    label_mean_square: float
    """Mean square of the teacher's labels [action units^2]: the training error of a clone
    that always shows the DP advice (action 0), what ``action_mse`` is to be read against."""
    wall_s: float
    """Wall time [s]."""


def mpc_teacher(env_config: dict[str, Any], model: Any = None,
                change_cost: float = ADVICE_CHANGE_COST) -> Any:
    """The MPC advisor with the offline population model (or ``model``, the seated person's
    own), bound to a one-episode env.

    :param env_config: env configuration of the training env (route, gamma, ...)
    :param model: a fitted Koopman model the teacher predicts with (None: the population's)
    :param change_cost: the teacher's price of changing the shown advice (the student's)
    """
    from agents.common import make_env
    from agents.mpc import MPCAdvisor, MPCSettings

    teacher = MPCAdvisor(MPCSettings(change_cost=change_cost), model=model)
    teacher.online_model = False
    cfg = {k: v for k, v in env_config.items() if k != "online_model"}
    make_env(teacher, "koopman:population", online_model=False, **cfg)
    return teacher


def label(teacher: Any, obs: np.ndarray) -> np.ndarray:
    """Teacher actions for a batch of observations, ``(n, 1)``."""
    return np.array([[teacher.decide(row, 0)] for row in np.asarray(obs, dtype=float)],
                    dtype=np.float32)


def rollout(model: Any, venv: VecEnv, teacher: Any, steps: int, gamma: float,
            student: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """``steps`` periods of every env, acting with the teacher or the stochastic student.

    :return: observations, teacher labels, discounted returns, mask of samples whose episode
        finished inside the rollout (only those have a return), episodes finished
    """
    obs = venv.reset()
    n = venv.num_envs
    all_obs, labels, rewards, dones = [], [], [], []
    for _ in range(steps):
        y = label(teacher, obs)
        act = model.predict(obs, deterministic=False)[0] if student else y
        all_obs.append(obs)
        labels.append(y)
        obs, rew, done, _ = venv.step(act)
        rewards.append(rew)
        dones.append(done)
    rew_a, done_a = np.asarray(rewards), np.asarray(dones)
    returns = np.zeros((steps, n))
    valid = np.zeros((steps, n), dtype=bool)
    running = np.zeros(n)
    closed = np.zeros(n, dtype=bool)
    for t in range(steps - 1, -1, -1):
        closed |= done_a[t]
        running = np.where(done_a[t], 0.0, running) * gamma + rew_a[t]
        returns[t], valid[t] = running, closed
    return (_by_env(all_obs), _by_env(labels), _by_env(returns)[:, 0], _by_env(valid)[:, 0],
            int(done_a.sum()))


def _by_env(a: Any) -> np.ndarray:
    """``(steps, n_envs, ...)`` -> ``(n_envs * steps, -1)``, each env's samples together."""
    a = np.asarray(a)
    return a.swapaxes(0, 1).reshape(a.shape[0] * a.shape[1], -1)


def fit(policy: Any, obs: np.ndarray, y: np.ndarray, ret: np.ndarray, valid: np.ndarray,
        epochs: int, lr: float, batch_size: int, rng: np.random.Generator) -> float:
    """Fit the policy's mean action to ``y`` and its value to ``ret`` (where ``valid``).

    :return: the action error of the last epoch (mean squared)
    """
    import torch

    params = list(policy.mlp_extractor.parameters()) + list(policy.action_net.parameters()) \
        + list(policy.value_net.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    o = torch.as_tensor(obs, dtype=torch.float32)
    a = torch.as_tensor(y, dtype=torch.float32)
    g = torch.as_tensor(ret, dtype=torch.float32)
    m = torch.as_tensor(valid, dtype=torch.float32)
    # returns are tens of cost units, actions within [-1, 1]: the small weight keeps the value
    # error from dominating the shared Adam step early on (the heads share no layers)
    last = float("nan")
    for _ in range(epochs):
        order = rng.permutation(len(o))
        total = 0.0
        for start in range(0, len(o), batch_size):
            idx = torch.as_tensor(order[start:start + batch_size])
            feats = policy.extract_features(o[idx])
            lat_pi, lat_vf = policy.mlp_extractor(feats)
            mean = policy.action_net(lat_pi)
            value = policy.value_net(lat_vf)[:, 0]
            loss_a = torch.mean((mean - a[idx]) ** 2)
            loss_v = torch.sum(m[idx] * (value - g[idx]) ** 2) / torch.clamp(m[idx].sum(), 1.0)
            opt.zero_grad()
            (loss_a + 0.01 * loss_v).backward()
            opt.step()
            total += loss_a.item() * len(idx)
        last = total / len(o)
    return last


def dagger_warm_start(model: Any, venv: VecEnv, env_config: dict[str, Any], *, rounds: int,
                      steps_per_round: int, epochs: int, lr: float, batch_size: int,
                      gamma: float, seed: int, progress: bool = True,
                      teacher_model: Any = None,
                      change_cost: float = ADVICE_CHANGE_COST) -> WarmStartResult:
    """Clone the MPC advisor into ``model.policy`` (see the module docstring).

    :param model: a fresh SB3 PPO model on ``venv``
    :param venv: the training env (shaped rewards)
    :param env_config: its configuration (for the teacher)
    :param rounds: DAgger rounds (round 0: the teacher acts)
    :param steps_per_round: periods per env per round
    :param epochs: passes over the aggregated data after each round
    :param lr: Adam step size of the fit
    :param batch_size: minibatch size of the fit
    :param gamma: discount of the value targets (PPO's)
    :param seed: seed of the minibatch order
    :param progress: tqdm bar over rounds
    :param teacher_model: the model the MPC teacher predicts with (:func:`mpc_teacher`)
    :param change_cost: the teacher's price of changing the shown advice
    """
    import time

    from koopenv.progress import progress_bar

    t0 = time.perf_counter()
    teacher = mpc_teacher(env_config, teacher_model, change_cost)
    rng = np.random.default_rng(seed)
    data: list[tuple[np.ndarray, ...]] = []
    episodes, mse = 0, float("nan")
    bar = progress_bar(range(rounds), desc="DAgger (MPC teacher)", disable=not progress)
    for r in bar:
        *batch, n_ep = rollout(model, venv, teacher, steps_per_round, gamma, student=r > 0)
        data.append(tuple(batch))
        episodes += n_ep
        cat = [np.concatenate(parts) for parts in zip(*data, strict=True)]
        mse = fit(model.policy, *cat, epochs=epochs, lr=lr, batch_size=batch_size, rng=rng)
        bar.set_postfix(action_mse=f"{mse:.4f}", samples=len(cat[0]), refresh=False)
    bar.close()
    samples = sum(len(d[0]) for d in data)
    label_ms = float(np.mean(np.concatenate([d[1] for d in data]) ** 2)) if data else math.nan
    return WarmStartResult(samples, episodes, mse, label_ms, time.perf_counter() - t0)
