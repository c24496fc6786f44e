"""Generate the synthetic human-subject study, its overview figure and its summary table.

    .venv/bin/python scripts/generate_study.py [--out out/study] [--seed 0] [--drivers 18]

Writes the study (one Parquet log per driver plus ``manifest.json``) to ``--out``,
``results/study_overview.png`` (advisory vs each driver's speed along distance),
``results/study_driver18.png`` (driver 18 against time, its inattention episode shaded) and
``results/study_summary.md`` / ``.csv`` (per driver: trip time, compliance RMSE, energy,
acceleration extremes, stops). Prints the study totals and timings.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from koopenv.advisory import solve_eco_driving  # noqa: E402
from koopenv.data import Study, compliance_rmse_mps, generate_study, signal_stop_mask  # noqa: E402
from koopenv.route import Route, mps_to_mph  # noqa: E402
from koopenv.units import MPS_PER_MPH  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "results"
MPH = 1.0 / MPS_PER_MPH


def overview_figure(study: Study, profile, route: Route, path: Path) -> None:
    """Small multiples: advisory, speed limit and each driver's speed along distance."""
    ids = list(study)
    ncol = 3
    nrow = int(np.ceil(len(ids) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(15, 1.9 * nrow + 0.8), sharex=True,
                             sharey=True, squeeze=False)
    s_grid = np.linspace(0.0, route.length_m, 3701)
    summary = study.summary().set_index("driver_id")
    for ax, i in zip(axes.flat, ids, strict=False):
        log = study[i]
        ax.plot(s_grid / 1000, np.asarray(route.speed_limit_at(s_grid)) * MPH, color="0.75",
                lw=0.8, label="limit")
        ax.plot(s_grid / 1000, np.asarray(profile.speed_at(s_grid)) * MPH, color="k", lw=1.0,
                label="advisory (DP)")
        ax.plot(log["s_m"] / 1000, log["v_mps"] * MPH, color="tab:blue", lw=0.9,
                label="driver")
        for x in route.stop_positions_m:
            ax.axvline(x / 1000, color="tab:red", lw=0.5, ls=":")
        for x in route.light_positions_m:
            ax.axvline(x / 1000, color="tab:green", lw=0.5, ls="--")
        p = study.params.get(i)
        style = f", {p.style}" if p is not None else ""
        row = summary.loc[i]
        ax.set_title(f"driver {i}{style}: {row.trip_time_s:.0f} s, RMSE {row.rmse_mph:.1f} mph",
                     fontsize=9)
    for ax in axes.flat[len(ids):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("speed [mph]")
    for ax in axes[-1]:
        ax.set_xlabel("distance [km]")
    axes.flat[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("Synthetic study: advisory vs each driver's speed along distance "
                 "(red dotted: stop signs, green dashed: traffic lights)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def driver18_figure(study: Study, path: Path) -> None:
    """Driver 18 against time: speed vs advisory and tractive force, episode shaded."""
    log = study[18]
    p = study.params.get(18)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
    ax1.plot(log["t_s"], log["v_ref_mps"] * MPH, color="k", lw=1.0, label="advisory")
    ax1.plot(log["t_s"], log["v_mps"] * MPH, color="tab:blue", lw=0.9, label="driver 18")
    ax2.plot(log["t_s"], log["f_tr_n"] / 1000, color="tab:purple", lw=0.8)
    if p is not None:
        for t0, d in zip(p.inattention_start_s, p.inattention_duration_s, strict=True):
            for ax in (ax1, ax2):
                ax.axvspan(t0, t0 + d, color="tab:orange", alpha=0.2)
    ax1.set_ylabel("speed [mph]")
    ax1.legend(loc="upper left", fontsize=8)
    ax2.set_ylabel("F_tr [kN]")
    ax2.set_xlabel("time [s]")
    ax1.set_title("Driver 18: inattention episode shaded (cf. the paper's 515-630 s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def episode_rmse(study: Study) -> tuple[float, float]:
    """Driver 18's compliance RMSE [mph] inside and outside its inattention episode."""
    log = study[18]
    following = ~signal_stop_mask(log, study.route)
    inside = study.params[18].inattentive_at(log["t_s"].to_numpy())
    return (mps_to_mph(compliance_rmse_mps(log, inside & following)),
            mps_to_mph(compliance_rmse_mps(log, ~inside & following)))


def write_summary(study: Study, timings: dict[str, float], md_path: Path,
                  csv_path: Path) -> pd.DataFrame:
    """Per-driver table as CSV and Markdown, with the study totals."""
    table = study.summary()
    styles = {i: p.style for i, p in study.params.items()}
    table.insert(1, "style", table["driver_id"].map(styles))
    table.to_csv(csv_path, index=False, float_format="%.4f")
    shown = table.rename(columns={
        "trip_time_s": "trip time [s]", "rmse_mph": "RMSE [mph]",
        "rmse_all_mph": "RMSE all [mph]", "fuel_g": "fuel [g]", "battery_kwh": "battery [kWh]",
        "max_accel_mps2": "max a [m/s2]", "min_accel_mps2": "min a [m/s2]",
        "ice_on_share": "ICE on [-]"})
    header = "| " + " | ".join(shown.columns) + " |"
    rule = "|" + "|".join("---" for _ in shown.columns) + "|"
    rows = ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in shown.itertuples(False)]
    rmse = table["rmse_mph"]
    inside, outside = episode_rmse(study)
    lines = [
        "# Synthetic study summary", "",
        f"{len(study)} drivers, seed {study.meta['seed']}, route "
        f"'{study.meta['route_name']}', {study.meta['sample_rate_hz']:g} Hz, SoC0 "
        f"{study.meta['soc0']:.2f}.", "",
        f"- total duration: {study.total_duration_s:.0f} s = "
        f"{study.total_duration_s / 3600:.2f} h (paper: ~3.4 h)",
        f"- trip time: {table.trip_time_s.min():.0f} - {table.trip_time_s.max():.0f} s",
        f"- compliance RMSE (outside traffic-light stops): min {rmse.min():.2f}, median "
        f"{rmse.median():.2f}, max {rmse.max():.2f} mph",
        f"- driver 18 RMSE inside its inattention episode {inside:.2f} mph, outside "
        f"{outside:.2f} mph",
        f"- generation {timings['generate_s']:.1f} s (DP advisory: {timings['dp_s']:.2f} s, "
        "cached separately)", "",
        "RMSE: speed against the advisory, excluding the stretches within 150 m of a traffic "
        "light at which the driver stopped (the advisory knows no signal phases); 'RMSE all' "
        "counts every sample. Battery: SoC drop times 16 kWh.", "",
        header, rule, *rows, ""]
    md_path.write_text("\n".join(lines), encoding="utf-8")
    return table


def _fmt(value) -> str:
    if isinstance(value, float | np.floating):
        return f"{value:.2f}"
    return str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=RESULTS.parent / "out" / "study",
                        help="study folder to write (default out/study, not versioned)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--drivers", type=int, default=18)
    args = parser.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    route = Route.default()
    t0 = time.perf_counter()
    profile = solve_eco_driving(route, progress=True)
    t1 = time.perf_counter()
    study = generate_study(args.drivers, args.seed, route, profile=profile, progress=True)
    t2 = time.perf_counter()
    study.save(args.out)
    timings = {"dp_s": t1 - t0, "generate_s": t2 - t1}
    overview_figure(study, profile, route, RESULTS / "study_overview.png")
    if 18 in study:
        driver18_figure(study, RESULTS / "study_driver18.png")
    table = write_summary(study, timings, RESULTS / "study_summary.md",
                          RESULTS / "study_summary.csv")
    print(f"study: {study}")
    print(f"written to {args.out}")
    print(f"total duration {study.total_duration_s:.0f} s = {study.total_duration_s / 3600:.2f} h; "
          f"trip time {table.trip_time_s.min():.0f}-{table.trip_time_s.max():.0f} s")
    print(f"compliance RMSE [mph]: min {table.rmse_mph.min():.2f}, median "
          f"{table.rmse_mph.median():.2f}, max {table.rmse_mph.max():.2f}")
    if 18 in study:
        inside, outside = episode_rmse(study)
        print(f"driver 18 RMSE inside episode {inside:.2f} mph, outside {outside:.2f} mph")
    print(f"DP advisory {timings['dp_s']:.2f} s (cache: {profile.meta.get('solve_time_s')} s "
          f"solve), study generation {timings['generate_s']:.2f} s")


if __name__ == "__main__":
    main()
