"""The deep-learning baseline the paper argues against: a GRU driver model beside the Koopman
model, on the paper's data split, its held-out drivers, its online study and in the loop.

The paper's case for Koopman + RLS is that machine-learning driver models need extensive
offline training and adapt poorly online. This script measures it on the synthetic study
(:mod:`koopenv.drivers.sequence` for the GRU):

1. both model families trained on the paper's cascade of drivers 1-16 (80 / 10 / 10 %, red-light
   stops cut out, :func:`koopenv.data.fitting.cascade_split`): the Koopman models of
   ``scripts/reproduce_paper.py`` (paper input; look-ahead chosen on validation) and a GRU with
   the Koopman look-ahead model's input (same state, same input, same look-ahead), early-stopped
   on the validation part; training time and model size;
2. one-step and open-loop RMSE on the held-out drivers 17 and 18 (open loop from the first
   sample over the whole route, as ``open_loop.md``; with and without the red-light stops);
3. online adaptation on driver 18, 515-630 s, at the paper's horizons (``table1/2``): RLS on the
   Koopman model against a few Adam steps per 1 s refresh on the GRU
   (:class:`koopenv.drivers.sequence.GradientAdapter`), with the cost per refresh;
4. closed-loop counterfactual fidelity (``scripts/closed_loop_fidelity.py``'s measure,
   :mod:`agents.common.fidelity`): ``J(a) - J(0)`` of each family's seat against the person
   ``human:<id>`` under constant advice offsets on held-out seeds. The Koopman seats are the
   env's ``koopman:<id>``; the GRU seats are the population GRU fine-tuned on each person's own
   trips (the data ``koopman:<id>`` is fitted on: DP trip and identification protocol,
   pull-aways kept), seated as batched drivers.

Writes ``OUT/sequence_baseline.md`` (all tables), ``sequence_models.csv``,
``sequence_accuracy.csv``, ``sequence_online.csv``, ``sequence_fidelity.csv`` (every paired
rollout), ``sequence_fidelity_summary.csv`` and ``fig_sequence_baseline.png``. The committed
``results/paper/`` files are::

    .venv/bin/python scripts/sequence_baseline.py

(single-threaded; seed 0; about 10 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop_fidelity import FidelitySettings, parse_floats, parse_ids  # noqa: E402
from reproduce_paper import Settings as PaperSettings  # noqa: E402
from reproduce_paper import fit_models  # noqa: E402

from koopenv.data import generate_study, signal_stop_mask  # noqa: E402
from koopenv.data.fitting import cascade_split, log_arrays  # noqa: E402
from koopenv.drivers import KoopmanDriverModel, RLSKoopman  # noqa: E402
from koopenv.drivers.evaluation import (  # noqa: E402
    HorizonPrediction,
    koopman_one_step,
    koopman_predictor,
    predict_horizons,
    predict_horizons_online,
)
from koopenv.drivers.lifting import (  # noqa: E402
    DEFAULT_FORCE_SCALE_N,
    DEFAULT_SPEED_SCALE_MPS,
)
from koopenv.drivers.sequence import (  # noqa: E402
    AdaptSettings,
    GradientAdapter,
    SequenceDriverModel,
    SequenceSettings,
)
from koopenv.route import Route  # noqa: E402
from koopenv.units import MPS_PER_MPH  # noqa: E402

PAPER = PaperSettings()
"""The paper reproduction's settings (split, held-out drivers, online study, RLS): one owner."""
PAPER_AUTO_HORIZON_S = KoopmanDriverModel().auto_horizon_s
"""Re-initialisation period [s] of the validation score of the Koopman look-ahead search."""
FIDELITY = FidelitySettings()
"""The fidelity script's settings (offsets, held-out seeds)."""


