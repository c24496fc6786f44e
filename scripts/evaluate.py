"""Evaluate advisors x drivers x seeds on SpeedAdvisory-v0; write the results table and figures.

Usage::

    python scripts/evaluate.py --advisors dp,speed_limit,mpc,ppo --drivers 17,18 \\
        --episodes 3 --out results/agents
    python scripts/evaluate.py --advisors dp,mpc,ppo --drivers 18 --seat human --out DIR

Writes ``DIR/results.csv`` (one row per advisor x driver, means over episodes, plus advisor
``perfect`` per driver: the vehicle tracking the DP profile exactly, see
:mod:`agents.common`), ``DIR/episodes.csv`` (every rollout), ``DIR/results.md`` and the
figures ``DIR/J_by_driver.png`` and ``DIR/speed_driver18.png``.
``--seat human`` (or drivers written ``human:18``) puts the synthetic person in the seat: the
transfer test of policies trained against the Koopman surrogate.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.common import (  # noqa: E402
    MPS_PER_MPH,
    dp_reference_cost,
    evaluate,
    summarise,
)
from agents.common.advisors import ADVISOR_NAMES, make_advisor  # noqa: E402
from koopenv.envs.seat_specs import parse_seat  # noqa: E402
from koopenv.route import Route  # noqa: E402

TABLE_COLUMNS = ("advisor", "driver", "episodes", "J", "gap_closed", "penalties", "fuel_g",
                 "battery_kwh", "eq_fuel_g", "mpge", "trip_time_s", "compliance_rmse_mph",
                 "violations", "red_light", "stop_sign", "speeding_m", "finished")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--advisors", default="dp,speed_limit,mpc,ppo",
                   help=f"comma list of {', '.join(ADVISOR_NAMES)}")
    p.add_argument("--drivers", default="17,18",
                   help="comma list of study ids (in the --seat kind) or seat specifications: "
                        "human:18, idm, a model .npz, package.module:Class")
    p.add_argument("--seat", choices=("koopman", "human"), default="koopman",
                   help="seat for bare ids: the Koopman surrogate or the synthetic human")
    p.add_argument("--episodes", type=int, default=3, help="episodes (seeds) per pair")
    p.add_argument("--seed", type=int, default=1000, help="first episode seed")
    p.add_argument("--out", default="results/agents", help="output folder")
    p.add_argument("--policy", default=None, help="override the ppo policy zip")
    p.add_argument("--population-policy", default=None, help="override the population zip")
    p.add_argument("--no-perfect", action="store_true", help="skip the perfect follower")
    return p.parse_args(argv)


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


def add_gap_closed(table: pd.DataFrame) -> pd.DataFrame:
    """``gap_closed = (J_dp - J) / (J_dp - J_perfect)`` per driver (NaN without both)."""
    out = table.copy()
    out["gap_closed"] = np.nan
    for _, grp in out.groupby("driver"):
        jd = grp.loc[grp.advisor == "dp", "J"]
        jp = grp.loc[grp.advisor == "perfect", "J"]
        if len(jd) and len(jp) and abs(jd.iloc[0] - jp.iloc[0]) > 1e-9:
            out.loc[grp.index, "gap_closed"] = (jd.iloc[0] - grp.J) / (jd.iloc[0] - jp.iloc[0])
    return out


def write_markdown(table: pd.DataFrame, path: Path, args, dp_ref: dict) -> None:
    cols = [c for c in TABLE_COLUMNS if c in table]
    fmt = table[cols].copy()
    for c in cols[2:]:
        fmt[c] = fmt[c].map(lambda x: f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}")
    lines = ["# Advisors on SpeedAdvisory-v0", "",
             f"`python scripts/evaluate.py --advisors {args.advisors} --drivers {args.drivers}"
             f" --seat {args.seat} --episodes {args.episodes} --seed {args.seed}`", "",
             "Means over episodes (seeds " f"{args.seed}..{args.seed + args.episodes - 1}; the "
             "same seeds, hence the same signal phases, for every advisor).", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in fmt.itertuples(False)]
    lines += ["", "* `J`: the env's DP cost of the trip, sum of `gamma m_eqf / mdot_norm + "
              "(1 - gamma) T` over the periods [cost units = s]; `penalties`: red light, stop "
              "sign and speeding terms (return = -(J + penalties)).",
              "* `perfect`: the vehicle tracking the DP profile exactly in the same env and "
              "seeds (it still stops at red lights); `gap_closed = (J_dp - J) / (J_dp - "
              "J_perfect)`.",
              f"* The DP's own price of its profile (no signal waits, 2 m steps): J = "
              f"{dp_ref['J']:.1f}, trip time {dp_ref['trip_time_s']:.0f} s, battery "
              f"{dp_ref['battery_kwh']:.3f} kWh; `J_perfect - J_DP` is the cost of the red "
              "lights of those seeds.",
              "* `compliance_rmse_mph`: RMS of speed at the end of each period minus the "
              "advisory shown during it (stops at red lights count).",
              "* `ppo`: the seated study driver's personalised policy where one is shipped "
              "(`agents/policies/ppo_driver<id>.zip`: drivers 17, 18), else the population policy "
              "(trained on drivers 1..16); `ppo_pop`: always the population policy. `mpc`: "
              "the driver-aware MPC advisor with the online Koopman-RLS model; `mpc_offline`: "
              "with the offline population model.",
              "* `speeding_m`: integral of (v - limit - 0.5 m/s)+ dt [m]; `violations` = "
              "red_light + stop_sign.",
              "* Three episodes are few: one trip's red-light luck moves J by tens. The "
              "transfer from surrogate to person is measured on 20 held-out seeds in "
              "`results/transfer/transfer.md` (`scripts/transfer.py`)."]
    path.write_text("\n".join(lines) + "\n")


def plot_j(table: pd.DataFrame, path: Path) -> None:
    drivers = list(dict.fromkeys(table.driver))
    advisors = list(dict.fromkeys(table.advisor))
    width = 0.8 / len(advisors)
    fig, ax = plt.subplots(figsize=(1.5 + 1.6 * len(drivers) * len(advisors) / 3, 4))
    x = np.arange(len(drivers))
    for k, adv in enumerate(advisors):
        vals = [table[(table.driver == d) & (table.advisor == adv)].J.mean() for d in drivers]
        ax.bar(x + (k - (len(advisors) - 1) / 2) * width, vals, width, label=adv)
    ax.set_xticks(x, drivers)
    ax.set_ylabel("J [cost units = s]")
    lo = np.nanmin(table.J)
    ax.set_ylim(0.9 * lo, None)
    ax.set_title("Trip cost J per driver and advisor (mean over episodes)")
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
    args = parse_args(argv)
    names = [a.strip() for a in args.advisors.split(",") if a.strip()]
    unknown = [a for a in names if a not in ADVISOR_NAMES]
    if unknown:
        raise SystemExit(f"unknown advisor(s) {unknown}; valid: {', '.join(ADVISOR_NAMES)}")
    drivers = [seat_of(d, args.seat) for d in args.drivers.split(",") if d.strip()]
    record = next((d for d in drivers if driver_id(d) == 18), drivers[0])
    factories = {n: (lambda spec, n=n: make_advisor(n, spec, policy=args.policy,
                                                     population_policy=args.population_policy))
                 for n in names}
    per_ep, traces = evaluate(factories, drivers, args.episodes, seed=args.seed,
                              perfect=not args.no_perfect, record_driver=record)
    table = add_gap_closed(summarise(per_ep))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    per_ep.to_csv(out / "episodes.csv", index=False)
    table[[c for c in TABLE_COLUMNS if c in table]].to_csv(out / "results.csv", index=False)
    write_markdown(table, out / "results.md", args, dp_reference_cost())
    plot_j(table, out / "J_by_driver.png")
    plot_speed(traces, record, out / f"speed_driver{driver_id(record) or ''}.png")
    print((out / "results.md").read_text())
    return table


if __name__ == "__main__":
    main()
