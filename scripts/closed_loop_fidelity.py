"""Closed-loop fidelity of the Koopman surrogates: koopman:<id> against human:<id>.

Both seats of every study driver under the same constant-offset advisors and seeds
(:mod:`agents.common.fidelity`); writes ``OUT/fidelity.csv`` (every pair of rollouts),
``OUT/fidelity.md`` (per driver and offset, and a summary), ``OUT/J_koopman_vs_human.png``
and ``OUT/speed_driver18.png``. The committed ``results/fidelity/`` is::

    python scripts/closed_loop_fidelity.py

(all 18 drivers, offsets -0.5, 0, +0.5, seed 1000; about 5 minutes, the synthetic people
being stepped sample by sample).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.common import MPS_PER_MPH  # noqa: E402
from agents.common.fidelity import compare_seats  # noqa: E402


@dataclasses.dataclass(frozen=True)
class FidelitySettings:
    """What :func:`main` runs."""

    drivers: str = "1-18"
    """Study drivers: a range ``a-b`` or a comma list."""
    offsets: str = "-0.5,0,0.5"
    """Actions of the constant-offset advisors (x ``offset_range_mps``); 0 is the DP advisor."""
    seeds: str = "1000"
    """Episode seeds (signal phases), comma-separated."""
    out: str = "results/fidelity"
    """Output folder."""


def parse_ids(text: str) -> list[int]:
    """``"1-18"`` or ``"17,18"`` -> driver ids."""
    if "-" in text:
        lo, hi = (int(x) for x in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(x) for x in text.split(",") if x.strip()]


def parse_args(argv=None) -> FidelitySettings:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(FidelitySettings):
        p.add_argument("--" + f.name, default=f.default)
    return FidelitySettings(**vars(p.parse_args(argv)))


def summary_table(table: pd.DataFrame) -> pd.DataFrame:
    """Means over seeds, one row per driver and offset."""
    cols = ["J_koopman", "J_human", "J_diff", "dJ_koopman", "dJ_human", "same_sign",
            "speed_rmse_mph", "trip_time_koopman_s", "trip_time_human_s"]
    return table.groupby(["driver", "offset"], as_index=False)[cols].mean()


def _corr(moved: pd.DataFrame) -> float:
    if len(moved) < 3:
        return float("nan")
    return float(np.corrcoef(moved.dJ_koopman, moved.dJ_human)[0, 1])


def write_markdown(table: pd.DataFrame, path: Path, st: FidelitySettings) -> None:
    per = summary_table(table)
    dp = per[per.offset == 0.0]
    moved = table[table.offset != 0.0]
    lines = [
        "# Closed-loop fidelity: Koopman surrogate against the synthetic person",
        "",
        f"`python scripts/closed_loop_fidelity.py --drivers {st.drivers} --offsets "
        f"{st.offsets} --seeds {st.seeds}`",
        "",
        "Same advice (constant offset `a` around the DP profile, `a = 0` is the DP advisor) "
        "and seeds for `koopman:<id>` and `human:<id>`. `speed_rmse_mph`: RMS difference of "
        "the two speed traces along the route (5 m grid). `dJ = J(a) - J(0)`: the effect of "
        "the advice on each seat; `same_sign`: whether the surrogate's effect has the "
        "person's sign.",
        "",
        "## Summary",
        "",
        f"* DP advice: speed RMSE along the route median {dp.speed_rmse_mph.median():.2f} mph "
        f"(range {dp.speed_rmse_mph.min():.2f}-{dp.speed_rmse_mph.max():.2f}); "
        f"|J_koopman - J_human| median {dp.J_diff.abs().median():.1f} "
        f"(max {dp.J_diff.abs().max():.1f}) on J of {dp.J_human.median():.0f}.",
        f"* Effect of the advice (offsets != 0): the surrogate's dJ has the person's sign in "
        f"{100 * moved.same_sign.mean():.0f} % of {len(moved)} cases; "
        f"correlation of dJ_koopman with dJ_human {_corr(moved):.2f}.",
        "",
        "## Per driver and offset (means over seeds)",
        "",
        "| " + " | ".join(per.columns) + " |",
        "|" + "---|" * len(per.columns),
    ]
    for _, r in per.iterrows():
        cells = [f"{int(r.driver)}", f"{r.offset:+.2f}"] + [
            "" if pd.isna(x) else f"{x:.3g}" for x in r.iloc[2:]]
        lines.append("| " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def plot_j(table: pd.DataFrame, path: Path) -> None:
    """Left: J of surrogate against person per driver and offset; right: the effect of the
    advice, ``J(a) - J(0)``, of the surrogate against the person's."""
    per = summary_table(table)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.8))
    offsets = sorted(per.offset.unique())
    for j, a in enumerate(offsets):
        sub = per[per.offset == a]
        style = dict(marker="v o ^ s D".split()[j % 5], color=f"C{j}", label=f"offset {a:+.2f}")
        ax.scatter(sub.J_human, sub.J_koopman, **style)
        if a != 0.0:
            bx.scatter(sub.dJ_human, sub.dJ_koopman, **style)
    lo = min(per.J_human.min(), per.J_koopman.min())
    hi = max(per.J_human.max(), per.J_koopman.max())
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="equal")
    ax.set_xlabel("J, synthetic person (human:<id>)")
    ax.set_ylabel("J, Koopman surrogate (koopman:<id>)")
    ax.set_title("Same advice, same seeds: trip cost", fontsize=10)
    ax.legend(fontsize=8)
    bx.axhline(0.0, color="0.6", lw=0.8)
    bx.axvline(0.0, color="0.6", lw=0.8)
    bx.set_xlabel("J(a) - J(0), person")
    bx.set_ylabel("J(a) - J(0), surrogate")
    bx.set_title("Effect of the advice: same sign in quadrants I and III", fontsize=10)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_speed(traces: dict, driver: int, path: Path) -> None:
    offsets = sorted({a for _, a in traces})
    fig, axes = plt.subplots(len(offsets), 1, figsize=(9, 2.4 * len(offsets)), sharex=True,
                             squeeze=False)
    for ax, a in zip(axes[:, 0], offsets, strict=True):
        for seat, style in (("human", "-"), ("koopman", "--")):
            tr = traces[(seat, a)]
            ax.plot(tr["s_m"], tr["v_mps"] / MPS_PER_MPH, style, lw=1.0, label=f"{seat}:{driver}")
        ax.plot(tr["s_m"], tr["v_adv_mps"] / MPS_PER_MPH, color="0.6", lw=0.8,
                label="advisory (koopman run)")
        ax.set_ylabel("speed [mph]")
        ax.set_title(f"offset {a:+.2f}", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("position [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> pd.DataFrame:
    from tqdm.auto import tqdm

    st = parse_args(argv)
    ids = parse_ids(st.drivers)
    offsets = sorted({0.0, *(float(x) for x in st.offsets.split(","))})
    seeds = [int(x) for x in st.seeds.split(",")]
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    record = 18 if 18 in ids else ids[0]
    with tqdm(total=len(ids) * len(offsets) * len(seeds), desc="seat pairs") as bar:
        table, traces = compare_seats(ids, offsets, seeds, record_driver=record,
                                      progress=bar.update)
    table.to_csv(out / "fidelity.csv", index=False)
    write_markdown(table, out / "fidelity.md", st)
    plot_j(table, out / "J_koopman_vs_human.png")
    plot_speed(traces, record, out / f"speed_driver{record}.png")
    print((out / "fidelity.md").read_text())
    return table


if __name__ == "__main__":
    main()
