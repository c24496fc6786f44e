"""Render one frame of the head-up display and save it as ``results/hud_frame.png``.

``koopenv/SpeedAdvisory-v0`` with study driver 18 (``koopman:18``), seed 0, after 200 decision
periods of the DP advice (action 0)::

    python scripts/hud_frame.py [--steps 200] [--out results/hud_frame.png]
    python scripts/hud_frame.py --traffic --out results/traffic/hud_frame.png

``--traffic`` puts lead vehicles on the route; the frame then has highway-env's top-down view
of the car, its leader and the next line below the display.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import koopenv  # noqa: F401  (registers the env)

ROOT = Path(__file__).resolve().parents[1]


def render_frame(steps: int = 200, seed: int = 0, driver: str = "koopman:18",
                 traffic: bool = False) -> np.ndarray:
    """The ``rgb_array`` frame after ``steps`` decision periods of action 0 (fewer if the
    episode ends first)."""
    env = gym.make("koopenv/SpeedAdvisory-v0", driver=driver, render_mode="rgb_array",
                   traffic=traffic)
    try:
        env.reset(seed=seed)
        action = np.zeros(1, dtype=np.float32)
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        return env.render()
    finally:
        env.close()


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="decision periods before the frame")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--driver", default="koopman:18")
    parser.add_argument("--traffic", action="store_true", help="lead vehicles on the route")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "hud_frame.png")
    args = parser.parse_args(argv)
    frame = render_frame(args.steps, args.seed, args.driver, args.traffic)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(args.out, frame)
    print(f"wrote {args.out} ({frame.shape[1]} x {frame.shape[0]} px)")
    return args.out


if __name__ == "__main__":
    main()
