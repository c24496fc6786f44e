"""Stress run: over 10,000 episodes of every seat kind under random and adversarial advice.

Every seat kind the env takes -- ``koopman:<id>`` for all 18 study drivers,
``koopman:population``, the absolute action mode, ``drift=True``, ``online_model=True``,
``human:<id>`` for all 18, a fitted model object and its ``.npz`` file, ``idm``, a driver
object of one's own (batched, per row, and as ``module:Class``) -- in
a vector env, its rows under uniform, slowest, fastest, bang-bang and random-walk advice, with
an invalid (``nan``) action batch tried every 97 steps (:mod:`koopenv.envs.stress`). Prints
and writes (``OUT/stress.md``, ``OUT/stress.csv``) per job: episodes, env steps, episodes with
a non-finite reward or observation, runaway truncations, driver faults, episodes above the
cap + 15 mph, time-limit truncations, rejected invalid actions, wall time. Exit status 1 if
any bad kind (non-finite, runaway, driver fault, an invalid action accepted) is not zero.
The committed ``results/stress/`` is::

    python scripts/stress.py

(seed 0, scale 1: 10,624 episodes; about 3 minutes on 2 cores). ``--scale 0.05`` is a
two-minute smoke run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.common import add_settings_arguments  # noqa: E402
from koopenv.envs.stress import ADVICE_KINDS, default_jobs, run_job  # noqa: E402
from koopenv.progress import progress_bar  # noqa: E402


@dataclass(frozen=True)
class StressSettings:
    """Settings of a stress run."""

    scale: float = 1.0
    """Multiplies every job's episode count (1: the full run, over 10,000 episodes)."""
    seed: int = 0
    """Seed of the envs and of the advice."""
    out: str = "results/stress"
    """Folder of ``stress.md`` and ``stress.csv``."""


COLUMNS = ("name", "episodes", "steps", "nonfinite", "runaway", "driver_fault", "over_cap",
           "over_cap_off_turns", "time_limit",
           "invalid_rejected", "max_over_cap_mps", "wall_s", "env_steps_per_s", "failures")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    st = StressSettings(**vars(add_settings_arguments(parser, StressSettings)
                                .parse_args(argv)))
    jobs = default_jobs(st.scale)
    total = sum(j.episodes for j in jobs)
    rows = []
    with progress_bar(total=total, unit="episode", desc="stress") as bar:
        for job in jobs:
            bar.set_postfix_str(job.name, refresh=False)
            res = run_job(job, seed=st.seed, on_episodes=bar.update)
            rows.append(res.row())
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    bad = int(table[["nonfinite", "runaway", "driver_fault"]].to_numpy().sum()
              + (table.failures != "").sum())
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "stress.csv", index=False)
    (out / "stress.md").write_text(_report(table, st, bad))
    print(_report(table, st, bad))
    return 1 if bad else 0


def _report(table: pd.DataFrame, st: StressSettings, bad: int) -> str:
    args = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in dataclasses.asdict(st).items()
                    if v != getattr(StressSettings, k))
    sums = table[["episodes", "steps", "nonfinite", "runaway", "driver_fault", "over_cap",
                  "over_cap_off_turns", "time_limit", "invalid_rejected"]].sum()
    lines = [
        "# Stress run: every seat kind under random and adversarial advice", "",
        f"`python scripts/stress.py{' ' + args if args else ''}` (seed {st.seed}; "
        f"{os.cpu_count()} cpus)", "",
        f"Advice per row, cycling: {', '.join(ADVICE_KINDS)}; an invalid (nan) action batch "
        "every 97 steps must raise `InvalidActionError` and change nothing.", "",
        f"**{int(sums.episodes):,} episodes, {int(sums.steps):,} env steps in "
        f"{table.wall_s.sum():.0f} s: {int(sums.nonfinite)} with a non-finite value, "
        f"{int(sums.runaway)} runaway truncations, {int(sums.driver_fault)} driver faults, "
        f"{int(sums.time_limit)} time-limit "
        "truncations, "
        f"{int(sums.invalid_rejected)} invalid action batches rejected; "
        f"{'no bad case' if bad == 0 else f'{bad} BAD'}.**", "",
        f"Apart from those: {int(sums.over_cap)} episodes went above the *cap* (the limit, "
        f"lowered to 15 mph at turns) + 15 mph: {int(sums.over_cap - sums.over_cap_off_turns)}"
        f" in a turn zone and {int(sums.over_cap_off_turns)} outside one. The guard holds "
        "every guarded seat (all but the synthetic people) under that bound wherever a turn "
        "or a lower limit brings the cap down, approached under its braking envelope; on an "
        "open road the runaway guard truncates and flags instead (the highest limit of the "
        "last 250 m + 15 mph). What goes above it is the synthetic people's own driving "
        "(unguarded) or a runaway.", "",
        "| job | episodes | env steps | non-finite | runaway | driver fault | "
        "above cap + 15 mph (off turns) | "
        "time limit | invalid rejected | max above cap [m/s] | wall [s] | env steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table.itertuples():
        lines.append(f"| {r.name} | {r.episodes} | {r.steps:,} | {r.nonfinite} | {r.runaway} | "
                     f"{r.driver_fault} | "
                     f"{r.over_cap} ({r.over_cap_off_turns}) | {r.time_limit} | "
                     f"{r.invalid_rejected} | "
                     f"{r.max_over_cap_mps:.1f} | {r.wall_s:.1f} | {r.env_steps_per_s:,.0f} |"
                     + (f" {r.failures}" if r.failures else ""))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
