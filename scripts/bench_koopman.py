"""Benchmark of the Koopman driver model: EDMD fit time, RLS segment cost, RLS wind-up.

Data: the synthetic delayed, previewing follower used by the tests (``tests/drivers/
synthetic_driver.py``), sized like the study: 16 drivers x 11 min at 40 Hz (~422k samples).

    .venv/bin/python scripts/bench_koopman.py
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "drivers"))
from synthetic_driver import advisory, follow  # noqa: E402

from koopenv.drivers.koopman import (  # noqa: E402
    KoopmanDriverModel,
    KoopmanFitWarning,
    preview_input,
)
from koopenv.drivers.rls import RLSKoopman  # noqa: E402

warnings.simplefilter("ignore", KoopmanFitWarning)
PREVIEW_S = 0.9


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def study_like(n_drivers: int, minutes: float, seed: int):
    u = advisory(n_drivers, minutes * 60.0, seed)
    x = follow(u, seed=seed + 1, noise_n=20.0)
    return list(x), list(u)


def bench_fit_and_rls() -> None:
    x, u = study_like(16, 11.0, seed=0)
    n = sum(len(xi) - 1 for xi in x)
    fit = median_time(lambda: KoopmanDriverModel(preview_s=PREVIEW_S).fit(x, u), 7)
    model = KoopmanDriverModel(preview_s=PREVIEW_S).fit(x, u)
    print(f"EDMD fit, degree 3, {n} pairs from 16 trajectories: median {fit * 1e3:.1f} ms "
          f"(condition number {model.condition_number_:.0f}, rank {model.rank_}, "
          f"spectral radius {model.spectral_radius_:.5f})")
    seg_x, seg_u = x[-1][:4601], u[-1][:4601]  # 115 s: 4600 pairs, 115 block updates

    def online(mode):
        rls = RLSKoopman(model, forgetting=0.9, update_every_s=1.0, mode=mode)
        rls.update_trajectory(seg_x, seg_u)
        return rls

    for mode, reps in (("block", 21), ("sample", 3)):
        t = median_time(lambda m=mode: online(m), reps)
        print(f"RLS {mode:6s} mode, 115 s segment ({online(mode).n_refreshes} refreshes): "
              f"median {t * 1e3:.2f} ms")
    per_sample = RLSKoopman(model, forgetting=0.9)
    u_in = preview_input(seg_u, model.preview_steps_)
    t0 = time.perf_counter()
    for k in range(4600):
        per_sample.update(seg_x[k], u_in[k], seg_x[k + 1])
    print(f"RLS block mode, same segment fed sample by sample via update(): "
          f"{(time.perf_counter() - t0) * 1e3:.1f} ms")

    def retrain():  # the paper's alternative: refit with the new measurements appended
        for end in range(40, 4601, 40):
            KoopmanDriverModel(preview_s=PREVIEW_S).fit(x[:-1] + [seg_x[: end + 1]],
                                                         u[:-1] + [seg_u[: end + 1]])

    t = median_time(retrain, 1)
    print(f"re-training offline with the segment appended, 115 refits: {t:.2f} s")


def windup() -> None:
    x, u = study_like(5, 10.0, seed=100)
    fit_x, fit_u = [xi[:12000] for xi in x[:4]], [ui[:12000] for ui in u[:4]]
    model = KoopmanDriverModel(preview_s=PREVIEW_S).fit(fit_x, fit_u)
    run_x = x[4][:19201]  # 8 min of RLS, fed 1 s at a time with the look-ahead applied
    run_u = preview_input(u[4], model.preview_steps_)[:19201]
    test_x, test_u = x[4][19200:], u[4][19200:]  # then 2 min to evaluate
    print("\nRLS wind-up, lambda = 0.9, 1 s refresh, 8 min online then 2 min test:")
    print("| mode, guard | max eig P | final trace P | non-finite P | guard acted / refreshes "
          "| RMSE v [m/s], F [N] at 5 s | at 50 s |")
    print("|---|---|---|---|---|---|---|")
    cases = (("sample, no bound on P, clip", "sample", np.inf, "clip"),
             ("sample, trace cap 1e4, clip", "sample", None, "clip"),
             ("sample, trace cap 1e4, reject", "sample", None, "reject"),
             ("block, clip (default)", "block", None, "clip"),
             ("block, reject", "block", None, "reject"))
    for name, mode, p_max, stability in cases:
        with np.errstate(all="ignore"):
            rls = RLSKoopman(model, forgetting=0.9, mode=mode, p_max=p_max, stability=stability)
            max_eig, bad = 0.0, False
            for lo in range(0, len(run_x) - 1, 40):
                rls.update_trajectory(run_x[lo: lo + 41], run_u[lo: lo + 41],
                                      input_is_previewed=True)
                p = rls.P
                if not np.all(np.isfinite(p)):
                    bad = True
                    continue
                max_eig = max(max_eig, float(np.max(np.abs(np.linalg.eigvals(p)))))
            tr = float(np.trace(rls.P))
            e5 = rls.model.rmse(test_x, test_u, horizon_s=5.0)
            e50 = rls.model.rmse(test_x, test_u, horizon_s=50.0)
        print(f"| {name} | {max_eig:.3g} | {tr:.3g} | {bad} | {int(rls.n_rejected[0])} / "
              f"{rls.n_refreshes} | {e5[0]:.3f}, {e5[1]:.0f} | {e50[0]:.3f}, {e50[1]:.0f} |")
    e5 = model.rmse(test_x, test_u, horizon_s=5.0)
    e50 = model.rmse(test_x, test_u, horizon_s=50.0)
    print(f"| offline model, no update | - | - | - | - | {e5[0]:.3f}, {e5[1]:.0f} | "
          f"{e50[0]:.3f}, {e50[1]:.0f} |")


if __name__ == "__main__":
    bench_fit_and_rls()
    windup()
