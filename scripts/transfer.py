"""Transfer of the shipped advisors from the surrogates to the people they stand for.

    python scripts/transfer.py

For the personalised policies (drivers 17 and 18: ``agents/policies/ppo_driver<id>.zip``,
trained against ``koopman:<id>``) and the population policy, J of the DP advice and of the
policy on the surrogate (``koopman:<id>``) and on the person (``human:<id>``), on episode
seeds that no fit, choice or training used; every (seat, advisor) is one vector env over
the seeds (:func:`agents.common.fidelity.rollout_rows`). The population policy is tried on
all 18 people and on their surrogates, and its change of J is split into trip time and
equivalent fuel on each: where a person's J rises, whether the surrogate got the time or the
fuel wrong. It is also tried on fresh cohorts of people drawn as the study's were and never
fitted or trained on (``--new-people``). Writes ``OUT/transfer.md``, ``OUT/transfer.csv``
(every episode), ``OUT/transfer.png`` and ``OUT/population.png`` (the split, per driver).
The committed ``results/transfer/`` is this command with its defaults (about a minute on 2
cores).

Acceptance (issue "surrogates that answer changed advice"): for drivers 17 and 18 the
personalised policy lowers the person's J below the DP advice's by at least half of what it
gains on the surrogate, with no more violations; the population policy raises no person's J.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@dataclasses.dataclass(frozen=True)
class TransferSettings:
    """What :func:`main` runs."""

    drivers: str = "17,18"
    """Study drivers with a personalised policy, comma-separated."""
    seed: int = 3000
    """First episode seed (seeds ``seed .. seed + episodes - 1``)."""
    episodes: int = 20
    """Episodes per seat and advisor [-] (red-light luck moves one trip's J by tens)."""
    population_episodes: int = 10
    """Episodes per person for the population policy over all 18 people [-]."""
    new_people: str = "1,2"
    """Seeds of fresh cohorts of 18 people each, drawn from the distribution the study's
    people were drawn from (:func:`koopenv.drivers.human.sample_population`) and never fitted
    or trained on, comma-separated (empty: none). The population policy against the DP advice
    on them, the same episode seeds: does it help people beyond the ones whose surrogates it
    was trained on?"""
    hold_periods: int = 1
    """Decision periods the action of a policy trained *unheld* is held (1: as trained); 8
    holds its offsets as long as the identification protocol's shortest hold
    (:class:`agents.common.advisors.HeldAdvisor`). A policy trained with a hold
    (``agents.training.TrainSettings.hold_periods``) is always held as it was trained."""
    policy_dir: str = ""
    """Optional: a folder laid out as ``agents/policies`` (``ppo_population.zip``,
    ``ppo_driver<id>.zip``) whose policies are tried instead of the shipped ones: with
    ``$KOOPENV_SEATS`` (:data:`koopenv.envs.models.SEATS_DIR_VAR`), how advisors trained on
    candidate seats are held against the people."""
    out: str = "results/transfer"
    """Output folder."""


def parse_args(argv=None) -> TransferSettings:
    from agents.common import parse_settings

    return parse_settings(TransferSettings, argv, __doc__.splitlines()[0])


def _rows(seat_driver, seeds, policy, **labels) -> pd.DataFrame:
    from agents.common.fidelity import rollout_rows

    tab, _ = rollout_rows(seat_driver, None, seeds, advisor=policy)
    return tab.drop(columns="action").assign(**labels)


def main(argv=None) -> pd.DataFrame:
    from agents.baselines import DPAdvisor
    from agents.common.advisors import HeldAdvisor
    from agents.training import SHIPPED_POLICIES, PolicyAdvisor
    from koopenv.envs import models
    from koopenv.progress import progress_bar

    st = parse_args(argv)
    if st.hold_periods < 1:
        raise SystemExit(f"--hold-periods must be >= 1, got {st.hold_periods}")
    parse_cohorts(st.new_people)  # a bad --new-people fails before the long runs

    holds: dict[str, int] = {}
    paths = {kind: Path(st.policy_dir) / path.name if st.policy_dir else path
             for kind, path in SHIPPED_POLICIES.items()}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise SystemExit(f"--policy-dir {st.policy_dir}: no {', '.join(missing)}")

    def policy(kind: str):
        adv = PolicyAdvisor(paths[kind])
        # a policy trained held keeps its own hold; one trained unheld gets --hold-periods
        holds[kind] = adv.hold_periods if adv.hold_periods > 1 else st.hold_periods
        return adv if holds[kind] == adv.hold_periods else HeldAdvisor(adv, holds[kind])

    ids = [int(x) for x in st.drivers.split(",") if x.strip()]
    seeds = list(range(st.seed, st.seed + st.episodes))
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"held-out episode seeds {seeds[0]}-{seeds[-1]}")
    parts = []
    jobs = [(i, seat) for i in ids for seat in ("surrogate", "person")]
    for i, seat in progress_bar(jobs, desc="personalised (seat x driver)"):
        spec = f"koopman:{i}" if seat == "surrogate" else f"human:{i}"
        advisors = {"dp": DPAdvisor(),
                    "personalised": policy(f"personalised_{i}"),
                    "population": policy("population")}
        for name, adv in advisors.items():
            parts.append(_rows(spec, seeds, adv, driver=i, seat=seat, advisor=name))
    pop_seeds = list(range(st.seed, st.seed + st.population_episodes))
    crowd = _crowd({i: models.human_params(i) for i in models.study_driver_ids()}, pop_seeds)
    for name, adv in progress_bar((("dp", DPAdvisor()), ("population", policy("population"))),
                                  desc="population (advisor)"):
        parts.append(crowd(adv, name, study="population"))
        for i in models.study_driver_ids():
            parts.append(_rows(f"koopman:{i}", pop_seeds, adv, driver=i, seat="surrogate",
                               advisor=name).assign(study="population"))
    parts += _new_people_rows(st, pop_seeds, policy("population"))
    table = pd.concat(parts, ignore_index=True)
    table["study"] = table["study"].fillna("personalised")
    table.to_csv(out / "transfer.csv", index=False)
    write_markdown(table, out / "transfer.md", st, holds)
    plot(table, out / "transfer.png")
    plot_population(table, out / "population.png")
    print((out / "transfer.md").read_text())
    return table


