"""Benchmark of koopenv/SpeedAdvisory-v0 against the speed targets (prints numbers; no
assertions).

Measured in one process, each against its target (a step is one decision period, 1 s of
driving = 40 samples of 25 ms):

* ``koopman:<id>`` single env under Gymnasium's ``benchmark_step``, as a ratio to CartPole-v1
  measured the same way in the same process (target >= 0.3x); its vector env of 1024 under
  ``benchmark_vector_step`` (target >= 600k env-steps/s). ``benchmark_step`` draws every
  action with ``action_space.sample()``; Gymnasium's ``Box`` takes about 16 us for it, two
  CartPole steps, and koopenv's :class:`koopenv.envs.actions.ActionBox` makes the same
  draw in about 2 us. The same ratio of an env that does nothing with koopenv's spaces is
  printed beside it: the most the harness lets an env with these spaces reach;
* ``human:<id>`` (the synthetic person) single env (>= 5,000 steps/s) and vector env of 1024
  (>= 100k env-steps/s);
* the cost of traffic (``traffic=True``, lead vehicles): the Koopman single and vector envs
  and the people's vector env, each without over with traffic (target <= 2x);
* a custom driver object working on arrays (a proportional speed tracker, as light as IDM)
  in a vector env of 256 (>= 20k env-steps/s), and the IDM seat likewise;
* the env's share of SB3 PPO's training time (16 envs, ``n_steps`` 256, MlpPolicy; target
  <= 10 %): the time spent in the vector env's ``step_wait`` and ``reset`` over the time of
  ``learn``; and the same for the training recipe's shape (advice held 8 periods per PPO
  step, rollouts of 64 steps; ``agents.training``), with its decision periods per second;
* first use: the time to the first step in a fresh process with an empty numba cache
  (compilation) and with the cache this run filled (:mod:`koopenv.jit`).

    python scripts/bench_env.py [--seconds 3] [--koopman koopman:17] [--human human:18]
        [--out results/bench/env.md]

Machines are noisy, and this one's speed can change by 2x within a minute: every quantity is
measured in ``--rounds`` short runs taken in turn with the ones it is compared with (CartPole-v1
and the single envs; each env with and without traffic), and the table quotes the medians, so
that a change of the machine's state moves both sides of a ratio alike. Run it two or three
times and quote the medians.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.utils.performance import benchmark_step, benchmark_vector_step

from koopenv.envs.registration import ENV_ID, register_envs
from koopenv.envs.vector import SpeedAdvisoryVectorEnv


@dataclass
class Settings:
    """What to measure."""

    seconds: float = 3.0
    """Time spent measuring each throughput, all its rounds together [s]."""
    rounds: int = 5
    """Runs of each throughput measurement, taken in turn with the others of its group; the
    table quotes their median."""
    koopman: str = "koopman:17"
    """The Koopman seat measured."""
    human: str = "human:18"
    """The synthetic person measured."""
    vector_n: int = 1024
    """Size of the Koopman and people vector envs."""
    custom_n: int = 256
    """Size of the custom-driver and IDM vector envs."""
    ppo_steps: int = 16 * 256 * 3
    """Environment steps of the PPO measurement (three rollouts of 16 x 256)."""
    out: str | None = None
    """Also write the table as Markdown here."""


class Tracker:
    """A custom batched driver: force proportional to the speed error, on arrays."""

    batched = True

    def reset(self, v0_mps, f0_n, *, rng=None):
        self.gain = 400.0 if rng is None else rng.uniform(300.0, 500.0)

    def step(self, v_adv_mps, road):
        return self.gain * (np.asarray(v_adv_mps) - road.v_mps) + 350.0


class NoOpEnv(gym.Env):
    """koopenv's spaces and nothing else: the harness's own cost for a ``Box``-action env."""

    def __init__(self):
        probe = SpeedAdvisoryVectorEnv(1, driver="idm")
        self.observation_space = probe.single_observation_space
        self.action_space = probe.single_action_space
        self._obs = self.observation_space.low.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs.copy(), {}

    def step(self, action):
        return self._obs.copy(), 0.0, False, False, {}


def single_env(driver, traffic: bool = False) -> gym.Env:
    """A single env of ``driver``, compiled / loaded and stepped once outside the measurement."""
    env = gym.make(ENV_ID, driver=driver, traffic=traffic)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    return env


def in_turn(envs: dict, seconds: float, rounds: int) -> dict[str, float]:
    """Steps per second of each env (env-steps per second of a vector env), the median of
    ``rounds`` runs of ``seconds / rounds`` each, the envs taken in turn round by round
    (Gymnasium's ``benchmark_step`` / ``benchmark_vector_step``, seed 0)."""
    runs: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(rounds):
        for name, env in envs.items():
            bench = (benchmark_vector_step if isinstance(env, gym.vector.VectorEnv)
                     else benchmark_step)
            runs[name].append(bench(env, target_duration=seconds / rounds, seed=0))
    return {name: float(np.median(r)) for name, r in runs.items()}


def with_and_without_traffic(n: int, driver, seconds: float, rounds: int
                             ) -> tuple[float, float]:
    """Env-steps per second of a vector env of ``n`` ``driver`` seats without and with
    traffic, measured in turn (:func:`in_turn`)."""
    got = in_turn({"plain": SpeedAdvisoryVectorEnv(n, driver=driver),
                   "traffic": SpeedAdvisoryVectorEnv(n, driver=driver, traffic=True)},
                  seconds, rounds)
    return got["plain"], got["traffic"]


def ppo_share(total_steps: int, hold_periods: int = 1, n_steps: int = 256
              ) -> tuple[float, float]:
    """(env share of PPO's learn time, learn time [s]).

    :param total_steps: PPO steps to time
    :param hold_periods: decision periods per PPO step (the training's advice hold)
    :param n_steps: PPO steps per env per rollout
    """
    from stable_baselines3 import PPO

    from koopenv.envs.sb3 import SB3SpeedAdvisoryVecEnv

    venv = SB3SpeedAdvisoryVecEnv(16, driver="koopman:17", hold_periods=hold_periods)
    spent = [0.0]
    for name in ("step_wait", "reset"):
        inner = getattr(venv, name)

        def timed(*a, _inner=inner, **kw):
            t0 = time.perf_counter()
            try:
                return _inner(*a, **kw)
            finally:
                spent[0] += time.perf_counter() - t0

        setattr(venv, name, timed)
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=1024, seed=0, device="cpu",
                verbose=0)
    model.learn(16 * n_steps)  # warm-up rollout (allocation, first compiled calls)
    spent[0] = 0.0
    t0 = time.perf_counter()
    model.learn(total_steps, reset_num_timesteps=False)
    learn = time.perf_counter() - t0
    return spent[0] / learn, learn


