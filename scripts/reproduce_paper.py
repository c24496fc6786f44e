"""Reproduce the paper's results on the synthetic study: Figs. 4-7 and Tables I-III analogs.

Ozkan et al., "Modeling Driver Behavior in Speed Advisory Systems: Koopman-based Approach
with Online Update", section IV, on :func:`koopenv.data.generate_study` instead of the
simulator data:

1. drivers 1-16 cascaded and split 80 / 10 / 10 % (training / validation / test), red-light
   stops cut out (:mod:`koopenv.data.fitting`); two Koopman models fitted: the paper's
   (current advisory as input) and one reading the advisory ahead (look-ahead chosen on the
   validation data); Fig. 4: their fit on training and validation data;
2. Figs. 5-6: drivers 17 and 18 simulated open loop from the start of the route with the
   advisory as input, beside the reference models (IDM, first-order lag);
3. Tables I-II and Fig. 7: offline against online (RLS, lambda = 0.9, 1 s updates) on driver
   18 between 515 s and 630 s, re-initialised from the measurement at every horizon start
   (50, 20, 10, 5 s); Table III: the online update's computation time against retraining the
   offline model with the new measurements appended, for the same updates.

Everything is written under ``--out`` (default ``results/paper``) as Markdown, CSV and PNG.

Usage::

    .venv/bin/python scripts/reproduce_paper.py [--seed 0] [--out results/paper]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from koopenv.data import generate_study, signal_stop_mask
from koopenv.data.fitting import CascadeSplit, cascade_split, log_arrays
from koopenv.drivers import (
    FirstOrderLagDriver,
    IDMDriver,
    KoopmanDriverModel,
    KoopmanFitWarning,
    LagParams,
    RLSKoopman,
)
from koopenv.drivers.evaluation import (
    HorizonPrediction,
    koopman_predictor,
    predict_horizons,
    predict_horizons_online,
    simulated_predictor,
    time_retraining,
)
from koopenv.route import Route
from koopenv.units import MPS_PER_MPH

MPH = MPS_PER_MPH
"""m/s per mph."""

PAPER_SPEED_RMSE_MPH = {"offline": (12.57, 11.58, 10.78, 7.22), "online": (10.45, 7.98, 5.93, 3.69)}
"""The paper's Table I (driver 18, 515-630 s, horizons 50/20/10/5 s) [mph]."""
PAPER_FORCE_RMSE_KN = {"offline": (1.58, 2.10, 2.61, 3.16), "online": (1.46, 1.54, 1.67, 1.83)}
"""The paper's Table II [kN]."""
PAPER_TIME_S = {"retraining": (4.48, 4.71, 4.37, 4.33), "online": (0.04, 0.04, 0.03, 0.04)}
"""The paper's Table III [s]."""


@dataclass(frozen=True)
class Settings:
    """What the reproduction runs; the defaults are the paper's."""

    seed: int = 0
    """Seed of the synthetic study."""
    out: Path = Path("results/paper")
    """Folder for tables and figures."""
    train_drivers: tuple[int, ...] = tuple(range(1, 17))
    """Drivers cascaded for training / validation / test (the paper: 1-16)."""
    test_drivers: tuple[int, ...] = (17, 18)
    """Held-out drivers simulated over the whole route (the paper: 17 and 18)."""
    split: tuple[float, float, float] = (0.8, 0.1, 0.1)
    """Training / validation / test shares of the cascade."""
    degree: int = 3
    """Polynomial degree of the observables (the paper: third order)."""
    online_driver: int = 18
    """Driver of the online-update study (the paper: 18)."""
    segment_s: tuple[float, float] = (515.0, 630.0)
    """Segment of the online-update study [s] (the paper: 515-630 s of driver 18)."""
    horizons_s: tuple[float, ...] = (50.0, 20.0, 10.0, 5.0)
    """Prediction horizons [s] (the paper's)."""
    forgetting: float = 0.9
    """RLS forgetting factor lambda (the paper's)."""
    update_every_s: float = 1.0
    """RLS operator refresh period [s] (the paper's)."""
    rls_p_max: float = 1.0 / 0.9
    """Bound on the RLS covariance: the paper's ``P0 = lambda^-1 I`` itself, so that P never
    exceeds its prior (see :data:`koopenv.drivers.rls.DEFAULT_P_MAX`; the ablation table
    shows the library default beside it)."""
    rls_stability: str = "clip"
    """RLS adoption guard for unstable candidates ("clip" or "reject")."""
    fig4_window_s: float = 120.0
    """Length of the training and validation excerpts in Fig. 4 [s]."""
    fig4_horizon_s: float = 20.0
    """Re-initialisation horizon of the Fig. 4 predictions [s]."""
    dt_s: float = 0.025
    """Sample time [s] (40 Hz)."""
    models: dict = field(default_factory=lambda: {"Koopman (paper)": 0.0,
                                                  "Koopman (look-ahead)": "auto"})
    """Koopman models compared: name -> input look-ahead [s] or "auto"."""


