"""Training a population policy for the driver it serves worst: soft-max weights over drivers.

PPO on several drivers' surrogates maximises the *mean* return over them, so a policy may
buy a large gain on some drivers with a loss on others. What a population advisor is judged
by is that it leaves nobody worse off than the DP advice. :class:`DriverWeighting` makes the
training objective a smooth maximum over the drivers, in the spirit of group distributionally
robust optimisation (Sagawa, Koh, Hashimoto and Liang, "Distributionally Robust Neural
Networks for Group Shifts", ICLR 2020): each driver's rewards are weighted by

    w_d = D * softmax_d(eta * e_d),

``e_d`` an exponentially weighted mean over the driver's recent training trips of its excess
trip cost ``J - J_DP,d`` over the DP advice's on the same surrogate (:func:`dp_baselines`),
``D`` the number of drivers (the weights average 1), ``eta`` the step
(:attr:`agents.training.TrainSettings.dro_step`; 0 is the plain mean). A driver whose trips
cost more than under the DP advice pulls the policy towards itself, one who gains lets go.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

BASELINE_SEEDS = tuple(range(900, 904))
"""Episode seeds of the DP-advice baseline of each driver (used by no evaluation)."""
MEMORY = 0.8
"""Weight of a driver's earlier excess when a trip of theirs ends [-]: about five trips."""


def dp_baselines(driver_ids: Sequence[int], seeds: Sequence[int] = BASELINE_SEEDS, *,
                 seat: str = "koopman", **config: Any) -> dict[int, float]:
    """Mean J of the DP advice on each driver's training seat (``<seat>:<id>``: the
    surrogate, or the person for an oracle run).

    :param driver_ids: study drivers
    :param seeds: episode seeds
    :param seat: ``"koopman"`` or ``"human"``
        (:attr:`agents.training.TrainSettings.population_seat`)
    :param config: further env configuration (the training env's)
    """
    from agents.common.fidelity import rollout_rows

    out = {}
    for i in driver_ids:
        tab, _ = rollout_rows(f"{seat}:{i}", [0.0] * len(seeds), list(seeds), **config)
        out[int(i)] = float(tab.J.mean())
    return out


class DriverWeighting(VecEnvWrapper):
    """Multiplies each env's reward by its driver's weight (see the module docstring).

    :param venv: the training env
    :param drivers: the study driver of each env, ``(num_envs,)``
    :param baseline: each driver's J under the DP advice (:func:`dp_baselines`)
    :param step: ``eta`` [1 / cost unit], > 0
    :param memory: see :data:`MEMORY`
    :raises ValueError: on a step <= 0, a memory outside [0, 1), drivers of the wrong length or
        without a baseline
    """

    def __init__(self, venv: VecEnv, drivers: Sequence[int], baseline: Mapping[int, float],
                 step: float, memory: float = MEMORY) -> None:
        super().__init__(venv)
        if not step > 0:
            raise ValueError(f"DriverWeighting: step must be > 0, got {step!r}")
        if not 0.0 <= memory < 1.0:
            raise ValueError(f"DriverWeighting: memory must lie in [0, 1), got {memory!r}")
        if len(drivers) != venv.num_envs:
            raise ValueError(f"DriverWeighting: {len(drivers)} drivers for {venv.num_envs} envs")
        missing = sorted(set(drivers) - set(baseline))
        if missing:
            raise ValueError(f"DriverWeighting: no DP baseline for drivers {missing}")
        self.ids = sorted(set(int(d) for d in drivers))
        self.group = np.array([self.ids.index(int(d)) for d in drivers])
        self.baseline = np.array([baseline[i] for i in self.ids])
        self.step_size = float(step)
        self.memory = float(memory)
        self.excess = np.zeros(len(self.ids))
        """Each driver's recent excess trip cost over the DP advice [cost units]."""
        self.trips = np.zeros(len(self.ids), dtype=np.int64)
        """Training trips finished per driver."""

    @property
    def weights(self) -> np.ndarray:
        """Each driver's reward weight (in :attr:`ids` order; mean 1)."""
        z = self.step_size * self.excess
        z = np.exp(z - z.max())
        return len(z) * z / z.sum()

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            g = self.group[i]
            e = float(infos[i]["cost"]) - self.baseline[g]
            self.excess[g] = e if self.trips[g] == 0 else (
                self.memory * self.excess[g] + (1.0 - self.memory) * e)
            self.trips[g] += 1
        return obs, (rewards * self.weights[self.group]).astype(np.float32), dones, infos

    def summary(self) -> dict[str, Any]:
        """Per driver: the recent excess over the DP advice, the weight, trips finished."""
        return {str(i): {"excess_J": float(e), "weight": float(w), "trips": int(n)}
                for i, e, w, n in zip(self.ids, self.excess, self.weights, self.trips,
                                      strict=True)}