def first_use_s(cache: str | None) -> float:
    """Seconds to the first step of a Koopman env and a person env in a fresh process."""
    code = ("import time; t0 = time.perf_counter(); import numpy as np; "
            "from koopenv.envs import SpeedAdvisoryEnv; "
            "[(e.reset(seed=0), e.step(np.zeros(1, np.float32))) for e in "
            "(SpeedAdvisoryEnv(driver='koopman:17'), SpeedAdvisoryEnv(driver='human:18'))]; "
            "print(time.perf_counter() - t0)")
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, value in vars(Settings()).items():
        kind = type(value) if value is not None else str
        parser.add_argument(f"--{name.replace('_', '-')}", type=kind, default=value,
                            help=f"(default: {value})")
    cfg = Settings(**vars(parser.parse_args()))
    register_envs()
    rows = []

    def row(what, value, unit, target, ok):
        rows.append((what, value, unit, target, "yes" if ok else "no"))
        print(f"{what:<48s} {value:>12s} {unit:<14s} target {target:<12s} met: "
              f"{'yes' if ok else 'no'}", flush=True)

    def traffic_row(what, plain, busy):
        row(f"{what}, no traffic / traffic", f"{plain / busy:.2f}x",
            f"({plain:.0f} / {busy:.0f})", "<= 2x", plain / busy <= 2.0)

    gym.register("koopenv-bench/NoOp-v0", entry_point=NoOpEnv)
    one = in_turn({"cart": gym.make("CartPole-v1"), "k": single_env(cfg.koopman),
                   "kt": single_env(cfg.koopman, traffic=True),
                   "nop": gym.make("koopenv-bench/NoOp-v0", max_episode_steps=700),  # a trip
                   "h": single_env(cfg.human)}, cfg.seconds, cfg.rounds)
    cart, k1, k1t, nop, h1 = one["cart"], one["k"], one["kt"], one["nop"], one["h"]
    row(f"{cfg.koopman} single env / CartPole-v1", f"{k1 / cart:.3f}x",
        f"({k1:.0f} / {cart:.0f})", ">= 0.3x", k1 / cart >= 0.3)
    row("no-op env with koopenv's spaces / CartPole-v1", f"{nop / cart:.3f}x",
        f"({nop:.0f} / {cart:.0f})", "(ceiling)", True)
    n = cfg.vector_n
    kv, kvt = with_and_without_traffic(n, cfg.koopman, cfg.seconds, cfg.rounds)
    row(f"{cfg.koopman} vector env, N = {n}", f"{kv:.0f}", "env-steps/s", ">= 600000",
        kv >= 600_000)
    traffic_row(f"{cfg.koopman} single env", k1, k1t)
    traffic_row(f"{cfg.koopman} vector env N = {n}", kv, kvt)
    row(f"{cfg.human} single env", f"{h1:.0f}", "steps/s", ">= 5000", h1 >= 5000)
    hv, hvt = with_and_without_traffic(n, cfg.human, cfg.seconds, cfg.rounds)
    row(f"{cfg.human} vector env, N = {n}", f"{hv:.0f}", "env-steps/s", ">= 100000",
        hv >= 100_000)
    traffic_row(f"{cfg.human} vector env N = {n}", hv, hvt)
    m = cfg.custom_n
    light = in_turn({"c": SpeedAdvisoryVectorEnv(m, driver=Tracker()),
                     "i": SpeedAdvisoryVectorEnv(m, driver="idm")}, cfg.seconds, cfg.rounds)
    row(f"custom array driver, vector env N = {m}", f"{light['c']:.0f}", "env-steps/s",
        ">= 20000", light["c"] >= 20_000)
    row(f"idm, vector env N = {m}", f"{light['i']:.0f}", "env-steps/s", "(reference)", True)
    share, learn = ppo_share(cfg.ppo_steps)
    row(f"env share of PPO learn ({cfg.ppo_steps} steps, {learn:.1f} s)", f"{100 * share:.1f}",
        "%", "<= 10 %", share <= 0.10)
    # the training recipe's own shape: advice held 8 periods, rollouts of 64 decisions
    held, learn_h = ppo_share(cfg.ppo_steps, hold_periods=8, n_steps=64)
    row(f"the same held 8 periods, n_steps 64 ({8 * cfg.ppo_steps / learn_h:.0f} periods/s)",
        f"{100 * held:.1f}", "%", "(reference)", True)
    with tempfile.TemporaryDirectory() as empty:
        cold = first_use_s(empty)
    warm = first_use_s(None)
    row("first use: import to first steps, empty numba cache", f"{cold:.1f}", "s",
        "(stated)", True)
    row("first use: the same with the cache filled", f"{warm:.1f}", "s", "(stated)", True)
    if cfg.out:
        path = Path(cfg.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        lines = ["| measurement | value | unit | target | met |", "|---|---|---|---|---|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        path.write_text("\n".join(lines) + "\n")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
