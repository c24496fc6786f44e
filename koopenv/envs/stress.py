"""Stress runs: many episodes of every seat kind under random and adversarial advice.

A job is one vector env (:class:`~koopenv.envs.vector.SpeedAdvisoryVectorEnv`) of one seat
kind driven until it has finished its episodes. Row ``i`` of a job follows the advice kind
``ADVICE_KINDS[i % len(ADVICE_KINDS)]``, so every job sees all of them at once:

==============  ==================================================================
kind            action every decision period
==============  ==================================================================
``uniform``     uniform in [-1, 1]
``slowest``     -1: the slowest advice (longest trips)
``fastest``     +1: the fastest advice the action allows
``bang_bang``   -1 / +1, switching every period (the hardest advice to follow)
``random_walk`` a walk in steps of 0.2, reflected at the bounds
==============  ==================================================================

and every :data:`INVALID_EVERY` steps the job also steps with a ``nan`` in one row, which
must raise :class:`~koopenv.envs.actions.InvalidActionError` and change nothing.

Counted per job (:class:`StressResult`): episodes, env steps, episodes with a non-finite
reward, observation or cost, episodes the runaway guard truncated
(:data:`~koopenv.envs.fleet.RUNAWAY_MARGIN_MPS`) or a driver fault ended
(``info["driver_fault"]``), episodes whose speed went above the *cap*
(the limit lowered at turns) plus that margin and how many of those were outside a turn
zone at the period's end, time-limit truncations, rejected invalid actions and wall time.
``scripts/stress.py`` runs :func:`default_jobs` (over 10,000 episodes); the test suite runs a
few episodes of each kind.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from koopenv.envs.actions import InvalidActionError
from koopenv.envs.fleet import RUNAWAY_MARGIN_MPS
from koopenv.envs.vector import SpeedAdvisoryVectorEnv

ADVICE_KINDS = ("uniform", "slowest", "fastest", "bang_bang", "random_walk")
"""The advice of the rows of a job, in row order (module docstring)."""
INVALID_EVERY = 97
"""Steps between two tries of an invalid (``nan``) action batch [-]."""
WALK_STEP = 0.2
"""Step of the ``random_walk`` advice per decision period [-]."""


@dataclass(frozen=True)
class Built:
    """A job setting made when the job runs, not when it is listed (a fitted model, a model
    file: listing the jobs stays cheap)."""

    make: Callable[[], Any]
    """Builds the value."""
    label: str
    """What it is, for the report."""

    def __str__(self) -> str:
        return self.label


@dataclass(frozen=True)
class StressJob:
    """One seat kind and how many of its episodes to run."""

    name: str
    """Label of the job in the report."""
    config: dict[str, Any]
    """Keyword arguments of the vector env (``driver=``, ``drift=``, ...)."""
    episodes: int
    """Episodes to finish [-]."""
    num_envs: int
    """Envs of the vector env [-] (at most ``episodes``)."""


@dataclass
class StressResult:
    """What one job counted (module docstring)."""

    name: str
    episodes: int = 0
    steps: int = 0
    nonfinite: int = 0
    runaway: int = 0
    driver_fault: int = 0
    over_cap: int = 0
    over_cap_off_turns: int = 0
    time_limit: int = 0
    invalid_rejected: int = 0
    max_over_cap_mps: float = -np.inf
    wall_s: float = 0.0
    failures: list[str] = field(default_factory=list)

    @property
    def bad(self) -> int:
        """Cases of the bad kinds: episodes with a non-finite value, a runaway truncation or a
        driver fault (a non-finite force), and invalid actions that were not rejected.
        Episodes above the cap + margin are counted apart (``over_cap``): the guard's speed
        bound holds guarded seats under it at turns and lower limits
        (:func:`koopenv.envs.seats.speed_bound_table`), so what remains there is the
        unguarded synthetic people's own driving or a runaway."""
        return self.nonfinite + self.runaway + self.driver_fault + len(self.failures)

    def row(self) -> dict[str, Any]:
        """The result as a flat table row."""
        out = asdict(self)
        out["failures"] = "; ".join(self.failures)
        out["env_steps_per_s"] = self.steps / self.wall_s if self.wall_s > 0 else np.nan
        return out


