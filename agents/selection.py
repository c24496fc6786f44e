"""Choosing the advisor to ship from a training run: its warm start or its PPO fine-tuning.

PPO fine-tuning (:mod:`agents.training`) optimises a discounted, shaped reward with a price on
changes of the shown advice; what the project judges an advisor by is the trip cost ``J``. On
a slow-answering surrogate the two part ways (study driver 18: the fine-tuned policy raised
its own surrogate's J from 629 to 660 on the validation episodes, its warm start lowered it
from 639). So a run's two policies, ``bc_init.zip`` and ``ppo_final.zip``, are compared by the
mean J **on the training seats** over validation episodes (seeds :data:`VALIDATION_SEED`
onwards, used by no evaluation, fidelity, transfer or personalisation report), and the lower
one is shipped. The people are never consulted: it is the choice a lab can make before
trying the advisor on the person.

Only advice the surrogates were checked on is trusted: a candidate whose action is held for
less than the identification protocol's shortest hold (8 s;
:func:`agents.common.hold.protocol_hold_periods`) is scored but not chosen while a held one is
there. An unheld policy can win on the surrogates with advice that changes every second,
which they were never fitted or checked for: the shipped population policy trained unheld
lowered its training surrogates' J by 12.4 on the validation episodes and raised the
people's by 27.8 on average (``results/transfer``).

With several training seats (the population) the choice is by the *worst* seat: the
largest change of a seat's mean J against the DP advice on it, ``max_d (J_d - J_DP,d)``, for
what a population advisor must do is leave nobody worse off; the mean J is reported beside it.

A retrained run can also be held against the advisor it would replace (``incumbent``, e.g. the
shipped zip): it is scored on the same seats and seeds and kept unless a new candidate has a
lower J. RL runs differ from one another by tens of J on the same seats, so a retrain alone
is no reason to give up an advisor that does better on them.
"""

from __future__ import annotations

import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.common.hold import protocol_hold_periods
from agents.common.shield import SHIELD_MARGINS_S, check_margin
from koopenv.envs.config import EnvConfig
from koopenv.progress import progress_bar

VALIDATION_SEED = 100
"""First seed of the validation episodes (evaluation uses 1000+, fidelity 2000+, transfer
3000+, personalisation reports 5000+)."""

CANDIDATES = ("bc_init", "ppo_final")
"""The run's policies that are compared (file stems in the run folder)."""


class SelectionWarning(UserWarning):
    """No candidate of a selection is held as long as the identification protocol holds."""


def choose(scores: dict[str, float], eligible: Sequence[str] | None = None) -> str:
    """The candidate with the lowest mean J (the first listed on a tie).

    :param scores: candidate name -> mean J on the validation episodes
    :param eligible: the candidates that may be chosen (default all)
    :raises ValueError: if no eligible score is finite
    """
    finite = {k: v for k, v in scores.items()
              if np.isfinite(v) and (eligible is None or k in eligible)}
    if not finite:
        raise ValueError(f"no candidate has a finite validation J: {scores}")
    order = list(scores)
    return min(finite, key=lambda k: (finite[k], order.index(k)))


def validation_j(advisor_path: Path | None, seats: Sequence[Any], episodes: int,
                 **config: Any) -> np.ndarray:
    """Mean J over ``episodes`` validation seeds, per seat (the DP advice for ``None``).

    :param advisor_path: an SB3 zip, or None for the DP advisor
    :param seats: the training seats (any ``driver=`` of the env)
    :param episodes: validation seeds per seat
    :param config: further env configuration (the run's)
    """
    from agents import load_advisor

    advisor = None if advisor_path is None else load_advisor(advisor_path)  # once, all seats
    return seat_j(advisor, seats, episodes, **config)


def seat_j(advisor: Any, seats: Sequence[Any], episodes: int, **config: Any) -> np.ndarray:
    """Mean J of an advisor object over ``episodes`` validation seeds, per seat (the DP advice
    for ``None``; :func:`validation_j` loads the advisor of a zip).

    :param advisor: an advisor with SB3's ``predict``, or None
    :param seats: the training seats
    :param episodes: validation seeds per seat
    :param config: further env configuration
    """
    from agents.common.fidelity import rollout_rows

    seeds = list(range(VALIDATION_SEED, VALIDATION_SEED + episodes))
    values = []
    for seat in seats:
        if advisor is None:
            tab, _ = rollout_rows(seat, [0.0] * len(seeds), seeds, **config)
        else:
            tab, _ = rollout_rows(seat, None, seeds, advisor=advisor, **config)
        values.append(float(tab.J.mean()))
    return np.asarray(values)


