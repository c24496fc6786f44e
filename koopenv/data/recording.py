"""Recording trips: drive any seat through the environment and keep its 40 Hz log.

:func:`record_trips` puts a driver in the seat of ``koopenv/SpeedAdvisory-v0`` (a study person
``"human:<id>"``, a driver object of one's own, a fitted model, any ``driver=`` the env takes),
drives one trip per advisor and seed, and returns the trips as a :class:`~koopenv.data.Study`
in the log schema (``docs/log_schema.md``), ready for
:func:`koopenv.data.fitting.fit_study_model`; with ``traffic=True`` the logs have the gap to
the leader (``lead_gap_m``, NaN without one), and the fit leaves out the samples spent
following it. The identification protocol
(:mod:`koopenv.data.protocol`) is recorded this way, so the logged ``v_ref_mps`` is exactly
the display a seated driver sees.

All trips of a call are rows of one vector env (one per action mode), started together and
driven until the last one ends; a finished row waits. This module sits above the env: it
imports :mod:`koopenv.envs` when called, not when imported.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from koopenv.data.schema import COLUMN_NAMES, DT_S, SAMPLE_RATE_HZ, SCHEMA_VERSION
from koopenv.data.study import SOC0, Study, compute_energy


def advisor_name(advisor: Any) -> str:
    """What a trip's ``advisor`` column says about the advice shown."""
    return str(getattr(advisor, "name", type(advisor).__name__))


def record_trips(driver: Any, advisors: Sequence[Any], seeds: Sequence[int], *,
                 route: Any = None, driver_id: int = 1, progress: bool = False,
                 **env_config: Any) -> Study:
    """Drive ``driver`` under every advisor with every episode seed; return the logs.

    :param driver: anything ``driver=`` of the env accepts
    :param advisors: the advice: objects with ``action_at(t_s, dp_mps, offset_range_mps)``
        (:mod:`koopenv.data.protocol`) or SB3's ``predict(obs)``, each with an
        ``action_mode`` (default ``"offset"``)
    :param seeds: episode seeds (signal phases, the driver's noise)
    :param route: the route (default: the env's default route)
    :param driver_id: the ``driver_id`` written into the logs (>= 1)
    :param progress: show a progress bar
    :param env_config: further env settings (``study_seed``, ``decision_period_s``, ...)
    :return: a :class:`Study` keyed 1..M (advisor-major), with its ``trips`` table
    :raises ValueError: on no advisors or seeds, or a bad ``driver_id``
    """
    if not advisors or not seeds:
        raise ValueError("record_trips: needs at least one advisor and one seed")
    rows = [(a, int(s)) for a in advisors for s in seeds]
    return record_rows(lambda n, idx: driver, rows, route=route,
                       driver_ids=[driver_id] * len(rows), progress=progress, **env_config)


def record_rows(make_driver: Any, rows: Sequence[tuple[Any, int]], *, route: Any = None,
                driver_ids: Sequence[int], progress: bool = False,
                meta: dict[str, Any] | None = None, **env_config: Any) -> Study:
    """Drive one trip per ``(advisor, seed)`` row; the seat of the rows ``idx`` of one action
    mode is ``make_driver(len(idx), idx)`` (a batched driver of those rows, or one seat
    specification for all of them).

    :param make_driver: ``(n, row indices) -> driver=`` value
    :param rows: ``(advisor, episode seed)`` per trip
    :param route: the route
    :param driver_ids: ``driver_id`` of each trip
    :param progress: show a progress bar
    :param meta: extra study metadata
    :param env_config: further env settings
    """
    if len(driver_ids) != len(rows):
        raise ValueError("record_rows: one driver id per row")
    if any(int(i) < 1 for i in driver_ids):
        raise ValueError(f"driver ids must be >= 1, got {sorted(set(driver_ids))}")
    from koopenv.envs.models import resolve_route

    route = resolve_route(route)
    modes: dict[str, list[int]] = {}
    for j, (advisor, _) in enumerate(rows):
        modes.setdefault(str(getattr(advisor, "action_mode", "offset")), []).append(j)
    logs: dict[int, pd.DataFrame] = {}
    soc0 = float(env_config.get("soc0", SOC0))
    for mode, idx in modes.items():
        traces = _drive(make_driver(len(idx), idx), [rows[j] for j in idx], route, mode,
                        progress, env_config)
        for j, tr in zip(idx, traces, strict=True):
            logs[j + 1] = _log(tr, int(driver_ids[j]), soc0, route)
    trips = pd.DataFrame({"key": np.arange(1, len(rows) + 1),
                          "driver_id": np.asarray(driver_ids, dtype=np.int64),
                          "advisor": [advisor_name(a) for a, _ in rows],
                          "seed": [int(s) for _, s in rows]})
    info = {"schema_version": SCHEMA_VERSION, "sample_rate_hz": SAMPLE_RATE_HZ, "dt_s": DT_S,
            "route_name": route.name, "route_fingerprint": route.fingerprint(),
            "source": "recorded", "generator": "koopenv.data.record_trips",
            "soc0": soc0, **(meta or {})}
    return Study(logs, info, route=route, trips=trips)


