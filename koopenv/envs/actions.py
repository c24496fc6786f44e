"""Checking the advisor's actions before they touch an episode.

An action that is not a finite number is a bug in the advisor, and letting it through corrupts
the episode silently: a NaN offset makes a NaN advisory, the seated driver's commands and every
later reward NaN, while the observation stays finite (it is clipped) so the agent never sees
it. Both envs therefore check the whole batch first and raise :class:`InvalidActionError`
naming what is wrong; nothing of the episode has changed when it is raised, so the env can be
stepped again with a good action.

Accepted: real numbers of any numeric dtype (integers and bools are cast), of shape ``()``,
``(1,)`` or ``(1, 1)`` in the single env and ``(N,)`` or ``(N, 1)`` in a vector env of N;
values outside ``[-1, 1]`` are clipped (the action space's bounds), ``nan`` and ``+-inf`` are
errors.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray


class ActionBox(spaces.Box):
    """The advisor's action space: ``Box(-1, 1, shape, float32)``.

    Its :meth:`sample` makes the draw :class:`gymnasium.spaces.Box` makes for coordinates
    bounded on both sides, one ``uniform(-1, 1)`` call on the space's generator, without
    Box's per-call sorting of the coordinates by the kind of their bounds and with the bounds
    as numbers rather than arrays; so it gives the same samples under the same seed
    (``tests/envs/test_actions.py``) in a fraction of the time (1.9 us against 16.4 us a
    call, measured in one process). Random advice is what Gymnasium's ``benchmark_step``,
    random baselines and smoke runs sample every step. A ``mask`` or ``probability`` goes to
    Box, which refuses it.

    :param shape: ``(1,)`` for one env, ``(N, 1)`` for a vector env of N
    :param seed: seed of the space's generator (Box's)
    """

    def __init__(self, shape: tuple[int, ...] = (1,), seed: Any = None):
        super().__init__(-1.0, 1.0, shape, np.float32, seed=seed)

    def sample(self, mask: None = None, probability: None = None) -> NDArray[np.float32]:
        if mask is not None or probability is not None:
            return super().sample(mask, probability)
        return self.np_random.uniform(-1.0, 1.0, self.shape).astype(np.float32)


class InvalidActionError(ValueError):
    """An action that is not a finite real number, or a batch of the wrong shape."""


def check_actions(action: Any, n: int) -> NDArray[np.float64]:
    """The actions of ``n`` envs as a float array of shape ``(n,)``, or an error.

    :param action: what the advisor passed to ``step``
    :param n: number of envs (1 for the single env)
    :raises InvalidActionError: on ``None``, a non-numeric dtype, a shape other than the
        accepted ones (module docstring), or a non-finite value
    """
    if (n == 1 and type(action) is np.ndarray and action.shape == (1,)
            and action.dtype.kind == "f"):  # the common case of the single env, quickly
        value = float(action[0])
        if math.isfinite(value):
            return np.array([value])
    elif (type(action) is np.ndarray and action.dtype.kind == "f"
          and action.shape in ((n,), (n, 1))):  # a batch from a policy, quickly
        out = action.astype(np.float64).reshape(n)
        if np.isfinite(out).all():
            return out
    if action is None:
        raise InvalidActionError("action is None; expected a number in [-1, 1] per env")
    arr = np.asarray(action)
    if arr.dtype.kind not in "biuf":
        raise InvalidActionError(f"action must be real numbers, got dtype {arr.dtype} "
                                 f"({type(action).__name__})")
    accepted = [(n,), (n, 1)] + ([(), (1, 1)] if n == 1 else [])
    if arr.shape not in accepted:
        raise InvalidActionError(f"action has shape {arr.shape}; expected one of "
                                 f"{', '.join(str(s) for s in accepted)} for {n} env(s)")
    out = arr.astype(np.float64).reshape(n)
    bad = ~np.isfinite(out)
    if bad.any():
        rows = np.flatnonzero(bad)
        where = "" if n == 1 else f" in env(s) {rows[:10].tolist()}" + \
            (" ..." if rows.size > 10 else "")
        raise InvalidActionError(f"action must be finite, got {out[rows[0]]!r}{where}")
    return out


def check_hold_periods(periods: Any, owner: str) -> int:
    """``periods`` (decision periods an action is held) as an int, if it is an int >= 1.

    :param periods: decision periods per hold
    :param owner: what is being set, for the message (``"hold_periods"``, ...)
    :raises ValueError: on anything else (a bool, a float, a string, 0 or less)
    """
    if isinstance(periods, bool) or not isinstance(periods, int | np.integer) or periods < 1:
        raise ValueError(f"{owner} must be an int >= 1, got {periods!r}")
    return int(periods)
