r"""Closed-loop counterfactual fidelity of a surrogate: does it answer *changed* advice like its
person?

A policy trained against the surrogate of study driver ``<id>`` transfers to the person only
as far as the two respond alike to the *same advice in the loop*, not only to the DP profile.
:func:`compare_seats` drives both seats under the same constant-offset advisors (offset ``a``
shows ``v_dp + a * offset_range_mps``; ``a = 0`` is the DP advisor) and the same episode seeds
(hence signal phases), every (driver, offset, seed) a row of one vector env per seat, and
reports per row

* ``J``, trip time, equivalent fuel, red-light and stop-sign violations of each seat;
* ``dJ_surrogate``, ``dJ_person`` -- the effect of the advice, ``J(a) - J(0)``: an advisor
  learns from the surrogate's ``dJ``; ``same_sign`` says whether the person's goes the same way;
* ``over_limit_surrogate_mps`` -- the surrogate's largest speed above the posted limit, and
  ``over_cap_surrogate_mps`` the same above the speed cap (the limit, lowered at turns): the
  runaway check, both must stay within :data:`RUNAWAY_MARGIN_MPS` (15 mph, the env's own
  runaway guard; the guard's speed bound holds guarded seats under the cap + 15 mph at turns
  and lower limits, :func:`koopenv.envs.seats.speed_bound_table`), and whether it finished;
* ``speed_rmse_mph`` -- RMS difference of the two speed traces *along the route*
  (:func:`speed_rmse_along_route`).

:func:`acceptance` condenses the table into the figures the surrogate is judged by
(:data:`ACCEPTANCE`): the sign agreement where the person's effect is at least
:data:`MIN_EFFECT` , the correlation of the effects, the DP-advice cost ratio, runaways.

Constant offsets are not all an advisor can show. A learned advisor that changes its advice
every decision period asks the surrogate a question the constant offsets never put:
:func:`compare_fast_advice` drives both seats under advice that alternates around the DP
profile (:class:`AlternatingOffsetAdvisor`, :data:`FAST_ADVICE`) and reports the same effects.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from agents.baselines import ConstantActionAdvisor
from agents.common import MPS_PER_MPH, run_episodes
from koopenv.envs.fleet import RUNAWAY_MARGIN_MPS

GRID_STEP_M = 5.0
"""Distance step of the grid on which two speed traces are compared [m]."""

MIN_EFFECT = 5.0
"""Smallest ``|J(a) - J(0)|`` of the person that counts for the sign agreement [-]: below it
the seeds' signal luck decides the sign."""


@dataclass(frozen=True)
class Acceptance:
    """What a faithful surrogate population must reach."""

    same_sign: float = 0.85
    """Share of cases with ``|dJ_person| >= MIN_EFFECT`` where the signs agree, at least."""
    correlation: float = 0.8
    """Pearson correlation of ``dJ_surrogate`` with ``dJ_person``, at least."""
    dp_ratio: float = 0.03
    """Median over drivers of ``|J_surrogate / J_person - 1|`` under DP advice, at most."""


ACCEPTANCE = Acceptance()
"""The figures of the fidelity acceptance (see the README's fidelity row)."""

FAST_ADVICE = ((0.4, 1), (0.4, 3))
"""``(amplitude, hold)`` of the alternating advisors of :func:`compare_fast_advice`: offset
``+-amplitude`` (x ``offset_range_mps``: +-2 m/s with the defaults) switched every ``hold``
decision periods. One period is what a policy that dithers its advice does; three is still
well below the 8-20 s holds of the identification protocol."""


