"""Cost of the GRU driver model against the Koopman model: training, online refresh, seat speed.

Trains both on the paper's split exactly as ``scripts/sequence_baseline.py`` does (same
settings, same seed, so the same GRU), then times on this machine, one thread:

* one online refresh on driver 18, 515-630 s: RLS (the paper reproduction's settings) and the
  GRU's Adam steps (:class:`koopenv.drivers.sequence.GradientAdapter`, 1 and 3 steps);
* the seat: env-steps per second of a vector env of 20 (the fidelity comparison's size) with
  ``koopman:18`` and with the population GRU seated, constant DP advice.

Usage::

    .venv/bin/python scripts/bench_sequence.py        # prints a table (about 5 minutes)
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reproduce_paper import fit_models  # noqa: E402
from sequence_baseline import PAPER, BaselineSettings  # noqa: E402

from koopenv.data import generate_study  # noqa: E402
from koopenv.data.fitting import cascade_split, log_arrays  # noqa: E402
from koopenv.drivers import RLSKoopman  # noqa: E402
from koopenv.drivers.evaluation import predict_horizons_online  # noqa: E402
from koopenv.drivers.sequence import GradientAdapter, SequenceDriverModel  # noqa: E402
from koopenv.envs.registration import ENV_ID, register_envs  # noqa: E402
from koopenv.route import Route  # noqa: E402

N_ENVS = 20
"""Rows of the vector env of the seat timing (5 offsets x 4 seeds in the fidelity run)."""
SEAT_STEPS = 100
"""Decision periods timed per seat (4,000 samples)."""


def seat_rate(driver) -> float:
    """Env-steps per second of a vector env of :data:`N_ENVS` with ``driver``."""
    register_envs()
    venv = gym.make_vec(ENV_ID, num_envs=N_ENVS, vectorization_mode="vector_entry_point",
                        driver=driver)
    venv.reset(seed=0)
    act = np.zeros((N_ENVS, 1), np.float32)
    venv.step(act)
    t0 = time.perf_counter()
    for _ in range(SEAT_STEPS):
        venv.step(act)
    return N_ENVS * SEAT_STEPS / (time.perf_counter() - t0)


def main() -> None:
    s = BaselineSettings()
    torch.set_num_threads(s.threads)
    route = Route.default()
    study = generate_study(18, seed=s.seed, route=route)
    split = cascade_split(study, PAPER.train_drivers, PAPER.split, route=route)
    koopman = fit_models(split, PAPER)["Koopman (look-ahead)"]
    st = dataclasses.replace(s.gru, preview_s=float(koopman.preview_s_), seed=s.seed)
    gru = SequenceDriverModel(st, device=s.device).fit(*split.train,
                                                       validation=split.validation)
    x, u = log_arrays(study[PAPER.online_driver])
    start, stop = (int(round(t / PAPER.dt_s)) for t in PAPER.segment_s)
    rls = RLSKoopman(koopman, forgetting=PAPER.forgetting, update_every_s=PAPER.update_every_s,
                     p_max=PAPER.rls_p_max, stability=PAPER.rls_stability)
    res = predict_horizons_online(rls, x, u, start=start, stop=stop, horizon_s=10.0)
    rows = [("Koopman (look-ahead) fit", f"{koopman.fit_time_s_:.2f} s (with the "
             "look-ahead search)"),
            ("GRU training (early-stopped)", f"{gru.fit_time_s_:.0f} s, {gru.n_epochs_} "
             f"epochs"),
            ("RLS refresh", f"{1e3 * res.update_time_s / res.n_refreshes:.3f} ms "
             f"({res.n_refreshes} refreshes)")]
    for steps in s.adapt_steps:
        ad = GradientAdapter(gru, dataclasses.replace(s.adapt, steps=steps))
        ad.update_trajectory(x[start:stop], u[start:stop])
        rows.append((f"GRU refresh, {steps} Adam step(s)",
                     f"{1e3 * ad.update_time_s / ad.n_refreshes:.0f} ms "
                     f"({ad.n_refreshes} refreshes)"))
    rows.append((f"seat koopman:18, vector env of {N_ENVS}",
                 f"{seat_rate('koopman:18'):.0f} env-steps/s"))
    rows.append((f"seat GRU, vector env of {N_ENVS}", f"{seat_rate(gru.seat()):.0f} "
                 "env-steps/s"))
    width = max(len(a) for a, _ in rows)
    for a, b in rows:
        print(f"{a:<{width}}  {b}")


if __name__ == "__main__":
    main()