@dataclass(frozen=True)
class BaselineSettings:
    """What :func:`main` runs."""

    seed: int = 0
    """Seed of the synthetic study (the paper reproduction's)."""
    out: str = "results/paper"
    """Output folder."""
    gru: SequenceSettings = SequenceSettings(hidden=32, window_s=10.0, batch_size=64,
                                             learning_rate=1e-2, max_epochs=30, patience=4)
    """The population GRU's architecture and training (its look-ahead is set to the Koopman
    look-ahead model's, see :attr:`same_look_ahead`)."""
    same_look_ahead: bool = True
    """Give the GRU the look-ahead the Koopman look-ahead model chose on the validation data."""
    device: str = "auto"
    """Where the GRU trains ("auto": CUDA when present, else CPU)."""
    adapt_steps: tuple[int, ...] = (1, 3)
    """Adam steps per 1 s refresh of the GRU's online adaptation (one run per value)."""
    adapt: AdaptSettings = AdaptSettings()
    """The rest of the online adaptation (step size, 10 s memory, 1 s refresh)."""
    fidelity_drivers: str = FIDELITY.drivers
    """Study drivers of the closed-loop comparison (both families on the same ones)."""
    fine_tune: SequenceSettings = SequenceSettings(hidden=32, window_s=10.0, batch_size=64,
                                                   learning_rate=3e-3, max_epochs=4, patience=2)
    """Fine-tuning of the population GRU to each person (last 20 % of every piece held out
    for early stopping)."""
    offsets: str = FIDELITY.offsets
    """Constant advice offsets of the fidelity comparison (0, the DP advice, is added)."""
    seeds: str = FIDELITY.seeds
    """Held-out episode seeds of the fidelity comparison."""
    runaway_offsets: str = FIDELITY.runaway_offsets
    """Offsets of the runaway check of both families' seats."""
    threads: int = 1
    """torch CPU threads."""


MPH = MPS_PER_MPH
"""m/s per mph."""


# ---------------------------------------------------------------------------- 1. models
def model_rows(koopman: dict, gru: SequenceDriverModel, split, tmp: Path) -> list[dict]:
    rows = []
    for name, m in koopman.items():
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            KoopmanDriverModel(degree=m.degree, preview_s=m.preview_s_).fit(*split.train)
        once = time.perf_counter() - t0
        path = m.save(tmp / f"{name}.npz")
        n_par = m.lifting.n_poly * (m.n_obs + 1)  # the rows [A_s B_s] of the observables
        rows.append({"model": name, "look-ahead [s]": m.preview_s_,
                     "training time [s]": m.fit_time_s_, "one fit [s]": once,
                     "epochs (best)": "-", "parameters": n_par,
                     "bytes (weights)": 8 * n_par,
                     "file [kB]": path.stat().st_size / 1e3, "device": "cpu",
                     "validation score": validation_score(m, split)})
    path = gru.save(tmp / "gru.npz")
    rows.append({"model": "GRU", "look-ahead [s]": gru.preview_s_,
                 "training time [s]": gru.fit_time_s_, "one fit [s]": gru.fit_time_s_,
                 "epochs (best)": f"{gru.n_epochs_} ({gru.best_epoch_})",
                 "parameters": gru.n_parameters_, "bytes (weights)": gru.n_bytes_,
                 "file [kB]": path.stat().st_size / 1e3, "device": gru.device_,
                 "validation score": validation_score(gru, split)})
    return rows


def validation_score(model, split) -> float:
    """``RMSE(v) / s_v + RMSE(F) / s_F`` of runs re-initialised every 20 s on the validation
    part: the score that chose the Koopman look-ahead and stopped the GRU."""
    xs, us = split.validation
    err = np.concatenate([model.simulate_horizons(x, u, PAPER_AUTO_HORIZON_S) - x
                          for x, u in zip(xs, us, strict=True)])
    rmse = np.sqrt(np.mean(err**2, axis=0))
    return float(rmse[0] / DEFAULT_SPEED_SCALE_MPS + rmse[1] / DEFAULT_FORCE_SCALE_N)


# ---------------------------------------------------------------------------- 2. accuracy
def accuracy_rows(models: dict, study, route, drivers) -> tuple[list[dict], dict]:
    rows, traces = [], {}
    for d in drivers:
        df = study[d]
        x, u = log_arrays(df)
        held = signal_stop_mask(df, route)
        for name, m in models.items():
            one = (koopman_one_step(m, x, u) if isinstance(m, KoopmanDriverModel)
                   else m.predict_one_step(x, u))
            e1 = np.sqrt(np.mean((one - x[1:]) ** 2, axis=0))
            p = m.simulate(x[0], u)[:-1]
            traces[d, name] = p
            e_all = np.sqrt(np.mean((p - x) ** 2, axis=0))
            e_adv = np.sqrt(np.mean((p[~held] - x[~held]) ** 2, axis=0))
            rows.append({"driver": d, "model": name,
                         "one-step RMSE v [mph]": e1[0] / MPH,
                         "one-step RMSE F [kN]": e1[1] / 1e3,
                         "open-loop RMSE v [mph]": e_all[0] / MPH,
                         "open-loop RMSE F [kN]": e_all[1] / 1e3,
                         "open-loop RMSE v, no red-light stops [mph]": e_adv[0] / MPH,
                         "open-loop RMSE F, no red-light stops [kN]": e_adv[1] / 1e3})
    return rows, traces


