r"""The identification protocol: drives designed to show how a person answers *changed* advice.

A surrogate fitted only to trips under the eco-driving DP advice learns how its person follows
that one profile, and nothing constrains how it answers other advice; an advisor that asks
the surrogate "what if I showed this instead?" then learns the surrogate's errors. A lab that
wants a personalised advisor designs its drives for that question. Protocol
:data:`PROTOCOL_NAME` (``"koopenv-id-1"``), per person, besides the DP trip of the paper:

=====================  =================================================================
``offsets:<seed>``     :data:`N_OFFSET_TRIPS` trips of piecewise-constant offsets from the DP
                       profile (:class:`PiecewiseOffsetAdvisor`): each offset held for a
                       duration drawn uniformly from :data:`HOLD_RANGE_S` (8-20 s), its value
                       uniformly over the whole action range [-1, 1] (x ``offset_range_mps``
                       = 5 m/s, i.e. +-11 mph); the schedule is seeded per trip
``scaled:<k>``         one trip of the DP profile scaled by ``k`` (:class:`ScaledProfileAdvisor`),
                       ``k`` drawn uniformly from :data:`SCALE_RANGE`
``speed_limit``        one trip showing the speed cap (limit, lowered in turns)
=====================  =================================================================

Every trip is driven in the environment itself (:func:`koopenv.data.record_trips`), so what
the person saw is exactly what the env shows a seated driver (the DP read 1 s ahead plus the
offset, held for the decision period, clipped to [0, cap]) and the logged ``v_ref_mps`` is that
display. Signal phases come from the trip's episode seed. Which advice each trip showed is in
the recorded study's ``trips`` table (``advisor`` column).

With the defaults a person drives about 6 x 11 min = 1.1 h of identification trips beside the
paper's 11 min DP trip (18 people: 3.4 h of DP trips, about 20 h of protocol trips).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

PROTOCOL_NAME = "koopenv-id-1"
"""Name of the identification protocol (recorded in study metadata)."""
N_OFFSET_TRIPS = 4
"""Trips of piecewise-constant offsets per person [-]."""
HOLD_RANGE_S = (8.0, 20.0)
"""Range of the time an offset is held [s]: long enough for a person to settle on it (a few
of their 2-5 s tracking time constants), short enough to see many levels per trip."""
SCALE_RANGE = (0.75, 1.15)
"""Range of the factor of the scaled-profile trip [-]."""
SCHEDULE_SPAN_S = 3000.0
"""Length of a drawn offset schedule [s] (twice the env's time limit)."""


class PiecewiseOffsetAdvisor:
    """Offsets from the DP profile, piecewise constant in time, drawn from a seed.

    The protocol's advisors answer ``action_at(t_s, dp_mps, offset_range_mps)``: the action for
    drive time ``t_s`` when the env's DP reference is ``dp_mps`` (what
    :func:`koopenv.data.record_trips` asks each decision period).

    :param seed: seed of the schedule
    :param hold_s: range of the holding time of each offset [s]
    :param low: lowest action
    :param high: highest action
    """

    action_mode = "offset"

    def __init__(self, seed: int, hold_s: tuple[float, float] = HOLD_RANGE_S,
                 low: float = -1.0, high: float = 1.0) -> None:
        if not (0.0 < hold_s[0] <= hold_s[1]):
            raise ValueError(f"hold_s: need 0 < low <= high, got {hold_s!r}")
        if not -1.0 <= low <= high <= 1.0:
            raise ValueError(f"need -1 <= low <= high <= 1, got {(low, high)!r}")
        self.seed = int(seed)
        self.name = f"offsets:{self.seed}"
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x4F4646]))
        n = int(np.ceil(SCHEDULE_SPAN_S / hold_s[0])) + 1
        self.change_s = np.concatenate([[0.0], np.cumsum(rng.uniform(*hold_s, n))])
        self.levels = rng.uniform(low, high, n + 1)

    def action_at(self, t_s: np.ndarray, dp_mps: np.ndarray,
                  offset_range_mps: float) -> np.ndarray:
        """Actions for drive times ``t_s`` [s], (M,)."""
        i = np.searchsorted(self.change_s, np.asarray(t_s, dtype=float), side="right") - 1
        return self.levels[np.clip(i, 0, self.levels.size - 1)]


