"""Advisors in traffic: the safety check of the gap guard and the advisors' table with and
without lead vehicles (``EnvConfig.traffic``, :mod:`koopenv.envs.traffic`).

Usage::

    python scripts/traffic.py                       # the defaults below, into results/traffic
    python scripts/traffic.py --episodes 200 --table-episodes 2 --out /tmp/traffic

Writes into ``--out``:

* ``safety.csv``: per seat and advice (random actions, DP advice, the shipped population
  policy), ``--episodes`` vector episodes with traffic: collisions, episodes with a
  non-finite observation, smallest gap, time following, red lights run, and the vector
  env's env-steps/s with and without traffic under the same advice (their ratio is the cost
  of traffic);
* ``results.csv``: per advisor, driver and traffic off/on, the means over
  ``--table-episodes`` seeds of J, trip time, equivalent fuel and the gap statistics, and the
  eco-driving gain ``fuel_saving_g`` (the equivalent fuel showing the advisor's speeds saves
  against showing the speed limit, in the same traffic);
* ``results.md``: both tables with the command that made them; ``J_traffic.png``: J per
  advisor and driver with and without traffic.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from agents.common import evaluate, summarise  # noqa: E402
from agents.common.advisors import make_advisor  # noqa: E402
from koopenv.envs.vector import SpeedAdvisoryVectorEnv  # noqa: E402
from koopenv.progress import progress_bar  # noqa: E402


@dataclass
class Settings:
    """What ``scripts/traffic.py`` runs (each field is a command-line option)."""

    episodes: int = 1000
    """Safety check: episodes per seat and advice, all in one vector env."""
    seats: str = "koopman:population,human:17,human:18,idm"
    """Safety check: seats (comma list), each seat kind of the env."""
    seed: int = 5000
    """Safety check: first episode seed (env ``i`` of the vector env is seeded ``seed + i``)."""
    advisors: str = "dp,speed_limit,mpc,ppo"
    """Table: advisors (``speed_limit`` is the baseline of the eco-driving gain)."""
    drivers: str = "koopman:17,koopman:18"
    """Table: seats."""
    table_episodes: int = 5
    """Table: episodes (seeds) per advisor, driver and traffic setting."""
    table_seed: int = 1000
    """Table: first episode seed (the same seeds with and without traffic)."""
    out: str = "results/traffic"
    """Output folder."""


def parse_args(argv=None) -> Settings:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    for f in fields(Settings):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default),
                       default=f.default, help=f"(default {f.default})")
    args = p.parse_args(argv)
    settings = Settings(**vars(args))
    if settings.episodes < 1 or settings.table_episodes < 1:
        p.error("--episodes and --table-episodes must be at least 1")
    return settings


# ------------------------------------------------------------------------------ safety
SAFETY_ADVICE = ("random", "dp", "ppo_pop")
"""Advice of the safety check: uniform random actions, the DP advice (action 0), the
shipped population policy (held as trained, blind to the leaders)."""


class _Advice:
    """One kind of :data:`SAFETY_ADVICE` for a vector env."""

    def __init__(self, kind: str, env, seed: int) -> None:
        self.kind = kind
        self.rng = np.random.default_rng(seed)
        self.policy = None
        if kind == "ppo_pop":
            from agents.training import shipped_policy

            self.policy = shipped_policy("population")
            self.policy.bind(env)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        n = len(obs)
        if self.kind == "random":
            return self.rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32)
        if self.policy is not None:
            action, _ = self.policy.predict(obs, deterministic=True)
            return np.asarray(action, dtype=np.float32).reshape(n, 1)
        return np.zeros((n, 1), dtype=np.float32)  # DP advice: offset 0


def safety_row(seat: str, advice: str, episodes: int, seed: int) -> dict:
    """``episodes`` episodes of ``seat`` under ``advice`` with traffic in one vector env (each
    env's first episode), then the same advice without traffic for the speed ratio."""
    rates = {}
    row: dict = {"seat": seat, "advice": advice, "episodes": episodes}
    for on in (True, False):
        env = SpeedAdvisoryVectorEnv(num_envs=episodes, driver=seat, traffic=on)
        obs, _ = env.reset(seed=seed)
        advise = _Advice(advice, env, seed)
        done = np.zeros(episodes, dtype=bool)
        bad = np.zeros(episodes, dtype=bool)
        stats = []
        steps, elapsed = 0, 0.0
        while not done.all():
            action = advise(obs)
            t0 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(action)
            elapsed += time.perf_counter() - t0
            steps += episodes
            bad |= ~done & ~np.isfinite(obs).all(axis=1)
            ended = np.flatnonzero((term | trunc) & ~done)
            if on:
                stats += [(env.fleet.traffic_info(i), env.fleet.info(i)["violations"])
                          for i in ended]
            done |= term | trunc
        rates[on] = steps / elapsed
        if on:
            tr = [s for s, _ in stats]
            row.update({
                "collisions": int(sum(s["collisions"] for s in tr)),
                "nan_episodes": int(bad.sum()),
                "min_gap_m": float(min(s["min_gap_m"] for s in tr)),
                "following_s_mean": float(np.mean([s["following_s"] for s in tr])),
                "red_light": int(sum(v["red_light"] for _, v in stats)),
            })
    row["steps_per_s_traffic"] = rates[True]
    row["steps_per_s_free"] = rates[False]
    row["slowdown"] = rates[False] / rates[True]
    return row


# ------------------------------------------------------------------------------ table
def advisor_table(settings: Settings) -> pd.DataFrame:
    """Every advisor with every driver, without and with traffic (the same seeds)."""
    names = [a for a in settings.advisors.split(",") if a]
    drivers = [d for d in settings.drivers.split(",") if d]
    factories = {n: (lambda spec, n=n: make_advisor(n, spec)) for n in names}
    parts = []
    for on in (False, True):
        per_ep, _ = evaluate(factories, drivers, settings.table_episodes,
                             seed=settings.table_seed, perfect=False, progress=True,
                             **({"traffic": True} if on else {}))
        table = summarise(per_ep)
        table.insert(2, "traffic", "on" if on else "off")
        parts.append(table)
    table = pd.concat(parts, ignore_index=True)
    base = table[table.advisor == "speed_limit"].set_index(["driver", "traffic"]).eq_fuel_g
    table["fuel_saving_g"] = [base.get((r.driver, r.traffic), np.nan) - r.eq_fuel_g
                              for r in table.itertuples()]
    return table


def plot(table: pd.DataFrame, path: Path) -> None:
    drivers = list(dict.fromkeys(table.driver))
    advisors = list(dict.fromkeys(table.advisor))
    fig, axes = plt.subplots(1, len(drivers), figsize=(4.5 * len(drivers), 3.8), sharey=True,
                             squeeze=False)
    x = np.arange(len(advisors))
    for ax, drv in zip(axes[0], drivers, strict=True):
        for k, on in enumerate(("off", "on")):
            rows = table[(table.driver == drv) & (table.traffic == on)].set_index("advisor")
            ax.bar(x + (k - 0.5) * 0.38, [rows.J.get(a, np.nan) for a in advisors], 0.38,
                   yerr=[rows.J_se.get(a, np.nan) for a in advisors], capsize=2,
                   label=f"traffic {on}")
        ax.set_xticks(x, advisors)
        ax.set_title(drv)
        ax.set_ylim(0.9 * np.nanmin(table.J), None)
    axes[0][0].set_ylabel("J [cost units = s]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Trip cost J with and without lead vehicles (mean ± SE over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cell(x) -> str:
    if isinstance(x, float):
        return f"{x:.4g}" if np.isfinite(x) else "n/a"
    return str(x)


def _markdown(frame: pd.DataFrame) -> list[str]:
    cols = list(frame.columns)
    return (["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
            + ["| " + " | ".join(_cell(v) for v in row) + " |"
               for row in frame.itertuples(index=False)])


def write_markdown(safety: pd.DataFrame, table: pd.DataFrame, settings: Settings,
                   command: str, path: Path) -> None:
    cols = ["advisor", "driver", "traffic", "n_seeds", "J", "J_se", "trip_time_s", "eq_fuel_g",
            "fuel_saving_g", "violations", "collisions", "min_gap_m", "mean_gap_m", "following_s"]
    shown = table[[c for c in cols if c in table]]
    survive = []
    for (adv, drv), rows in table.groupby(["advisor", "driver"], sort=False):
        gains = rows.set_index("traffic").fuel_saving_g
        if adv != "speed_limit" and gains.get("off", np.nan) > 0:
            survive.append(f"{adv} @ {drv}: {gains['off']:.1f} g -> {gains['on']:.1f} g "
                           f"({100 * gains['on'] / gains['off']:.0f} %)")
    lines = ["# Advisors in traffic", "", "Written by", "", "```sh", command, "```", "",
             f"## Safety of the gap guard ({settings.episodes} episodes per row, seeds "
             f"{settings.seed}..{settings.seed + settings.episodes - 1})", "",
             *_markdown(safety), "",
             "* `advice`: uniform random actions, the DP advice (action 0), the shipped "
             "population policy (`ppo_pop`, held as trained, blind to the leaders).",
             "* `collisions`: bumper-to-bumper gaps turning negative, summed over the "
             "episodes; `nan_episodes`: episodes with a non-finite observation; `min_gap_m`: "
             "the smallest gap of any episode [m]; `following_s_mean`: mean time per episode "
             "behind a leader within 100 m [s]; `red_light`: red lights the seated car ran.",
             "* `steps_per_s_traffic` / `steps_per_s_free`: env-steps/s of the vector env of "
             f"{settings.episodes} with and without traffic under the same advice (this run's "
             "machine; the time of `step` alone, not of the advice); `slowdown` their ratio.",
             "",
             f"## The advisors with and without traffic ({settings.table_episodes} seeds from "
             f"{settings.table_seed}, the same with and without)", "",
             *_markdown(shown), "",
             "* `J` [cost units = s], `trip_time_s` [s], `eq_fuel_g` [g] as in "
             "`scripts/evaluate.py`; `J_se` the standard error of `J` over the seeds.",
             "* `fuel_saving_g = eq_fuel_speed_limit - eq_fuel`: the equivalent fuel that "
             "showing the advisor's speeds saves against showing the speed limit, in the same "
             "traffic (the eco-driving gain; J also prices time, and showing the limit is "
             "faster). How much of it survives in traffic: "
             + ("; ".join(survive) if survive else "n/a") + ".",
             "* The advisors do not see the leaders (the DP profile and MPC plan on the "
             "road alone; the shipped PPO policies were trained without traffic and are shown "
             "the observation without its traffic columns). With traffic every seat keeps "
             "its gap by the gap guard (IDM's interaction term with the seat's headway, "
             "`koopenv.envs.traffic`).", ""]
    path.write_text("\n".join(lines))


def main(argv=None) -> None:
    command = "python scripts/traffic.py" + (" " + shlex.join(argv) if argv else
                                             (" " + shlex.join(sys.argv[1:])
                                              if sys.argv[1:] else ""))
    settings = parse_args(argv)
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    seats = [s for s in settings.seats.split(",") if s]
    jobs = [(s, a) for s in seats for a in SAFETY_ADVICE]
    bar = progress_bar(total=len(jobs), desc="safety")
    rows = []
    for seat, advice in jobs:
        bar.set_postfix_str(f"{seat} {advice}", refresh=True)
        rows.append(safety_row(seat, advice, settings.episodes, settings.seed))
        bar.update(1)
    bar.close()
    safety = pd.DataFrame(rows)
    safety.to_csv(out / "safety.csv", index=False)
    table = advisor_table(settings)
    table.to_csv(out / "results.csv", index=False)
    plot(table, out / "J_traffic.png")
    write_markdown(safety, table, settings, command, out / "results.md")
    print((out / "results.md").read_text())


if __name__ == "__main__":
    main()