def write_table(rows: list[dict], stem: Path, title: str, note: str = "") -> None:
    """``rows`` as ``stem.csv`` and a Markdown table ``stem.md``."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)

    def fmt(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = [f"# {title}", "", note, "", "| " + " | ".join(keys) + " |",
             "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------- 1. fits
def fit_models(split: CascadeSplit, s: Settings) -> dict[str, KoopmanDriverModel]:
    """The Koopman models of ``s.models`` on the training data (look-ahead on validation)."""
    models = {}
    for name, preview in s.models.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", KoopmanFitWarning)
            model = KoopmanDriverModel(degree=s.degree, preview_s=preview).fit(
                *split.train, validation=split.validation)
        model.fit_warnings_ = [str(w.message) for w in caught]
        models[name] = model
    return models


def fit_table(models: dict[str, KoopmanDriverModel], split: CascadeSplit, s: Settings) -> list:
    rows = []
    for name, m in models.items():
        # the fit time of the chosen model alone (the look-ahead search fits once per grid value)
        t0 = time.perf_counter()
        KoopmanDriverModel(degree=s.degree, preview_s=m.preview_s_).fit(*split.train)
        fit_s = time.perf_counter() - t0
        row = {"model": name, "look-ahead [s]": m.preview_s_,
               "training samples": m.n_samples_, "fit time [s]": fit_s,
               "spectral radius": f"{m.spectral_radius_:.6f}",
               "condition number": m.condition_number_,
               "rank": f"{m.rank_}/{m.n_regressors_}"}
        for part in ("train", "validation", "test"):
            xs, us = getattr(split, part)
            err = np.sqrt(np.mean(np.concatenate(
                [(m.simulate_horizons(x, u, s.fig4_horizon_s) - x) ** 2 for x, u in zip(xs, us,
                                                                                       strict=True)]),
                axis=0))
            row[f"{part} RMSE v [mph]"] = err[0] / MPH
            row[f"{part} RMSE F [kN]"] = err[1] / 1e3
        row["warnings"] = "; ".join(m.fit_warnings_) or "none"
        rows.append(row)
    return rows


def reference_models(split: CascadeSplit, s: Settings) -> dict:
    """IDM with highway-env's parameters, and a first-order lag with tau fitted on training."""
    lag = FirstOrderLagDriver(LagParams(tau_s=lag_tau_by_open_loop(split, s)), dt=s.dt_s)
    return {"IDM": IDMDriver(dt=s.dt_s), "first-order lag": lag}


def lag_tau_by_open_loop(split: CascadeSplit, s: Settings) -> float:
    """The lag's tau with the smallest open-loop speed RMSE on the training data.

    (Its own one-step least-squares fit, ``FirstOrderLagDriver.fit``, gives ~26 s here: people
    read the advisory ahead, so the one-step relation to the current advisory is weak.) Without
    acceleration limits the lag is the linear filter ``v_{k+1} = d v_k + (1 - d) u_k``.
    """
    from scipy.signal import lfilter

    grid = np.geomspace(0.3, 30.0, 41)
    sse = np.zeros(len(grid))
    for x, u in zip(*split.train, strict=True):
        for i, tau in enumerate(grid):
            d = np.exp(-s.dt_s / tau)
            v, _ = lfilter([0.0, 1.0 - d], [1.0, -d], u, zi=[x[0, 0]])
            sse[i] += np.sum((v - x[:, 0]) ** 2)
    return float(grid[np.argmin(sse)])