class ScaledProfileAdvisor:
    """The DP profile scaled by ``k`` (offset mode: ``a = (k - 1) v_dp / offset_range``).

    :param k: the factor
    """

    action_mode = "offset"

    def __init__(self, k: float) -> None:
        if not 0.0 < k <= 2.0:
            raise ValueError(f"k must be in (0, 2], got {k!r}")
        self.k = float(k)
        self.name = f"scaled:{self.k:.3f}"

    def action_at(self, t_s: np.ndarray, dp_mps: np.ndarray,
                  offset_range_mps: float) -> np.ndarray:
        """Actions for the DP speeds the env would show now [m/s], (M,)."""
        return np.clip((self.k - 1.0) * np.asarray(dp_mps) / offset_range_mps, -1.0, 1.0)


class ConstantAdvisor:
    """One action all trip long.

    :param action: the action in [-1, 1]
    :param action_mode: the env ``action_mode`` it is meant for
    :param name: what the trip's ``advisor`` column says
    """

    def __init__(self, action: float, action_mode: str, name: str) -> None:
        self.action, self.action_mode, self.name = float(action), action_mode, name

    def action_at(self, t_s: np.ndarray, dp_mps: np.ndarray,
                  offset_range_mps: float) -> np.ndarray:
        """The action for every row."""
        return np.full(len(np.atleast_1d(t_s)), self.action)


def CapAdvisor() -> ConstantAdvisor:  # noqa: N802 (reads as the advisor it builds)
    """Show the speed cap: the posted limit, lowered in turn zones (absolute mode, 1)."""
    return ConstantAdvisor(1.0, "absolute", "speed_limit")


def DPProfileAdvisor() -> ConstantAdvisor:  # noqa: N802
    """Show the DP profile unchanged (offset mode, action 0)."""
    return ConstantAdvisor(0.0, "offset", "dp")


@dataclass(frozen=True)
class IdentificationProtocol:
    """Which identification trips each person drives (see the module docstring)."""

    n_offset_trips: int = N_OFFSET_TRIPS
    """Trips of piecewise-constant offsets per person."""
    scaled_trip: bool = True
    """Drive one trip of the scaled DP profile."""
    speed_limit_trip: bool = True
    """Drive one trip showing the speed cap."""
    dp_trip: bool = False
    """Also drive the DP advice in the env (the study's paper trip is driven apart)."""
    seed: int = 0
    """Seed of the schedules, factors and episode seeds."""

    def __post_init__(self) -> None:
        if self.n_offset_trips < 0:
            raise ValueError(f"IdentificationProtocol.n_offset_trips: must be >= 0, got "
                             f"{self.n_offset_trips!r}")
        if self.seed < 0:
            raise ValueError(f"IdentificationProtocol.seed: must be >= 0, got {self.seed!r}")

    def trips(self, person: int) -> list[tuple[Any, int]]:
        """``(advisor, episode seed)`` of each trip of person ``person`` (>= 1)."""
        ss = np.random.SeedSequence([self.seed, int(person), 0x4944])
        rng = np.random.default_rng(ss)
        out: list[tuple[Any, int]] = []
        if self.dp_trip:
            out.append((DPProfileAdvisor(), int(rng.integers(2 ** 31))))
        for _ in range(self.n_offset_trips):
            out.append((PiecewiseOffsetAdvisor(int(rng.integers(2 ** 31))),
                        int(rng.integers(2 ** 31))))
        if self.scaled_trip:
            out.append((ScaledProfileAdvisor(float(rng.uniform(*SCALE_RANGE))),
                        int(rng.integers(2 ** 31))))
        if self.speed_limit_trip:
            out.append((CapAdvisor(), int(rng.integers(2 ** 31))))
        return out

    def to_dict(self) -> dict[str, Any]:
        """The settings and the protocol's name (for metadata)."""
        return {"name": PROTOCOL_NAME, "n_offset_trips": self.n_offset_trips,
                "scaled_trip": self.scaled_trip, "speed_limit_trip": self.speed_limit_trip,
                "dp_trip": self.dp_trip, "seed": self.seed}
