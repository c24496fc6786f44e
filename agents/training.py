"""Training of learned advisors: SB3 PPO (default) or SAC on the batched speed-advisory env.

The env is :class:`koopenv.envs.sb3.SB3SpeedAdvisoryVecEnv` (one array step for all its
episodes). A *personalised* policy trains with one study driver's Koopman model in every seat
(``driver="koopman:18"``); the *population* policy with the study drivers except the held-out
ones (:data:`HELD_OUT_DRIVERS`), spread round-robin over the envs by
:class:`MultiDriverVecEnv` (``koopman:population`` would seat all 18, the held-out included).

Reward shaping. The env's reward is the DP stage cost per period, about 0.5 per second at
rest and about 1 per second cruising, and the trip's value lies in *finishing* (the costs
stop). Discounted with ``gamma = 0.99`` (a 100 s horizon on a ~700 s trip) standing still
looks cheaper than driving, and an unshaped PPO policy learns to stop the car (measured: the
80k-step trial parked driver 18 until the time limit). Training therefore adds the
progress term ``Phi(s') - Phi(s) = C_dp(s) - C_dp(s')`` with ``C_dp(s)`` the DP profile's
cost-to-go from position ``s``, so every metre of progress is paid for at the DP's price as
it is driven (:class:`DPProgressShaping`). Over a finished trip the term telescopes to the
constant ``C_dp(0)``, so the undiscounted objective -- the trip's J -- and its optimal
policy are unchanged (a potential-based shaping, Ng, Harada and Russell, ICML 1999). The
discounted form ``gamma Phi(s') - Phi(s)`` was tried first and is wrong here: it contains
``(1 - gamma) C_dp(s')``, about 2.7 per step at ``gamma = 0.995``, which pays for staying far
from the goal (the 80k-step trial with it slowed driver 18 from 724 s to 908 s).
(That form keeps the *discounted* optimum exactly, but the discounted objective is itself the
problem: with costs ~1 per step and no reward for arriving, it prefers a long trip.) The
undiscounted form makes the shaped reward the period's cost *in excess of the DP's price for
the progress made*, about zero-mean along a good trip. Not exactly zero: over a trip it sums
to ``-(J - C_dp(0))``, the cost of red-light waits and imperfect following (~50 cost units),
and a discount ``gamma < 1`` shrinks whatever of it comes late -- so a slower trip, which
pushes that excess later, looks cheaper by about ``(1 - gamma) * delay * excess``. At
``gamma = 0.995`` this was visible: the population run's trips lengthened from 675 s to 790 s
over 1M steps of fine-tuning and its J on the held-out drivers rose above the DP's;
``gamma = 0.999`` (a 1000 s horizon, longer than the trip) makes the bias five times
smaller; the shipped population policy is trained with it (driver 18's, with the default
0.995, finished before this was found and is within target). Evaluation always uses the
env's own reward and ``J``.

Why PPO from scratch failed, and the recipe that works (the defaults of
:class:`TrainSettings`). A random Gaussian policy with ``std ~ 0.4`` of the action range
jitters the advisory by ~2 m/s every second; the driver answers the jitter with wasted
acceleration, every step looks expensive, and the easiest improvement PPO finds is slow
advice (the 80k-step trial: trip 894 s against the DP's 724 s). The defaults therefore
(1) warm-start the policy by behaviour cloning of the driver-aware MPC advisor with DAgger
(:mod:`agents.warmstart`; the MPC with the offline population model is a function of the
observation, so it labels every state the student visits), value head included, (2) explore
little (``log_std_init = -2``: 0.7 m/s), and (3) fine-tune with a small step and a tight
clip (``learning_rate = 1e-4``, ``clip_range = 0.1``, ``target_kl = 0.02``) over rollouts of
1024 decisions of 16 envs. Observation normalisation is not needed (the env normalises and clips
every entry to about [0, 1]) and the shaped rewards are O(1), so no ``VecNormalize``
statistics have to travel with the policy: the shipped zip is the whole advisor. The warm
start is saved as ``<out>/bc_init.zip`` (with ``warm_start.json``) so that its share of the
gain can be reported beside PPO's.

Held advice (:attr:`TrainSettings.hold_periods`, default 8). The surrogates are fitted and
checked on offsets from the DP profile held 8-20 s (the identification protocol); how they
answer advice that changes every second nobody checked, and a policy trained unheld learns
to use exactly that: the population policy trained unheld lowered its training surrogates'
J and raised the people's by 27.8 on average, by up to 88 (``results/transfer`` before the
hold). Each policy step therefore shows its action for 8 decision periods (the SB3 adapter's
``hold_periods``), the policy is saved with its hold (:data:`HOLD_ATTR`), and every loader
holds it so (:class:`PolicyAdvisor`). Trained held, the population policy's mean change of
the people's J is +1.1 and both held-out people gain (``results/transfer``). Held steps are
also cheap: a personalised run's 16 envs take 6,000-6,500 policy steps (48k-52k decision
periods) per second in PPO on 2 cores, against about 5,000 periods per second unheld (the
population's 16 one-driver envs about 1,800 policy steps per second).

The shipped personalised policies start from the shipped population policy
(``warm_start=<population zip>``) and fine-tune it on the person's surrogate: the
population's prior, trained on 16 people, transfers better than an MPC clone of one
surrogate (driver 18: +16.6 on the surrogate and +9.1 on the person, against -1.9 / +8.4
from the MPC warm start; ``agents/policies/README.md``).

Outputs, all under ``out``:

- ``checkpoints/<algo>_<steps>_steps.zip`` every ``checkpoint_every`` timesteps (SAC: with
  ``checkpoints/<algo>_replay_buffer_<steps>_steps.pkl``), each file written whole or not at
  all (:class:`AtomicCheckpointCallback`; the buffer before the zip, so a readable zip has
  its buffer beside it);
- ``logs/progress.csv``: one row per SB3 log dump (``time/total_timesteps`` and the rollout
  and training statistics), one header; a resumed run appends to it (:func:`train`). Beside
  SB3's own columns: the project's figures of the training episodes finished since the last
  dump (:class:`TripStatsCallback`: ``trip/cost``, ``trip/time_s``, ``trip/eq_fuel_g``,
  ``trip/red_light``, ``trip/stop_sign``, ``trip/finished``, ``trip/runaway``), and a first
  row with the MPC warm start's figures (``warm_start/samples``, ``warm_start/action_mse``,
  ``warm_start/wall_s``, ...);
- ``tb/``: TensorBoard event files of the same records, when the ``tensorboard`` package is
  installed (one event file per run);
- ``settings.json`` (this run's settings), ``<algo>_final.zip`` (the policy), and with the
  MPC warm start ``bc_init.zip`` and ``warm_start.json``.

Policies are SB3 zips (SB3's format: PyTorch weights plus a JSON description).

Resuming (``resume=True``) continues from the newest *readable* checkpoint, so an interrupted
run loses at most one interval. A checkpoint whose zip is damaged (a kill during an in-place
write, as SB3's own ``CheckpointCallback`` does) or whose SAC replay buffer is missing or
unreadable is skipped with a :class:`ResumeWarning` naming the file and the reason, and the
next older one is tried; with none readable the run starts fresh, says so, and moves the old
``logs/progress.csv`` aside (``logs/progress.old-<n>.csv``) instead of overwriting it. The
resumed run's rows continue the CSV: rows of the interrupted run logged *after* the
checkpoint are dropped (that stretch of training is redone), so ``time/total_timesteps``
increases down the file. (A run begun when the CSV rows went to ``tb/progress.csv`` continues
from that file's rows.) Progress: a tqdm bar (:class:`TqdmCallback`; SB3's own bar needs
``rich``) that ends where SB3 stops (a PPO run is rounded up to whole rollouts,
:func:`learn_total`) and writes a line a minute when its output is a file
(:mod:`koopenv.progress`).

The warm start can be reused: ``warm_start=<path of a policy zip>`` (e.g. an earlier run's
``bc_init.zip``) starts from its weights instead of running the DAgger again (about 2 min of a
run on 2 cores).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import pickle
import re
import time
import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.logger import CSVOutputFormat, Logger, make_output_format
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor

from agents.common import ADVICE_CHANGE_COST
from agents.common.hold import PROTOCOL_HOLD_PERIODS, HeldAdvisor, check_hold_periods
from agents.common.shield import SHIELD_ATTR, SignalShield, check_margin
from koopenv.atomic import write_atomic
from koopenv.envs.config import EnvConfig
from koopenv.envs.sb3 import ArrayVecEnv, SB3SpeedAdvisoryVecEnv
from koopenv.envs.seat_specs import parse_seat
from koopenv.progress import progress_bar

ALGOS = ("ppo", "sac")
"""Supported algorithms."""
WARM_STARTS = ("mpc", "none")
"""Initial policies by name (:attr:`TrainSettings.warm_start`; a saved zip is the third
kind)."""
POPULATION_SEATS = ("koopman", "human")
"""Who may sit in a population run's seats (:attr:`TrainSettings.population_seat`)."""
HELD_OUT_DRIVERS = (17, 18)
"""Study drivers the population policy never sees in training (its evaluation drivers)."""
HOLD_ATTR = "advice_hold_periods"
"""Attribute of a trained SB3 model holding its :attr:`TrainSettings.hold_periods`; SB3
saves a model's attributes in its zip and restores them at load, so the hold travels with
the policy (a zip without it was trained unheld)."""
POLICY_DIR = Path(__file__).resolve().parent / "policies"
"""Where the shipped policies live."""
SHIPPED_POLICIES = {"personalised_17": POLICY_DIR / "ppo_driver17.zip",
                    "personalised_18": POLICY_DIR / "ppo_driver18.zip",
                    "population": POLICY_DIR / "ppo_population.zip"}