def advice_actions(kinds: np.ndarray, prev: np.ndarray, step: int,
                   rng: np.random.Generator) -> np.ndarray:
    """The actions of one step: row ``i`` of advice kind ``ADVICE_KINDS[kinds[i]]``.

    :param kinds: (N,) indices into :data:`ADVICE_KINDS`
    :param prev: (N,) the previous step's actions (the random walk's state)
    :param step: step counter (the bang-bang phase)
    :param rng: the advice's Generator
    """
    n = kinds.size
    a = rng.uniform(-1.0, 1.0, n)
    a = np.where(kinds == 1, -1.0, a)
    a = np.where(kinds == 2, 1.0, a)
    a = np.where(kinds == 3, 1.0 if step % 2 else -1.0, a)
    walk = prev + WALK_STEP * rng.choice((-1.0, 1.0), n)
    walk = np.where(walk > 1.0, 2.0 - walk, np.where(walk < -1.0, -2.0 - walk, walk))
    return np.where(kinds == 4, walk, a)


def run_job(job: StressJob, *, seed: int = 0,
            on_episodes: Callable[[int], None] | None = None) -> StressResult:
    """Run one job to its episode count.

    :param job: the job
    :param seed: seed of the envs (env ``i`` gets ``seed + i``) and of the advice
    :param on_episodes: called with the number of episodes just finished (a progress bar)
    """
    res = StressResult(job.name)
    n = min(job.num_envs, job.episodes)
    config = {k: v.make() if isinstance(v, Built) else v for k, v in job.config.items()}
    env = SpeedAdvisoryVectorEnv(num_envs=n, **config)
    fleet = env.fleet
    rng = np.random.default_rng([seed, 0x5354])
    kinds = np.arange(n) % len(ADVICE_KINDS)
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    bad_now = np.zeros(n, dtype=bool)
    over_now = np.zeros(n, dtype=bool)
    over_elsewhere = np.zeros(n, dtype=bool)  # above cap + margin outside a turn zone
    prev = np.zeros(n)
    step = 0
    started = n  # episodes begun; a row whose episode would exceed the count idles
    idle = np.zeros(n, dtype=bool)
    resetting = np.zeros(n, dtype=bool)  # ended last step: this step only resets them
    while res.episodes < job.episodes:
        step += 1
        if step % INVALID_EVERY == 0:
            _try_invalid(env, res, n)
        a = advice_actions(kinds, prev, step, rng)
        prev = a
        s_start = fleet.s.copy()
        obs, reward, terminated, truncated, info = env.step(a.astype(np.float32))
        live = ~idle & ~resetting
        res.steps += int(live.sum())
        finite = (np.isfinite(reward) & np.all(np.isfinite(obs), axis=1)
                  & np.isfinite(info["cost"]))
        bad_now |= ~finite
        vs = fleet.last_period[0]
        cap = np.maximum(np.asarray(fleet.route.speed_cap_at(s_start), dtype=float),
                         np.asarray(fleet.route.speed_cap_at(fleet.s), dtype=float))
        over = np.where(live, np.max(vs, axis=1) - cap, -np.inf)
        res.max_over_cap_mps = max(res.max_over_cap_mps, float(over.max()))
        over_now |= over > RUNAWAY_MARGIN_MPS
        at_turn = np.asarray(fleet.route.speed_cap_at(fleet.s)) < np.asarray(
            fleet.route.speed_limit_at(fleet.s))
        over_elsewhere |= (over > RUNAWAY_MARGIN_MPS) & ~at_turn
        done = (terminated | truncated) & live
        resetting = terminated | truncated
        for i in np.flatnonzero(done):
            res.episodes += 1
            res.nonfinite += int(bad_now[i])
            res.over_cap += int(over_now[i])
            res.over_cap_off_turns += int(over_elsewhere[i])
            res.runaway += int(info["runaway"][i])
            res.driver_fault += int(info["driver_fault"][i])
            res.time_limit += int(truncated[i] and not (info["runaway"][i]
                                                        or info["driver_fault"][i]))
            bad_now[i] = over_now[i] = over_elsewhere[i] = False
            if started < job.episodes:
                started += 1
            else:
                idle[i] = True
        if on_episodes is not None and done.any():
            on_episodes(int(done.sum()))
    res.wall_s = time.perf_counter() - t0
    env.close()
    return res