NEW_PEOPLE = "new people {}"
"""``study`` label of the rows of a fresh cohort (its :func:`sample_population` seed)."""


def parse_cohorts(text: str) -> list[int]:
    """The cohort seeds of ``--new-people`` (``"1,2"``; empty: none)."""
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--new-people {text!r}: comma-separated integer seeds") from None
    if 0 in seeds:
        raise SystemExit("--new-people: seed 0 draws the study's own people; give other seeds")
    return seeds


def _crowd(people: dict[int, Any], seeds: list[int]):
    """Every person of ``people`` (driver id -> :class:`koopenv.drivers.human.HumanParams`) on
    every seed, in one vector env of people: ``run(advisor, name, **labels)`` gives their
    rows (``seat`` person, ``advisor`` name, ``driver`` the id)."""
    from koopenv.drivers.human import HumanDriver

    rows = [(i, s) for i in people for s in seeds]
    driver = HumanDriver([people[i] for i, _ in rows])

    def run(adv, name: str, **labels) -> pd.DataFrame:
        tab = _rows(driver, [s for _, s in rows], adv, seat="person", advisor=name)
        return tab.assign(driver=[i for i, _ in rows], **labels)

    return run


def _new_people_rows(st: TransferSettings, seeds: list[int], policy) -> list[pd.DataFrame]:
    """The DP advice and the population policy on each fresh cohort of ``--new-people``."""
    from agents.baselines import DPAdvisor
    from koopenv.drivers.human import sample_population
    from koopenv.envs import models
    from koopenv.progress import progress_bar

    n = len(models.study_driver_ids())
    parts = []
    for c in progress_bar(parse_cohorts(st.new_people), desc="new people (cohort)"):
        crowd = _crowd(dict(enumerate(sample_population(n, c), start=1)), seeds)
        for name, adv in (("dp", DPAdvisor()), ("population", policy)):
            parts.append(crowd(adv, name, study=NEW_PEOPLE.format(c)))
    return parts


