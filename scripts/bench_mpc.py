"""Decision time of the driver-aware MPC advisor (prints numbers; asserts nothing).

    python scripts/bench_mpc.py [--driver koopman:18] [--model online|offline] [--steps 300]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.common import make_env  # noqa: E402
from agents.mpc import MPCAdvisor  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--driver", default="koopman:18")
    p.add_argument("--model", choices=("online", "offline"), default="online")
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args()
    adv = MPCAdvisor()
    adv.online_model = args.model == "online"
    env = make_env(adv, args.driver)
    obs, _ = env.reset(seed=0)
    t_env = 0.0
    for _ in range(args.steps):
        a, _ = adv.predict(obs)
        t0 = time.perf_counter()
        obs, _, term, trunc, _ = env.step(a)
        t_env += time.perf_counter() - t0
        if term or trunc:
            obs, _ = env.reset()
    ms = 1e3 * np.asarray(adv.decision_time_s)
    print(f"MPC ({args.model} model, {adv.settings.n_candidates} plans x "
          f"{adv.settings.horizon_periods} periods), {len(ms)} decisions: "
          f"mean {ms.mean():.2f} ms, median {np.median(ms):.2f} ms, p99 "
          f"{np.percentile(ms, 99):.2f} ms, max {ms.max():.2f} ms; env step "
          f"{1e3 * t_env / args.steps:.2f} ms")


if __name__ == "__main__":
    main()