"""The shipped PPO policies (see :func:`shipped_policy`)."""


@dataclass(frozen=True)
class TrainSettings:
    """Settings of one training run (``scripts/train_advisor.py`` exposes every field)."""

    driver: str = "koopman:18"
    """Who sits in the seat: any seat specification (:mod:`koopenv.envs.seat_specs`:
    ``"koopman:<id>"`` or ``<id>`` (personalised), ``"human:<id>"``, ``"idm"``, the path of a
    fitted model, e.g. ``scripts/personalise.py``'s ``model.npz``, or
    ``"package.module:Class"``), ``"population"`` (study drivers 1..18 except
    :data:`HELD_OUT_DRIVERS`) or a comma list of ids. The warm start's MPC teacher predicts
    with the seated model when there is one (:func:`seat_model`), else with the population
    model."""
    algo: str = "ppo"
    """``"ppo"`` (default) or ``"sac"``."""
    timesteps: int = 300_000
    """Total PPO environment steps to train for [-], each one decision of the policy
    (``hold_periods`` decision periods; the warm start's steps come on top: ``bc_rounds *
    bc_steps * n_envs``). The population's shipped run trains 600,000."""
    seed: int = 0
    """Seed of the policy initialisation and of the episodes."""
    n_envs: int = 16
    """Episodes stepped together in the batched env [-]."""
    checkpoint_every: int = 50_000
    """Timesteps between checkpoints [-]."""
    resume: bool = False
    """Continue from the newest checkpoint in ``out`` (fresh run if there is none)."""
    out: str = "runs/ppo_driver18"
    """Output folder: checkpoints, logs, settings, the final policy."""
    learning_rate: float = 1e-4
    """Adam step size of PPO [-] (small: fine-tuning a warm-started policy, not learning from
    scratch)."""
    n_steps: int = 64
    """PPO: steps per env between updates [-] (rollout = ``n_steps * n_envs`` = 1024
    decisions with 16 envs, 8192 s of driving held 8: about 12 trips' worth)."""
    batch_size: int = 512
    """Minibatch size [-]."""
    n_epochs: int = 5
    """PPO: passes over each rollout [-]."""
    gamma: float = 0.995
    """Discount factor per decision period [-] (a 200 s horizon: several signal cycles).
    Values below 1 reward delaying the trip's excess cost (see the module docstring); use
    0.999 for long runs and for the population (the shipped population policy's)."""
    gae_lambda: float = 0.95
    """PPO: GAE bias-variance trade-off [-]."""
    clip_range: float = 0.1
    """PPO: clip of the probability ratio [-] (tight, so an update cannot throw the warm
    start away)."""
    target_kl: float = 0.02
    """PPO: stop an update's epochs early once the approximate KL to the rollout policy exceeds
    this [-]; 0 disables."""
    ent_coef: float = 0.0
    """PPO: entropy bonus [-] (none: exploration comes from ``log_std_init``)."""
    shaping: bool = True
    """Add the DP cost-to-go progress shaping (see the module docstring)."""
    log_std_init: float = -2.0
    """Initial log standard deviation of the Gaussian policy [-] (std 0.14 of the action
    range, 0.7 m/s of advisory at the env's 5 m/s offset range: a random jitter of metres per
    second makes the driver waste energy answering it, and the first thing an explorative
    policy learns is then to show slow advice)."""
    warm_start: str = "mpc"
    """Initial policy: ``"mpc"`` (behaviour cloning of the MPC advisor with DAgger,
    :mod:`agents.warmstart`), ``"none"`` (PPO from a random policy whose mean action is near
    0, the DP profile), or the path of a saved policy zip of the same algorithm and network,
    e.g. an earlier run's ``bc_init.zip`` (its weights are the start; the costly DAgger is
    not repeated)."""
    hold_periods: int = PROTOCOL_HOLD_PERIODS
    """Decision periods each action is shown for [-] (the policy decides every
    ``hold_periods`` seconds; :class:`koopenv.envs.sb3.SB3SpeedAdvisoryVecEnv`). The
    surrogates' answer to changed advice is fitted and checked on offsets held 8-20 s (the
    identification protocol), so a policy held 8 s asks them only what they were checked
    for. ``timesteps``, ``n_steps`` and ``bc_steps`` then count decisions, each
    ``hold_periods`` periods; ``gamma`` stays per period (PPO's is ``gamma **
    hold_periods``). The hold is saved with the policy (:data:`HOLD_ATTR`) and applied
    wherever it is loaded (:class:`PolicyAdvisor`)."""
    bc_rounds: int = 4
    """DAgger rounds of the warm start [-] (round 0 rolls out the teacher)."""
    bc_steps: int = 120
    """Decisions per env per DAgger round [-] (a trip's worth or more, so every env finishes
    one and yields value targets: 120 decisions held 8 periods are 960 s; unheld, 900)."""
    bc_epochs: int = 20
    """Passes over the aggregated labels after each DAgger round [-]."""
    bc_learning_rate: float = 1e-3
    """Adam step size of the behaviour-cloning fit [-]."""
    net_arch: int = 64
    """Width of the two hidden layers of the policy and of the value network [-]."""
    change_cost: float = ADVICE_CHANGE_COST
    """Price of changing the shown offset [cost units per m/s] added to the training reward
    (:class:`AdviceChangeCost`; :data:`agents.common.ADVICE_CHANGE_COST` says why); 0 off."""
    dro_step: float = 0.0
    """Population runs: weight each training driver's rewards by a soft maximum over the
    drivers of their excess trip cost over the DP advice [1 / cost unit]
    (:class:`agents.robust.DriverWeighting`); 0 trains for the mean over the drivers."""
    population_seat: str = "koopman"
    """Who sits in the seats of a population run or an id list (:data:`POPULATION_SEATS`):
    ``"koopman"``, the drivers' surrogates (the recipe), or ``"human"``, the synthetic people
    themselves. A policy trained on the people is an *oracle*: it is judged on the very
    people it learned from, so it is never one to ship, but it tells what the learning recipe
    can gain with a perfect model from what the surrogates' errors cost
    (``docs/personalisation.md``, *The population policy trained on the people*)."""
    torch_threads: int = 1
    """Torch CPU threads (the machine is shared) [-]."""
    progress: bool = True
    """Show a tqdm progress bar."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"TrainSettings.algo: {self.algo!r} is not one of {ALGOS}")
        if self.warm_start not in WARM_STARTS:
            problem = (checkpoint_problem(self.warm_start) if Path(self.warm_start).is_file()
                       else "no such file")
            if problem is not None:
                raise ValueError(f"TrainSettings.warm_start: {self.warm_start!r} is neither one "
                                 f"of {WARM_STARTS} nor a readable policy zip ({problem})")
        if self.warm_start == "mpc" and self.algo != "ppo":
            raise ValueError("TrainSettings.warm_start='mpc' needs algo='ppo' (use 'none')")
        if self.change_cost < 0:
            raise ValueError("TrainSettings.change_cost: must be >= 0")
        if not self.dro_step >= 0:
            raise ValueError("TrainSettings.dro_step: must be >= 0")
        if self.population_seat not in POPULATION_SEATS:
            raise ValueError(f"TrainSettings.population_seat: {self.population_seat!r} is not "
                             f"one of {POPULATION_SEATS}")
        if self.population_seat != "koopman" and seat_ids(self.driver) is None:
            raise ValueError("TrainSettings.population_seat: seats a population run or an id "
                             "list; for one person set driver='human:<id>'")
        if self.dro_step > 0 and seat_ids(self.driver) is None:
            raise ValueError("TrainSettings.dro_step: weights drivers against one another, so "
                             "it needs several (driver='population' or a comma list of ids)")
        check_hold_periods(self.hold_periods, "TrainSettings.hold_periods")
        for name in ("timesteps", "n_envs", "checkpoint_every", "n_steps", "batch_size",
                     "n_epochs", "torch_threads", "bc_rounds", "bc_steps", "bc_epochs",
                     "net_arch"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainSettings.{name}: must be >= 1")
        if seat_ids(self.driver) is None:  # validates: a clear error before any work
            parse_seat(self.driver, allow_bare_id=True)


def seat_ids(driver: str) -> list[int] | None:
    """Study ids of a population setting, or None for a single seat specification.

    :raises ValueError: on an id outside 1..18
    """
    text = str(driver).strip()
    if text == "population":
        return [i for i in range(1, 19) if i not in HELD_OUT_DRIVERS]
    if "," in text:
        ids = [int(x) for x in text.split(",") if x.strip()]
        bad = [i for i in ids if not 1 <= i <= 18]
        if bad:
            raise ValueError(f"driver ids {bad} are not study drivers (1..18)")
        return ids
    return None


def seat_model(driver: str, env_config: dict[str, Any] | None = None) -> Any:
    """The fitted model in a single seat (``koopman:<id>``, a model file or object), else
    None: what the warm start's MPC teacher predicts with (the population model for the
    others)."""
    from koopenv.drivers.koopman import KoopmanDriverModel
    from koopenv.envs import models

    if seat_ids(driver) is not None:
        return None
    seat = parse_seat(driver, allow_bare_id=True)
    if seat.kind == "model_file":
        return KoopmanDriverModel.load(seat.path)
    if seat.kind == "model":
        return seat.obj
    if seat.kind == "koopman":
        cfg = env_config or {}
        return models.koopman_driver(seat.driver_id,
                                     route=models.resolve_route(cfg.get("route")),
                                     seed=cfg.get("study_seed", 0))
    return None


class MultiDriverVecEnv(ArrayVecEnv):
    """Several batched envs, each with its own seat, as one SB3 ``VecEnv``.

    :param parts: the envs; env indices run through them in order
    """

    def __init__(self, parts: list[VecEnv]) -> None:
        self.parts = parts
        self._sizes = [p.num_envs for p in parts]
        self._bounds = np.cumsum([0] + self._sizes)
        self.render_mode = None
        super().__init__(int(sum(self._sizes)), parts[0].observation_space,
                         parts[0].action_space)

    def reset(self):
        obs = np.concatenate([p.reset() for p in self.parts])
        self.reset_infos = [i for p in self.parts for i in p.reset_infos]
        return obs

    def seed(self, seed: int | None = None):
        return [s for j, p in enumerate(self.parts)
                for s in p.seed(None if seed is None else seed + int(self._bounds[j]))]

    def step_async(self, actions: np.ndarray) -> None:
        for j, p in enumerate(self.parts):
            p.step_async(actions[self._bounds[j]:self._bounds[j + 1]])

    def step_wait(self):
        outs = [p.step_wait() for p in self.parts]
        return (np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs]),
                np.concatenate([o[2] for o in outs]), [i for o in outs for i in o[3]])

    def close(self) -> None:
        for p in self.parts:
            p.close()



class AdviceChangeCost(VecEnvWrapper):
    """Subtracts ``cost * offset_range_mps * |a_t - a_(t-1)|`` from every reward: the price of
    changing the shown offset (:data:`agents.common.ADVICE_CHANGE_COST`). Each episode
    starts from offset 0 (the DP profile, what the env shows at reset).

    :param venv: the SpeedAdvisory VecEnv (offset action mode)
    :param cost: cost units per m/s of change
    :param offset_range_mps: the env's ``offset_range_mps``
    """

    def __init__(self, venv: VecEnv, cost: float, offset_range_mps: float) -> None:
        super().__init__(venv)
        self.scale = float(cost) * float(offset_range_mps)
        self.prev = np.zeros(venv.num_envs)
        self.now = np.zeros(venv.num_envs)

    def reset(self) -> np.ndarray:
        self.prev[:] = 0.0
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self.now = np.clip(np.asarray(actions, dtype=float).reshape(self.num_envs), -1.0, 1.0)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        rewards = rewards - self.scale * np.abs(self.now - self.prev)
        self.prev = np.where(dones, 0.0, self.now)
        return obs, rewards, dones, infos


class DPProgressShaping(VecEnvWrapper):
    """Adds the progress term ``Phi(s') - Phi(s)``, ``Phi(s) = -C_dp(s)``, to every reward.

    ``C_dp(s)`` is the DP profile's cost-to-go from ``s`` (:func:`dp_cost_to_go`), read at
    the observed position (observation 0 times the route length); at an episode's end the
    terminal observation's position is used, and the next episode starts from its own.

    :param venv: the SpeedAdvisory VecEnv (observation 0 = position / route length)
    :param config: ``route``, ``soc0``, ``gamma`` (the cost's) of the env
    """

    def __init__(self, venv: VecEnv, **config: Any) -> None:
        super().__init__(venv)
        self.s_grid, self.ctg = dp_cost_to_go(**config)
        self.length = float(self.s_grid[-1])
        self.phi = np.zeros(venv.num_envs)

    def potential(self, obs: np.ndarray) -> np.ndarray:
        """``Phi = -C_dp(position)`` for a batch of observations."""
        return -np.interp(np.asarray(obs)[:, 0] * self.length, self.s_grid, self.ctg)

    def reset(self) -> np.ndarray:
        obs = self.venv.reset()
        self.phi = self.potential(obs)
        return obs

    def step_wait(self):
        obs, rew, done, infos = self.venv.step_wait()
        last = obs.copy()
        for i in np.flatnonzero(done):
            last[i] = infos[i]["terminal_observation"]
        phi_new = self.potential(last)
        shaped = rew + (phi_new - self.phi).astype(np.float32)
        self.phi = np.where(done, self.potential(obs), phi_new)
        return obs, shaped, done, infos


def dp_cost_to_go(route: Any = None, soc0: float = 0.40, gamma: float = 0.5,
                  **_: Any) -> tuple[np.ndarray, np.ndarray]:
    """The DP profile's cost-to-go ``C_dp(s)`` on its grid: ``(s, C)`` (``C[-1] = 0``).

    Priced by :func:`koopenv.advisory.evaluate_profile_cost` (the DP's stage cost).
    """
    from koopenv.advisory import evaluate_profile_cost
    from koopenv.envs import models

    route = models.resolve_route(route)
    prof = models.dp_profile(route, soc0, gamma)
    priced = evaluate_profile_cost(route, prof.s, prof.v, gamma=gamma, soc0=soc0)
    cum = np.concatenate(([0.0], np.cumsum(priced.stage)))
    return np.asarray(prof.s, dtype=float), cum[-1] - cum


def driver_counts(ids: Sequence[int], n_envs: int) -> list[int]:
    """Envs per driver of a population env: ``n_envs`` dealt round-robin over ``ids``."""
    return [len(range(j, n_envs, len(ids))) for j in range(len(ids))]


def row_drivers(ids: Sequence[int], n_envs: int) -> list[int]:
    """The driver of each env of :func:`make_vec_env`'s population env, in env order."""
    return [i for i, c in zip(ids, driver_counts(ids, n_envs), strict=True) for _ in range(c)]


def make_vec_env(driver: str, n_envs: int, seed: int, *, hold_periods: int = 1,
                 population_seat: str = "koopman", **config: Any) -> VecEnv:
    """The training env: one batched env, or one per driver for a population.

    :param driver: see :attr:`TrainSettings.driver`
    :param n_envs: total number of episodes stepped together
    :param seed: env ``i`` is seeded ``seed + i``
    :param hold_periods: decision periods per step (:attr:`TrainSettings.hold_periods`)
    :param population_seat: who sits in a population's seats
        (:attr:`TrainSettings.population_seat`)
    :param config: further env configuration
    """
    ids = seat_ids(driver)
    if ids is None:
        venv: VecEnv = SB3SpeedAdvisoryVecEnv(
            n_envs, driver=parse_seat(driver, allow_bare_id=True).env_value,
            hold_periods=hold_periods, **config)
    else:
        counts = driver_counts(ids, n_envs)
        venv = MultiDriverVecEnv([SB3SpeedAdvisoryVecEnv(c, driver=f"{population_seat}:{i}",
                                                         hold_periods=hold_periods, **config)
                                  for i, c in zip(ids, counts, strict=True) if c > 0])
    venv.seed(seed)
    # the adapter reports SB3's episode statistics itself; the population's wrapper of
    # several adapters does not say so, so a VecMonitor does it there
    return venv if ids is None else VecMonitor(venv)


class TqdmCallback(BaseCallback):
    """A tqdm bar over timesteps, with the mean episode return (SB3's bar needs ``rich``).

    :param total: the timestep count the run ends at (SB3 rounds a PPO run up to whole
        rollouts: :func:`learn_total`)
    """

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar = None

    def _on_training_start(self) -> None:
        self.bar = progress_bar(total=self.total, initial=self.model.num_timesteps,
                                unit="step", desc="training")

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        buf = self.model.ep_info_buffer
        if buf:
            self.bar.set_postfix(ep_return=f"{np.mean([e['r'] for e in buf]):.1f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def learn_total(st: TrainSettings, done: int, remaining: int, num_envs: int) -> int:
    """The timestep count ``model.learn(remaining)`` ends at: PPO collects whole rollouts of
    ``n_steps`` per env, SAC one step per env at a time.

    :param st: settings
    :param done: timesteps already trained
    :param remaining: timesteps asked for
    :param num_envs: envs of the training env
    """
    chunk = st.n_steps * num_envs if st.algo == "ppo" else num_envs
    return done + -(-remaining // chunk) * chunk


TRIP_STATS = {"trip/cost": "cost", "trip/time_s": "elapsed_s", "trip/eq_fuel_g": "eqf_g"}
"""Figures of every finished training episode logged by :class:`TripStatsCallback`, by the
env's ``info`` key: the trip cost ``J`` without penalties (the DP's currency), trip time [s],
equivalent fuel [g]."""


class TripStatsCallback(BaseCallback):
    """Logs the project's own figures of the training episodes, means per log dump: trip cost,
    time, equivalent fuel (:data:`TRIP_STATS`), red lights and stop signs run, the share of
    episodes that reached the end of the route and the share the runaway guard truncated."""

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if not done:
                continue
            for key, field in TRIP_STATS.items():
                self.logger.record_mean(key, float(info[field]))
            viol = info["violations"]
            self.logger.record_mean("trip/red_light", float(viol["red_light"]))
            self.logger.record_mean("trip/stop_sign", float(viol["stop_sign"]))
            self.logger.record_mean("trip/finished",
                                    float(not info.get("TimeLimit.truncated", False)))
            self.logger.record_mean("trip/runaway", float(info.get("runaway", False)))
        return True


class ResumeWarning(UserWarning):
    """A resumed run could not use what it found (a damaged checkpoint, no checkpoint)."""


CHECKPOINT_MEMBERS = ("data", "policy.pth")
"""Members every SB3 checkpoint zip holds (a truncated zip whose tail is the torch archive
of one of its ``.pth`` members opens as a zip without them)."""


def checkpoints(out: str | Path, algo: str) -> list[Path]:
    """All ``<algo>_<steps>_steps.zip`` under ``out/checkpoints``, newest (most steps) first.

    :param out: the run's output folder
    :param algo: ``"ppo"`` or ``"sac"``
    """
    found = []
    for path in (Path(out) / "checkpoints").glob(f"{algo}_*_steps.zip"):
        m = re.fullmatch(rf"{algo}_(\d+)_steps\.zip", path.name)
        if m:
            found.append((int(m.group(1)), path))
    return [path for _, path in sorted(found, reverse=True)]


def checkpoint_problem(path: str | Path) -> str | None:
    """Why the SB3 zip ``path`` cannot be loaded, or None if it is whole.

    Checks the archive's structure and every member's CRC, and that it holds
    :data:`CHECKPOINT_MEMBERS` with a JSON ``data``; reads the file once, loads nothing.

    :param path: a checkpoint zip
    """
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            missing = [m for m in CHECKPOINT_MEMBERS if m not in names]
            if missing:
                return f"missing member(s) {', '.join(missing)}: truncated, or not an SB3 zip"
            bad = z.testzip()
            if bad is not None:
                return f"member {bad} fails its CRC check"
            json.loads(z.read("data"))
    except zipfile.BadZipFile as e:
        return f"not a readable zip ({e})"
    except (OSError, EOFError, ValueError) as e:  # short reads, bad JSON, bad compression
        return f"unreadable ({type(e).__name__}: {e})"
    return None


def latest_checkpoint(out: str | Path, algo: str) -> Path | None:
    """Newest checkpoint zip under ``out/checkpoints`` that is whole (None if there is none).

    Each newer damaged one is skipped with a :class:`ResumeWarning` naming it and why
    (:func:`checkpoint_problem`). A SAC checkpoint's replay buffer is not checked here
    (:func:`train` does, by loading it).

    :param out: the run's output folder
    :param algo: ``"ppo"`` or ``"sac"``
    """
    for path in checkpoints(out, algo):
        problem = checkpoint_problem(path)
        if problem is None:
            return path
        _warn_skipped(path, problem, stacklevel=3)
    return None


def replay_buffer_path(checkpoint: Path, algo: str) -> Path:
    """The replay buffer file SB3's checkpoint callback writes beside ``checkpoint``."""
    return checkpoint.with_name(checkpoint.name.replace(f"{algo}_", f"{algo}_replay_buffer_", 1)
                                .replace("_steps.zip", "_steps.pkl"))


def _warn_skipped(path: Path, problem: str, *, stacklevel: int) -> None:
    """Warn that ``path`` is passed over; ``stacklevel`` counts from the caller."""
    warnings.warn(f"resume: skipping checkpoint {path}: {problem}; trying an older one",
                  ResumeWarning, stacklevel=stacklevel + 1)


class AtomicCheckpointCallback(CheckpointCallback):
    """SB3's :class:`CheckpointCallback` with every file written whole or not at all.

    SB3 writes the zip in place, so a kill mid-write leaves a truncated zip under the final
    name. Here each file is serialised in memory and written by
    :func:`koopenv.atomic.write_atomic` (temporary file, fsync, ``os.replace``). The replay
    buffer is written before the zip: a kill between the two leaves an orphan buffer (harmless,
    overwritten next time), never a readable zip without its buffer. VecNormalize statistics
    are not saved (training uses no ``VecNormalize``).
    """

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
                buf = io.BytesIO()
                self.model.save_replay_buffer(buf)
                write_atomic(self._checkpoint_path("replay_buffer_", extension="pkl"),
                             buf.getvalue())
            save_atomic(self.model, Path(self._checkpoint_path(extension="zip")))
        return True


def save_atomic(model: Any, path: Path) -> Path:
    """``model.save(path)``, written whole or not at all (see :class:`AtomicCheckpointCallback`).

    :param model: an SB3 model
    :param path: destination zip; its folder is created if needed
    :return: the path written
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    model.save(buf)
    return write_atomic(path, buf.getvalue())


class ContinuedCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV output, optionally continuing an existing file.

    SB3's :class:`CSVOutputFormat` opens with ``"w+"`` and so empties the file. With
    ``append=True`` an existing non-empty file is opened for update at its end and its header
    becomes the column list, so new rows line up under it; a key the file has not seen yet
    widens the header and pads the old rows (SB3's own handling, which rewrites from the top:
    safe in ``"r+"`` because the content only grows).

    :param filename: the CSV file
    :param append: continue the file rather than start it afresh
    """

    def __init__(self, filename: str | Path, *, append: bool = False) -> None:
        path = Path(filename)
        header = _csv_header(path) if append else None
        # SB3's own attributes, set here since its __init__ would truncate the file.
        self.file = open(path, "r+" if header else "w+")
        self.file.seek(0, io.SEEK_END)
        self.keys: list[str] = list(header or [])
        self.separator = ","
        self.quotechar = '"'


def _csv_header(path: Path) -> list[str] | None:
    """The first row of a CSV file, None if the file is missing or empty."""
    if not path.is_file():
        return None
    with path.open(newline="") as f:
        return next(csv.reader(f), None) or None


def continue_progress_csv(path: Path, *, upto: int, legacy: Path | None = None
                          ) -> tuple[int, int]:
    """Prepare ``path`` for a run resumed at ``upto`` timesteps.

    Keeps the header and every row with ``time/total_timesteps <= upto`` (rows logged after the
    checkpoint describe training the resumed run redoes) and rewrites the file atomically. A
    row that cannot be a logged row -- another number of fields than the header (a write cut
    off by a kill), a step that is not a number or not above the row before, or a last line
    without its newline (a write cut off) -- is dropped too, and counted apart. When
    ``path`` is missing or empty and ``legacy`` holds rows, those rows are the history.

    :param path: the run's ``logs/progress.csv``
    :param upto: the checkpoint's timesteps
    :param legacy: an older location of the same CSV (``tb/progress.csv``)
    :return: ``(late, damaged)``: rows dropped as logged after the checkpoint, and as damaged
    """
    source = path
    if _csv_header(path) is None:
        if legacy is None or _csv_header(legacy) is None:
            return 0, 0
        source = legacy
    text = source.read_text()
    lines = text.splitlines(keepends=True)
    torn = 1 if len(lines) > 1 and not lines[-1].endswith("\n") else 0
    header, *rows = [r for r in csv.reader(lines[:len(lines) - torn]) if r]
    col = header.index("time/total_timesteps") if "time/total_timesteps" in header else None

    def step(row: list[str]) -> float | None:
        """The row's step (-inf where none is logged), None if the row is damaged."""
        if len(row) != len(header):
            return None
        if col is None or row[col] == "":
            return -np.inf  # no step recorded: nothing says it is too late
        try:
            value = float(row[col])
        except ValueError:
            return None
        return value if np.isfinite(value) else None

    kept, late, damaged, last = [], 0, torn, -np.inf
    for row in rows:
        t = step(row)
        if t is None or (t != -np.inf and t <= last):
            damaged += 1
        elif t > upto:
            late += 1
        else:
            kept.append(row)
            last = max(last, t)
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows([header, *kept])
    write_atomic(path, out.getvalue())
    return late, damaged


def _move_aside(path: Path) -> Path | None:
    """Rename a non-empty ``path`` to the first free ``<stem>.old-<n><suffix>``; its new name."""
    if _csv_header(path) is None:
        return None
    n = 1
    while (dest := path.with_name(f"{path.stem}.old-{n}{path.suffix}")).exists():
        n += 1
    path.replace(dest)
    return dest


def tensorboard_available() -> bool:
    """Whether the ``tensorboard`` package is installed (SB3 needs it for TB logs)."""
    import importlib.util

    return importlib.util.find_spec("tensorboard") is not None


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC

    return {"ppo": PPO, "sac": SAC}[algo]


def _new_model(st: TrainSettings, venv: VecEnv):
    cls = _algo_class(st.algo)
    policy_kwargs = {"log_std_init": st.log_std_init, "net_arch": [st.net_arch] * 2}
    common = {"learning_rate": st.learning_rate, "gamma": step_gamma(st), "seed": st.seed,
              "device": "cpu", "verbose": 0, "batch_size": st.batch_size}
    if st.algo == "ppo":
        model = cls("MlpPolicy", venv, n_steps=st.n_steps, n_epochs=st.n_epochs,
                    gae_lambda=st.gae_lambda, clip_range=st.clip_range, ent_coef=st.ent_coef,
                    target_kl=st.target_kl or None, policy_kwargs=policy_kwargs, **common)
    else:
        model = cls("MlpPolicy", venv, buffer_size=200_000, learning_starts=1000,
                    policy_kwargs=policy_kwargs, **common)
    setattr(model, HOLD_ATTR, st.hold_periods)
    return model


def step_gamma(st: TrainSettings) -> float:
    """The discount per policy step: ``gamma`` per period over ``hold_periods`` periods."""
    return float(st.gamma ** st.hold_periods)


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced."""

    policy_path: Path
    """The final policy (SB3 zip)."""
    timesteps: int
    """Timesteps trained in total (over all resumed runs)."""
    wall_s: float
    """Wall time of this run [s]."""
    timesteps_per_s: float
    """Throughput of this run [steps/s]."""
    resumed_from: Path | None
    """The checkpoint this run continued from."""
    warm_start: Any = None
    """:class:`agents.warmstart.WarmStartResult` of this run (None without one)."""
    skipped_checkpoints: tuple[tuple[Path, str], ...] = ()
    """Checkpoints a resume passed over, newest first, each with the reason."""


def train(st: TrainSettings, **env_config: Any) -> TrainResult:
    """Train (or resume) one advisor policy; see the module docstring for the outputs.

    With ``st.resume`` the run continues from the newest readable checkpoint (damaged ones are
    skipped with a :class:`ResumeWarning`; with none readable it starts fresh and warns so)
    and appends to ``<out>/logs/progress.csv``.

    :param st: settings
    :param env_config: further env configuration (e.g. ``max_time_s`` in tests)
    """
    import torch

    torch.set_num_threads(st.torch_threads)
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "settings.json", json.dumps(
        {"format_version": 1, "settings": dataclasses.asdict(st), "env_config": env_config},
        indent=2, default=str))
    venv = make_vec_env(st.driver, st.n_envs, st.seed, hold_periods=st.hold_periods,
                        population_seat=st.population_seat, **env_config)
    if st.shaping:
        venv = DPProgressShaping(venv, **{k: env_config[k] for k in ("route", "soc0", "gamma")
                                    if k in env_config})
    if st.change_cost > 0:
        venv = AdviceChangeCost(venv, st.change_cost,
                                EnvConfig(**env_config).offset_range_mps)
    weighting = None
    if st.dro_step > 0:
        from agents.robust import DriverWeighting, dp_baselines

        ids = seat_ids(st.driver)
        weighting = venv = DriverWeighting(venv, row_drivers(ids, st.n_envs),
                                           dp_baselines(ids, seat=st.population_seat,
                                                        **env_config), st.dro_step)
    csv_path = out / "logs" / "progress.csv"
    csv_path.parent.mkdir(exist_ok=True)
    model, ckpt, skipped = _load_checkpoint(st, venv, out) if st.resume else (None, None, [])
    if ckpt is not None:
        venv.seed(st.seed + model.num_timesteps)  # fresh episodes, not a replay of the first
        warm = None
        dropped, damaged = continue_progress_csv(csv_path, upto=model.num_timesteps,
                                                 legacy=out / "tb" / "progress.csv")
        if dropped:
            warnings.warn(f"resume: dropped {dropped} row(s) of {csv_path} logged after "
                          f"{ckpt.name} (that training is redone)", ResumeWarning, stacklevel=2)
        if damaged:
            warnings.warn(f"resume: dropped {damaged} damaged row(s) of {csv_path} (a write cut "
                          "off, or not a logged row)", ResumeWarning, stacklevel=2)
    else:
        if st.resume:
            aside = _move_aside(csv_path)
            warnings.warn(
                f"resume: no readable checkpoint in {out / 'checkpoints'}"
                + (f" ({len(skipped)} damaged, skipped)" if skipped else "")
                + "; starting a fresh run"
                + (f"; the earlier {csv_path.name} is kept as {aside}" if aside else ""),
                ResumeWarning, stacklevel=2)
        model = _new_model(st, venv)
        warm = _warm_start(st, model, venv, out, env_config)
    # One logger: the CSV in logs/, TensorBoard (if installed) in tb/. SB3's configure() takes
    # one folder for all formats, and its CSV output would empty the file on a resume.
    formats = [ContinuedCSVOutputFormat(csv_path, append=ckpt is not None)]
    if tensorboard_available():
        formats.append(make_output_format("tensorboard", str(out / "tb")))
    logger = Logger(str(csv_path.parent), formats)
    model.set_logger(logger)
    every = max(st.checkpoint_every // venv.num_envs, 1)
    callbacks: list[BaseCallback] = [AtomicCheckpointCallback(
        every, str(out / "checkpoints"), name_prefix=st.algo,
        save_replay_buffer=st.algo == "sac")]
    remaining = max(st.timesteps - model.num_timesteps, 0)
    callbacks.append(TripStatsCallback())
    if st.progress:
        callbacks.append(TqdmCallback(learn_total(st, model.num_timesteps, remaining,
                                                  venv.num_envs)))
    if warm is not None:  # the warm start's figures head the CSV
        for key, value in dataclasses.asdict(warm).items():
            if isinstance(value, int | float):
                logger.record(f"warm_start/{key}", value)
        logger.dump(model.num_timesteps)
    t0 = time.perf_counter()
    done0 = model.num_timesteps
    try:
        if remaining > 0:
            model.learn(remaining, callback=CallbackList(callbacks),
                        reset_num_timesteps=ckpt is None)
        wall = time.perf_counter() - t0
        path = save_atomic(model, out / f"{st.algo}_final.zip")
        if weighting is not None:
            write_atomic(out / "driver_weights.json", json.dumps(
                {"format_version": 1, "drivers": weighting.summary()}, indent=2))
    finally:
        logger.close()
        venv.close()
    trained = model.num_timesteps - done0
    return TrainResult(path, int(model.num_timesteps), wall,
                       trained / wall if wall > 0 else float("nan"), ckpt, warm,
                       tuple(skipped))


def _load_checkpoint(st: TrainSettings, venv: VecEnv,
                     out: Path) -> tuple[Any, Path | None, list[tuple[Path, str]]]:
    """Load the newest checkpoint of ``st.algo`` in ``out`` that loads whole.

    A zip that fails :func:`checkpoint_problem`, or (SAC) whose replay buffer is missing or
    does not unpickle, is skipped with a :class:`ResumeWarning`. A whole zip that SB3 still
    cannot load (e.g. another observation space) raises: that is no damage, and an older
    checkpoint of the same run would fail alike.

    :param st: settings (``algo`` picks the checkpoints and the class that loads them)
    :param venv: the training env the model is loaded onto
    :param out: the run's output folder
    :return: ``(model, checkpoint, skipped)``; ``(None, None, skipped)`` if none loads
    """
    skipped: list[tuple[Path, str]] = []
    for path in checkpoints(out, st.algo):
        problem = checkpoint_problem(path)
        if problem is None:
            model = _algo_class(st.algo).load(path, env=venv, device="cpu")
            if st.algo != "sac":
                return model, path, skipped
            buffer = replay_buffer_path(path, st.algo)
            if not buffer.is_file():
                problem = f"its replay buffer {buffer.name} is missing"
            else:
                try:
                    model.load_replay_buffer(buffer)
                    return model, path, skipped
                except (EOFError, pickle.UnpicklingError, ValueError, OSError) as e:
                    problem = f"its replay buffer {buffer.name} is unreadable ({e})"
        skipped.append((path, problem))
        _warn_skipped(path, problem, stacklevel=3)  # the caller of train()
    return None, None, skipped


def _warm_start(st: TrainSettings, model: Any, venv: VecEnv, out: Path,
                env_config: dict[str, Any]) -> Any:
    """Run the warm start of ``st`` on a fresh model; save it as ``<out>/bc_init.zip``.

    A saved zip as ``st.warm_start`` only loads its weights into the model (nothing is
    returned: no DAgger ran)."""
    if st.warm_start == "none":
        return None
    if st.warm_start not in WARM_STARTS:
        model.set_parameters(st.warm_start, exact_match=True, device="cpu")
        save_atomic(model, out / "bc_init.zip")
        return None
    from agents.warmstart import dagger_warm_start

    res = dagger_warm_start(model, venv, env_config, rounds=st.bc_rounds,
                            steps_per_round=st.bc_steps, epochs=st.bc_epochs,
                            lr=st.bc_learning_rate, batch_size=st.batch_size,
                            gamma=step_gamma(st),
                            seed=st.seed, progress=st.progress,
                            teacher_model=seat_model(st.driver, env_config),
                            change_cost=st.change_cost)
    save_atomic(model, out / "bc_init.zip")
    write_atomic(out / "warm_start.json", json.dumps(
        {"format_version": 1, **dataclasses.asdict(res)}, indent=2))
    venv.seed(st.seed + res.samples)  # PPO starts on fresh episodes
    return res


class PolicyAdvisor:
    """A trained SB3 policy as an advisor (deterministic actions).

    A policy trained with a hold (:attr:`TrainSettings.hold_periods`, saved in the zip as
    :data:`HOLD_ATTR`) is held the same way here (:class:`agents.common.hold.HeldAdvisor`):
    each row is asked for a new action at its episode's start (:meth:`bind`, or SB3's
    ``episode_start``) and every ``hold_periods`` calls after.

    A policy saved with a signal shield margin (:data:`agents.common.shield.SHIELD_ATTR`, set
    by the selection, :mod:`agents.selection`) is shielded with it
    (:class:`agents.common.shield.SignalShield`): a slowing offset is shown only on the way
    to a red light, elsewhere the DP advice.

    :param path: SB3 zip
    :param name: label in results
    :param shield_margin_s: the shield's margin [s] (0: none); None takes the policy's own
    """

    action_mode = "offset"

    def __init__(self, path: str | Path, name: str = "ppo",
                 shield_margin_s: float | None = None) -> None:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"policy {path} does not exist; train it with "
                                    "scripts/train_advisor.py (see agents/policies/README.md)")
        algo = "sac" if path.name.startswith("sac") else "ppo"
        meta = _zip_algo(path)
        self.model = _algo_class(meta or algo).load(path, device="cpu")
        self.name = name
        self.path = path
        self.hold_periods = check_hold_periods(getattr(self.model, HOLD_ATTR, 1),
                                               f"{path}: {HOLD_ATTR}")
        """Decision periods each action is held for [-] (1: unheld)."""
        self._held = HeldAdvisor(self.model, self.hold_periods)
        self.shield_margin_s = float((getattr(self.model, SHIELD_ATTR, 0.0) or 0.0)
                                     if shield_margin_s is None else shield_margin_s)
        """The signal shield's margin saved with the policy [s] (0: unshielded;
        :mod:`agents.common.shield`)."""
        self._advisor = (self._held if self.shield_margin_s == 0 else
                         SignalShield(self._held, self.shield_margin_s))

    def bind(self, env: Any) -> None:
        """Start a new evaluation: every row's next call asks the policy."""
        self._advisor.bind(env)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """SB3's ``predict``; deterministic by default; held as trained. A policy trained
        without traffic, run in an env with it, is shown the observation without the traffic
        columns (:data:`koopenv.envs.traffic.TRAFFIC_OBS_NAMES`, the last ones): it advises
        blind to the leader, as the DP advice does."""
        observation = self._traffic_blind(observation)
        if self.hold_periods == 1 and self.shield_margin_s == 0:
            return self.model.predict(observation, state, episode_start, deterministic)
        return self._advisor.predict(observation, state, episode_start, deterministic)


    def _traffic_blind(self, observation):
        from koopenv.envs.traffic import TRAFFIC_OBS_NAMES

        obs = np.asarray(observation)
        trained = self.model.observation_space.shape[0]
        if obs.shape[-1] == trained + len(TRAFFIC_OBS_NAMES):
            return obs[..., :trained]
        return observation


def write_shield_margin(path: str | Path, margin_s: float) -> None:
    """Save a signal shield margin [s] into a policy zip (:data:`SHIELD_ATTR`; 0: none), so
    that :class:`PolicyAdvisor` applies it wherever the zip is loaded.

    :param path: an SB3 zip (rewritten in place)
    :param margin_s: margin [s], >= 0
    :raises ValueError: on a negative or non-finite margin
    """
    margin_s = check_margin(margin_s, "write_shield_margin: margin_s")
    path = Path(path)
    model = _algo_class(_zip_algo(path) or "ppo").load(path, device="cpu")
    setattr(model, SHIELD_ATTR, margin_s)
    model.save(path)


def _zip_algo(path: Path) -> str | None:
    """``"ppo"``/``"sac"`` from an SB3 zip's JSON ``data`` (its policy class), if readable."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    text = json.dumps(data.get("policy_class", ""))
    return "sac" if "sac" in text.lower() else "ppo"


def shipped_policy(kind: str) -> PolicyAdvisor:
    """A shipped PPO policy: ``"personalised_17"``, ``"personalised_18"`` or ``"population"``."""
    if kind not in SHIPPED_POLICIES:
        raise ValueError(f"unknown shipped policy {kind!r}; valid: {sorted(SHIPPED_POLICIES)}")
    return PolicyAdvisor(SHIPPED_POLICIES[kind], name=f"ppo_{kind}")
