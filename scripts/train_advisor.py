"""Train a speed-advisory policy (SB3 PPO or SAC) against the Koopman driver surrogate.

Every field of :class:`agents.training.TrainSettings` is an option (``--driver``, ``--algo``,
``--timesteps``, ``--seed``, ``--n-envs``, ``--checkpoint-every``, ``--resume``, ``--out``,
...). The defaults are the recipe of the shipped policies (a DAgger warm start from the MPC
advisor, then PPO fine-tuning; see :mod:`agents.training`), which are retrained by::

    python scripts/train_advisor.py --driver 18 --out runs/ppo_driver18
    cp runs/ppo_driver18/ppo_final.zip agents/policies/ppo_driver18.zip
    python scripts/train_advisor.py --driver population --timesteps 600000 --gamma 0.999 \\
        --out runs/ppo_population
    cp runs/ppo_population/ppo_final.zip agents/policies/ppo_population.zip

``--warm-start none`` trains PPO from a random policy instead (and SAC needs it).

An interrupted run continues with the same command plus ``--resume``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.training import TrainSettings, train  # noqa: E402


def field_docs() -> dict[str, str]:
    """Attribute docstrings of :class:`TrainSettings`, for ``--help``."""
    import inspect

    tree = ast.parse(inspect.getsource(TrainSettings))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def parse_args(argv=None) -> TrainSettings:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    docs = field_docs()
    for f in dataclasses.fields(TrainSettings):
        flag = "--" + f.name.replace("_", "-")
        if f.type in (bool, "bool"):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default,
                           help=docs.get(f.name, ""))
        else:
            kind = {"int": int, "float": float, "str": str}.get(str(f.type), str)
            p.add_argument(flag, type=kind, default=f.default, help=docs.get(f.name, ""))
    ns = p.parse_args(argv)
    return TrainSettings(**vars(ns))


def main(argv=None) -> None:
    st = parse_args(argv)
    res = train(st)
    if res.warm_start is not None:
        w = res.warm_start
        print(f"warm start (DAgger from the MPC advisor): {w.samples} labelled steps, "
              f"{w.episodes} episodes, action MSE {w.action_mse:.4f}, wall {w.wall_s:.1f} s")
    print(f"policy: {res.policy_path}")
    print(f"timesteps: {res.timesteps}  wall: {res.wall_s:.1f} s  "
          f"throughput: {res.timesteps_per_s:.0f} steps/s"
          + (f"  (resumed from {res.resumed_from.name})" if res.resumed_from else ""))


if __name__ == "__main__":
    main()
