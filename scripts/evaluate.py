"""Evaluate advisors x drivers x seeds on SpeedAdvisory-v0; write the results table and figures.

Usage::

    python scripts/evaluate.py --advisors dp,speed_limit,mpc,ppo --drivers 17,18 \\
        --episodes 3 --out results/agents
    python scripts/evaluate.py --advisors dp,mpc,ppo --drivers 18 --seat human --out DIR
    python scripts/evaluate.py --advisors dp,mpc,ppo --drivers 17,18 --traffic --out DIR
    python scripts/evaluate.py --advisors dp --drivers 17 --policy runs/a/ppo_final.zip \\
        --policy sac18=runs/b/sac_final.zip --out DIR

Writes ``DIR/results.csv`` (one row per advisor x driver: means over episodes, their
standard errors ``J_se``, ``trip_time_s_se``, ``eq_fuel_g_se``, ``n_seeds``, ``gap_closed``
and ``gap_closed_se``, the ``algo`` and ``policy`` file of learned advisors; plus advisor
``perfect`` per driver: the vehicle tracking the DP profile exactly, see
:mod:`agents.common`), ``DIR/episodes.csv`` (every rollout), ``DIR/results.md`` (the table,
the command line and package version that made it, what every column means) and the
figures ``DIR/J_by_driver.png`` and ``DIR/speed_driver18.png``.
``--seat human`` (or drivers written ``human:18``) puts the synthetic person in the seat: the
transfer test of policies trained against the Koopman surrogate. ``--traffic`` puts lead
vehicles on the route (:mod:`koopenv.envs.traffic`) and adds their gap statistics to the table.

``--policy [NAME=]PATH`` (repeatable) adds a learned policy of one's own, an SB3 zip (PPO or
SAC, told apart by the zip itself) or a ``scripts/personalise.py`` folder, as its own row
labelled ``NAME`` (default: the zip's file stem, or the folder's name). The advisors ``ppo``
and ``ppo_pop`` always run the shipped policies.

Each advisor x driver pair (and each driver's ``perfect`` row) is one task
(:func:`evaluate_pair`, :mod:`agents.common.executor`): one after the other here
(``--executor serial``, the default) or one Ray task each (``--executor ray``, on a local Ray
or the cluster at ``--address``), with the same rows either way. A pair that fails is named
and left out of the tables, the others are written, and the exit status is 1.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import re
import shlex
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from agents.common import (  # noqa: E402
    MPS_PER_MPH,
    dp_reference_cost,
    evaluate,
    summarise,
)
from agents.common.advisors import ADVISOR_NAMES, make_advisor, policy_label  # noqa: E402
from agents.common.executor import (  # noqa: E402
    Task,
    add_executor_arguments,
    check_executor_arguments,
    failure_summary,
    run_tasks,
)
from koopenv.envs.seat_specs import parse_seat  # noqa: E402
from koopenv.route import Route  # noqa: E402

TABLE_COLUMNS = ("advisor", "driver", "algo", "episodes", "n_seeds", "J", "J_se", "gap_closed",
                 "gap_closed_se", "penalties", "fuel_g", "battery_kwh", "eq_fuel_g",
                 "eq_fuel_g_se", "mpge", "trip_time_s", "trip_time_s_se",
                 "compliance_rmse_mph", "violations", "red_light", "stop_sign", "speeding_m",
                 "finished", "collisions", "min_gap_m", "mean_gap_m", "following_s", "policy")
"""Columns of ``results.csv``."""

MARKDOWN_COLUMNS = ("advisor", "driver", "algo", "n_seeds", "J", "gap_closed", "penalties",
                    "fuel_g", "battery_kwh", "eq_fuel_g", "mpge", "trip_time_s",
                    "compliance_rmse_mph", "violations", "red_light", "stop_sign",
                    "speeding_m", "finished", "collisions", "min_gap_m", "mean_gap_m",
                    "following_s")
"""Columns of the table in ``results.md`` (a mean with a ``<col>_se`` is shown ``mean ± se``;
the gap statistics with ``--traffic`` only)."""

RESERVED_LABELS = (*ADVISOR_NAMES, "perfect")
"""Labels a ``--policy`` may not take: the built-in advisors keep their meaning."""

LABEL_RE = re.compile(r"[A-Za-z0-9_.+-]+")
"""What a ``NAME`` of ``--policy NAME=PATH`` may hold."""

EPILOG = """\
--policy forms (repeat the option for several policies):
  --policy runs/x/ppo_final.zip         row labelled ppo_final (the file stem)
  --policy mine=runs/x/ppo_final.zip    row labelled mine
  --policy runs/person7                 a scripts/personalise.py folder, labelled person7