def criterion_for(seats: Sequence[Any]) -> str:
    """How candidates (and shield margins) are ranked: ``"worst"`` seat's change of J
    against the DP advice with several seats, ``"mean"`` J with one."""
    return "worst" if len(seats) > 1 else "mean"


def select_run_policy(run: str | Path, seats: Sequence[Any], *, episodes: int = 10,
                      incumbent: str | Path | None = None,
                      shield_margins: Sequence[float] | None = None,
                      **config: Any) -> dict[str, Any]:
    """Score a run's candidates on its training seats and copy the chosen one to
    ``<run>/selected.zip``; for a population each candidate is scored with the signal shield
    margin best for it (:func:`shield_margin_scores`), as it would ship, and the chosen one's
    margin is saved in ``selected.zip``.

    The shield is for the people a population policy is not fitted to: it lets the policy
    slow a car only on its way to a red light, where slowing pays whatever the driver. For
    one seat it is tried only when asked: the personalised policies' own surrogates prefer
    them unshielded (driver 17's mean J -20.5 against the DP advice unshielded, -13.4 at
    6 s; driver 18's -17.2 and -9.3, validation seeds 100-109), and so do their people
    (``docs/personalisation.md``).

    :param run: a finished ``scripts/train_advisor.py`` output folder
    :param seats: its training seats
    :param episodes: validation seeds per seat
    :param incumbent: an advisor zip the run would replace; a candidate too, chosen on a tie
    :param shield_margins: margins the shield is tried with [s]; empty: the chosen zip is
        copied as it is; None: :data:`agents.common.shield.SHIELD_MARGINS_S` with several
        seats, none with one
    :param config: further env configuration
    :return: ``{"criterion": "mean" or "worst", "mean_J": {"dp": ..., "bc_init": ...,
        "ppo_final": ...}, "worst_change_J": {...}, "per_seat_J": {...}, "chosen": name,
        "path": <run>/selected.zip, "shields": {candidate: what
        :func:`shield_margin_scores` returned}, "shield": the chosen one's or None, ...}``
        (and ``"incumbent"`` among the candidates with one)
    :raises FileNotFoundError: naming the candidates the run lacks, or a missing incumbent
    """
    run = Path(run)
    missing = [f"{c}.zip" for c in CANDIDATES if not (run / f"{c}.zip").is_file()]
    if missing:
        raise FileNotFoundError(f"{run}: no {', '.join(missing)} (a finished "
                                "scripts/train_advisor.py run has both)")
    files = {c: run / f"{c}.zip" for c in CANDIDATES}
    if incumbent is not None:
        if not Path(incumbent).is_file():
            raise FileNotFoundError(f"incumbent {incumbent}: no such file")
        files = {"incumbent": Path(incumbent), **files}  # first: it wins a tie
    if shield_margins is None:
        shield_margins = SHIELD_MARGINS_S if len(seats) > 1 else ()
    per_seat = {"dp": validation_j(None, seats, episodes, **config)}
    shields = {}
    for c, f in files.items():  # each candidate as it would ship: with its best margin
        if len(shield_margins):
            shields[c] = shield_margin_scores(f, seats, per_seat["dp"], margins=shield_margins,
                                              episodes=episodes, **config)
            per_seat[c] = np.asarray(shields[c]["per_seat_J"][shields[c]["best"]])
        else:
            per_seat[c] = validation_j(f, seats, episodes, **config)
    means = {c: float(np.mean(v)) for c, v in per_seat.items()}
    worst = {c: float(np.max(per_seat[c] - per_seat["dp"])) for c in files}
    criterion = criterion_for(seats)
    scores = worst if criterion == "worst" else means
    holds = {c: hold_of(f) for c, f in files.items()}
    least = protocol_hold_periods(EnvConfig.from_kwargs(None, **config).decision_period_s)
    eligible = [c for c in files if holds[c] >= least]
    if not eligible:
        warnings.warn(f"{run}: no candidate is held {least} decision periods or more (the "
                      "identification protocol's shortest hold); choosing among all of them, "
                      "on advice the surrogates were not checked for", SelectionWarning,
                      stacklevel=2)
        eligible = list(files)
    chosen = choose({c: scores[c] for c in files}, eligible)
    path = run / "selected.zip"
    shutil.copyfile(files[chosen], path)
    if shields:
        from agents.training import write_shield_margin

        write_shield_margin(path, shields[chosen]["chosen_s"])
    return {"seats": [str(s) for s in seats], "seeds_per_seat": episodes,
            "shield": shields.get(chosen), "shields": shields,
            "first_seed": VALIDATION_SEED, "criterion": criterion, "mean_J": means,
            "worst_change_J": worst,
            "per_seat_J": {c: [float(x) for x in v] for c, v in per_seat.items()},
            "hold_periods": holds,
            "eligible": eligible, "chosen": chosen, "path": str(path),
            **({"incumbent": str(incumbent)} if incumbent else {})}