# ---------------------------------------------------------------------------- plotting
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig4(models, split: CascadeSplit, s: Settings, path: Path) -> None:
    plt = _plt()
    n = int(s.fig4_window_s / s.dt_s)
    fig, ax = plt.subplots(2, 2, figsize=(12, 6), sharey="row", constrained_layout=True)
    for j, part in enumerate(("train", "validation")):
        xs, us = getattr(split, part)
        i = int(np.argmax([len(x) for x in xs]))
        x, u = xs[i][:n], us[i][:n]
        t = np.arange(len(x)) * s.dt_s
        ax[0, j].plot(t, u / MPH, "k:", lw=1, label="advisory")
        ax[0, j].plot(t, x[:, 0] / MPH, "k", lw=1.5, label="measured")
        ax[1, j].plot(t, x[:, 1] / 1e3, "k", lw=1.5)
        for name, m in models.items():
            p = m.simulate_horizons(x, u, s.fig4_horizon_s)
            ax[0, j].plot(t, p[:, 0] / MPH, lw=1, label=name)
            ax[1, j].plot(t, p[:, 1] / 1e3, lw=1)
        ax[0, j].set_title(f"{part} data (re-initialised every {s.fig4_horizon_s:g} s)")
        ax[1, j].set_xlabel("time [s]")
    ax[0, 0].set_ylabel("speed [mph]")
    ax[1, 0].set_ylabel("tractive force [kN]")
    ax[0, 0].legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_open_loop(driver, x, u, preds: dict, held: np.ndarray, path: Path, dt: float) -> None:
    plt = _plt()
    t = np.arange(len(x)) * dt
    fig, ax = plt.subplots(2, 1, figsize=(12, 6), sharex=True, constrained_layout=True)
    for a in ax:
        for k0, k1 in _runs(held):
            a.axvspan(k0 * dt, k1 * dt, color="0.9", lw=0)
    ax[0].plot(t, u / MPH, "k:", lw=1, label="advisory")
    ax[0].plot(t, x[:, 0] / MPH, "k", lw=1.5, label=f"driver {driver}")
    ax[1].plot(t, x[:, 1] / 1e3, "k", lw=1.5)
    for name, p in preds.items():
        ax[0].plot(t, p[:, 0] / MPH, lw=1, label=name)
        ax[1].plot(t, p[:, 1] / 1e3, lw=1)
    ax[0].set_ylabel("speed [mph]")
    ax[1].set_ylabel("tractive force [kN]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend(fontsize=8, ncol=3)
    ax[0].set_title(f"Driver {driver}, open loop from the start of the route "
                    "(grey: held by a red light)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.r_[False, mask, False]))
    return list(zip(edges[::2], edges[1::2], strict=True))


def plot_fig7(results: dict, s: Settings, path: Path) -> None:
    plt = _plt()
    hs = s.horizons_s
    fig, ax = plt.subplots(len(hs), 2, figsize=(13, 2.4 * len(hs)), sharex=True,
                           constrained_layout=True)
    t0 = s.segment_s[0]
    for i, h in enumerate(hs):
        off, on = results[h]
        t = t0 + np.arange(len(off.measured)) * s.dt_s
        for j, (scale, unit) in enumerate(((MPH, "mph"), (1e3, "kN"))):
            ax[i, j].plot(t, off.measured[:, j] / scale, "k", lw=1.4, label="measured")
            ax[i, j].plot(t, off.predicted[:, j] / scale, lw=1, label="offline")
            ax[i, j].plot(t, on.predicted[:, j] / scale, lw=1, label="online (RLS)")
            ax[i, j].set_ylabel(f"{h:g} s horizon\n[{unit}]")
    ax[0, 0].set_title("speed")
    ax[0, 1].set_title("tractive force")
    ax[0, 0].legend(fontsize=8)
    for j in range(2):
        ax[-1, j].set_xlabel("time [s]")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- 2. open loop
def open_loop(models, refs, study, route, s: Settings) -> list[dict]:
    rows = []
    for d in s.test_drivers:
        df = study[d]
        x, u = log_arrays(df)
        grade = df["grade"].to_numpy()
        held = signal_stop_mask(df, route)
        preds = {name: m.simulate(x[0], u)[:-1] for name, m in models.items()}
        preds |= {name: r.simulate(x[0], u[:-1], grade[:-1]) for name, r in refs.items()}
        for name, p in preds.items():
            e_all = np.sqrt(np.mean((p - x) ** 2, axis=0))
            e_adv = np.sqrt(np.mean((p[~held] - x[~held]) ** 2, axis=0))
            rows.append({"driver": d, "model": name, "RMSE v [mph]": e_all[0] / MPH,
                         "RMSE F [kN]": e_all[1] / 1e3,
                         "RMSE v, no red-light stops [mph]": e_adv[0] / MPH,
                         "RMSE F, no red-light stops [kN]": e_adv[1] / 1e3})
        plot_open_loop(d, x, u, preds, held, s.out / f"fig{5 + s.test_drivers.index(d)}"
                       f"_driver{d}_open_loop.png", s.dt_s)
    return rows


# ---------------------------------------------------------------------------- 3. online
def online_study(models, refs, study, split, s: Settings):
    df = study[s.online_driver]
    x, u = log_arrays(df)
    grade = df["grade"].to_numpy()
    start, stop = (int(round(t / s.dt_s)) for t in s.segment_s)
    stop = min(stop, len(x))
    speed, force, timing, ablation, fig7 = [], [], [], [], {}
    for name, m in models.items():
        offline, online = {}, {}
        for h in s.horizons_s:
            offline[h] = predict_horizons(koopman_predictor(m, u), x, start=start, stop=stop,
                                          horizon_s=h, dt=s.dt_s)
            rls = RLSKoopman(m, forgetting=s.forgetting, update_every_s=s.update_every_s,
                             p_max=s.rls_p_max, stability=s.rls_stability)
            online[h] = predict_horizons_online(rls, x, u, start=start, stop=stop, horizon_s=h)
        if name.endswith("(look-ahead)") or len(models) == 1:
            fig7 = {h: (offline[h], online[h]) for h in s.horizons_s}
        for kind, res in (("offline", offline), ("online", online)):
            speed.append({"model": f"{name}, {kind}"}
                         | {f"{h:g} s": res[h].rmse[0] / MPH for h in s.horizons_s})
            force.append({"model": f"{name}, {kind}"}
                         | {f"{h:g} s": res[h].rmse[1] / 1e3 for h in s.horizons_s})
        everywhere = np.ones(stop - start, dtype=bool)
        away = ~signal_stop_mask(df, study.route)[start:stop]
        for label, keep in (("online gain", everywhere),
                            ("online gain away from the red light", away)):
            for table, j in ((speed, 0), (force, 1)):
                table.append({"model": f"{name}, {label}"}
                             | {f"{h:g} s": f"{_gain(online[h], offline[h], keep)[j]:+.0%}"
                                for h in s.horizons_s})
        retrain_s, n_refits = time_retraining(m, *split.train, x, u, start=start, stop=stop,
                                              update_every_s=s.update_every_s)
        timing.append({"model": f"{name}, offline with retraining"}
                      | {f"{h:g} s": retrain_s for h in s.horizons_s})
        timing.append({"model": f"{name}, online (RLS)"}
                      | {f"{h:g} s": online[h].update_time_s for h in s.horizons_s})
        timing.append({"model": f"{name}, speed-up"}
                      | {f"{h:g} s": f"{retrain_s / online[h].update_time_s:.0f}x"
                         for h in s.horizons_s})
        timing.append({"model": f"{name}, refreshes (operators used that were clipped)"}
                      | {f"{h:g} s": f"{online[h].n_refreshes} ({online[h].n_rejected})"
                         for h in s.horizons_s})
        ablation += rls_ablation(name, m, x, u, start, stop, offline, s)
    for name, r in refs.items():
        res = {h: predict_horizons(simulated_predictor(r, u, grade), x, start=start, stop=stop,
                                   horizon_s=h, dt=s.dt_s) for h in s.horizons_s}
        speed.append({"model": name} | {f"{h:g} s": res[h].rmse[0] / MPH for h in s.horizons_s})
        force.append({"model": name} | {f"{h:g} s": res[h].rmse[1] / 1e3 for h in s.horizons_s})
    for kind in ("offline", "online"):
        speed.append({"model": f"paper, {kind}"} | dict(zip(
            [f"{h:g} s" for h in s.horizons_s], PAPER_SPEED_RMSE_MPH[kind], strict=False)))
        force.append({"model": f"paper, {kind}"} | dict(zip(
            [f"{h:g} s" for h in s.horizons_s], PAPER_FORCE_RMSE_KN[kind], strict=False)))
    for kind in ("retraining", "online"):
        timing.append({"model": f"paper, {kind}"} | dict(zip(
            [f"{h:g} s" for h in s.horizons_s], PAPER_TIME_S[kind], strict=False)))
    return speed, force, timing, ablation, fig7, n_refits


def _gain(online: HorizonPrediction, offline: HorizonPrediction, keep: np.ndarray) -> np.ndarray:
    """``1 - RMSE_online / RMSE_offline`` of ``[v, F]`` over the samples ``keep``."""

    def rmse(p: HorizonPrediction) -> np.ndarray:
        return np.sqrt(np.mean((p.predicted[keep] - p.measured[keep]) ** 2, axis=0))

    return 1.0 - rmse(online) / rmse(offline)


def rls_ablation(name, m, x, u, start, stop, offline, s: Settings) -> list[dict]:
    """Online gain for the RLS guard and covariance bound variants."""
    rows = []
    for stability in ("clip", "reject"):
        for p_max, label in ((s.rls_p_max, "P0"), (None, "library default (1e4)")):
            row = {"model": name, "guard": stability, "P bound": label}
            for h in s.horizons_s:
                rls = RLSKoopman(m, forgetting=s.forgetting, update_every_s=s.update_every_s,
                                 p_max=p_max, stability=stability)
                on = predict_horizons_online(rls, x, u, start=start, stop=stop, horizon_s=h)
                gain = 1 - on.rmse / offline[h].rmse
                row[f"{h:g} s v / F"] = f"{gain[0]:+.0%} / {gain[1]:+.0%}"
            rows.append(row)
    return rows


def main(s: Settings) -> None:
    """Run every step and write its table and figure."""
    from koopenv.progress import progress_bar

    steps = progress_bar(total=5, desc="reproduce paper", unit="step")
    route = Route.default()
    t0 = time.perf_counter()
    study = generate_study(18, seed=s.seed, route=route)
    steps.set_postfix_str(f"study {time.perf_counter() - t0:.1f} s", refresh=False)
    steps.update()
    split = cascade_split(study, s.train_drivers, s.split, route=route)
    models = fit_models(split, s)
    refs = reference_models(split, s)
    fits = fit_table(models, split, s)
    write_table(fits, s.out / "fit", "Koopman fits (drivers 1-16 cascaded, 80/10/10 split)",
                f"RMSE of predictions re-initialised every {s.fig4_horizon_s:g} s. Lag model "
                f"tau = {refs['first-order lag'].params.tau_s:.2f} s (smallest open-loop speed "
                "error on the training data).")
    plot_fig4(models, split, s, s.out / "fig4_training_validation.png")
    steps.update()
    write_table(open_loop(models, refs, study, route, s), s.out / "open_loop",
                "Figs. 5-6 analog: open loop over the whole route",
                "Simulated from the first sample with the advisory as the only input. The "
                "advisory knows no signal phases, so no model predicts a red-light wait; the "
                "right-hand columns leave those stretches out.")
    steps.update()
    speed, force, timing, ablation, fig7, n_refits = online_study(models, refs, study, split, s)
    seg = f"driver {s.online_driver}, {s.segment_s[0]:g}-{s.segment_s[1]:g} s"
    held = signal_stop_mask(study[s.online_driver], route)[
        int(s.segment_s[0] / s.dt_s): int(s.segment_s[1] / s.dt_s)]
    stopped = (study[s.online_driver]["v_mps"].to_numpy()[
        int(s.segment_s[0] / s.dt_s): int(s.segment_s[1] / s.dt_s)] < 0.1) & held
    rls_note = (f"Online: RLS from the offline operator, lambda = {s.forgetting}, one update per "
                f"{s.update_every_s:g} s, P bounded by P0, unstable candidates {s.rls_stability}"
                "ped onto the offline radius. State re-initialised from the measurement at every "
                f"horizon start. In this segment the driver is held by a red light for "
                f"{stopped.sum() * s.dt_s:.0f} s (standing still while the advisory, which knows "
                "no signal phases, shows the cruise speed); no model is told of the light. The "
                "'away from the red light' rows leave out the 150 m either side of it "
                f"({held.sum() * s.dt_s:.0f} s of the segment), so the gain is not the wait's.")
    write_table(speed, s.out / "table1_speed_rmse", f"Table I analog: speed RMSE [mph], {seg}",
                rls_note)
    write_table(force, s.out / "table2_force_rmse",
                f"Table II analog: tractive-force RMSE [kN], {seg}", rls_note)
    write_table(timing, s.out / "table3_computation_time",
                f"Table III analog: computation time [s], {seg}",
                f"Retraining: the offline model refitted on its training data plus the segment's "
                f"measurements so far at each of the {n_refits} refreshes (measured once; the "
                "refreshes are the same at every horizon). Online: the RLS updates of the same "
                "refreshes, measured per horizon. One run, this machine.")
    write_table(ablation, s.out / "rls_ablation", f"Online gain over offline (v / F), {seg}",
                "Guard for unstable candidates and bound on the RLS covariance.")
    steps.update()
    plot_fig7(fig7, s, s.out / "fig7_online_vs_offline.png")
    steps.update()
    steps.close()
    for stem in ("fit", "open_loop", "table1_speed_rmse", "table2_force_rmse",
                 "table3_computation_time"):
        print((s.out / f"{stem}.md").read_text())


def parse_args() -> Settings:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    defaults = Settings()
    parser.add_argument("--seed", type=int, default=defaults.seed, help="study seed")
    parser.add_argument("--out", type=Path, default=defaults.out, help="output folder")
    args = parser.parse_args()
    return dataclasses.replace(defaults, seed=args.seed, out=args.out)


if __name__ == "__main__":
    main(parse_args())