# ---------------------------------------------------------------------------- 3. online
def gru_online(gru: SequenceDriverModel, x, u, start: int, stop: int, steps: int,
               adapt: AdaptSettings) -> tuple[dict[float, HorizonPrediction], int, float]:
    """The adapted GRU at every paper horizon: one pass of the adapter over the segment (its
    refreshes do not depend on the horizon), each window predicted with the model of the last
    refresh whose data ends at or before the window's start (a causal forecast, as
    :func:`koopenv.drivers.evaluation.predict_horizons_online` makes for RLS)."""
    ad = GradientAdapter(gru, dataclasses.replace(adapt, steps=steps), record=True)
    ad.update_trajectory(x[start:stop], u[start:stop])
    ends = np.array([start + n - 1 for n, _ in ad.history])

    def predict(x0, k0, k1):
        i = np.searchsorted(ends, k0, side="right") - 1
        m = gru if i < 0 else ad.history[i][1]
        return m.predictor(u)(x0, k0, k1)

    res = {h: predict_horizons(predict, x, start=start, stop=stop, horizon_s=h, dt=gru.dt)
           for h in PAPER.horizons_s}
    return res, ad.n_refreshes, ad.update_time_s


def online_rows(koopman: dict, gru: SequenceDriverModel, study, s: BaselineSettings):
    x, u = log_arrays(study[PAPER.online_driver])
    start, stop = (int(round(t / PAPER.dt_s)) for t in PAPER.segment_s)
    stop = min(stop, len(x))
    hs = PAPER.horizons_s
    rows, curves = [], {}

    def add(name, res, refreshes, seconds):
        curves[name] = res
        row = {"model": name}
        row |= {f"v {h:g} s [mph]": res[h].rmse[0] / MPH for h in hs}
        row |= {f"F {h:g} s [kN]": res[h].rmse[1] / 1e3 for h in hs}
        row["refreshes"] = refreshes
        row["ms per refresh"] = 1e3 * seconds / refreshes if refreshes else float("nan")
        rows.append(row)

    m = koopman["Koopman (look-ahead)"]
    off = {h: predict_horizons(koopman_predictor(m, u), x, start=start, stop=stop, horizon_s=h,
                               dt=PAPER.dt_s) for h in hs}
    add("Koopman (look-ahead), offline", off, 0, 0.0)
    on, n_ref, secs = {}, 0, 0.0
    for h in hs:
        rls = RLSKoopman(m, forgetting=PAPER.forgetting, update_every_s=PAPER.update_every_s,
                         p_max=PAPER.rls_p_max, stability=PAPER.rls_stability)
        on[h] = predict_horizons_online(rls, x, u, start=start, stop=stop, horizon_s=h)
        n_ref += on[h].n_refreshes
        secs += on[h].update_time_s
    add("Koopman (look-ahead), online (RLS)", on, n_ref // len(hs), secs / len(hs))
    off = {h: predict_horizons(gru.predictor(u), x, start=start, stop=stop, horizon_s=h,
                               dt=PAPER.dt_s) for h in hs}
    add("GRU, offline", off, 0, 0.0)
    for steps in s.adapt_steps:
        res, n_ref, secs = gru_online(gru, x, u, start, stop, steps, s.adapt)
        add(f"GRU, online ({steps} Adam step{'s' if steps > 1 else ''} per refresh)", res,
            n_ref, secs)
    return rows, curves


# ---------------------------------------------------------------------------- 4. fidelity
def person_data(study_with_protocol, i: int, route: Route):
    """Person ``i``'s own trips as the seated Koopman model is fitted on them
    (:func:`koopenv.envs.models.fit_seated_model`: DP trip and protocol, pull-aways kept)."""
    from koopenv.envs.models import seat_pieces

    return seat_pieces(study_with_protocol, [i], route=route)[:2]


def gru_seats(gru: SequenceDriverModel, ids, route, s: BaselineSettings, bar) -> dict:
    from koopenv.envs import models

    st = models.study(route, s.seed)
    seats, rows = {}, []
    for i in ids:
        xs, us = person_data(st, i, route)
        tuned = SequenceDriverModel(s.fine_tune, device=s.device).fit(xs, us, init_from=gru)
        seats[i] = tuned.seat(name=f"gru:{i}")
        rows.append({"driver": i, "fine-tune time [s]": tuned.fit_time_s_,
                     "epochs (best)": f"{tuned.n_epochs_} ({tuned.best_epoch_})",
                     "validation score before / after":
                     f"{tuned.history_[0]['val_score']:.3f} / {tuned.best_score_:.3f}"})
        bar.update()
    return seats, rows


def fidelity(gru_seat_of: dict, ids, s: BaselineSettings, bar):
    from agents.common.fidelity import acceptance, compare_seats, runaway_check

    offsets = parse_floats(s.offsets, "offsets")
    seeds = [int(v) for v in parse_floats(s.seeds, "seeds")]
    runaway_offsets = parse_floats(s.runaway_offsets, "runaway-offsets")
    out, tables = [], []
    for family, surrogate in (("Koopman (koopman:<id>)", None),
                              ("GRU (fine-tuned per person)", gru_seat_of.__getitem__)):
        t0 = time.perf_counter()
        table, _ = compare_seats(ids, offsets, seeds, surrogate=surrogate)
        run = runaway_check(ids, runaway_offsets, seeds[:1], surrogate=surrogate)
        acc = acceptance(table)
        tables.append(table.assign(family=family))
        out.append({"family": family, "same sign of dJ": acc["same_sign"],
                    "cases": acc["n_cases"], "correlation of dJ": acc["correlation"],
                    "DP ratio median": acc["dp_ratio_median"],
                    "DP ratio max": acc["dp_ratio_max"],
                    "largest speed above the limit, runaway check [mph]":
                    float(run.max_over_limit_mps.max()) / MPH,
                    "all trips finished": bool(acc["all_finished"]
                                               and run.all_finished.all()),
                    "seconds": time.perf_counter() - t0,
                    "per driver correlation": {i: round(v["correlation"], 3)
                                               for i, v in acc["per_driver"].items()}})
        bar.update()
    return out, pd.concat(tables, ignore_index=True)


# ---------------------------------------------------------------------------- output
def _fmt(v) -> str:
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, float | np.floating):
        return "-" if not np.isfinite(v) else f"{v:.3g}"
    return str(v)


