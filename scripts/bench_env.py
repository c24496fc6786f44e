"""Benchmark of koopenv/SpeedAdvisory-v0 (prints numbers; no assertions).

Measured in one process: single-env steps/s (a step is 1 s of driving = 40 samples) with
random actions next to CartPole-v1's and their ratio; the vector env's env-steps/s at
N = 1024; the median ``reset`` time. Targets: >= 5,000 steps/s and >= 0.1x CartPole,
>= 300,000 env-steps/s, reset <= 5 ms. For Koopman seats the same two envs on the numpy
reference path (``fleet.use_kernel = False``) show what the compiled kernel
(:mod:`koopenv.envs.kernel`) buys; last, the vector env with the online RLS model on.

    python scripts/bench_env.py [--driver koopman:17] [--seconds 3] [--num-envs 1024]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from koopenv.envs import kernel
from koopenv.envs.registration import ENV_ID, register_envs
from koopenv.envs.vector import SpeedAdvisoryVectorEnv


def steps_per_s(env, seconds: float) -> float:
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(4096)]
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(256):
            _, _, te, tr, _ = env.step(actions[n % 4096])
            n += 1
            if te or tr:
                env.reset()
    return n / (time.perf_counter() - t0)


def vector_steps_per_s(n_envs: int, driver: str, seconds: float,
                       use_kernel: bool = True, **config) -> float:
    venv = SpeedAdvisoryVectorEnv(n_envs, driver=driver, **config)
    venv.fleet.use_kernel = venv.fleet.use_kernel and use_kernel
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    act = rng.uniform(-1, 1, (n_envs, 1)).astype(np.float32)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(act)
        calls += 1
    return calls * n_envs / (time.perf_counter() - t0)


def reset_ms(env, n: int = 200) -> float:
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        env.reset(seed=i)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--driver", default="koopman:17")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--num-envs", type=int, default=1024)
    args = parser.parse_args()
    register_envs()
    env = gym.make(ENV_ID, driver=args.driver)
    env.reset(seed=0)  # models and profile load here, once
    ours = steps_per_s(env, args.seconds)
    cart = steps_per_s(gym.make("CartPole-v1"), args.seconds)
    vec = vector_steps_per_s(args.num_envs, args.driver, args.seconds)
    print(f"driver: {args.driver}")
    print(f"single env      : {ours:10.0f} steps/s  (target >= 5000)")
    print(f"CartPole-v1     : {cart:10.0f} steps/s")
    print(f"ratio           : {ours / cart:10.3f}        (target >= 0.1)")
    print(f"vector N={args.num_envs:<5d}: {vec:10.0f} env-steps/s  (target >= 300000; "
          f"{kernel.threads()} kernel thread(s), OMP_NUM_THREADS)")
    print(f"reset median    : {reset_ms(env):10.3f} ms  (target <= 5)")
    if env.unwrapped.fleet.use_kernel:
        env.unwrapped.fleet.use_kernel = False
        ref = steps_per_s(env, args.seconds)
        ref_vec = vector_steps_per_s(args.num_envs, args.driver, args.seconds, use_kernel=False)
        print(f"numpy reference : {ref:10.0f} steps/s single ({ours / ref:.1f}x slower), "
              f"{ref_vec:.0f} env-steps/s vector ({vec / ref_vec:.1f}x slower)")
    else:
        print("(this seat is stepped sample by sample in Python: no compiled kernel)")
    online = vector_steps_per_s(args.num_envs, args.driver, args.seconds, online_model=True)
    print(f"vector, online model (online_model=True): {online:.0f} env-steps/s")


if __name__ == "__main__":
    main()
