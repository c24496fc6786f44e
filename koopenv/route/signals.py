"""Fixed-time traffic-signal timing.

A fixed-time (pre-timed) signal repeats one cycle of length ``C``: green for ``g``, yellow for
``y``, red for ``r = C - g - y``. The cycle's green starts at ``t = offset + k C``. With the
time into the cycle ``tau = (t - offset) mod C`` (in ``[0, C)``)::

    phase = GREEN   if tau < g            time_to_change = g - tau
            YELLOW  if g <= tau < g + y   time_to_change = g + y - tau
            RED     otherwise             time_to_change = C - tau

so at an exact change instant the *new* phase holds. ``time_to_change`` is the time until the
phase changes, always in ``(0, C]``. (Phase order and fixed timing as in the Highway Capacity
Manual's pre-timed signal model; yellow 3-5 s per ITE practice.)

:func:`fixed_time_phase` broadcasts over arrays; :func:`signal_phase_row` is the same clock for
one signal at one time, compiled, for per-car kernels (it gives the same numbers, bit for bit).
:func:`time_into_cycle` goes back from what a driver is shown (the phase and its time to
change, as in SPaT messages) to ``tau``, so that the rest of the cycle can be read ahead.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from koopenv.jit import INLINE
from koopenv.npscalar import np_mod

GREEN = 0
"""Phase code for green."""
YELLOW = 1
"""Phase code for yellow."""
RED = 2
"""Phase code for red."""


def fixed_time_phase(t_s: np.ndarray, cycle_s: np.ndarray, green_s: np.ndarray,
                     yellow_s: np.ndarray, offset_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Phase and time to the next change of fixed-time signals, broadcast over all arguments.

    :param t_s: time [s]
    :param cycle_s: cycle length [s], > 0
    :param green_s: green duration [s]
    :param yellow_s: yellow duration [s]
    :param offset_s: start of a green [s]
    :return: ``(phase, time_to_change_s)``: int array of GREEN/YELLOW/RED and float array [s]
    """
    tau = np.mod(np.asarray(t_s, dtype=float) - offset_s, cycle_s)
    # np.mod of a tiny negative number can round up to exactly the cycle length.
    tau = np.where(tau >= cycle_s, tau - cycle_s, tau)
    phase = np.where(tau < green_s, GREEN, np.where(tau < green_s + yellow_s, YELLOW, RED))
    return phase.astype(np.int64), _phase_end(phase, cycle_s, green_s, yellow_s) - tau


def _phase_end(phase: np.ndarray, cycle_s: np.ndarray, green_s: np.ndarray,
               yellow_s: np.ndarray) -> np.ndarray:
    """Time into the cycle [s] at which each signal's current ``phase`` ends."""
    return np.where(phase == GREEN, green_s,
                    np.where(phase == YELLOW, np.add(green_s, yellow_s), cycle_s))


def time_into_cycle(phase: np.ndarray, time_to_change_s: np.ndarray, cycle_s: np.ndarray,
                    green_s: np.ndarray, yellow_s: np.ndarray) -> np.ndarray:
    """The time into the cycle ``tau`` [s] of signals in ``phase`` with ``time_to_change_s``
    left: the inverse of :func:`fixed_time_phase` (broadcasts over arrays).

    :param phase: :data:`GREEN`, :data:`YELLOW` or :data:`RED`
    :param time_to_change_s: time until the phase changes [s]
    :param cycle_s: cycle length [s]; ``green_s``, ``yellow_s`` the green and yellow [s]
    :return: ``tau`` [s]
    :raises ValueError: on a phase code that is none of the three
    """
    phase = np.asarray(phase)
    if not np.isin(phase, (GREEN, YELLOW, RED)).all():
        raise ValueError(f"time_into_cycle: phase codes must be {GREEN}, {YELLOW} or {RED}, "
                         f"got {np.unique(phase).tolist()}")
    return _phase_end(phase, cycle_s, green_s, yellow_s) - np.asarray(time_to_change_s,
                                                                       dtype=float)


@njit(**INLINE)
def signal_phase_row(t_s: float, cycle_s: float, green_s: float, yellow_s: float,
                     offset_s: float) -> tuple[int, float]:
    """:func:`fixed_time_phase` for one signal at one time (compiled; same numbers).

    ``tau`` is numpy's remainder (:func:`koopenv.npscalar.np_mod`), so the phases
    agree with the array version to the last bit.

    :param t_s: time [s]
    :param cycle_s: cycle length [s], > 0
    :param green_s: green duration [s]
    :param yellow_s: yellow duration [s]
    :param offset_s: start of a green [s]
    :return: ``(phase, time_to_change_s)``
    """
    tau = np_mod(t_s - offset_s, cycle_s)
    if tau >= cycle_s:
        tau = tau - cycle_s
    end_yellow = green_s + yellow_s
    if tau < green_s:
        return GREEN, green_s - tau
    if tau < end_yellow:
        return YELLOW, end_yellow - tau
    return RED, cycle_s - tau