def md_table(rows: list[dict]) -> list[str]:
    keys = list(rows[0])
    return (["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
            + ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows])


def plot(traces, curves, fid_table, study, s: BaselineSettings, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(13, 8), constrained_layout=True)
    for j, d in enumerate(PAPER.test_drivers):
        x, u = log_arrays(study[d])
        t = np.arange(len(x)) * PAPER.dt_s
        ax[0, j].plot(t, u / MPH, "k:", lw=0.8, label="advisory")
        ax[0, j].plot(t, x[:, 0] / MPH, "k", lw=1.2, label=f"driver {d}")
        for name in ("Koopman (look-ahead)", "GRU"):
            ax[0, j].plot(t, traces[d, name][:, 0] / MPH, lw=1, label=name)
        ax[0, j].set_title(f"driver {d}, open loop over the route")
        ax[0, j].set_xlabel("time [s]")
        ax[0, j].set_ylabel("speed [mph]")
        ax[0, j].legend(fontsize=7)
    hs = list(PAPER.horizons_s)
    for name, res in curves.items():
        ax[1, 0].plot(hs, [res[h].rmse[0] / MPH for h in hs], "o-", label=name)
    ax[1, 0].set_xscale("log")
    ax[1, 0].set_xlabel("prediction horizon [s]")
    ax[1, 0].set_ylabel("speed RMSE [mph]")
    ax[1, 0].set_title(f"driver {PAPER.online_driver}, {PAPER.segment_s[0]:g}-"
                       f"{PAPER.segment_s[1]:g} s: offline and online")
    ax[1, 0].legend(fontsize=7)
    from agents.common.fidelity import per_driver_offset

    for k, (family, sub) in enumerate(fid_table.groupby("family", sort=False)):
        per = per_driver_offset(sub.drop(columns="family"))
        moved = per[per.offset != 0.0]
        ax[1, 1].scatter(moved.dJ_person, moved.dJ_surrogate, color=f"C{k}", label=family)
    lim = ax[1, 1].get_xlim()
    ax[1, 1].plot(lim, lim, "k--", lw=0.8)
    ax[1, 1].axhline(0, color="0.6", lw=0.8)
    ax[1, 1].axvline(0, color="0.6", lw=0.8)
    ax[1, 1].set_xlabel("J(a) - J(0), person")
    ax[1, 1].set_ylabel("J(a) - J(0), surrogate")
    ax[1, 1].set_title("effect of changed advice in the loop")
    ax[1, 1].legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(s: BaselineSettings) -> None:
    """Run every step and write its tables and figure."""
    import tempfile

    from koopenv.progress import progress_bar

    torch.set_num_threads(s.threads)
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    ids = parse_ids(s.fidelity_drivers)
    bar = progress_bar(total=4 + len(ids) + 2, desc="sequence baseline", unit="step")
    route = Route.default()
    study = generate_study(18, seed=s.seed, route=route)
    split = cascade_split(study, PAPER.train_drivers, PAPER.split, route=route)
    koopman = fit_models(split, PAPER)
    bar.update()
    look = koopman["Koopman (look-ahead)"].preview_s_ if s.same_look_ahead else \
        s.gru.preview_s
    gru_settings = dataclasses.replace(s.gru, preview_s=float(look), seed=s.seed)
    gru = SequenceDriverModel(gru_settings, device=s.device).fit(
        *split.train, validation=split.validation,
        progress=lambda e: bar.set_postfix_str(f"GRU epoch {e['epoch']} val "
                                               f"{e['val_score']:.4f}"))
    bar.update()
    with tempfile.TemporaryDirectory() as tmp:
        models_tab = model_rows(koopman, gru, split, Path(tmp))
    models = {**koopman, "GRU": gru}
    acc, traces = accuracy_rows(models, study, route, PAPER.test_drivers)
    bar.update()
    online, curves = online_rows(koopman, gru, study, s)
    bar.update()
    seats, tune_rows = gru_seats(gru, ids, route, s, bar)
    fid, fid_table = fidelity(seats, ids, s, bar)
    bar.close()

    pd.DataFrame(models_tab).to_csv(out / "sequence_models.csv", index=False)
    pd.DataFrame(acc).to_csv(out / "sequence_accuracy.csv", index=False)
    pd.DataFrame(online).to_csv(out / "sequence_online.csv", index=False)
    fid_table.to_csv(out / "sequence_fidelity.csv", index=False)
    pd.DataFrame(fid).to_csv(out / "sequence_fidelity_summary.csv", index=False)
    plot(traces, curves, fid_table, study, s, out / "fig_sequence_baseline.png")
    write_report(s, gru, models_tab, acc, online, tune_rows, fid, ids, out)
    print((out / "sequence_baseline.md").read_text())


