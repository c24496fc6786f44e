r"""How fast a seat answers a change of the advice: the paired response to a held step.

The constant offsets of :mod:`agents.common.fidelity` ask what a held advice does to a trip's
J. An advisor also learns *how fast* the driver follows: how much speed a few seconds of
slower advice buy, how long the car keeps the speed after the advice returns, whether it
overshoots and brakes back (energy a surrogate "saves" when the advice is calm and its person
never spent). :func:`step_response` measures it pairwise: every episode seed is driven twice
in one vector env, once under the DP advice and once with the offset ``amplitude`` shown for
``hold`` decision periods from period ``start`` on; the difference of the two runs' speed and
applied force, sample by sample from the step, averaged over seeds and starts, is the seat's
answer to the step (the same seed gives the same signal phases and, for a person, the same
noise draws, so what differs is the advice's doing).

:func:`compare_step_response` does it for surrogate and person of study drivers and
:func:`step_summary` reads the answer at a few instants (``scripts/closed_loop_fidelity.py``,
not in the acceptance).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd


class TripEndedError(RuntimeError):
    """A trip ended before a step's window closed: the route is too short for the starts."""


STEP_AMPLITUDE = -0.4
"""Offset of the step [-] (x ``offset_range_mps``: -2 m/s with the defaults): slower advice,
what an advisor shows to buy fuel with time, within the range of the fidelity acceptance's
offsets."""
STEP_HOLD = 20
"""Decision periods the step is held: inside the identification protocol's 8-20 s holds."""
STEP_STARTS = (60, 150, 250)
"""Decision periods after the reset where a step starts (one pair of runs each): three places
on the route, all well before the fastest trip's end."""
STEP_WINDOW = 40
"""Decision periods recorded from the step on: the hold and as long again after it."""
READ_AT_S = (2.0, 8.0, STEP_HOLD - 0.025, STEP_HOLD + 5.0)
"""Instants after the step [s] :func:`step_summary` reads the speed change at: early, settled,
the hold's last sample, 5 s after the advice returned (with the default 1 s decision period)."""
READ_AT_NAMES = ("2 s", "8 s", "the hold's end", "5 s after it")
"""How reports name the instants of :data:`READ_AT_S`."""
TABLE_STEP_S = 0.25
"""Time step of the answer as the scripts write it to CSV [s]: every tenth sample, enough to
draw it (the full 40 Hz table of 18 drivers is 3.4 MB)."""


def step_response(driver: Any, seeds: Sequence[int], *, amplitude: float = STEP_AMPLITUDE,
                  hold: int = STEP_HOLD, starts: Sequence[int] = STEP_STARTS,
                  window: int = STEP_WINDOW, **config: Any) -> pd.DataFrame:
    """The seat's mean answer to a held step of the advice (module docstring).

    :param driver: any ``driver=`` of the env (``"koopman:17"``, ``"human:17"``, a model)
    :param seeds: episode seeds (each driven with and without the step)
    :param amplitude: the step's offset, in [-1, 1] (x ``offset_range_mps``)
    :param hold: decision periods the step is shown, >= 1
    :param starts: decision periods after the reset where a step starts, >= 0
    :param window: decision periods recorded from the step on, >= ``hold``
    :param config: further env configuration
    :return: one row per sample from the step on: ``t_s`` (end of the sample, from the step),
        ``dv_mps`` and ``df_n`` (stepped minus DP-advice speed [m/s] and applied force [N])
    :raises ValueError: on bad arguments
    :raises TripEndedError: when a trip ends inside a window (the starts are too late)
    """
    from koopenv.envs import SpeedAdvisoryVectorEnv

    seeds = [int(s) for s in seeds]
    if not seeds or not starts:
        raise ValueError("step_response: needs at least one seed and one start")
    if not (-1.0 <= amplitude <= 1.0) or int(hold) != hold or hold < 1 or window < hold \
            or min(starts) < 0:
        raise ValueError(f"step_response: amplitude in [-1, 1], a whole hold >= 1, window >= "
                         f"hold and starts >= 0; got {amplitude!r}, {hold!r}, {window!r}, "
                         f"{list(starts)!r}")
    n = len(seeds)
    parts_v, parts_f = [], []
    for start in starts:
        env = SpeedAdvisoryVectorEnv(2 * n, driver=driver, **config)
        env.reset(seed=seeds + seeds)
        action = np.zeros((2 * n, 1), dtype=np.float32)
        dv, df = [], []
        for k in range(start + window):
            action[n:] = amplitude if start <= k < start + hold else 0.0
            _, _, terminated, truncated, _ = env.step(action)
            if np.any(terminated | truncated):
                raise TripEndedError(f"step_response: a trip ended at period {k}, before the "
                                     f"window of the step at period {start} closed; start "
                                     f"earlier")
            if k < start:
                continue
            vs, fs, _ = env.fleet.last_period
            dv.append(vs[n:, 1:] - vs[:n, 1:])
            df.append(fs[n:, 1:] - fs[:n, 1:])
        env.close()
        parts_v.append(np.concatenate(dv, axis=1).mean(axis=0))
        parts_f.append(np.concatenate(df, axis=1).mean(axis=0))
    dv_mean = np.mean(parts_v, axis=0)
    dt = env.fleet.cfg.decision_period_s / env.fleet.k  # the sample time
    return pd.DataFrame({"t_s": dt * np.arange(1, dv_mean.size + 1), "dv_mps": dv_mean,
                         "df_n": np.mean(parts_f, axis=0)})