class AlternatingOffsetAdvisor:
    """Offset ``+amplitude`` for ``hold`` decision periods, then ``-amplitude``, and so on,
    from the reset (an SB3-style ``predict`` for :func:`agents.common.run_episodes`).

    :param amplitude: the offset's size, in [0, 1] (x ``offset_range_mps``)
    :param hold: decision periods each sign is held, >= 1
    """

    action_mode = "offset"

    def __init__(self, amplitude: float, hold: int) -> None:
        if not 0.0 <= amplitude <= 1.0 or int(hold) != hold or hold < 1:
            raise ValueError(f"AlternatingOffsetAdvisor: need amplitude in [0, 1] and a whole "
                             f"hold >= 1, got {amplitude!r}, {hold!r}")
        self.amplitude, self.hold = float(amplitude), int(hold)
        self.name = f"alternating {self.amplitude:+.1f}/{self.hold}"
        self._period = 0

    def bind(self, env: Any) -> None:
        """Start a new schedule (called once per vector env, before its reset)."""
        self._period = 0

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The same action for every row of ``obs``; each call is one decision period."""
        sign = 1.0 if (self._period // self.hold) % 2 == 0 else -1.0
        self._period += 1
        n = np.asarray(obs).shape[0] if np.ndim(obs) > 1 else 1
        return np.full((n, 1), sign * self.amplitude, dtype=np.float32), None


def speed_rmse_along_route(a: dict[str, np.ndarray], b: dict[str, np.ndarray],
                           step_m: float = GRID_STEP_M) -> float:
    """RMS difference [m/s] of two recorded traces' speeds along the distance both covered.

    Each trace (``s_m``, ``v_mps``) is read at the first time it reaches each grid point
    (positions never decrease; at rest the car's first arrival counts).

    :param a: trace with ``s_m`` and ``v_mps``
    :param b: trace with ``s_m`` and ``v_mps``
    :param step_m: grid step [m]
    :raises ValueError: if the traces cover less than one grid step
    """
    end = min(float(np.max(a["s_m"])), float(np.max(b["s_m"])))
    if not end >= step_m:
        raise ValueError(f"traces cover {end:.1f} m, less than one grid step of {step_m} m")
    grid = np.arange(0.0, end, step_m)
    va = _speed_on_grid(a, grid)
    vb = _speed_on_grid(b, grid)
    return float(np.sqrt(np.mean((va - vb) ** 2)))


def _speed_on_grid(trace: dict[str, np.ndarray], grid: np.ndarray) -> np.ndarray:
    s = np.maximum.accumulate(np.asarray(trace["s_m"], dtype=float))
    first = np.concatenate(([True], np.diff(s) > 0.0))  # drop the samples at rest
    return np.interp(grid, s[first], np.asarray(trace["v_mps"], dtype=float)[first])


def rollout_rows(driver: Any, actions: Sequence[float] | None, seeds: Sequence[int], *,
                 advisor: Any = None, action_mode: str = "offset", **config: Any
                 ) -> tuple[pd.DataFrame, list[dict]]:
    """One episode per row, all in one vector env of seat ``driver``
    (:func:`agents.common.run_episodes`): a constant action per row, or an advisor's actions
    for every row.

    :param driver: any ``driver=`` of the env (a seat string, a model, a driver object)
    :param actions: constant action of each row, in [-1, 1] (None with ``advisor``)
    :param seeds: episode seed of each row
    :param advisor: an object with SB3's ``predict`` (and ``action_mode``; bound with ``bind``
        if it has one) that acts in every row instead of ``actions``
    :param action_mode: the env's action mode of the constant actions
    :param config: further env configuration
    :return: one row of metrics per episode (``J``, ``trip_time_s``, ``eq_fuel_g``,
        ``finished``, ``red_light``, ``stop_sign``, ``over_limit_mps``, ``over_cap_mps``) and
        each episode's
        trace (``s_m``, ``v_mps``, ``v_adv_mps`` at the reset and every decision instant)
    """
    if advisor is None and (actions is None or len(actions) != len(seeds)) or not len(seeds):
        raise ValueError(f"rollout_rows: {0 if actions is None else len(actions)} actions for "
                         f"{len(seeds)} seeds")
    acting = advisor if advisor is not None else ConstantActionAdvisor(actions, action_mode)
    eps = run_episodes(acting, driver, seeds, record=True, **config)
    keys = ("J", "trip_time_s", "eq_fuel_g", "red_light", "stop_sign")
    table = pd.DataFrame({
        "action": np.asarray(actions if advisor is None else [np.nan] * len(seeds),
                             dtype=float),
        "seed": np.asarray(seeds, dtype=int),
        **{k: [ep.metrics[k] for ep in eps] for k in keys},
        "finished": [bool(ep.metrics["finished"]) for ep in eps],
        "over_limit_mps": [ep.max_over_limit_mps for ep in eps],
        "over_cap_mps": [ep.max_over_cap_mps for ep in eps]})
    return table, [ep.trace for ep in eps]


def compare_seats(driver_ids: Sequence[int], offsets: Sequence[float], seeds: Sequence[int],
                  *, surrogate: Callable[[int], Any] | None = None,
                  person: Callable[[list[int]], Any] | None = None,
                  progress: Callable[[int], Any] | None = None,
                  **config: Any) -> tuple[pd.DataFrame, dict]:
    """Surrogate and person of every driver under every constant offset and seed.

    :param driver_ids: study driver ids
    :param offsets: actions in [-1, 1] of the constant-offset advisors; 0 is added if absent
        (the reference of ``dJ``)
    :param seeds: episode seeds
    :param surrogate: driver id -> the surrogate's ``driver=`` (default ``koopman:<id>``)
    :param person: list of driver ids (one per row) -> the people's ``driver=`` for one
        vector env (default the study's :class:`~koopenv.drivers.human.HumanDriver` s, the
        seat ``human:<id>`` of each row)
    :param progress: called with the number of seats finished (1 + number of drivers)
    :param config: further env configuration
    :return: one row per driver, offset and seed; every row's two traces
        ``{(driver, offset, seed): (surrogate trace, person trace)}``
    """
    offsets = sorted({0.0, *map(float, offsets)})
    grid = [(i, a, int(s)) for i in driver_ids for a in offsets for s in seeds]
    surrogate = surrogate or (lambda i: f"koopman:{i}")
    person = person or _study_people(config.get("study_seed", 0))
    people, person_traces = rollout_rows(person([i for i, _, _ in grid]),
                                         [a for _, a, _ in grid], [s for *_, s in grid], **config)
    if progress is not None:
        progress(1)
    parts, traces = [], {}
    for i in driver_ids:
        rows = [j for j, (d, _, _) in enumerate(grid) if d == i]
        sub, sur_traces = rollout_rows(surrogate(i), [grid[j][1] for j in rows],
                                       [grid[j][2] for j in rows], **config)
        ppl = people.iloc[rows].reset_index(drop=True)
        part = pd.DataFrame({"driver": i, "offset": sub.action, "seed": sub.seed})
        for col in ("J", "trip_time_s", "eq_fuel_g", "red_light", "stop_sign", "finished"):
            part[f"{col}_surrogate"] = sub[col]
            part[f"{col}_person"] = ppl[col]
        part["over_limit_surrogate_mps"] = sub.over_limit_mps
        part["over_cap_surrogate_mps"] = sub.over_cap_mps
        part["speed_rmse_mph"] = [
            speed_rmse_along_route(sur_traces[k], person_traces[j]) / MPS_PER_MPH
            for k, j in enumerate(rows)]
        for k, j in enumerate(rows):
            traces[grid[j]] = (sur_traces[k], person_traces[j])
        parts.append(part)
        if progress is not None:
            progress(1)
    table = pd.concat(parts, ignore_index=True)
    return add_effects(table), traces


def compare_fast_advice(driver_ids: Sequence[int], seeds: Sequence[int], dp: pd.DataFrame, *,
                        advice: Sequence[tuple[float, int]] = FAST_ADVICE,
                        surrogate: Callable[[int], Any] | None = None,
                        person: Callable[[int], Any] | None = None,
                        **config: Any) -> pd.DataFrame:
    """Surrogate and person of every driver under the alternating advisors of ``advice``.

    :param driver_ids: study driver ids
    :param seeds: episode seeds (those of ``dp``)
    :param dp: a :func:`compare_seats` table with the offset-0 rows of these drivers and
        seeds (the reference ``J(0)`` of the effects)
    :param advice: ``(amplitude, hold)`` of each advisor (:class:`AlternatingOffsetAdvisor`)
    :param surrogate: driver id -> the surrogate's ``driver=`` (default ``koopman:<id>``)
    :param person: driver id -> the person's ``driver=`` (default ``human:<id>``)
    :param config: further env configuration
    :return: one row per driver, advisor and seed: ``J``, ``eq_fuel_g``, ``trip_time_s`` of
        each seat and the effects ``dJ_surrogate``, ``dJ_person`` against the DP advice
    """
    surrogate = surrogate or (lambda i: f"koopman:{i}")
    person = person or (lambda i: f"human:{i}")
    ref = dp[dp.offset == 0.0].set_index(["driver", "seed"])
    parts = []
    for i in driver_ids:
        for amplitude, hold in advice:
            part = pd.DataFrame({"driver": i, "advisor": f"+-{amplitude:g}/{hold}",
                                 "seed": np.asarray(seeds, dtype=int)})
            for who, seat in (("surrogate", surrogate(i)), ("person", person(i))):
                tab, _ = rollout_rows(seat, None, seeds,
                                      advisor=AlternatingOffsetAdvisor(amplitude, hold), **config)
                for col in ("J", "eq_fuel_g", "trip_time_s"):
                    part[f"{col}_{who}"] = tab[col].to_numpy()
                j0 = ref[f"J_{who}"].loc[[(i, int(s)) for s in seeds]].to_numpy()
                part[f"dJ_{who}"] = part[f"J_{who}"].to_numpy() - j0
            parts.append(part)
    return pd.concat(parts, ignore_index=True)


def fast_advice_summary(table: pd.DataFrame) -> dict[str, Any]:
    """Means over seeds of a :func:`compare_fast_advice` table, condensed like
    :func:`acceptance`: ``same_sign`` (cases with ``|dJ_person| >= MIN_EFFECT``),
    ``n_cases``, ``correlation``, and the mean effects of both seats."""
    per = table.groupby(["driver", "advisor"], as_index=False).mean(numeric_only=True)
    big = per[per.dJ_person.abs() >= MIN_EFFECT]
    return {"same_sign": float(np.mean(np.sign(big.dJ_surrogate) == np.sign(big.dJ_person)))
            if len(big) else float("nan"),
            "n_cases": int(len(big)),
            "correlation": _corr(per.dJ_surrogate, per.dJ_person),
            "mean_dJ_surrogate": float(per.dJ_surrogate.mean()),
            "mean_dJ_person": float(per.dJ_person.mean())}


def _study_people(study_seed: int) -> Callable[[list[int]], Any]:
    def people(ids: list[int]) -> Any:
        from koopenv.drivers.human import HumanDriver
        from koopenv.envs import models

        return HumanDriver([models.human_params(i, seed=study_seed) for i in ids])
    return people


def add_effects(table: pd.DataFrame) -> pd.DataFrame:
    """Add ``J_diff``, the effects ``dJ_surrogate``/``dJ_person`` (against offset 0 of the same
    driver and seed) and ``same_sign`` to a table of paired rollouts (in place; returned)."""
    table["J_diff"] = table["J_surrogate"] - table["J_person"]
    ref = table[table.offset == 0.0].set_index(["driver", "seed"])
    key = pd.MultiIndex.from_frame(table[["driver", "seed"]])
    for who in ("surrogate", "person"):
        table[f"dJ_{who}"] = table[f"J_{who}"].to_numpy() - ref[f"J_{who}"].loc[key].to_numpy()
    table["same_sign"] = np.where(
        table.offset == 0.0, np.nan,
        (np.sign(table.dJ_surrogate) == np.sign(table.dJ_person)) * 1.0)
    return table


def per_driver_offset(table: pd.DataFrame) -> pd.DataFrame:
    """Means over seeds, one row per driver and offset (the maxima for the runaway check)."""
    cols = [c for c in table.columns if c not in ("driver", "offset", "seed")]
    agg = {c: "mean" for c in cols}
    agg["over_limit_surrogate_mps"] = "max"
    agg["over_cap_surrogate_mps"] = "max"
    agg["finished_surrogate"] = "min"
    return table.groupby(["driver", "offset"], as_index=False).agg(agg)


def acceptance(table: pd.DataFrame, criteria: Acceptance = ACCEPTANCE) -> dict[str, Any]:
    """The fidelity figures of a :func:`compare_seats` table, on the means over seeds.

    :return: ``same_sign`` (share), ``n_cases`` (cases with ``|dJ_person| >= MIN_EFFECT``),
        ``correlation``, ``dp_ratio_median`` and ``dp_ratio_max``, ``max_over_limit_mps``
        (and ``max_over_cap_mps``), ``all_finished``, ``passed`` (all criteria met),
        ``per_driver`` (each driver's sign share, correlation and DP ratio: its fidelity
        score)
    """
    per = per_driver_offset(table)
    moved = per[per.offset != 0.0]
    big = moved[moved.dJ_person.abs() >= MIN_EFFECT]
    dp = per[per.offset == 0.0].set_index("driver")
    ratio = (dp.J_surrogate / dp.J_person - 1.0).abs()
    out = {
        "same_sign": float(np.mean(np.sign(big.dJ_surrogate) == np.sign(big.dJ_person)))
        if len(big) else float("nan"),
        "n_cases": int(len(big)),
        "correlation": _corr(moved.dJ_surrogate, moved.dJ_person),
        "dp_ratio_median": float(ratio.median()),
        "dp_ratio_max": float(ratio.max()),
        "max_over_limit_mps": float(table.over_limit_surrogate_mps.max()),
        "max_over_cap_mps": float(table.over_cap_surrogate_mps.max()),
        "all_finished": bool(table.finished_surrogate.all()),
    }
    out["passed"] = bool(out["same_sign"] >= criteria.same_sign
                         and out["correlation"] >= criteria.correlation
                         and out["dp_ratio_median"] <= criteria.dp_ratio
                         and out["max_over_limit_mps"] <= RUNAWAY_MARGIN_MPS
                         and out["max_over_cap_mps"] <= RUNAWAY_MARGIN_MPS
                         and out["all_finished"])
    out["per_driver"] = {int(i): driver_score(g, float(ratio.loc[i]))
                         for i, g in moved.groupby("driver")}
    return out


def driver_score(moved: pd.DataFrame, dp_ratio: float) -> dict[str, float]:
    """One driver's fidelity score from its rows with moved advice (means over seeds)."""
    big = moved[moved.dJ_person.abs() >= MIN_EFFECT]
    return {"same_sign": float(np.mean(np.sign(big.dJ_surrogate) == np.sign(big.dJ_person)))
            if len(big) else float("nan"),
            "correlation": _corr(moved.dJ_surrogate, moved.dJ_person),
            "dp_ratio": dp_ratio,
            "mean_abs_effect_error": float(np.mean(np.abs(moved.dJ_surrogate
                                                          - moved.dJ_person)))}