def write_report(s, gru, models_tab, acc, online, tune_rows, fid, ids, out: Path) -> None:
    st = gru.settings
    seg = f"driver {PAPER.online_driver}, {PAPER.segment_s[0]:g}-{PAPER.segment_s[1]:g} s"
    lines = [
        "# The deep-learning baseline: a GRU driver model beside the Koopman model",
        "",
        "`.venv/bin/python scripts/sequence_baseline.py` (study seed "
        f"{s.seed}, one torch thread, {gru.device_}). The GRU "
        "(`koopenv.drivers.sequence`): state `[v, F_tr]`, input the advisory read "
        f"{gru.preview_s_:g} s ahead (the look-ahead the Koopman look-ahead model chose on the "
        f"validation data), one GRU layer of {st.hidden} units, the next state as the state plus "
        f"a learned increment; trained by simulation error on {st.window_s:g} s open-loop "
        f"windows, Adam (step {st.learning_rate:g}, batch {st.batch_size}, gradient norm "
        f"clipped at {st.grad_clip:g}), early stopping on the validation part after "
        f"{st.patience} epochs without improvement (at most {st.max_epochs}). Both families on "
        "the paper's split (drivers 1-16 cascaded, 80 / 10 / 10 %, red-light stops cut out).",
        "",
        "## Training cost and size",
        "",
        "Training time: the whole fit; for the Koopman look-ahead model that is the look-ahead "
        "search (13 least-squares fits scored on the validation data), beside the chosen "
        "model's one fit; for the GRU, every epoch up to the early stop. Validation score: "
        "`RMSE(v) / 35 m/s + RMSE(F) / 10 kN` of runs re-initialised every 20 s (the score "
        "that chose the Koopman look-ahead). Parameters: the operator's entries "
        "(`[A B]` rows of the polynomial observables) and the network's weights.",
        "",
        *md_table(models_tab),
        "",
        "## Drivers 17 and 18: one step and open loop",
        "",
        "One step: every next state predicted from the measured state (the GRU's hidden state "
        "reading the measured history). Open loop: one run from the first sample over the whole "
        "route with the advisory as the only input (as `open_loop.md`); the right-hand columns "
        "leave out the red-light stops (the advisory knows no signal phases).",
        "",
        *md_table(acc),
        "",
        f"## Online adaptation, {seg}",
        "",
        "RMSE of predictions re-initialised from the measurement at every horizon start "
        "(as `table1_speed_rmse.md` / `table2_force_rmse.md`). RLS: lambda = "
        f"{PAPER.forgetting}, one refresh per {PAPER.update_every_s:g} s, P bounded by P0, "
        "unstable candidates clipped (the paper reproduction's settings). GRU: at every "
        f"{s.adapt.update_every_s:g} s refresh, Adam steps (step {s.adapt.learning_rate:g}) on "
        f"the open-loop error over the last {s.adapt.memory_s:g} s (about RLS's memory at "
        "lambda = 0.9); each window is predicted with the model adopted from the data before "
        "its start. ms per refresh: wall time of the updates / refreshes (one run, this "
        "machine, one thread). The GRU's online step size was chosen on this segment "
        "(0.001 barely moved its errors), so its online rows are tuned on their own test "
        "data; RLS's guard and covariance bound were chosen on it too "
        "(`rls_ablation.md`).",
        "",
        *md_table(online),
        "",
        "## Closed loop: does the surrogate answer changed advice like its person?",
        "",
        f"Drivers {s.fidelity_drivers}"
        + ("" if len(ids) == 18 else " (a subset of the 18)")
        + ", constant advice offsets "
        f"{s.offsets} (and 0, the DP advice) on the held-out seeds {s.seeds}; "
        "`dJ = J(a) - J(0)`, means over the seeds, as `results/fidelity/fidelity.md` "
        "(`agents.common.fidelity`). Koopman: the env's `koopman:<id>` seats (degree 2, with "
        "the advice map: they also see the perceived cap). GRU: the population GRU above "
        "fine-tuned on each person's own trips (DP trip and identification protocol, the data "
        f"`koopman:<id>` is fitted on; at most {s.fine_tune.max_epochs} epochs, step "
        f"{s.fine_tune.learning_rate:g}, early stopping on the last 20 % of every piece), "
        "seated as a batched driver: it reads the measured speed and the displayed advice, "
        "and its force state is its own command. Runaway check: offsets "
        f"{s.runaway_offsets} on seed {parse_floats(s.seeds, 'seeds')[0]:g}.",
        "",
        *md_table([{k: v for k, v in r.items() if k != "per driver correlation"}
                   for r in fid]),
        "",
        "Per-driver correlation of dJ: "
        + "; ".join(f"{r['family']}: " + ", ".join(f"{i} {c:.2f}" for i, c in
                                                  r["per driver correlation"].items())
                    for r in fid) + ".",
        "",
        "Fine-tuning of the GRU seats:",
        "",
        *md_table(tune_rows),
        "",
        "![GRU beside Koopman](fig_sequence_baseline.png)",
        "",
    ]
    (out / "sequence_baseline.md").write_text("\n".join(lines))


def parse_args(argv=None) -> BaselineSettings:
    defaults = BaselineSettings()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=defaults.seed, help="study seed")
    p.add_argument("--out", default=defaults.out, help="output folder")
    p.add_argument("--fidelity-drivers", default=defaults.fidelity_drivers,
                   help="drivers of the closed-loop comparison (a-b or a comma list)")
    p.add_argument("--max-epochs", type=int, default=defaults.gru.max_epochs,
                   help="most epochs of the population GRU")
    p.add_argument("--device", default=defaults.device, help="GRU training device")
    a = p.parse_args(argv)
    return dataclasses.replace(defaults, seed=a.seed, out=a.out,
                               fidelity_drivers=a.fidelity_drivers, device=a.device,
                               gru=dataclasses.replace(defaults.gru, max_epochs=a.max_epochs))


if __name__ == "__main__":
    main(parse_args())