def compare_step_response(driver_ids: Sequence[int], seeds: Sequence[int], *,
                          surrogate: Callable[[int], Any] | None = None,
                          person: Callable[[int], Any] | None = None,
                          **kwargs: Any) -> pd.DataFrame:
    """:func:`step_response` of surrogate and person of every study driver.

    :param driver_ids: study driver ids
    :param seeds: episode seeds
    :param surrogate: driver id -> the surrogate's ``driver=`` (default ``koopman:<id>``)
    :param person: driver id -> the person's ``driver=`` (default ``human:<id>``)
    :param kwargs: further arguments of :func:`step_response`
    :return: the responses stacked, with columns ``driver`` and ``seat`` (person, surrogate)
    """
    surrogate = surrogate or (lambda i: f"koopman:{i}")
    person = person or (lambda i: f"human:{i}")
    parts = []
    for i in driver_ids:
        for seat, spec in (("person", person(i)), ("surrogate", surrogate(i))):
            parts.append(step_response(spec, seeds, **kwargs).assign(driver=i, seat=seat))
    return pd.concat(parts, ignore_index=True)


def step_summary(table: pd.DataFrame, read_at_s: Sequence[float] = READ_AT_S) -> pd.DataFrame:
    """The speed change of each driver's seats at ``read_at_s`` after the step.

    :param table: a :func:`compare_step_response` table
    :param read_at_s: instants after the step [s] (the nearest sample of each)
    :return: one row per driver, columns ``person_<t>`` and ``surrogate_<t>`` [m/s]
    """
    rows = []
    for i, part in table.groupby("driver", sort=True):
        row: dict[str, float] = {"driver": int(i)}
        for seat, sub in part.groupby("seat"):
            t = sub.t_s.to_numpy()
            for at in read_at_s:
                row[f"{seat}_{at:g}"] = float(sub.dv_mps.to_numpy()[np.argmin(np.abs(t - at))])
        rows.append(row)
    return pd.DataFrame(rows)


def for_table(table: pd.DataFrame, step_s: float = TABLE_STEP_S) -> pd.DataFrame:
    """The rows of a :func:`step_response` (or :func:`compare_step_response`) table at
    multiples of ``step_s``, speeds rounded to 0.1 mm/s and forces to 0.1 N: what the scripts
    write to CSV.

    :param table: the answer, every sample
    :param step_s: time step of the rows kept [s], a multiple of the sample time
    """
    ticks = table.t_s / step_s
    keep = np.isclose(ticks, np.round(ticks), atol=1e-9)
    return table[keep].round({"dv_mps": 4, "df_n": 1}).reset_index(drop=True)
