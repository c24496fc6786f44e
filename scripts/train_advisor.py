"""Train a speed-advisory policy (SB3 PPO or SAC) against the Koopman driver surrogate.

Every field of :class:`agents.training.TrainSettings` is an option (``--driver``, ``--algo``,
``--timesteps``, ``--seed``, ``--n-envs``, ``--checkpoint-every``, ``--resume``, ``--out``,
...). The defaults are the recipe of the shipped policies (a DAgger warm start from the MPC
advisor, then PPO fine-tuning; see :mod:`agents.training`), which are retrained by::

    python scripts/train_advisor.py --driver 18 --out runs/ppo_driver18
    python scripts/select_policy.py --run runs/ppo_driver18 --driver 18
    cp runs/ppo_driver18/selected.zip agents/policies/ppo_driver18.zip
    python scripts/train_advisor.py --driver population --timesteps 600000 --gamma 0.999 \\
        --out runs/ppo_population
    python scripts/select_policy.py --run runs/ppo_population --driver population
    cp runs/ppo_population/selected.zip agents/policies/ppo_population.zip

(``select_policy.py`` keeps the better of the warm start and the PPO fine-tuning by the trip
cost J on the training seats; ``agents/policies/README.md``.)

``--warm-start none`` trains PPO from a random policy instead (and SAC needs it).

An interrupted run continues with the same command plus ``--resume``: from the newest
readable checkpoint (a damaged one, e.g. cut short by a kill, is skipped with a warning naming
it), appending to ``<out>/logs/progress.csv``; with no readable checkpoint it starts afresh and
says so. The outputs under ``--out`` are listed in :mod:`agents.training`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.common import add_settings_arguments  # noqa: E402
from agents.training import TrainSettings, train  # noqa: E402


def parse_args(argv: list[str] | None = None) -> TrainSettings:
    """The settings from the command line (``sys.argv`` when ``argv`` is None)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    return TrainSettings(**vars(add_settings_arguments(p, TrainSettings).parse_args(argv)))


def main(argv: list[str] | None = None) -> None:
    """Train as the command line says and print a summary.

    :param argv: arguments (``sys.argv[1:]`` when None)
    """
    st = parse_args(argv)
    res = train(st)
    if res.warm_start is not None:
        w = res.warm_start
        print(f"warm start (DAgger from the MPC advisor): {w.samples} labelled steps, "
              f"{w.episodes} episodes, action MSE {w.action_mse:.4f} (the labels' mean square "
              f"{w.label_mean_square:.4f}), wall {w.wall_s:.1f} s")
    print(f"policy: {res.policy_path}")
    print(f"timesteps: {res.timesteps}  wall: {res.wall_s:.1f} s  "
          f"throughput: {res.timesteps_per_s:.0f} steps/s"
          + (f"  (resumed from {res.resumed_from.name})" if res.resumed_from else ""))
    for path, why in res.skipped_checkpoints:
        print(f"skipped damaged checkpoint {path.name}: {why}")
    if st.resume and res.resumed_from is None:
        print("no readable checkpoint to resume from: this was a fresh run")
    print(f"log: {Path(st.out) / 'logs' / 'progress.csv'}")


if __name__ == "__main__":
    main()
