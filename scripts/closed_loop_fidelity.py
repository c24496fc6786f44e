"""Closed-loop counterfactual fidelity of the Koopman surrogates: koopman:<id> against human:<id>.

Both seats of every study driver under the same constant-offset advisors and episode seeds
(:mod:`agents.common.fidelity`), on seeds that no fit or model choice used; then the
surrogates alone over the whole action range (the runaway check); then both seats under
advice that alternates every few seconds (:func:`agents.common.fidelity.compare_fast_advice`)
and their answer to a held step of the advice (:mod:`agents.common.step_response`), both
reported beside the acceptance, not in it. Writes
``OUT/fidelity.csv`` (every pair of rollouts), ``OUT/runaway.csv``, ``OUT/fast_advice.csv``,
``OUT/step_response.csv``, ``OUT/fidelity.md``
(acceptance, per driver, per driver and offset), ``OUT/fidelity.json`` (the acceptance
figures and each driver's fidelity score), ``OUT/effect_surrogate_vs_person.png``,
``OUT/step_response.png`` and ``OUT/speed_driver18.png``. The committed ``results/fidelity/`` is::

    python scripts/closed_loop_fidelity.py

(all 18 drivers, offsets -0.6, -0.3, +0.3, +0.6 and 0, seeds 2000-2003; runaway check at
offsets -1, -0.5, 0, +0.5, +1 on seed 2000; the alternating advice and the step on seeds
2000-2003; under a minute on 2 cores, plus the fits of the surrogates on the first use).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.common import MPS_PER_MPH  # noqa: E402
from agents.common.fidelity import (  # noqa: E402
    ACCEPTANCE,
    FAST_ADVICE,
    MIN_EFFECT,
    RUNAWAY_MARGIN_MPS,
    acceptance,
    compare_fast_advice,
    compare_seats,
    fast_advice_summary,
    per_driver_offset,
    runaway_check,
)
from agents.common.step_response import (  # noqa: E402
    READ_AT_NAMES,
    READ_AT_S,
    STEP_AMPLITUDE,
    STEP_HOLD,
    compare_step_response,
    for_table,
    step_summary,
)


@dataclasses.dataclass(frozen=True)
class FidelitySettings:
    """What :func:`main` runs."""

    drivers: str = "1-18"
    """Study drivers: a range ``a-b`` or a comma list."""
    offsets: str = "-0.6,-0.3,0.3,0.6"
    """Actions of the constant-offset advisors (x ``offset_range_mps``); 0, the DP advisor, is
    always added as the reference."""
    seeds: str = "2000,2001,2002,2003"
    """Episode seeds (signal phases), comma-separated: none of them is used by the study,
    its identification protocol or any fit."""
    runaway_offsets: str = "-1,-0.5,0,0.5,1"
    """Offsets of the surrogates-only runaway check."""
    runaway_seeds: str = "2000"
    """Seeds of the runaway check."""
    fast_advice: bool = True
    """Also drive both seats under advice alternating every 1 and 3 decision periods
    (:data:`agents.common.fidelity.FAST_ADVICE`), on the same seeds: ``OUT/fast_advice.csv``
    and a section of ``OUT/fidelity.md`` (not part of the acceptance)."""
    step_response: bool = True
    """Also measure both seats' answer to a held step of the advice
    (:mod:`agents.common.step_response`), on the same seeds: ``OUT/step_response.csv``, a
    section of ``OUT/fidelity.md`` and ``OUT/step_response.png`` (not part of the
    acceptance)."""
    models: str = ""
    """Optional: a folder of candidate surrogates, ``driver<id>.npz`` for every driver
    (:meth:`koopenv.drivers.koopman.KoopmanDriverModel.save`), measured instead of the
    seats ``koopman:<id>``: how a new fit or model choice is held against the people before
    it becomes the seats'."""
    out: str = "results/fidelity"
    """Output folder."""


def surrogate_specs(folder: str, ids: list[int]):
    """Driver id -> the surrogate's ``driver=``: the seats, or the models in ``folder``
    (:func:`koopenv.envs.models.load_candidate`).

    :raises SystemExit: when the folder lacks a driver's file or was fitted for another study
    """
    if not folder:
        return lambda i: f"koopman:{i}"
    from koopenv.envs import models

    try:
        fitted = {i: models.load_candidate(folder, i) for i in ids}
    except (FileNotFoundError, ValueError) as exc:
        raise SystemExit(f"--models: {exc}") from None
    return lambda i: fitted[i]