def _drive(driver: Any, rows: list[tuple[Any, int]], route: Any, mode: str, progress: bool,
           env_config: dict[str, Any]) -> list[dict[str, np.ndarray]]:
    """Run the rows of one action mode to their ends; per row the sampled trace."""
    from koopenv.envs.vector import SpeedAdvisoryVectorEnv
    from koopenv.progress import progress_bar

    n = len(rows)
    env = SpeedAdvisoryVectorEnv(num_envs=n, route=route, driver=driver, action_mode=mode,
                                 **env_config)
    fleet = env.fleet
    offset_range = env.config.offset_range_mps
    obs, _ = env.reset(seed=[s for _, s in rows])
    advisors = [a for a, _ in rows]
    parts: list[list[tuple[np.ndarray, ...]]] = [[] for _ in range(n)]
    done = np.zeros(n, dtype=bool)
    bar = progress_bar(total=n, desc=f"trips ({mode})", unit="trip", disable=not progress,
               leave=False)
    while not done.all():
        t = fleet.t.copy()
        dp = fleet.reference_advisory()
        actions = np.zeros(n)
        for j, advisor in enumerate(advisors):
            if hasattr(advisor, "action_at"):
                actions[j] = advisor.action_at(t[j:j + 1], dp[j:j + 1], offset_range)[0]
            else:
                actions[j] = np.asarray(advisor.predict(obs[j], deterministic=True)[0]
                                        ).reshape(-1)[0]
        obs, _, term, trunc, _ = env.step(actions[:, None].astype(np.float32))
        vs, fs, dts = fleet.last_period
        gaps = fleet.leader_gaps()
        for j in np.flatnonzero(~done):
            parts[j].append((vs[j].copy(), fs[j].copy(), np.asarray(dts[j]).copy(),
                             float(fleet.v_adv[j]), gaps[j].copy()))
        ended = ~done & (term | trunc)
        bar.update(int(ended.sum()))
        done |= term | trunc
    bar.close()
    env.close()
    return [_trace(p, with_gap=fleet.traffic) for p in parts]


def _trace(parts: list[tuple[np.ndarray, ...]], with_gap: bool) -> dict[str, np.ndarray]:
    """Samples of one trip: speed at each sample start, the force applied over it, the
    display, with traffic the gap to the leader; the arrival state as the last row (its
    force and display repeated, as the study's logs)."""
    v, f, u, gap = [], [], [], []
    v_end, gap_end = parts[0][0][:1], parts[0][4][:1]
    for vs, fs, dts, shown, gaps in parts:
        used = dts > 0.0
        if used.any():
            v.append(vs[:-1][used])
            f.append(fs[1:][used])
            u.append(np.full(int(used.sum()), shown))
            gap.append(gaps[:-1][used])
            v_end, gap_end = vs[1:][used][-1:], gaps[1:][used][-1:]
    f_all, u_all = np.concatenate(f), np.concatenate(u)
    out = {"v": np.concatenate(v + [v_end]), "f": np.append(f_all, f_all[-1]),
           "u": np.append(u_all, u_all[-1])}
    if with_gap:
        out["lead_gap_m"] = np.concatenate(gap + [gap_end])
    return out


def _log(tr: dict[str, np.ndarray], driver_id: int, soc0: float, route: Any) -> pd.DataFrame:
    v, f = tr["v"], tr["f"]
    m = v.size
    # positions as the env integrates them (trapezoid per sample)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[:-1] + v[1:]) * DT_S)])
    a = np.append(np.diff(v) / DT_S, 0.0)
    energy = compute_energy(v, f, soc0=soc0)
    cols = {"t_s": DT_S * np.arange(m), "s_m": s, "v_mps": v, "f_tr_n": f,
            "v_ref_mps": tr["u"], "a_mps2": a,
            "grade": np.asarray(route.grade_at(s), dtype=float),
            "soc": energy["soc"], "fuel_g": energy["fuel_g"],
            "ice_on": np.asarray(energy["ice_on"], dtype=bool),
            "driver_id": np.full(m, driver_id, dtype=np.int64)}
    names = list(COLUMN_NAMES) + (["lead_gap_m"] if "lead_gap_m" in tr else [])
    cols["lead_gap_m"] = tr.get("lead_gap_m")
    return pd.DataFrame({name: cols[name] for name in names})