def shield_margin_scores(path: str | Path, seats: Sequence[Any], dp: np.ndarray, *,
                         margins: Sequence[float] = SHIELD_MARGINS_S, episodes: int = 10,
                         **config: Any) -> dict[str, Any]:
    """A policy's J on its training seats under each signal shield margin (its saved margin
    set aside), and the best margin.

    The margins are ranked as the candidates are (:func:`select_run_policy`): by the worst
    seat's change of J against the DP advice with several seats, by the mean J with one; a
    tie goes to the margin listed first.

    :param path: an SB3 zip in the ``offset`` action mode
    :param seats: the training seats
    :param dp: the DP advice's mean J per seat (:func:`validation_j` of None)
    :param margins: margins to try [s], each >= 0
    :param episodes: validation seeds per seat
    :param config: further env configuration
    :return: ``{"margins_s": [...], "criterion": ..., "mean_J": [...],
        "worst_change_J": [...], "per_seat_J": [[...], ...], "dp_mean_J": ...,
        "chosen_s": ..., "best": index of the chosen margin}``
    :raises ValueError: on no margins or a negative one
    """
    from agents.training import PolicyAdvisor

    if not len(margins):
        raise ValueError("shield margins: none given")
    margins = [check_margin(m, "shield margins") for m in margins]
    per_margin = [seat_j(PolicyAdvisor(path, shield_margin_s=m), seats, episodes, **config)
                  for m in progress_bar(margins, desc=f"shield margin ({Path(path).name})")]
    criterion = criterion_for(seats)
    worst = [float(np.max(j - dp)) for j in per_margin]
    means = [float(np.mean(j)) for j in per_margin]
    best = int(np.argmin(worst if criterion == "worst" else means))  # first on a tie
    return {"margins_s": margins, "criterion": criterion, "mean_J": means,
            "worst_change_J": worst, "per_seat_J": [[float(x) for x in j] for j in per_margin],
            "dp_mean_J": float(np.mean(dp)), "chosen_s": margins[best], "best": best}


def choose_shield_margin(path: str | Path, seats: Sequence[Any], *,
                         margins: Sequence[float] = SHIELD_MARGINS_S, episodes: int = 10,
                         **config: Any) -> dict[str, Any]:
    """Choose a policy's signal shield margin on its training seats
    (:func:`shield_margin_scores`) and save it in the zip
    (:data:`agents.common.shield.SHIELD_ATTR`), so that every loader applies it.

    :param path: an SB3 zip in the ``offset`` action mode (rewritten in place)
    :param seats: the training seats
    :param margins: margins to try [s], each >= 0
    :param episodes: validation seeds per seat
    :param config: further env configuration
    :return: what :func:`shield_margin_scores` returns
    :raises ValueError: on no margins or a negative one
    """
    from agents.training import write_shield_margin

    dp = validation_j(None, seats, episodes, **config)
    out = shield_margin_scores(path, seats, dp, margins=margins, episodes=episodes, **config)
    write_shield_margin(path, out["chosen_s"])
    return out


def hold_of(path: Path) -> int:
    """Decision periods a policy zip's action is held for (1: trained unheld)."""
    from agents import load_advisor

    return load_advisor(path).hold_periods