def _try_invalid(env: SpeedAdvisoryVectorEnv, res: StressResult, n: int) -> None:
    """Step with a ``nan`` row: it must raise and leave every env as it was."""
    before = env.fleet.t.copy(), env.fleet.s.copy()
    bad = np.zeros(n, dtype=np.float32)
    bad[n // 2] = np.nan
    try:
        env.step(bad)
    except InvalidActionError:
        if np.array_equal(env.fleet.t, before[0]) and np.array_equal(env.fleet.s, before[1]):
            res.invalid_rejected += 1
        else:
            res.failures.append("an invalid action changed the state")
    else:
        res.failures.append("a nan action was accepted")


class LagDriver:
    """A driver of one's own on arrays: speed follows the advice with a 2 s lag (the example
    of ``docs/driver_interface.md``); ``batched`` says it works on all rows at once."""

    def __init__(self, *, batched: bool = True, tau_s: float = 2.0) -> None:
        self.batched = batched
        self.tau_s = tau_s

    def reset(self, v0_mps: Any, f0_n: Any, *, rng: Any = None) -> None:
        """Nothing to remember between samples."""

    def step(self, v_adv_mps: Any, road: Any) -> np.ndarray:
        """Force for an acceleration towards the advice, comfort-limited."""
        from koopenv.vehicle import tractive_force_n

        a = np.clip((np.asarray(v_adv_mps) - road.v_mps) / self.tau_s, -2.5, 2.0)
        return tractive_force_n(road.v_mps, a, road.grade)


def _model_file(driver_id: int) -> str:
    """Study driver ``driver_id``'s seated model saved as a file (the ``.npz`` seat kind),
    under the cache (:func:`koopenv.fileio.cache_root`)."""
    from koopenv.envs import models
    from koopenv.fileio import cache_root

    path = cache_root() / "stress" / f"koopman-driver{driver_id}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    return str(models.koopman_driver(driver_id).save(path))


def _model_object(driver_id: int) -> Any:
    from koopenv.envs import models

    return models.koopman_driver(driver_id)


def default_jobs(scale: float = 1.0, driver_ids: Sequence[int] = range(1, 19)) -> list[StressJob]:
    """The full stress run (over 10,000 episodes at ``scale = 1``) over every seat kind.

    :param scale: multiplies every job's episode count (at least one episode each)
    :param driver_ids: the study drivers of the ``koopman:<id>`` and ``human:<id>`` jobs
    """
    def job(name: str, episodes: int, num_envs: int, **config: Any) -> StressJob:
        eps = max(1, round(episodes * scale))
        return StressJob(name, config, eps, min(num_envs, eps))

    jobs = [job(f"koopman:{i}", 400, 200, driver=f"koopman:{i}") for i in driver_ids]
    jobs += [job("koopman:population", 1000, 500, driver="koopman:population"),
             job("koopman:17 absolute", 400, 200, driver="koopman:17",
                 action_mode="absolute"),
             job("koopman:18 drift", 400, 200, driver="koopman:18", drift=True),
             job("koopman:17 online_model", 400, 200, driver="koopman:17",
                 online_model=True)]
    jobs += [job(f"human:{i}", 12, 12, driver=f"human:{i}") for i in driver_ids]
    last = list(driver_ids)[-1]
    jobs += [job(f"koopman:{last} model object", 200, 200,
                 driver=Built(functools.partial(_model_object, last), "KoopmanDriverModel")),
             job(f"koopman:{last} model file", 200, 200,
                 driver=Built(functools.partial(_model_file, last), "model file (.npz)"))]
    jobs += [job("idm", 200, 200, driver="idm"),
             job("custom (batched)", 200, 200, driver=LagDriver()),
             job("custom (per row)", 8, 8, driver=LagDriver(batched=False)),
             job("custom (module:Class)", 200, 200, driver=f"{__name__}:LagDriver")]
    return jobs