def person_changes(crowd: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
    """Per person of ``crowd`` (rows of the ``dp`` and ``population`` advisors on the same
    seeds): the mean change of J, population policy less DP advice, and its paired standard
    error (the two advisors ran the same seeds, so the change is judged pair by pair)."""
    paired = crowd.pivot_table(index=["driver", "seed"], columns="advisor", values="J")
    diff = (paired["population"] - paired["dp"]).groupby(level="driver")
    return diff.mean(), diff.std(ddof=1) / np.sqrt(diff.count())


def change_summary(change: pd.Series, se: pd.Series) -> str:
    """``mean +x, raised for n of N people (largest +y, driver i); more than two paired
    standard errors above zero for m``."""
    return (f"mean {change.mean():+.1f}, raised for {int((change > 0).sum())} of {len(change)} "
            f"people (largest {change.max():+.1f}, driver {int(change.idxmax())}); more than two "
            f"paired standard errors above zero for {int((change > 2.0 * se).sum())}")


def _new_people_lines(table: pd.DataFrame, st: TransferSettings) -> list[str]:
    cohorts = parse_cohorts(st.new_people)
    if not cohorts:
        return []
    size = table[table.study == NEW_PEOPLE.format(cohorts[0])].driver.nunique()
    lines = ["", "## Population policy on people it was never fitted to", "",
             f"Fresh cohorts of {size} people, drawn as the study's were "
             f"(`koopenv.drivers.human.sample_population({size}, seed)`); nobody fitted a "
             "surrogate of them or trained on them. Same episode seeds as above. "
             "J(population policy) - J(DP advice) per person:", "",
             "| cohort seed | summary |", "|---|---|"]
    for c in cohorts:
        change, se = person_changes(table[table.study == NEW_PEOPLE.format(c)])
        lines.append(f"| {c} | {change_summary(change, se)} |")
    return lines


def _gains(table: pd.DataFrame) -> pd.DataFrame:
    sub = table[table.study == "personalised"]
    means = sub.groupby(["driver", "seat", "advisor"])[["J", "trip_time_s", "eq_fuel_g",
                                                        "red_light", "stop_sign"]].mean()
    return means.reset_index()


def _seats_line() -> list[str]:
    """A line naming candidate seats where ``$KOOPENV_SEATS`` put them in place."""
    from koopenv.envs.models import candidate_seats_note

    note = candidate_seats_note()
    return [f"Surrogates: {note}.", ""] if note else []


def write_markdown(table: pd.DataFrame, path: Path, st: TransferSettings,
                   holds: dict[str, int]) -> None:
    m = _gains(table)
    lines = ["# Transfer: advisors trained on surrogates, tried on the people", "",
             f"`python scripts/transfer.py --drivers {st.drivers} --seed {st.seed} --episodes "
             f"{st.episodes} --population-episodes {st.population_episodes}"
             + (f" --new-people {st.new_people}"
                if st.new_people != TransferSettings.new_people else "")
             + (f" --hold-periods {st.hold_periods}" if st.hold_periods != 1 else "")
             + (f" --policy-dir {st.policy_dir}" if st.policy_dir else "") + "`",
             "", *_seats_line(),
             f"Seeds {st.seed}-{st.seed + st.episodes - 1}: used by no fit, model choice or "
             "training. J in the env's cost units (lower is better); means over the seeds."
             + " Decision periods each policy's action is held: "
             + ", ".join(f"{k} {v}" for k, v in holds.items()) + ".",
             "", "## Personalised policies", "",
             "| driver | seat | advisor | J | trip time [s] | eq. fuel [g] | red lights | "
             "stop signs |", "|---|---|---|---|---|---|---|---|"]
    for _, r in m.iterrows():
        lines.append(f"| {r.driver} | {r.seat} | {r.advisor} | {r.J:.1f} | {r.trip_time_s:.0f} "
                     f"| {r.eq_fuel_g:.1f} | {r.red_light:.2f} | {r.stop_sign:.2f} |")
    lines += ["", "| driver | advisor | gain on the surrogate | gain on the person | share "
              "transferred | violations (person, vs DP) | target met |",
              "|---|---|---|---|---|---|---|"]
    for i in sorted(m.driver.unique()):
        for adv in ("personalised", "population"):
            def val(seat, name, col="J", i=i):
                row = m[(m.driver == i) & (m.seat == seat) & (m.advisor == name)]
                return float(row[col].iloc[0])
            g_s = val("surrogate", "dp") - val("surrogate", adv)
            g_p = val("person", "dp") - val("person", adv)
            viol = (val("person", adv, "red_light") + val("person", adv, "stop_sign"),
                    val("person", "dp", "red_light") + val("person", "dp", "stop_sign"))
            if adv == "personalised":  # the target: half of the surrogate's gain, or more
                share = g_p / g_s if g_s > 0 else float("nan")
                ok = g_s > 0 and g_p >= 0.5 * g_s and viol[0] <= viol[1]
            else:  # the population policy's target: no person's J raised
                share = float("nan")
                ok = g_p >= 0.0 and viol[0] <= viol[1]
            lines.append(f"| {i} | {adv} | {g_s:+.1f} | {g_p:+.1f} | "
                         f"{'' if np.isnan(share) else f'{100 * share:.0f} %'} | "
                         f"{viol[0]:.2f} vs {viol[1]:.2f} | {'yes' if ok else '**no**'} |")
    crowd = table[(table.study == "population") & (table.seat == "person")]
    change, se = person_changes(crowd)
    clear = change > 2.0 * se
    lines += ["", "## Population policy on all 18 people", "",
              f"J(population policy) - J(DP advice) per person, {st.population_episodes} "
              f"seeds each: {change_summary(change, se)}.", "",
              "| driver | " + " | ".join(str(i) for i in change.index) + " |",
              "|---|" + "---|" * len(change),
              "| change of J | " + " | ".join(f"{x:+.1f}" for x in change) + " |",
              "| paired SE | " + " | ".join(f"{x:.1f}" for x in se) + " |"]
    lines += _population_split(table, clear)
    lines += _new_people_lines(table, st)
    path.write_text("\n".join(lines) + "\n")


SPLIT_COLUMNS = ("J", "trip_time_s", "eq_fuel_g")
"""What the population policy's change is split into (:func:`population_changes`)."""


def population_changes(table: pd.DataFrame) -> pd.DataFrame:
    """Per driver and seat (person, surrogate): the population policy's mean change against
    the DP advice of :data:`SPLIT_COLUMNS`, on the same seeds."""
    crowd = table[table.study == "population"]
    means = crowd.groupby(["driver", "seat", "advisor"])[list(SPLIT_COLUMNS)].mean()
    change = means.xs("population", level="advisor") - means.xs("dp", level="advisor")
    return change.unstack("seat")


def _population_split(table: pd.DataFrame, clear: pd.Series) -> list[str]:
    """The population policy's change of J, trip time and fuel on each person and on their
    surrogate; a summary over the people it raises clearly."""
    ch = population_changes(table)
    lines = ["", "### The change on the person and on the surrogate", "",
             "The same seeds on `human:<id>` and `koopman:<id>`: the change of J against the DP "
             "advice and what makes it up, trip time [s] and equivalent fuel [g] (J prices "
             "both, `gamma` = 0.5).", "",
             "| driver | dJ person | dJ surrogate | d time person | d time surrogate "
             "| d fuel person | d fuel surrogate |", "|---|---|---|---|---|---|---|"]
    for i, r in ch.iterrows():
        lines.append(f"| {i} | {r[('J', 'person')]:+.1f} | {r[('J', 'surrogate')]:+.1f} | "
                     f"{r[('trip_time_s', 'person')]:+.0f} | "
                     f"{r[('trip_time_s', 'surrogate')]:+.0f} | "
                     f"{r[('eq_fuel_g', 'person')]:+.1f} | {r[('eq_fuel_g', 'surrogate')]:+.1f} |")
    raised = [i for i in ch.index if bool(clear.get(i, False))]
    if raised:
        sub = ch.loc[raised]
        lines += ["", f"Over the {len(raised)} people it raises by more than two paired "
                  f"standard errors (drivers {', '.join(str(i) for i in raised)}): J "
                  f"{sub[('J', 'person')].mean():+.1f} on the person against "
                  f"{sub[('J', 'surrogate')].mean():+.1f} on the surrogate; trip time "
                  f"{sub[('trip_time_s', 'person')].mean():+.0f} s against "
                  f"{sub[('trip_time_s', 'surrogate')].mean():+.0f} s; equivalent fuel "
                  f"{sub[('eq_fuel_g', 'person')].mean():+.1f} g against "
                  f"{sub[('eq_fuel_g', 'surrogate')].mean():+.1f} g."]
    return lines


def plot(table: pd.DataFrame, path: Path) -> None:
    """Per driver: the J gain against DP advice on the surrogate and on the person."""
    m = _gains(table)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    labels, surr, pers = [], [], []
    for i in sorted(m.driver.unique()):
        for adv in ("personalised", "population"):
            j = m[m.driver == i].set_index(["seat", "advisor"]).J
            labels.append(f"{adv}\ndriver {i}")
            surr.append(j[("surrogate", "dp")] - j[("surrogate", adv)])
            pers.append(j[("person", "dp")] - j[("person", adv)])
    x = np.arange(len(labels))
    ax.bar(x - 0.2, surr, 0.4, label="on the surrogate (koopman:<id>)")
    ax.bar(x + 0.2, pers, 0.4, label="on the person (human:<id>)")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("J(DP advice) - J(advisor)  [higher is better]")
    ax.set_title("What an advisor gains on its surrogate and on the person", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_population(table: pd.DataFrame, path: Path) -> None:
    """Per driver, person beside surrogate: the population policy's change of J, trip time
    and equivalent fuel against the DP advice."""
    ch = population_changes(table)
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.5), sharex=True)
    x = np.arange(len(ch.index))
    titles = {"J": "change of J", "trip_time_s": "change of trip time [s]",
              "eq_fuel_g": "change of equivalent fuel [g]"}
    for ax, col in zip(axes, SPLIT_COLUMNS, strict=True):
        ax.bar(x - 0.2, ch[(col, "person")], 0.4, label="person (human:<id>)")
        ax.bar(x + 0.2, ch[(col, "surrogate")], 0.4, label="surrogate (koopman:<id>)")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_ylabel(titles[col], fontsize=8)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Population policy against the DP advice, per study driver", fontsize=10)
    axes[-1].set_xticks(x, [str(i) for i in ch.index], fontsize=8)
    axes[-1].set_xlabel("study driver")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
