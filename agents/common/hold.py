"""Advice held for several decision periods: the one implementation of an action hold.

The identification protocol shows offsets from the DP profile held for 8-20 s
(``docs/identification_protocol.md``), so the surrogates' answer to *changed* advice is
checked on piecewise-constant advice. An advisor whose action is held for ``H`` periods
shows advice of that kind. :class:`HeldAdvisor` holds any advisor at evaluation;
:class:`agents.training.PolicyAdvisor` holds a policy trained with a hold
(:attr:`agents.training.TrainSettings.hold_periods`) the way it was trained, through it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from koopenv.data.protocol import HOLD_RANGE_S
from koopenv.envs.actions import check_hold_periods
from koopenv.envs.config import EnvConfig

__all__ = ["PROTOCOL_HOLD_PERIODS", "HeldAdvisor", "check_hold_periods",
           "protocol_hold_periods"]


def protocol_hold_periods(decision_period_s: float = EnvConfig.decision_period_s) -> int:
    """The identification protocol's shortest hold (:data:`koopenv.data.protocol.HOLD_RANGE_S`)
    in decision periods: the fastest-changing advice the surrogates are fitted and checked on.

    :param decision_period_s: the env's decision period [s]
    """
    return max(1, math.ceil(HOLD_RANGE_S[0] / decision_period_s - 1e-9))


PROTOCOL_HOLD_PERIODS = protocol_hold_periods()
""":func:`protocol_hold_periods` of the default env (8 periods of 1 s)."""


class HeldAdvisor:
    """An advisor whose action is held for ``periods`` decision periods.

    In the default ``offset`` mode the shown advice is then the DP profile plus an offset that
    is piecewise constant over ``periods`` seconds. Each row of a batch (each env of a vector
    env) keeps its own count: a row is asked for a new action at its episode's start and every
    ``periods`` calls after. An episode starts at :meth:`bind`, at a change of the batch size,
    and for the rows flagged in SB3's ``episode_start``. When any row is due, the inner
    advisor is asked once for the whole batch and only the due rows take its answer (the rows
    of an evaluation start together, so they are all due on the same calls).

    :param advisor: any advisor with SB3's ``predict`` (``bind`` and ``action_mode`` are passed
        through); an SB3 model itself will do
    :param periods: decision periods per hold, an int >= 1 (1: the advisor as it is)
    :raises ValueError: on a hold that is not an int >= 1
    """

    def __init__(self, advisor: Any, periods: int) -> None:
        self.periods = check_hold_periods(periods, "HeldAdvisor: periods")
        self.advisor = advisor
        self.action_mode = getattr(advisor, "action_mode", "offset")
        self._age: np.ndarray | None = None
        """Calls since each row's action was asked for (None: a new batch)."""
        self._held: np.ndarray | None = None

    def bind(self, env: Any) -> None:
        """Start a new evaluation (and bind the inner advisor if it binds)."""
        self._age = self._held = None
        if hasattr(self.advisor, "bind"):
            self.advisor.bind(env)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """SB3's ``predict``: the held actions, the inner advisor's where a hold is due."""
        obs = np.asarray(observation)
        rows = 1 if obs.ndim == 1 else len(obs)  # a single env gives one observation
        if self._age is None or len(self._age) != rows:
            self._age = np.zeros(rows, dtype=np.int64)
            self._held = None
        elif episode_start is not None:
            self._age[np.asarray(episode_start, dtype=bool).reshape(rows)] = 0
        due = self._age % self.periods == 0
        if self._held is None or due.any():
            action, _ = self.advisor.predict(observation, deterministic=deterministic)
            action = np.array(action, copy=True)
            if self._held is None:
                self._held = action
            else:
                shaped = action.reshape(rows, -1)
                self._held.reshape(rows, -1)[due] = shaped[due]
        self._age += 1
        return self._held.copy(), None
