"""Choose the advisor to ship from a training run: its warm start or its PPO fine-tuning.

    python scripts/select_policy.py --run runs/ppo_driver18 --driver 18

PPO fine-tuning optimises a discounted, shaped reward with a price on changes of the shown
advice; what the project judges an advisor by is the trip's ``J``. On a slow-answering
surrogate the two part ways (driver 18: the fine-tuned policy raised its own surrogate's J
from 629 to 660 on the validation episodes, the warm start lowered it from 639). So the run's
two policies, ``bc_init.zip`` and ``ppo_final.zip``, are compared by the mean J **on the
training seats** over validation episodes (seeds :data:`VALIDATION_SEED` onwards; none of
them is an evaluation or transfer seed), and the lower one is copied to ``<run>/selected.zip``
with ``<run>/selection.json``. The people are never consulted: the choice is what a lab
could make before trying the advisor on the person.

``--driver`` is the run's training seat: a study id (its surrogate), a seat specification or
``population`` (the population's training drivers, :data:`agents.training.HELD_OUT_DRIVERS`
left out, ``--episodes`` seeds each).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

VALIDATION_SEED = 100
"""First seed of the validation episodes (evaluation uses 1000+, fidelity 2000+, transfer
3000+, personalisation 5000+)."""

CANDIDATES = ("bc_init", "ppo_final")
"""The run's policies that are compared (file stems under the run folder)."""


def choose(scores: dict[str, float]) -> str:
    """The candidate with the lowest mean J (the first listed on a tie).

    :param scores: candidate name -> mean J on the validation episodes
    :raises ValueError: on no finite score
    """
    finite = {k: v for k, v in scores.items() if v == v and abs(v) != float("inf")}
    if not finite:
        raise ValueError(f"no candidate has a finite validation J: {scores}")
    return min(finite, key=lambda k: (finite[k], list(scores).index(k)))


def seats(driver: str) -> list[str]:
    """The training seats of ``--driver``."""
    from agents.common import driver_spec
    from agents.training import seat_ids

    ids = seat_ids(driver)
    return [driver_spec(driver)] if ids is None else [f"koopman:{i}" for i in ids]


def validation_j(advisor_path: Path | None, seat_list: list[str], episodes: int) -> float:
    """Mean J over ``episodes`` validation seeds per seat (DP advice for ``None``)."""
    import numpy as np

    from agents import load_advisor
    from agents.common.fidelity import rollout_rows

    seeds = list(range(VALIDATION_SEED, VALIDATION_SEED + episodes))
    values = []
    for seat in seat_list:
        if advisor_path is None:
            tab, _ = rollout_rows(seat, [0.0] * len(seeds), seeds)
        else:
            tab, _ = rollout_rows(seat, None, seeds, advisor=load_advisor(advisor_path))
        values.append(tab.J.mean())
    return float(np.mean(values))


def main(argv: list[str] | None = None) -> dict:
    """Score the run's candidates, copy the chosen one, print and return the scores."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True,
                   help="training run folder (scripts/train_advisor.py --out)")
    p.add_argument("--driver", required=True, help="the run's --driver")
    p.add_argument("--episodes", type=int, default=10, help="validation seeds per seat")
    a = p.parse_args(argv)
    run = Path(a.run)
    missing = [c for c in CANDIDATES if not (run / f"{c}.zip").is_file()]
    if missing:
        raise SystemExit(f"{run}: no {', '.join(m + '.zip' for m in missing)} "
                         "(a finished scripts/train_advisor.py run has both)")
    seat_list = seats(a.driver)
    scores = {"dp": validation_j(None, seat_list, a.episodes)}
    scores.update({c: validation_j(run / f"{c}.zip", seat_list, a.episodes) for c in CANDIDATES})
    chosen = choose({c: scores[c] for c in CANDIDATES})
    shutil.copyfile(run / f"{chosen}.zip", run / "selected.zip")
    out = {"driver": a.driver, "seats": seat_list, "seeds_per_seat": a.episodes,
           "first_seed": VALIDATION_SEED, "mean_J": scores, "chosen": chosen}
    (run / "selection.json").write_text(json.dumps(out, indent=2) + "\n")
    print(" | ".join(f"{k} J {v:.1f}" for k, v in scores.items()) + f" -> {chosen}")
    return out


if __name__ == "__main__":
    main()
