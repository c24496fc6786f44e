r"""Evaluation machinery shared by every advisor: envs, rollouts, metrics, the perfect follower.

One episode of an advisor with one driver in the seat is a Gymnasium rollout of
``koopenv/SpeedAdvisory-v0`` (:func:`run_episode`); all advisors of a comparison see the same
episode seeds, hence the same signal phases. Metrics (:func:`episode_metrics`) come from the
env's final ``info``:

* ``J`` -- the env's DP cost of the trip, ``sum_k [gamma m_eqf,k / mdot_norm + (1 - gamma)
  T_k]`` over all periods (``info["cost"]``), i.e. the undiscounted return without the
  penalties; ``penalties`` the red-light, stop-sign and speeding terms, so
  ``return = -(J + penalties)``;
* ``fuel_g``, ``battery_kwh`` (net out of the battery terminals), ``eq_fuel_g`` (the ECMS
  equivalent fuel with the DP's equivalence factor), ``mpge`` (EPA: 33.7 kWh per gallon
  equivalent, fuel at the vehicle's density), ``trip_time_s``, ``finished``;
* ``compliance_rmse_mph`` -- RMS over decision periods of ``v(t_k+1) - v_adv,k``, the speed at
  the end of each period against what was shown during it;
* ``red_light``, ``stop_sign`` (counts), ``violations`` (their sum), ``speeding_m``
  (``int max(v - v_lim - tol, 0) dt`` [m]).

The perfect follower
--------------------
``perfect`` is the vehicle tracking the DP profile exactly: :class:`PerfectFollower` in the
seat (the advisory is ignored) commands the force that puts the car on ``v_dp(s)`` at the
next sample, within the DP's own acceleration bounds, and the env prices the trip with the
same reward terms as every advisor. It is *not* the DP's own ``J``
(:func:`dp_reference_cost`, ``evaluate_profile_cost`` on the profile): the DP's (v, SoC)
programme cannot know signal phases, so its J contains no red-light waits, while the
follower in the env must stop at red lights (the stop guard) and re-accelerate; it is
priced at 40 Hz with per-sample ECMS instead of 2 m steps. Hence

    J_perfect(env) = J_DP + (cost of the signal waits and re-accelerations of that seed)
                     + (pricing differences, < 1 %),

and ``J_perfect`` is the lower bound of what *advice along the DP profile* can achieve with a
driver who obeys the lights -- the reference of the "gap closed" target. It is not a bound
on advice that times the lights better than the DP profile does, so an advisor may beat it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

import koopenv  # noqa: F401  (registers koopenv/SpeedAdvisory-v0)
from koopenv.advisory import DPConfig, evaluate_profile_cost
from koopenv.envs import models
from koopenv.route import Route
from koopenv.units import METRES_PER_MILE, MPS_PER_MPH
from koopenv.vehicle import PACIFICA_HYBRID, grade_force_n, road_load_force_n
from koopenv.vehicle.params import KWH_PER_GALLON_EQUIVALENT, LITRES_PER_US_GALLON

ENV_ID = "koopenv/SpeedAdvisory-v0"

ADVICE_CHANGE_COST = 0.15
"""What a learned or planning advisor pays per m/s by which it changes the shown advice
[cost units per m/s]; not part of the trip's J. Why: the surrogates are identified on advice
held 8-20 s (``docs/identification_protocol.md``) and have never seen advice that changes
every period. Left free, MPC and PPO advisors found that jittering the display by 2-3 m/s
every second damped the surrogate's own slow speed oscillation and saved it fuel, while the
person it stood for tracked every jump and spent more (``scripts/personalise.py`` on
human:17: DP 636, MPC 720, PPO 682 on the same held-out seeds). Measured on the shipped
recipe (PPO for koopman:<id>, DP advice vs the policy, seeds 1000-1009, J gain on the
surrogate / on the person): at 0.05, driver 17 20.9 / -5.7 and driver 18 29.7 / 11.8; at
0.15, driver 17 17.5 / 21.8 and driver 18 32.9 / 12.2. A jitter of 2 m/s every period then
costs about 200 per trip; following the protocol's kind of advice (a few dozen changes of a
few m/s) about 10. An advisory display that changes every second is also one no driver
would accept."""
"""The environment every rollout runs."""

LAUNCH_SPEED_MPS = 2.0
"""Least speed of the perfect follower's look-ahead [m/s]: at rest on a stop line the DP
profile reads 0 there, and a look-ahead of ``v dt`` would never start the car."""

LAUNCH_LOOKAHEAD_M = 3.0
"""Look-ahead of the perfect follower when slow [m] (past the profile's zero at a stop)."""

METRIC_COLUMNS = ("J", "penalties", "return", "fuel_g", "battery_kwh", "eq_fuel_g", "mpge",
                  "trip_time_s", "finished", "compliance_rmse_mph", "violations", "red_light",
                  "stop_sign", "speeding_m", "collisions", "min_gap_m", "mean_gap_m",
                  "following_s")
"""Per-episode metrics, in the order of the results table (the last four with traffic only,
:func:`traffic_metrics`)."""


def driver_spec(driver: str | int) -> str:
    """Seat specification from a short form: ``18`` -> ``"koopman:18"``, others as given."""
    text = str(driver)
    return f"koopman:{text}" if text.isdigit() else text


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a settings dataclass (for ``--help``), by field name."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)):
            docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def add_settings_arguments(parser: Any, cls: type, *, skip: Sequence[str] = (),
                           types: dict[str, Callable[[str], Any]] | None = None) -> Any:
    """One option per field of the settings dataclass ``cls`` (``--field-name``), its default
    the field's, its help the field's docstring (:func:`field_docs`) and the default.
    Booleans become ``--flag/--no-flag``; the others parse as the type of their default.

    :param parser: an :class:`argparse.ArgumentParser`
    :param cls: the settings dataclass
    :param skip: fields the caller adds itself
    :param types: parsers for particular fields, instead of the above
    :return: the parser
    """
    import argparse

    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = "--" + f.name.replace("_", "-")
        kw = {"dest": f.name, "default": f.default,
              "help": f"{docs.get(f.name, '')} (default: %(default)s)".strip()}
        if types and f.name in types:
            parser.add_argument(flag, type=types[f.name], **kw)
        elif isinstance(f.default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        else:
            parser.add_argument(flag, type=type(f.default), **kw)
    return parser


def parse_settings(cls: type, argv: Sequence[str] | None, description: str) -> Any:
    """A script's settings dataclass ``cls`` from its command line: one option per field
    (:func:`add_settings_arguments`), defaults shown in ``--help``.

    :param cls: the settings dataclass
    :param argv: the arguments (None: ``sys.argv[1:]``)
    :param description: the ``--help`` description (the script's first docstring line)
    """
    import argparse

    p = argparse.ArgumentParser(description=description,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_settings_arguments(p, cls)
    return cls(**vars(p.parse_args(argv)))


def make_env(advisor: Any, driver: Any, **config: Any) -> gym.Env:
    """The single env an advisor runs in: its ``action_mode`` and, if it asks, the online
    model; MPC-style advisors (with ``bind``) are bound to it.

    :param advisor: object with ``predict`` (and optionally ``action_mode``, ``online_model``,
        ``bind``)
    :param driver: seat specification or driver object
    :param config: further :class:`koopenv.envs.config.EnvConfig` fields
    """
    kw = {"action_mode": getattr(advisor, "action_mode", "offset")}
    if getattr(advisor, "online_model", False):
        kw["online_model"] = True
    kw.update(config)
    env = gym.make(ENV_ID, driver=driver, **kw)
    if hasattr(advisor, "bind"):
        advisor.bind(env)
    return env


@dataclasses.dataclass
class Episode:
    """One rollout: its metrics and, if recorded, its trace along the route."""

    metrics: dict[str, float]
    """Per-episode metrics (see the module docstring)."""
    trace: dict[str, np.ndarray] | None = None
    """``t_s, s_m, v_mps, v_adv_mps, limit_mps`` at each decision (when recorded)."""
    max_over_limit_mps: float = float("nan")
    """Largest speed above the posted limit within the trip [m/s] (:func:`run_episodes`)."""
    max_over_cap_mps: float = float("nan")
    """Largest speed above the speed cap (the limit, lowered at turns) within the trip [m/s]
    (:func:`run_episodes`): the yardstick of the surrogates' runaway check."""


def run_episode(advisor: Any, env: gym.Env, seed: int, *, record: bool = False) -> Episode:
    """Roll one episode of ``advisor`` in ``env`` from ``env.reset(seed=seed)``.

    :param advisor: object with SB3's ``predict(obs, state, episode_start, deterministic)``;
        the first call of the episode has ``episode_start=[True]`` (a held policy starts a
        new hold there, as in SB3's own evaluation)
    :param env: the env (from :func:`make_env`)
    :param seed: episode seed (signal phases, population draw)
    :param record: keep the trace for figures
    """
    obs, info = env.reset(seed=seed)
    gaps = []
    rows = [(info["elapsed_s"], info["position_m"], info["speed_mps"], info["advisory_mps"])]
    ret = 0.0
    start = np.array([True])
    while True:
        action, _ = advisor.predict(obs, episode_start=start, deterministic=True)
        start = np.array([False])
        obs, reward, terminated, truncated, info = env.step(action)
        ret += reward
        gaps.append(info["speed_mps"] - info["advisory_mps"])
        if record:
            rows.append((info["elapsed_s"], info["position_m"], info["speed_mps"],
                         info["advisory_mps"]))
        if terminated or truncated:
            break
    metrics = episode_metrics(info, np.asarray(gaps), ret, finished=bool(terminated))
    trace = None
    if record:
        arr = np.asarray(rows)
        route = env.unwrapped.fleet.route
        trace = {"t_s": arr[:, 0], "s_m": arr[:, 1], "v_mps": arr[:, 2], "v_adv_mps": arr[:, 3],
                 "limit_mps": np.asarray(route.speed_limit_at(np.minimum(arr[:, 1],
                                                                         route.length_m)))}
    return Episode(metrics, trace)


def traffic_metrics(info: dict) -> dict[str, float]:
    """An episode's gap statistics with traffic (``info["traffic"]``; none without):
    ``collisions``, ``min_gap_m`` (smallest bumper-to-bumper gap), ``mean_gap_m`` (mean gap
    while following within 100 m) and ``following_s`` (time spent so)."""
    tr = info.get("traffic")
    if tr is None:
        return {}
    return {"collisions": float(tr["collisions"]), "min_gap_m": tr["min_gap_m"],
            "mean_gap_m": tr["mean_gap_m"], "following_s": tr["following_s"]}


def episode_metrics(info: dict, gaps_mps: np.ndarray, episode_return: float,
                    finished: bool) -> dict[str, float]:
    """Metrics of a finished rollout from its last ``info`` (see the module docstring).

    :param info: the last step's info
    :param gaps_mps: speed at the end of each period minus the advisory shown during it [m/s]
    :param episode_return: undiscounted return
    :param finished: the episode terminated at the end of the route
    """
    veh = PACIFICA_HYBRID
    viol = info["violations"]
    gallons = (info["fuel_g"] / 1000.0 / veh.fuel_density_kg_per_l / LITRES_PER_US_GALLON
               + info["battery_kwh"] / KWH_PER_GALLON_EQUIVALENT)
    miles = info["position_m"] / METRES_PER_MILE
    rms = float(np.sqrt(np.mean(np.square(gaps_mps)))) if gaps_mps.size else 0.0
    return {
        "J": info["cost"], "penalties": -episode_return - info["cost"],
        "return": episode_return, "fuel_g": info["fuel_g"], "battery_kwh": info["battery_kwh"],
        "eq_fuel_g": info["eqf_g"], "mpge": miles / gallons if gallons > 0 else math.inf,
        "trip_time_s": info["elapsed_s"], "finished": float(finished),
        "compliance_rmse_mph": rms / MPS_PER_MPH,
        "violations": float(viol["red_light"] + viol["stop_sign"]),
        "red_light": float(viol["red_light"]), "stop_sign": float(viol["stop_sign"]),
        "speeding_m": viol["speeding_excess_m"],
        **traffic_metrics(info),
    }


class PerfectFollower:
    """A driver who puts the car exactly on the DP profile (the batched driver interface).

    Each 40 Hz sample it commands ``F = m_eff a + F_rl(v) + m g sin(theta)`` with
    ``a = clip((v_dp(s + max(v, v_0) dt) - v) / dt, a_min, a_max)``, the DP's acceleration
    bounds, so the speed reaches the profile's at the next sample wherever the bounds allow
    (``v_0 = LAUNCH_SPEED_MPS``). Slower than ``v_0`` it aims at the larger of that and
    ``v_dp(s + LAUNCH_LOOKAHEAD_M)``: the profile is 0 at a stop sign, and a car released
    by the stop guard just short of the line would otherwise creep towards that zero
    forever (the guard, not the follower, makes it stop and dwell). The
    advisory is ignored; the env's stop guard still stops it at red lights.

    :param profile: object with ``speed_at(s)`` (default: the env's DP profile)
    :param dt: sample time [s]
    """

    def __init__(self, profile: Any = None, dt: float = 0.025) -> None:
        self.profile = profile if profile is not None else models.dp_profile(Route.default())
        self.dt = dt
        dp = DPConfig()
        self.a_min, self.a_max = dp.a_min_mps2, dp.a_max_mps2

    def reset(self, v0_mps: Any, f0_n: Any, *, rng: Any = None) -> None:
        """Nothing to reset: the follower has no state."""

    def step(self, v_adv_mps: Any, road: Any) -> np.ndarray:
        """Force command [N] for the next sample (``v_adv_mps`` is ignored)."""
        v = np.asarray(road.v_mps, dtype=float)
        look = road.s_m + np.maximum(v, LAUNCH_SPEED_MPS) * self.dt
        target = np.asarray(self.profile.speed_at(look), dtype=float)
        ahead = np.asarray(self.profile.speed_at(road.s_m + LAUNCH_LOOKAHEAD_M), dtype=float)
        target = np.where(v < LAUNCH_SPEED_MPS, np.maximum(target, ahead), target)
        a = np.clip((target - v) / self.dt, self.a_min, self.a_max)
        veh = PACIFICA_HYBRID
        return (veh.m_eff_kg * a + road_load_force_n(v, veh)
                + grade_force_n(np.asarray(road.grade, dtype=float), veh))


def dp_reference_cost(route: Route | None = None, soc0: float = 0.40,
                      gamma: float = 0.5) -> dict[str, float]:
    """The DP profile's own price (no signals): ``J``, trip time, fuel, battery, eq. fuel."""
    route = models.resolve_route(route)
    prof = models.dp_profile(route, soc0, gamma)
    c = evaluate_profile_cost(route, prof.s, prof.v, gamma=gamma, soc0=soc0)
    return {"J": c.J, "trip_time_s": c.trip_time_s, "fuel_g": c.fuel_g,
            "battery_kwh": c.battery_kwh, "eq_fuel_g": c.eq_fuel_g}


AdvisorFactory = Callable[[str], Any]
"""Builds an advisor for a seat specification (policies may differ per driver)."""


def evaluate(advisors: dict[str, AdvisorFactory], drivers: Sequence[str], episodes: int, *,
             seed: int = 0, perfect: bool = True, record_driver: str | None = None,
             progress: bool = True, **config: Any) -> tuple[pd.DataFrame, dict]:
    """Every advisor with every driver for ``episodes`` seeds (``seed .. seed + episodes - 1``).

    :param advisors: name -> factory(seat spec) -> advisor
    :param drivers: seat specifications
    :param episodes: episodes per advisor and driver
    :param seed: first episode seed
    :param perfect: add the perfect follower (advisor ``perfect``) for each driver
    :param record_driver: keep the first episode's trace of this driver for every advisor
    :param progress: tqdm bar over rollouts
    :param config: further env configuration
    :return: per-episode rows (advisor, driver, episode, seed, metrics..., and ``algo``,
        ``policy``: what a learned advisor ran, :func:`advisor_source`) and the traces
        ``{advisor: trace}`` of ``record_driver``
    """
    from koopenv.progress import progress_bar

    jobs = [(name, drv) for drv in drivers for name in advisors]
    if perfect:
        jobs += [("perfect", drv) for drv in drivers]
    rows, traces = [], {}
    seeds = [seed + e for e in range(episodes)]
    bar = progress_bar(total=len(jobs) * episodes, desc="rollouts", disable=not progress)
    for name, drv in jobs:
        bar.set_postfix_str(f"{name} @ {drv}", refresh=False)
        if name == "perfect":
            from agents.baselines import DPAdvisor

            advisor, seat = DPAdvisor(), PerfectFollower()
        else:
            advisor, seat = advisors[name](drv), drv
        source = advisor_source(advisor)
        eps = run_episodes(advisor, seat, seeds, record=drv == record_driver, **config)
        for e, ep in enumerate(eps):
            rows.append({"advisor": name, "driver": drv, "episode": e, "seed": seeds[e],
                         **ep.metrics, **source})
        if eps[0].trace is not None:
            traces[name] = eps[0].trace
        bar.update(episodes)
    bar.close()
    return pd.DataFrame(rows), traces


def run_episodes(advisor: Any, driver: Any, seeds: Sequence[int], *, record: bool = False,
                 **config: Any) -> list[Episode]:
    """:func:`run_episode` for every seed at once: one vector env, a row per seed (the same
    episodes, step for step: the vector env equals N single envs). Each episode also gets its
    largest speed above the posted limit (``max_over_limit_mps``: every sample of a period
    against the larger limit at its two ends) and above the speed cap (``max_over_cap_mps``,
    likewise with the cap, which is lower at turns).

    :param advisor: object with SB3's ``predict`` on a batch of observations (and optionally
        ``action_mode``, ``online_model``, ``bind``, as for :func:`make_env`)
    :param driver: seat specification or driver object
    :param seeds: episode seeds
    :param record: keep every episode's trace
    :param config: further env configuration
    """
    from koopenv.envs.vector import SpeedAdvisoryVectorEnv

    kw = {"action_mode": getattr(advisor, "action_mode", "offset")}
    if getattr(advisor, "online_model", False):
        kw["online_model"] = True
    kw.update(config)
    n = len(seeds)
    env = SpeedAdvisoryVectorEnv(num_envs=n, driver=driver, **kw)
    fleet = env.fleet
    route = fleet.route
    if hasattr(advisor, "bind"):
        advisor.bind(env)
    obs, _ = env.reset(seed=[int(s) for s in seeds])
    done = np.zeros(n, dtype=bool)
    ret = np.zeros(n)
    over = np.full(n, -np.inf)
    over_cap = np.full(n, -np.inf)
    gaps: list[list[float]] = [[] for _ in range(n)]
    rows = [[(float(fleet.t[i]), float(fleet.s[i]), float(fleet.v[i]), float(fleet.v_adv[i]))]
            for i in range(n)]
    out: list[Episode | None] = [None] * n
    try:
        while not done.all():
            action, _ = advisor.predict(obs, deterministic=True)
            s_before = fleet.s.copy()
            obs, reward, term, trunc, _ = env.step(np.asarray(action, dtype=np.float32)
                                                   .reshape(n, -1))
            limit = np.maximum(np.asarray(route.speed_limit_at(s_before), dtype=float),
                               np.asarray(route.speed_limit_at(fleet.s), dtype=float))
            vs, _, dts = fleet.last_period
            top = vs.max(axis=1)
            over = np.where(done, over, np.maximum(over, top - limit))
            over_cap = np.where(done, over_cap,
                                np.maximum(over_cap, period_over_cap(route, s_before, vs, dts)))
            live = np.flatnonzero(~done)
            ret[live] += reward[live]
            for i in live:
                gaps[i].append(float(fleet.v[i] - fleet.v_adv[i]))
                if record:
                    rows[i].append((float(fleet.t[i]), float(fleet.s[i]), float(fleet.v[i]),
                                    float(fleet.v_adv[i])))
                if term[i] or trunc[i]:
                    out[i] = Episode(episode_metrics(fleet.info(i), np.asarray(gaps[i]),
                                                     float(ret[i]), finished=bool(term[i])))
            done |= term | trunc
    finally:
        env.close()
    for i, ep in enumerate(out):
        ep.max_over_limit_mps = float(over[i])
        ep.max_over_cap_mps = float(over_cap[i])
        if record:
            arr = np.asarray(rows[i])
            ep.trace = {"t_s": arr[:, 0], "s_m": arr[:, 1], "v_mps": arr[:, 2],
                        "v_adv_mps": arr[:, 3],
                        "limit_mps": np.asarray(route.speed_limit_at(
                            np.minimum(arr[:, 1], route.length_m)))}
    return out


def period_over_cap(route: Route, s0: np.ndarray, vs: np.ndarray, dts: np.ndarray) -> np.ndarray:
    """Each car's largest speed above the cap at the sample instants of a period [m/s] (the
    positions by the env's trapezoid rule from ``s0``; a turn zone is 20 m, shorter than a
    period's travel at speed, so the period's ends alone could miss it)."""
    s = s0[:, None] + np.concatenate([np.zeros((len(s0), 1)),
                                      np.cumsum(0.5 * (vs[:, :-1] + vs[:, 1:]) * dts, axis=1)],
                                     axis=1)
    cap = np.asarray(route.speed_cap_at(np.minimum(s, route.length_m)), dtype=float)
    return (vs - cap).max(axis=1)


SPREAD_COLUMNS = ("J", "trip_time_s", "eq_fuel_g")
"""Metrics :func:`summarise` gives a spread for (``<metric>_se``)."""


def standard_error(values: Any) -> float:
    """Standard error of the mean of ``values``: ``std(ddof=1) / sqrt(n)``; NaN for fewer
    than two values (one seed has no spread)."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size < 2:
        return float("nan")
    return float(np.std(x, ddof=1) / math.sqrt(x.size))


def advisor_source(advisor: Any) -> dict[str, str]:
    """What an advisor runs, for the results tables: ``algo`` (the SB3 class of a learned
    policy as loaded, ``"PPO"`` or ``"SAC"``; ``""`` for the others) and ``policy`` (its zip,
    ``""`` for the others)."""
    algo = getattr(advisor, "algo", None)
    model = getattr(advisor, "model", None)
    if not algo and model is not None and type(model).__module__.startswith("stable_baselines3"):
        algo = type(model).__name__
    path = getattr(advisor, "path", None) if algo else None
    return {"algo": str(algo or ""), "policy": str(path) if path else ""}


def summarise(per_episode: pd.DataFrame,
              spread: Sequence[str] = SPREAD_COLUMNS) -> pd.DataFrame:
    """Means over episodes, one row per advisor and driver (in first-seen order).

    Besides the means: ``episodes`` (rows), ``n_seeds`` (distinct seeds), ``<metric>_se`` for
    each metric of ``spread``, the standard error of its mean over the episodes
    (:func:`standard_error`: NaN for a single seed), and ``algo`` / ``policy`` where the
    per-episode rows carry them (:func:`advisor_source`).
    """
    cols = [c for c in METRIC_COLUMNS if c in per_episode]
    groups = per_episode.groupby(["advisor", "driver"], sort=False)
    out = groups[cols].mean().reset_index()
    out.insert(2, "episodes", groups.size().to_numpy())
    seeds = (groups["seed"].nunique().to_numpy() if "seed" in per_episode
             else out["episodes"].to_numpy())
    out.insert(3, "n_seeds", seeds)
    for c in spread:
        if c in per_episode:
            out.insert(out.columns.get_loc(c) + 1, f"{c}_se",
                       groups[c].agg(standard_error).to_numpy())
    for c in ("algo", "policy"):
        if c in per_episode:
            out[c] = groups[c].first().to_numpy()
    return out