def _corr(a: pd.Series, b: pd.Series) -> float:
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def runaway_check(driver_ids: Sequence[int], offsets: Sequence[float], seeds: Sequence[int], *,
                  surrogate: Callable[[int], Any] | None = None, **config: Any
                  ) -> pd.DataFrame:
    """The surrogates alone under constant offsets spanning the action range: does any run
    away (speed above the posted limit, or the cap at turns, by more than
    :data:`RUNAWAY_MARGIN_MPS`) or not finish?

    :return: one row per driver: ``max_over_limit_mps``, ``max_over_cap_mps``,
        ``worst_offset`` (of the limit's excess), ``all_finished``, ``ok``
    """
    surrogate = surrogate or (lambda i: f"koopman:{i}")
    grid = [(a, int(s)) for a in offsets for s in seeds]
    rows = []
    for i in driver_ids:
        tab, _ = rollout_rows(surrogate(i), [a for a, _ in grid], [s for _, s in grid], **config)
        worst = int(np.argmax(tab.over_limit_mps.to_numpy()))
        rows.append({"driver": i, "max_over_limit_mps": float(tab.over_limit_mps.max()),
                     "max_over_cap_mps": float(tab.over_cap_mps.max()),
                     "worst_offset": float(tab.action.iloc[worst]),
                     "all_finished": bool(tab.finished.all())})
    out = pd.DataFrame(rows)
    out["ok"] = ((out.max_over_limit_mps <= RUNAWAY_MARGIN_MPS)
                 & (out.max_over_cap_mps <= RUNAWAY_MARGIN_MPS) & out.all_finished)
    return out