PPO or SAC is read from the zip and shown in the table's algo column. The labels of the
built-in advisors and 'perfect' are reserved; 'ppo' and 'ppo_pop' are the shipped policies.
"""


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in ``--help``, the epilog's lines as written."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], epilog=EPILOG,
                                formatter_class=_HelpFormatter)
    p.add_argument("--advisors", default="dp,speed_limit,mpc,ppo",
                   help=f"comma list of {', '.join(ADVISOR_NAMES)} (may be empty with --policy)")
    p.add_argument("--drivers", default="17,18",
                   help="comma list of study ids (in the --seat kind) or seat specifications: "
                        "human:18, idm, a model .npz, package.module:Class")
    p.add_argument("--seat", choices=("koopman", "human"), default="koopman",
                   help="seat for bare ids: the Koopman surrogate or the synthetic human")
    p.add_argument("--episodes", type=int, default=3, help="episodes (seeds) per pair")
    p.add_argument("--seed", type=int, default=1000, help="first episode seed")
    p.add_argument("--out", default="results/agents", help="output folder")
    p.add_argument("--policy", action="append", default=None, metavar="[NAME=]PATH",
                   help="a learned policy of one's own (SB3 zip, PPO or SAC, or a "
                        "scripts/personalise.py folder) as its own row, labelled NAME or the "
                        "file stem; repeat for several (see below)")
    p.add_argument("--population-policy", default=None,
                   help="population policy zip of ppo_pop and of ppo's fallback; None: the "
                        "shipped agents/policies/ppo_population.zip")
    p.add_argument("--traffic", action="store_true",
                   help="lead vehicles on the route (EnvConfig.traffic): the table gains the "
                        "gap statistics")
    p.add_argument("--no-perfect", action="store_true",
                   help="skip the perfect follower (gap_closed is then n/a)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                   help="a progress bar over the advisor x driver pairs")
    add_executor_arguments(p, what="advisor x driver pair")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be at least 1")
    check_executor_arguments(args.executor, args.address, args.task_threads)
    return args


def evaluate_pair(advisor: str, driver: str, *, episodes: int, seed: int, record: bool,
                  population_policy: str | None = None, policy: str | None = None,
                  traffic: bool = False) -> tuple[pd.DataFrame, dict | None]:
    """One advisor with one driver for ``episodes`` seeds: the function every task of this
    script runs, with either executor (:func:`agents.common.evaluate` on the pair).

    :param advisor: a built-in advisor's name, a ``--policy`` label (with ``policy``) or
        ``perfect`` (the perfect follower in the driver's stead)
    :param driver: the seat specification
    :param episodes: episodes (seeds ``seed ..``)
    :param seed: first episode seed
    :param record: keep the first episode's trace
    :param population_policy: ``--population-policy``
    :param policy: the policy file of a ``--policy`` label
    :param traffic: lead vehicles on the route (``--traffic``)
    :return: the per-episode rows and the first episode's trace (None unless ``record``)
    """
    if advisor == "perfect":
        factories = {}
    elif policy is not None:
        factories = {advisor: lambda spec: make_advisor(advisor, spec, policy=Path(policy))}
    else:
        factories = {advisor: lambda spec: make_advisor(advisor, spec,
                                                        population_policy=population_policy)}
    per_ep, traces = evaluate(factories, [driver], episodes, seed=seed,
                              perfect=advisor == "perfect",
                              record_driver=driver if record else None, progress=False,
                              **({"traffic": True} if traffic else {}))
    return per_ep, traces.get(advisor)


def pair_tasks(names: list[str], policies: dict[str, Path], drivers: list[str], args,
               record: str) -> list[Task]:
    """The tasks of a run: every advisor and policy with every driver, then each driver's
    ``perfect`` row (the order of the tables)."""
    jobs = [(n, d, None) for d in drivers for n in names]
    jobs += [(label, d, str(path)) for d in drivers for label, path in policies.items()]
    jobs.sort(key=lambda j: drivers.index(j[1]))  # driver-major, as the tables read
    if not args.no_perfect:
        jobs += [("perfect", d, None) for d in drivers]
    return [Task(f"{name} @ {drv}", "scripts.evaluate:evaluate_pair",
                 {"advisor": name, "driver": drv, "episodes": args.episodes, "seed": args.seed,
                  "record": drv == record, "population_policy": args.population_policy,
                  "policy": policy, "traffic": args.traffic})
            for name, drv, policy in jobs]


def parse_policies(entries: list[str] | None, advisors: list[str]) -> dict[str, Path]:
    """``--policy`` entries as ``{label: path}``: ``NAME=PATH`` or ``PATH`` (labelled by
    :func:`agents.common.advisors.policy_label`). An ``=`` whose left side is not a plain name
    (it holds a ``/``, say), or where only the whole entry names a file, is part of the path.

    :raises SystemExit: a missing path, a reserved or repeated label
    """
    out: dict[str, Path] = {}
    for entry in entries or ():
        head, sep, tail = entry.partition("=")
        named = (sep and LABEL_RE.fullmatch(head)
                 and (Path(tail).exists() or not Path(entry).exists()))
        label, path = (head, Path(tail)) if named else (None, Path(entry))
        if not path.exists():
            hint = (" (a NAME before '=' may hold only letters, digits and _ . + -)"
                    if sep and label is None else "")
            raise SystemExit(f"--policy {entry}: no such file or folder {path}{hint}")
        label = label or policy_label(path)
        if label in RESERVED_LABELS:
            raise SystemExit(f"--policy {entry}: the label {label!r} is a built-in advisor's; "
                             f"name it: --policy NAME={path}")
        if label in out or label in advisors:
            raise SystemExit(f"--policy {entry}: the label {label!r} is used twice; name it: "
                             f"--policy NAME={path}")
        out[label] = path
    return out


def command_line(argv: list[str] | None) -> str:
    """The command as given, shell-quoted (``sys.argv``; ``argv`` of a call of :func:`main`
    after the script's path)."""
    prog, args = (sys.argv[0], sys.argv[1:]) if argv is None else ("scripts/evaluate.py", argv)
    return "python " + shlex.join([prog, *map(str, args)])


def package_version() -> str:
    """The installed version of ``koopenv``."""
    try:
        return importlib.metadata.version("koopenv")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def shown_path(path: str) -> str:
    """``path`` relative to the repository when inside it, else as given."""
    if not path:
        return path
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def seat_of(text: str, seat: str) -> str:
    """A ``--drivers`` entry as a seat specification: a bare id in the ``--seat`` kind,
    anything else (:mod:`koopenv.envs.seat_specs`) checked as is."""
    text = text.strip()
    spec = f"{seat}:{text}" if text.isdigit() else text
    try:
        parse_seat(spec)
    except ValueError as err:
        raise SystemExit(f"--drivers: {err}") from None
    return spec


def driver_id(spec: str) -> int | None:
    """The study driver id of a seat specification (None if it has none)."""
    return parse_seat(spec).driver_id


def add_gap_closed(table: pd.DataFrame, per_episode: pd.DataFrame | None = None) -> pd.DataFrame:
    """``gap_closed = (J_dp - J) / (J_dp - J_perfect)`` per driver, and its jackknife standard
    error over the seeds ``gap_closed_se`` (from ``per_episode``).

    NaN without a ``dp`` and a ``perfect`` row for the driver, and where ``J_dp <=
    J_perfect``: no gap to close (the ratio's sign would flip). The jackknife leaves one seed
    out of every mean at once (the advisors share the seeds, so the pairing is kept):
    ``se = sqrt((n-1)/n sum_i (g_(i) - mean g_(.))^2)``; NaN for one seed or where a
    leave-one-out gap is not positive.
    """
    out = table.copy()
    out["gap_closed"] = np.nan
    out["gap_closed_se"] = np.nan
    for drv, grp in out.groupby("driver", sort=False):
        jd = grp.loc[grp.advisor == "dp", "J"]
        jp = grp.loc[grp.advisor == "perfect", "J"]
        if not (len(jd) and len(jp)) or jd.iloc[0] - jp.iloc[0] <= 1e-9:
            continue
        out.loc[grp.index, "gap_closed"] = (jd.iloc[0] - grp.J) / (jd.iloc[0] - jp.iloc[0])
        if per_episode is None:
            continue
        runs = per_episode[per_episode.driver == drv].pivot_table(
            index="seed", columns="advisor", values="J", aggfunc="mean")
        for idx, adv in zip(grp.index, grp.advisor, strict=True):
            out.loc[idx, "gap_closed_se"] = jackknife_gap_se(runs, adv)
    return out


def jackknife_gap_se(runs: pd.DataFrame, advisor: str) -> float:
    """Jackknife standard error of ``gap_closed`` of ``advisor`` over the seeds of ``runs``
    (J by seed x advisor, with columns ``dp`` and ``perfect``); see :func:`add_gap_closed`."""
    m = runs[["dp", "perfect", advisor]].dropna().to_numpy(dtype=float)
    n = len(m)
    if n < 2:
        return float("nan")
    loo = (m.sum(axis=0) - m) / (n - 1)          # means without seed i, row i
    gap = loo[:, 0] - loo[:, 1]
    if np.any(gap <= 1e-9):
        return float("nan")
    g = (loo[:, 0] - loo[:, 2]) / gap
    return float(math.sqrt((n - 1) / n * np.sum((g - g.mean()) ** 2)))


def fmt_number(x: float) -> str:
    """A table cell: 3 significant digits below 10, one decimal above; ``n/a`` for NaN."""
    if isinstance(x, str):
        return x or "–"
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}"


def markdown_cell(row: pd.Series, col: str) -> str:
    """``mean ± se`` where the table has ``<col>_se`` and it is finite, else the value."""
    val = row[col]
    if col in ("advisor", "driver"):
        return str(val)
    if col == "n_seeds":
        return str(int(val))
    text = fmt_number(val)
    se = row.get(f"{col}_se", np.nan)
    if isinstance(val, float) and not math.isnan(val) and np.isfinite(se):
        text += f" ± {fmt_number(se)}"
    return text


def write_markdown(table: pd.DataFrame, path: Path, args, dp_ref: dict, command: str,
                   version: str) -> None:
    from scipy.stats import t as student_t

    cols = [c for c in MARKDOWN_COLUMNS if c in table]
    n = sorted(set(int(k) for k in table.n_seeds))
    n_text = " or ".join(str(k) for k in n)
    t95 = {k: student_t.ppf(0.975, k - 1) for k in n if k >= 2}
    t_text = ", ".join(f"{t95[k]:.2f} for n = {k}" for k in t95)
    lines = ["# Advisors on SpeedAdvisory-v0", "",
             "Written by", "", "```sh", command, "```", "",
             f"with koopenv {version}. Drivers {', '.join(dict.fromkeys(table.driver))}; "
             f"seeds {args.seed}..{args.seed + args.episodes - 1} ({args.episodes} per advisor "
             "and driver: the same seeds, hence the same signal phases, for every advisor)."
             + (" With traffic (`--traffic`): lead vehicles pull in and turn off as the "
                "episode's seed draws them, the same for every advisor; the advisors do not "
                "see them (learned policies are shown the observation without the traffic "
                "columns)." if args.traffic else ""),
             "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(markdown_cell(row, c) for c in cols) + " |"
              for _, row in table.iterrows()]
    spread = (f"`J`, `eq_fuel_g`, `trip_time_s` read `mean ± SE`: the mean over the "
              f"`n_seeds` = {n_text} seeds and the standard error of that mean, "
              "`std(ddof=1) / sqrt(n)` over the seeds (`J_se`, `eq_fuel_g_se`, "
              "`trip_time_s_se` in `results.csv`).")
    if t95:
        spread += (" A 95 % interval is about `mean ± t SE` with Student's t of n - 1 degrees "
                   f"of freedom ({t_text}). The SE is of each mean alone; the advisors share "
                   "the seeds, so the difference of two of them is better resolved than their "
                   "two SEs suggest.")
    if 1 in n:
        spread += (" With one seed there is no spread: the SE is not shown, and is empty "
                   "(NaN) in `results.csv`.")
    gap = ("* `gap_closed = (J_dp - J) / (J_dp - J_perfect)`, per driver, with `J_dp` that "
           "driver's `dp` row: 0 = as good as DP advice to this driver, 1 = as good as the "
           "perfect follower, below 0 = worse than DP advice. **Above 1** the advisor did "
           "better than the perfect follower: possible, because `J_perfect` is the best that "
           "advice *along the DP profile* can do with a driver who obeys the lights, not a "
           "bound on advice that leaves the profile (timing the lights better than the "
           "profile does, which cannot see them). **n/a** (empty in `results.csv`): the run "
           "has no `perfect` row (`--no-perfect`) or no `dp` row for the driver (`dp` not in "
           "`--advisors`), or `J_dp <= J_perfect`: the DP-advised driver already did as well "
           "as the perfect follower on these seeds, so there is no gap to close (the ratio "
           "would flip sign). `± SE`: the jackknife standard error over the seeds (each seed "
           "left out of every mean at once, which keeps the pairing of the shared seeds; "
           "`gap_closed_se` in `results.csv`), n/a for one seed or where leaving a seed out "
           "leaves no positive gap.")
    if args.no_perfect:
        gap += " This run had `--no-perfect`: `gap_closed` is n/a throughout."
    policies = [f"  * `{r.advisor}` @ {r.driver}: `{r.policy}` ({r.algo})"
                for r in table.itertuples() if getattr(r, "policy", "")]
    lines += ["", f"* {spread}",
              "* `J`: the env's DP cost of the trip, sum of `gamma m_eqf / mdot_norm + "
              "(1 - gamma) T` over the periods [cost units = s]; `penalties`: red light, stop "
              "sign and speeding terms (return = -(J + penalties)).",
              "* `perfect`: not an advisor but a car that tracks the DP speed profile exactly "
              "(`agents.common.PerfectFollower` in the seat instead of the driver: it commands "
              "the force that puts the car on the profile at the next sample, within the DP's "
              "acceleration bounds; the advisory is ignored), in the same env and seeds and "
              "priced by the same reward terms. It still stops at the red lights the profile "
              "runs into and re-accelerates, so `J_perfect` contains those waits, which the "
              "DP's own price of the profile (next item) does not; and as no driver is in the "
              "seat its rows do not depend on the driver column.",
              gap,
              f"* The DP's own price of its profile (no signal waits, 2 m steps): J = "
              f"{dp_ref['J']:.1f}, trip time {dp_ref['trip_time_s']:.0f} s, battery "
              f"{dp_ref['battery_kwh']:.3f} kWh; `J_perfect - J_DP` is the cost of the red "
              "lights of those seeds.",
              "* `compliance_rmse_mph`: RMS of speed at the end of each period minus the "
              "advisory shown during it (stops at red lights count).",
              "* `ppo`: the seated study driver's personalised policy where one is shipped "
              "(`agents/policies/ppo_driver<id>.zip`: drivers 17, 18), else the population policy "
              "(trained on drivers 1..16, or `--population-policy`); `ppo_pop`: always the "
              "population policy. `mpc`: the driver-aware MPC advisor with the online "
              "Koopman-RLS model; `mpc_offline`: with the offline population model. Other "
              "labels: policies given with `--policy`, one row each. `algo`: the SB3 algorithm "
              "a learned policy loaded as (read from its zip), – for the others.",
              *(["* The policy files that ran (the `policy` column of `results.csv`):",
                 *policies] if policies else []),
              "* `speeding_m`: integral of (v - limit - 0.5 m/s)+ dt [m]; `violations` = "
              "red_light + stop_sign.",
              *(["* With traffic: `collisions` per trip (a bumper-to-bumper gap turning "
                 "negative), `min_gap_m` the smallest gap to a leader [m], `mean_gap_m` the "
                 "mean gap while following within 100 m [m], `following_s` the time spent so "
                 "[s] (`koopenv.envs.traffic`)."] if args.traffic else []),
              f"* {n_text} seeds are few: one trip's red-light luck moves J by tens, and an SE "
              "from a handful of seeds is itself rough. The transfer from surrogate to person "
              "is measured on 20 held-out seeds in `results/transfer/transfer.md` "
              "(`scripts/transfer.py`)."]
    path.write_text("\n".join(lines) + "\n")


def plot_j(table: pd.DataFrame, path: Path) -> None:
    drivers = list(dict.fromkeys(table.driver))
    advisors = list(dict.fromkeys(table.advisor))
    width = 0.8 / len(advisors)
    fig, ax = plt.subplots(figsize=(1.5 + 1.6 * len(drivers) * len(advisors) / 3, 4))
    x = np.arange(len(drivers))
    for k, adv in enumerate(advisors):
        rows = [table[(table.driver == d) & (table.advisor == adv)] for d in drivers]
        vals = [r.J.mean() for r in rows]
        err = np.nan_to_num([r.J_se.mean() if "J_se" in r and len(r) else np.nan
                             for r in rows])
        ax.bar(x + (k - (len(advisors) - 1) / 2) * width, vals, width, yerr=err, capsize=2,
               label=adv)
    ax.set_xticks(x, drivers)
    ax.set_ylabel("J [cost units = s]")
    lo = np.nanmin(table.J)
    ax.set_ylim(0.9 * lo, None)
    ax.set_title("Trip cost J per driver and advisor (mean ± SE over seeds)")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_speed(traces: dict, driver: str, path: Path) -> None:
    route = Route.default()
    fig, ax = plt.subplots(figsize=(12, 4.5))
    s = np.linspace(0, route.length_m, 3000)
    ax.step(s, np.asarray(route.speed_limit_at(s)) / MPS_PER_MPH, "k-", lw=1, where="post",
            label="speed limit")
    for name, tr in traces.items():
        ax.plot(tr["s_m"], tr["v_mps"] / MPS_PER_MPH, lw=1, label=name)
    for k, st in enumerate(route.stop_signs):
        ax.axvline(st.position_m, color="r", lw=0.8, label="stop sign" if k == 0 else None)
    for k, lt in enumerate(route.traffic_lights):
        ax.axvline(lt.position_m, color="orange", ls="--", lw=0.8,
                   label="traffic light" if k == 0 else None)
    ax.set_xlabel("position along the route [m]")
    ax.set_ylabel("speed [mph]")
    ax.set_title(f"Speed along the route, {driver} in the seat (first episode)")
    ax.legend(fontsize=8, ncol=4, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> pd.DataFrame:
    command = command_line(argv)
    args = parse_args(argv)
    names = [a.strip() for a in args.advisors.split(",") if a.strip()]
    unknown = [a for a in names if a not in ADVISOR_NAMES]
    if unknown:
        raise SystemExit(f"unknown advisor(s) {unknown}; valid: {', '.join(ADVISOR_NAMES)} "
                         "(a policy of one's own: --policy [NAME=]PATH)")
    policies = parse_policies(args.policy, names)
    if not names and not policies:
        raise SystemExit("nothing to evaluate: give --advisors or --policy")
    drivers = [seat_of(d, args.seat) for d in args.drivers.split(",") if d.strip()]
    if not drivers:
        raise SystemExit("--drivers: no driver given")
    for label, path in policies.items():  # a damaged zip fails now, not after the others ran
        try:
            make_advisor(label, drivers[0], policy=path)
        except (FileNotFoundError, ValueError) as err:
            raise SystemExit(f"--policy {label}={path}: {err}") from None
    record = next((d for d in drivers if driver_id(d) == 18), drivers[0])
    tasks = pair_tasks(names, policies, drivers, args, record)
    results = run_tasks(tasks, executor=args.executor, address=args.address,
                        threads=args.task_threads, progress=args.progress, desc="pairs")
    done = [(t, r) for t, r in zip(tasks, results, strict=True) if r.ok]
    if not done:
        raise SystemExit(failure_summary(results))
    per_ep = pd.concat([r.value[0] for _, r in done], ignore_index=True)
    traces = {t.kwargs["advisor"]: r.value[1] for t, r in done if r.value[1] is not None}
    if "policy" in per_ep:
        per_ep["policy"] = per_ep["policy"].map(shown_path)
    table = add_gap_closed(summarise(per_ep), per_ep)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    per_ep.to_csv(out / "episodes.csv", index=False)
    table[[c for c in TABLE_COLUMNS if c in table]].to_csv(out / "results.csv", index=False)
    write_markdown(table, out / "results.md", args, dp_reference_cost(), command,
                   package_version())
    plot_j(table, out / "J_by_driver.png")
    plot_speed(traces, record, out / f"speed_driver{driver_id(record) or ''}.png")
    print((out / "results.md").read_text())
    failed = failure_summary(results)
    if failed:
        raise SystemExit(f"{failed}; the tables in {out} hold the other pairs")
    return table


if __name__ == "__main__":
    main()
