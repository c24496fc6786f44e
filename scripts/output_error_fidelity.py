"""Seated surrogates with the operator fitted by output error, against the shipped seats.

The shipped seats (``koopman:<id>``) take their operator from one-step least squares, which
the people's own closed loop biases towards a weak answer to the advice
(:mod:`koopenv.data.output_error`). This script refits every chosen person's operator by the
output error of seat-like runs (same data, same advice map, look-ahead 0) and puts both
surrogates through the closed-loop fidelity measure of ``scripts/closed_loop_fidelity.py``
(:mod:`agents.common.fidelity`): constant offsets on held-out seeds, and advice that
alternates every 1 and 3 decision periods. It also tabulates each surrogate's force 1 s after
a 2 m/s step of the advice it takes, beside what the person's pedal controller asks for.

Writes ``OUT/output_error.md``, ``OUT/output_error_drivers.csv`` (one row per driver),
``OUT/output_error_fidelity.csv`` and ``OUT/output_error_fast.csv`` (every paired rollout,
column ``fit``) and ``OUT/output_error.png``. The committed ``results/fidelity/output_error/``
is::

    .venv/bin/python scripts/output_error_fidelity.py

(all 18 drivers; about one minute of fitting per driver on one core, then about 5 minutes of
rollouts on 2 cores).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop_fidelity import parse_floats, parse_ids  # noqa: E402

from agents.common.fidelity import (  # noqa: E402
    ACCEPTANCE,
    MIN_EFFECT,
    acceptance,
    compare_fast_advice,
    compare_seats,
    fast_advice_summary,
)
from koopenv.data.output_error import OutputErrorSettings, fit_output_error  # noqa: E402
from koopenv.envs import models  # noqa: E402

STEP_MPS = 2.0
"""Step of the taken advice whose force response is tabulated [m/s] (the size of the
alternating advice's change, 0.4 x 5 m/s)."""


@dataclasses.dataclass(frozen=True)
class OutputErrorFidelitySettings:
    """What :func:`main` runs."""

    drivers: str = "1-18"
    """Study drivers: a range ``a-b`` or a comma list."""
    offsets: str = "-0.6,-0.3,0.3,0.6"
    """Actions of the constant-offset advisors (the acceptance's)."""
    seeds: str = "2000,2001,2002,2003"
    """Episode seeds, none used by the study or any fit."""
    horizon_s: float = OutputErrorSettings.horizon_s
    """Length of the output-error runs [s]
    (:class:`koopenv.data.output_error.OutputErrorSettings`)."""
    out: str = "results/fidelity/output_error"
    """Output folder."""


def parse_args(argv=None) -> OutputErrorFidelitySettings:
    from agents.common import parse_settings

    return parse_settings(OutputErrorFidelitySettings, argv, __doc__.splitlines()[0])


def force_step_n(model, k_steps: int) -> float:
    """The model's force change after ``k_steps`` samples of a held :data:`STEP_MPS` step of its
    input, from the same lifted state [N] (the period plan's gain)."""
    _, gains = model.period_plan(k_steps)
    return float(gains[-1] * model.force_scale / model.speed_scale * STEP_MPS)


def person_force_step_n(driver_id: int) -> float:
    """What person ``driver_id``'s pedal controller asks for on a :data:`STEP_MPS` step of the
    advice they take: tracking gain x effective mass x step [N] (reached within their pedal
    lag, after their reaction time; :mod:`koopenv.drivers.human`)."""
    from koopenv.vehicle import PACIFICA_HYBRID

    hp = models.human_params(driver_id)
    return float(hp.tracking_gain_per_s * PACIFICA_HYBRID.m_eff_kg * STEP_MPS)


def fit_all(ids: list[int], settings: OutputErrorSettings) -> tuple[dict, list[dict]]:
    from koopenv.progress import progress_bar

    route = models.resolve_route(None)
    study = models.study(route, 0)
    fitted, rows = {}, []
    for i in progress_bar(ids, desc="output-error fits", unit="driver"):
        seat = models.koopman_driver(i)
        oe = fit_output_error(seat, *models.seat_pieces(study, [i], route=route),
                              settings=settings)
        fitted[i] = oe
        k = int(round(1.0 / seat.dt))
        rows.append({"driver": i, "fit_time_s": oe.fit_time_s_,
                     "loss_least_squares": oe.output_error_loss_start_,
                     "loss_output_error": oe.output_error_loss_,
                     "preview_s_seat": seat.preview_s_, "preview_s_output_error": oe.preview_s_,
                     "force_step_seat_n": force_step_n(seat, k),
                     "force_step_output_error_n": force_step_n(oe, k),
                     "force_step_person_n": person_force_step_n(i)})
    return fitted, rows


def both_fidelities(ids, offsets, seeds, fitted):
    seats = {"least squares (shipped seats)": lambda i: f"koopman:{i}",
             "output error": lambda i: fitted[i]}
    fid, fast, summary = [], [], {}
    for name, surrogate in seats.items():
        tab, _ = compare_seats(ids, offsets, seeds, surrogate=surrogate)
        fa = compare_fast_advice(ids, seeds, tab, surrogate=surrogate)
        summary[name] = (acceptance(tab), fast_advice_summary(fa), fa)
        fid.append(tab.assign(fit=name))
        fast.append(fa.assign(fit=name))
    return pd.concat(fid, ignore_index=True), pd.concat(fast, ignore_index=True), summary


def _f(x, fmt=".3g") -> str:
    return "" if pd.isna(x) else format(x, fmt)


def write_report(s, ids, seeds, drivers: pd.DataFrame, summary: dict, out: Path) -> None:
    lines = [
        "# Seated surrogates fitted by output error",
        "",
        "`.venv/bin/python scripts/output_error_fidelity.py"
        + ("" if s.drivers == "1-18" else f" --drivers {s.drivers}") + "`: for study drivers "
        f"{s.drivers}, the shipped seat `koopman:<id>` (operator by one-step least squares) "
        "against the same data, advice map and degree with the operator fitted by the output "
        f"error of {s.horizon_s:g} s seat-like runs (`koopenv.data.output_error`, look-ahead "
        f"0). Episode seeds {', '.join(map(str, seeds))} (no fit used them).",
        "",
        "## Constant offsets (the acceptance of `scripts/closed_loop_fidelity.py`)",
        "",
        f"Targets: same sign >= {ACCEPTANCE.same_sign:.0%} of the cases with the person's "
        f"|dJ| >= {MIN_EFFECT:g}, correlation >= {ACCEPTANCE.correlation:g}, DP cost ratio "
        f"median <= {ACCEPTANCE.dp_ratio:.0%}.",
        "",
        "| operator fit | same sign | cases | correlation | DP ratio, median | DP ratio, max "
        "| fastest above the limit [m/s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, (acc, _, _) in summary.items():
        lines.append(f"| {name} | {acc['same_sign']:.0%} | {acc['n_cases']} | "
                     f"{acc['correlation']:.2f} | {acc['dp_ratio_median']:.1%} | "
                     f"{acc['dp_ratio_max']:.1%} | {acc['max_over_limit_mps']:.1f} |")
    lines += [
        "",
        "## Advice alternating every 1 and 3 decision periods (+-0.4 x 5 m/s)",
        "",
        "`J - J(DP advice)`, means over seeds and drivers; same sign over the cases with the "
        f"person's |dJ| >= {MIN_EFFECT:g}.",
        "",
        "| operator fit | same sign | cases | correlation | surrogate, every period | person, "
        "every period | surrogate, every 3 periods | person, every 3 periods |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, (_, fs, fa) in summary.items():
        by = fa.groupby("advisor")[["dJ_surrogate", "dJ_person"]].mean()
        lines.append(f"| {name} | {fs['same_sign']:.0%} | {fs['n_cases']} | "
                     f"{fs['correlation']:.2f} | {by.dJ_surrogate.iloc[0]:+.1f} | "
                     f"{by.dJ_person.iloc[0]:+.1f} | {by.dJ_surrogate.iloc[-1]:+.1f} | "
                     f"{by.dJ_person.iloc[-1]:+.1f} |")
    lines += [
        "",
        "## Per driver",
        "",
        f"Force change 1 s after a {STEP_MPS:g} m/s step of the advice the model takes "
        "(the period plan's gain), beside the person's pedal controller (tracking gain x "
        "effective mass x step, reached within the pedal lag after the reaction time). "
        "Correlation and DP ratio as above, per driver; `fast` = mean `dJ` under the "
        "alternating advice (both schedules).",
        "",
        "| driver | force step, LS [N] | force step, OE [N] | person [N] | correlation LS | "
        "correlation OE | DP ratio LS | DP ratio OE | fast LS | fast OE | fast person | "
        "fit [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in drivers.itertuples():
        lines.append(
            f"| {r.driver} | {r.force_step_seat_n:.0f} | {r.force_step_output_error_n:.0f} | "
            f"{r.force_step_person_n:.0f} | {_f(r.correlation_ls, '.2f')} | "
            f"{_f(r.correlation_oe, '.2f')} | {r.dp_ratio_ls:.1%} | {r.dp_ratio_oe:.1%} | "
            f"{r.fast_dJ_ls:+.1f} | {r.fast_dJ_oe:+.1f} | {r.fast_dJ_person:+.1f} | "
            f"{r.fit_time_s:.0f} |")
    lines += ["", "![force steps and effects](output_error.png)", ""]
    (out / "output_error.md").write_text("\n".join(lines))


def plot(drivers: pd.DataFrame, summary: dict, path: Path) -> None:
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    x = np.arange(len(drivers))
    for k, (col, label) in enumerate((("force_step_seat_n", "least squares (seats)"),
                                      ("force_step_output_error_n", "output error"),
                                      ("force_step_person_n", "person's pedal controller"))):
        ax[0].bar(x + (k - 1) * 0.27, drivers[col] / 1000.0, 0.27, label=label)
    ax[0].set_xticks(x, drivers.driver)
    ax[0].set_xlabel("study driver")
    ax[0].set_ylabel(f"force 1 s after a {STEP_MPS:g} m/s step [kN]")
    ax[0].legend(fontsize=8)
    for k, (name, (_, _, fa)) in enumerate(summary.items()):
        per = fa.groupby(["driver", "advisor"]).mean(numeric_only=True)
        ax[1].scatter(per.dJ_person, per.dJ_surrogate, color=f"C{k}", label=name, s=18)
    lim = ax[1].get_xlim()
    ax[1].plot(lim, lim, "k--", lw=0.8)
    ax[1].axhline(0, color="0.6", lw=0.8)
    ax[1].set_xlabel("J - J(DP), person")
    ax[1].set_ylabel("J - J(DP), surrogate")
    ax[1].set_title("advice alternating every 1 and 3 periods")
    ax[1].legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> pd.DataFrame:
    s = parse_args(argv)
    ids = parse_ids(s.drivers)
    offsets = parse_floats(s.offsets, "offsets")
    seeds = [int(x) for x in parse_floats(s.seeds, "seeds")]
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    fitted, rows = fit_all(ids, OutputErrorSettings(horizon_s=s.horizon_s))
    fid, fast, summary = both_fidelities(ids, offsets, seeds, fitted)
    drivers = pd.DataFrame(rows)
    for tag, name in (("ls", "least squares (shipped seats)"), ("oe", "output error")):
        acc, _, fa = summary[name]
        per = acc["per_driver"]
        drivers[f"correlation_{tag}"] = [per[i]["correlation"] for i in ids]
        drivers[f"dp_ratio_{tag}"] = [per[i]["dp_ratio"] for i in ids]
        mean_fast = fa.groupby("driver")[["dJ_surrogate", "dJ_person"]].mean()
        drivers[f"fast_dJ_{tag}"] = mean_fast.dJ_surrogate.loc[ids].to_numpy()
    # the people are the same under both fits
    drivers["fast_dJ_person"] = mean_fast.dJ_person.loc[ids].to_numpy()
    drivers.to_csv(out / "output_error_drivers.csv", index=False)
    fid.to_csv(out / "output_error_fidelity.csv", index=False)
    fast.to_csv(out / "output_error_fast.csv", index=False)
    write_report(s, ids, seeds, drivers, summary, out)
    plot(drivers, summary, out / "output_error.png")
    print((out / "output_error.md").read_text())
    return drivers


if __name__ == "__main__":
    main()