def _seat_words() -> str:
    from koopenv.envs.models import candidate_seats_note

    note = candidate_seats_note()
    return f"`koopman:<id>` ({note})" if note else "`koopman:<id>`"


def parse_ids(text: str) -> list[int]:
    """``"1-18"`` or ``"17,18"`` -> driver ids."""
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-"))
            return list(range(lo, hi + 1))
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--drivers: expected a range like 1-18 or a list like 17,18, got "
                         f"{text!r}") from None


def parse_floats(text: str, name: str) -> list[float]:
    """A comma list of numbers, or a clear exit."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--{name}: expected comma-separated numbers, got {text!r}") from None


def parse_args(argv=None) -> FidelitySettings:
    from agents.common import parse_settings

    return parse_settings(FidelitySettings, argv, __doc__.splitlines()[0])


def _fmt(x) -> str:
    if isinstance(x, bool | np.bool_):
        return "yes" if x else "no"
    return "" if pd.isna(x) else f"{x:.3g}"


def write_markdown(table: pd.DataFrame, runaway: pd.DataFrame, acc: dict, path: Path,
                   st: FidelitySettings, fast: pd.DataFrame | None = None,
                   step: pd.DataFrame | None = None) -> None:
    per = per_driver_offset(table)
    dp = per[per.offset == 0.0]
    mark = {True: "met", False: "**not met**"}
    finished = bool(runaway.all_finished.all()) and acc["all_finished"]
    lines = [
        "# Closed-loop fidelity: Koopman surrogate against the synthetic person",
        "",
        f"`python scripts/closed_loop_fidelity.py --drivers {st.drivers} --offsets {st.offsets} "
        f"--seeds {st.seeds} --runaway-offsets {st.runaway_offsets} --runaway-seeds "
        f"{st.runaway_seeds}" + (f" --models {st.models}" if st.models else "") + "`",
        "",
        "Same advice (constant offset `a` around the DP profile, x `offset_range_mps`; `a = 0` "
        "is the DP advisor) and episode seeds for "
        + (f"the models of `{st.models}`" if st.models else _seat_words())
        + " and `human:<id>`. "
        "`dJ = J(a) - J(0)`: the effect of the advice on each seat, means over the seeds. "
        f"Seeds {st.seeds}: used by no fit and no model choice.",
        "",
        "## Acceptance",
        "",
        "| figure | value | target | |",
        "|---|---|---|---|",
        f"| same sign of dJ (cases with \\|dJ_person\\| >= {MIN_EFFECT:g}) | "
        f"{100 * acc['same_sign']:.0f} % of {acc['n_cases']} | >= "
        f"{100 * ACCEPTANCE.same_sign:.0f} % | {mark[acc['same_sign'] >= ACCEPTANCE.same_sign]} |",
        f"| correlation of dJ_surrogate with dJ_person | {acc['correlation']:.2f} | >= "
        f"{ACCEPTANCE.correlation:g} | {mark[acc['correlation'] >= ACCEPTANCE.correlation]} |",
        f"| DP advice: \\|J_surrogate / J_person - 1\\|, median (max) over drivers | "
        f"{100 * acc['dp_ratio_median']:.1f} % ({100 * acc['dp_ratio_max']:.1f} %) | <= "
        f"{100 * ACCEPTANCE.dp_ratio:.0f} % | "
        f"{mark[acc['dp_ratio_median'] <= ACCEPTANCE.dp_ratio]} |",
        f"| runaway check (offsets {st.runaway_offsets}): largest speed above the limit | "
        f"{runaway.max_over_limit_mps.max() / MPS_PER_MPH:.1f} mph | <= "
        f"{RUNAWAY_MARGIN_MPS / MPS_PER_MPH:.0f} mph | "
        f"{mark[bool(runaway.ok.all())]} |",
        f"| the same, above the cap (the limit, lowered at turns) | "
        f"{runaway.max_over_cap_mps.max() / MPS_PER_MPH:.1f} mph | <= "
        f"{RUNAWAY_MARGIN_MPS / MPS_PER_MPH:.0f} mph | "
        f"{mark[bool((runaway.max_over_cap_mps <= RUNAWAY_MARGIN_MPS).all())]} |",
        f"| every surrogate trip finished | {_fmt(finished)} | yes | {mark[finished]} |",
        "",
        f"DP advice: speed RMSE along the route median {dp.speed_rmse_mph.median():.2f} mph "
        f"(range {dp.speed_rmse_mph.min():.2f}-{dp.speed_rmse_mph.max():.2f}).",
        "",
        "## Fidelity score per driver",
        "",
        "| driver | same sign | correlation | DP ratio | mean \\|dJ error\\| "
        "| runaway: max over the limit [mph] | max over the cap [mph] |",
        "|---|---|---|---|---|---|---|",
    ]
    run = runaway.set_index("driver")
    for i, sc in acc["per_driver"].items():
        lines.append(f"| {i} | {_fmt(sc['same_sign'])} | {_fmt(sc['correlation'])} | "
                     f"{100 * sc['dp_ratio']:+.1f} % | {sc['mean_abs_effect_error']:.1f} | "
                     f"{run.max_over_limit_mps.loc[i] / MPS_PER_MPH:.1f} | "
                     f"{run.max_over_cap_mps.loc[i] / MPS_PER_MPH:.1f} |")
    lines += effect_split_lines(effect_split(table))
    if fast is not None:
        lines += fast_advice_lines(fast, acc["fast_advice"])
    if step is not None:
        lines += step_response_lines(step)
    cols = ["driver", "offset", "J_person", "J_surrogate", "dJ_person", "dJ_surrogate",
            "same_sign", "speed_rmse_mph", "trip_time_s_person", "trip_time_s_surrogate",
            "red_light_person", "red_light_surrogate"]
    lines += ["", "## Per driver and offset (means over seeds)", "",
              "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in per[cols].iterrows():
        cells = [f"{int(r.driver)}", f"{r.offset:+.2f}"] + [_fmt(x) for x in r.iloc[2:]]
        lines.append("| " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def effect_split(table: pd.DataFrame) -> pd.DataFrame:
    """Per offset, what the advice's effect is made of on each seat: the change of trip time
    [s] and of equivalent fuel [g] against the DP advice (same driver and seed), means over
    drivers and seeds; ``fuel_ratio`` the surrogates' mean fuel change over the people's,
    ``fuel_corr`` the correlation over drivers of their per-driver means."""
    cols = {"trip_time_s": "time", "eq_fuel_g": "fuel"}
    base = table[table.offset == 0.0].set_index(["driver", "seed"])
    rows = []
    for off in sorted(x for x in table.offset.unique() if x != 0.0):
        cur = table[table.offset == off].set_index(["driver", "seed"])
        row = {"offset": off}
        per_driver = {}
        for col, short in cols.items():
            for seat in ("person", "surrogate"):
                d = (cur[f"{col}_{seat}"] - base[f"{col}_{seat}"]).groupby(level="driver").mean()
                per_driver[(short, seat)] = d
                row[f"d_{short}_{seat}"] = float(d.mean())
        row["fuel_ratio"] = (row["d_fuel_surrogate"] / row["d_fuel_person"]
                             if row["d_fuel_person"] != 0 else float("nan"))
        fp, fs = per_driver[("fuel", "person")], per_driver[("fuel", "surrogate")]
        row["fuel_corr"] = float(np.corrcoef(fp, fs)[0, 1]) if len(fp) > 2 else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def effect_split_lines(split: pd.DataFrame) -> list[str]:
    """The section of ``fidelity.md`` on the time and fuel that make up ``dJ``."""
    lines = ["", "## Time and fuel behind the effect (not in the acceptance)", "",
             "J prices trip time and equivalent fuel; an advisor trained on a surrogate trades "
             "one for the other at the surrogate's rate. Changes against the DP advice, means "
             "over drivers and seeds; `fuel ratio` the surrogates' fuel change over the "
             "people's (1: right), `fuel corr.` across drivers.", "",
             "| offset | d time person [s] | d time surrogate [s] | d fuel person [g] "
             "| d fuel surrogate [g] | fuel ratio | fuel corr. |", "|---|---|---|---|---|---|---|"]
    for _, r in split.iterrows():
        lines.append(f"| {r.offset:+.2f} | {r.d_time_person:+.1f} | {r.d_time_surrogate:+.1f} "
                     f"| {r.d_fuel_person:+.2f} | {r.d_fuel_surrogate:+.2f} | "
                     f"{r.fuel_ratio:.2f} | {r.fuel_corr:.2f} |")
    return lines


def fast_advice_lines(fast: pd.DataFrame, summary: dict) -> list[str]:
    """The section of ``fidelity.md`` on alternating advice."""
    per = fast.groupby(["driver", "advisor"], as_index=False).mean(numeric_only=True)
    holds = " and ".join(f"+-{a:g} every {h} period{'s' * (h > 1)}" for a, h in FAST_ADVICE)
    lines = ["", "## Fast-changing advice (not in the acceptance)", "",
             f"The offset alternates ({holds}; x `offset_range_mps`), as an advisor that "
             "changes its advice every decision period shows it. Same seeds, `dJ` against "
             "the DP advice of the same seat and seed. "
             f"Same sign in {100 * summary['same_sign']:.0f} % of {summary['n_cases']} cases "
             f"with \\|dJ_person\\| >= {MIN_EFFECT:g}; correlation "
             f"{summary['correlation']:.2f}; mean dJ {summary['mean_dJ_surrogate']:+.1f} on "
             f"the surrogates, {summary['mean_dJ_person']:+.1f} on the people.", "",
             "| driver | advice | dJ person | dJ surrogate | eq. fuel person [g] "
             "| eq. fuel surrogate [g] |", "|---|---|---|---|---|---|"]
    for _, r in per.iterrows():
        lines.append(f"| {int(r.driver)} | {r.advisor} | {r.dJ_person:+.1f} | "
                     f"{r.dJ_surrogate:+.1f} | {r.eq_fuel_g_person:.1f} | "
                     f"{r.eq_fuel_g_surrogate:.1f} |")
    return lines


def step_response_lines(step: pd.DataFrame) -> list[str]:
    """The section of ``fidelity.md`` on the answer to a held step of the advice."""
    summary = step_summary(step)
    names = READ_AT_NAMES
    med = {seat: [summary[f"{seat}_{at:g}"].median() for at in READ_AT_S]
           for seat in ("person", "surrogate")}
    lines = ["", "## Answer to a held step of the advice (not in the acceptance)", "",
             f"Offset {STEP_AMPLITUDE:+g} (x `offset_range_mps`) shown for {STEP_HOLD} "
             "decision periods from three places on the route, each seed driven with and "
             "without it (`agents.common.step_response`); the change of speed [m/s] it makes, "
             "means over seeds and places. Medians over drivers, person / surrogate: "
             + "; ".join(f"{n} {p:+.2f} / {q:+.2f}"
                         for n, p, q in zip(names, med["person"], med["surrogate"],
                                            strict=True))
             + ". A surrogate that answers late or keeps the speed after the advice returned "
             "lets an advisor buy fuel with time at a rate its person does not give.", "",
             "| driver | " + " | ".join(f"person {n} | surrogate {n}" for n in names) + " |",
             "|---|" + "---|" * (2 * len(names))]
    for _, r in summary.iterrows():
        cells = [f"{r[f'person_{at:g}']:+.2f} | {r[f'surrogate_{at:g}']:+.2f}"
                 for at in READ_AT_S]
        lines.append(f"| {int(r.driver)} | " + " | ".join(cells) + " |")
    return lines


def plot_step_response(step: pd.DataFrame, path: Path) -> None:
    """Speed change after a held step of the advice: every driver thin, the mean thick."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for j, seat in enumerate(("person", "surrogate")):
        sub = step[step.seat == seat]
        for _, part in sub.groupby("driver"):
            ax.plot(part.t_s, part.dv_mps, color=f"C{j}", lw=0.5, alpha=0.35)
        mean = sub.groupby("t_s", as_index=False).dv_mps.mean()
        label = "synthetic person (human:<id>)" if seat == "person" else \
            "Koopman surrogate (koopman:<id>)"
        ax.plot(mean.t_s, mean.dv_mps, color=f"C{j}", lw=2.0, label=f"{label}, mean")
    ax.axvspan(0.0, STEP_HOLD, color="0.9", zorder=0, label="step shown")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("time after the step [s]")
    ax.set_ylabel("speed change [m/s]")
    ax.set_title(f"Answer to a {STEP_AMPLITUDE:+g} offset held {STEP_HOLD} periods, "
                 "paired with the DP advice", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_effects(table: pd.DataFrame, path: Path) -> None:
    """Left: J of surrogate against person per driver and offset; right: the effect of the
    advice, ``J(a) - J(0)``, of the surrogate against the person's."""
    per = per_driver_offset(table)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.8))
    offsets = sorted(per.offset.unique())
    for j, a in enumerate(offsets):
        sub = per[per.offset == a]
        style = dict(marker="v<o>^sD"[j % 7], color=f"C{j}", label=f"offset {a:+.2f}")
        ax.scatter(sub.J_person, sub.J_surrogate, **style)
        if a != 0.0:
            bx.scatter(sub.dJ_person, sub.dJ_surrogate, **style)
    lo = min(per.J_person.min(), per.J_surrogate.min())
    hi = max(per.J_person.max(), per.J_surrogate.max())
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="equal")
    ax.set_xlabel("J, synthetic person (human:<id>)")
    ax.set_ylabel("J, Koopman surrogate (koopman:<id>)")
    ax.set_title("Same advice, same seeds: trip cost", fontsize=10)
    ax.legend(fontsize=8)
    moved = per[per.offset != 0.0]
    lo = min(moved.dJ_person.min(), moved.dJ_surrogate.min())
    hi = max(moved.dJ_person.max(), moved.dJ_surrogate.max())
    bx.plot([lo, hi], [lo, hi], "k--", lw=0.8)
    bx.axhline(0.0, color="0.6", lw=0.8)
    bx.axvline(0.0, color="0.6", lw=0.8)
    bx.set_xlabel("J(a) - J(0), person")
    bx.set_ylabel("J(a) - J(0), surrogate")
    bx.set_title("Effect of the advice: same sign in quadrants I and III", fontsize=10)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_speed(traces: dict, driver: int, seed: int, path: Path) -> None:
    keys = sorted(k for k in traces if k[0] == driver and k[2] == seed)
    fig, axes = plt.subplots(len(keys), 1, figsize=(9, 2.2 * len(keys)), sharex=True,
                             squeeze=False)
    for ax, key in zip(axes[:, 0], keys, strict=True):
        sur, per = traces[key]
        ax.plot(per["s_m"], per["v_mps"] / MPS_PER_MPH, "-", lw=1.0, label=f"human:{driver}")
        ax.plot(sur["s_m"], sur["v_mps"] / MPS_PER_MPH, "--", lw=1.0, label=f"koopman:{driver}")
        ax.plot(per["s_m"][1:], per["v_adv_mps"][1:] / MPS_PER_MPH, color="0.6", lw=0.8,
                label="advice shown to the person")
        ax.set_ylabel("speed [mph]")
        ax.set_title(f"offset {key[1]:+.2f}, seed {seed}", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("position [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    from koopenv.progress import progress_bar

    st = parse_args(argv)
    ids = parse_ids(st.drivers)
    offsets = parse_floats(st.offsets, "offsets")
    seeds = [int(x) for x in parse_floats(st.seeds, "seeds")]
    if any(not -1.0 <= a <= 1.0 for a in offsets):
        raise SystemExit(f"--offsets must lie in [-1, 1], got {offsets}")
    surrogate = surrogate_specs(st.models, ids)
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"held-out episode seeds: {seeds}; offsets {offsets} and 0; drivers {st.drivers}"
          + (f"; surrogates from {st.models}" if st.models else ""))
    with progress_bar(total=len(ids) + 1, desc="seats (people, then surrogates)") as bar:
        table, traces = compare_seats(ids, offsets, seeds, surrogate=surrogate,
                                      progress=bar.update)
    runaway = runaway_check(ids, parse_floats(st.runaway_offsets, "runaway-offsets"),
                            [int(x) for x in parse_floats(st.runaway_seeds, "runaway-seeds")],
                            surrogate=surrogate)
    acc = acceptance(table)
    fast = None
    if st.fast_advice:
        fast = compare_fast_advice(ids, seeds, table, surrogate=surrogate)
        fast.to_csv(out / "fast_advice.csv", index=False)
        acc["fast_advice"] = fast_advice_summary(fast)
    step = None
    if st.step_response:
        step = compare_step_response(ids, seeds, surrogate=surrogate)
        for_table(step).to_csv(out / "step_response.csv", index=False)
        plot_step_response(step, out / "step_response.png")
    table.to_csv(out / "fidelity.csv", index=False)
    runaway.to_csv(out / "runaway.csv", index=False)
    acc["runaway_ok"] = bool(runaway.ok.all())
    acc["passed"] = acc["passed"] and acc["runaway_ok"]
    acc["seeds"] = seeds
    acc["effect_split"] = effect_split(table).to_dict(orient="records")
    (out / "fidelity.json").write_text(json.dumps(acc, indent=2) + "\n")
    write_markdown(table, runaway, acc, out / "fidelity.md", st, fast, step)
    plot_effects(table, out / "effect_surrogate_vs_person.png")
    record = 18 if 18 in ids else ids[0]
    plot_speed(traces, record, seeds[0], out / f"speed_driver{record}.png")
    text = (out / "fidelity.md").read_text()
    print(text[: text.index("## Per driver and offset")])
    return acc


if __name__ == "__main__":
    main()
