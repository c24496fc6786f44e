r"""The advice a person *takes*: a static map in front of the Koopman model (Hammerstein form).

Why
    The paper's model is driven by the displayed advisory, ``u = v_ref``, so it answers a cut
    of 5 m/s five times as strongly as a cut of 1 m/s. People do not: compliance with
    advisory and limit speeds falls as the advice moves away from the speed the person wants
    (Lai & Carsten 2012, intelligent speed adaptation; Hellinga & Mandelzys 2011, variable
    speed limits; Jamson et al. 2015, eco-driving support), and nobody follows advice far
    above the limit. A model fitted only on the DP trip never sees this, and one fitted on
    perturbed advice with a linear input learns an average that is wrong at both ends:
    on the default study it answered an offset of -0.6 (x 5 m/s) with 5-7x the person's
    change of trip cost.

The map
    With the perceived cap ``c`` (:func:`perceived_cap`) and the person's wish
    ``w = wish_ratio * c``, the advice ``v_ref`` is taken as

    .. math::

        u = \begin{cases}
            w - \min(\delta, \kappa) - \sigma_b \max(\delta - \kappa, 0), & v_{ref} < w,
                \quad \delta = w - v_{ref} \\
            w + \sigma_a (v_{ref} - w), & v_{ref} \ge w
        \end{cases}

    a cut up to ``kappa = full_cut_mps`` is taken in full, the rest of it only in the share
    ``sigma_b = far_share``; advice above the wish is taken in the share
    ``sigma_a = above_share``. The map is continuous and non-decreasing in ``v_ref``; with a
    ``full_cut_mps`` beyond any cut and ``above_share = 1`` it is the identity (a model
    without a map, ``advice_map_ = None``, is the paper's). Its
    four numbers are fitted with the operator (:func:`koopenv.data.fitting.fit_advice_map`),
    so the form is a prior on *how* compliance falls off, not on how much.

The map is stored with the model (:attr:`koopenv.drivers.koopman.KoopmanDriverModel.advice_map_`)
and applied by the environment's Koopman seat once per decision period, to the advice it
shows, before the operator's input term (:class:`koopenv.envs.fleet.Fleet`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numba import njit

from koopenv.drivers.road import RoadSensor, RoadTables, limit_and_cap
from koopenv.jit import INLINE, JIT
from koopenv.npscalar import np_maximum, np_minimum, searchsorted_right

PARAM_NAMES = ("wish_ratio", "full_cut_mps", "far_share", "above_share")
"""The map's parameters, in the order of :meth:`AdviceMap.as_array`."""

PARAM_BOUNDS = ((0.5, 2.0), (0.0, 20.0), (0.0, 1.5), (0.0, 1.5))
"""Bounds of the fitted parameters: a wish between half and twice the cap [-], a fully taken
cut up to 20 m/s [m/s], shares up to 1.5 [-] (people may over-react to advice)."""

CAP_ENVELOPE_DECEL_MPS2 = 1.9
"""Deceleration of the braking envelope under which a lower cap ahead (a turn, a lower
limit) lowers the cap a driver heeds [m/s^2]: the planned-stop deceleration of the study's
average style (:data:`koopenv.drivers.human.STYLE_TABLE`; Treiber & Kesting, *Traffic Flow
Dynamics*, 2013: comfortable 1.5-2 m/s^2). The people lower their wish the same way, each
under their own stop deceleration."""


@njit(**INLINE)
def perceived_cap_row(tables: RoadTables, s: float) -> float:
    """The cap a driver heeds at ``s`` [m/s]: the cap here (``Route.speed_cap_at``: the
    limit, lowered at turns), lowered to ``sqrt(c_j^2 + 2 b d_j)`` for every lower cap
    ``c_j`` at distance ``d_j`` ahead (``b`` = :data:`CAP_ENVELOPE_DECEL_MPS2`): the speed
    from which a comfortable braking still reaches it.

    :param tables: the route's arrays (:attr:`koopenv.drivers.road.RoadSensor.tables`)
    :param s: position [m]
    """
    cap = limit_and_cap(tables, s)[1]
    two_b = 2.0 * CAP_ENVELOPE_DECEL_MPS2
    j = searchsorted_right(tables.cap_breaks, s)  # the first change of the cap ahead
    while j < tables.cap_values.size:
        d = tables.cap_breaks[j] - s
        if two_b * d >= cap * cap:  # no cap further ahead can lower it
            break
        c = tables.cap_values[j]
        cap = np_minimum(cap, math.sqrt(c * c + two_b * d))
        j += 1
    return cap


@njit(**JIT)
def _perceived_all(sensor_tables: tuple, s: np.ndarray, out: np.ndarray) -> None:
    tables = RoadTables(*sensor_tables)
    for i in range(s.shape[0]):
        out[i] = perceived_cap_row(tables, s[i])


@functools.lru_cache(maxsize=8)
def _route_tables(route: Any) -> tuple:
    return tuple(RoadSensor(route).tables)


def perceived_cap(route: Any, s_m: Any) -> np.ndarray:
    """:func:`perceived_cap_row` at positions ``s_m`` [m] of ``route`` (a
    :class:`koopenv.route.Route`) [m/s], same shape."""
    s = np.asarray(s_m, dtype=float)
    out = np.empty(s.shape)
    _perceived_all(_route_tables(route), np.ascontiguousarray(s).reshape(-1), out.reshape(-1))
    return out


def take_advice(v_ref: Any, cap: Any, params: Any) -> np.ndarray:
    """The map of the module docstring, broadcast over rows of ``params``.

    :param v_ref: displayed advice [m/s]
    :param cap: perceived cap [m/s] (:func:`perceived_cap`)
    :param params: ``(..., 4)`` rows ``(wish_ratio, full_cut_mps, far_share, above_share)``
    :return: the advice taken [m/s]
    """
    p = np.asarray(params, dtype=float)
    u, c, w, k, f, a = np.broadcast_arrays(np.asarray(v_ref, dtype=float),
                                           np.asarray(cap, dtype=float), p[..., 0], p[..., 1],
                                           p[..., 2], p[..., 3])
    out = np.empty(u.shape)
    _take_all(*(np.ascontiguousarray(x).reshape(-1) for x in (u, c, w, k, f, a)),
              out.reshape(-1))
    return out if out.ndim else out[()]


@njit(**INLINE)
def take_advice_row(v_ref: float, cap: float, wish_ratio: float, full_cut_mps: float,
                    far_share: float, above_share: float) -> float:
    """:func:`take_advice` of one advice [m/s] (the one implementation of the map; the
    env's compiled period calls it too).

    :param v_ref: displayed advice [m/s]
    :param cap: perceived cap [m/s]
    :param wish_ratio: and the rest: the parameters of :data:`PARAM_NAMES`
    """
    wish = wish_ratio * cap
    cut = wish - v_ref
    if v_ref < wish:
        return wish - np_minimum(cut, full_cut_mps) - far_share * np_maximum(
            cut - full_cut_mps, 0.0)
    return wish + above_share * (v_ref - wish)


@njit(**JIT)
def _take_all(u, cap, wish_ratio, full_cut, far_share, above_share, out) -> None:
    for i in range(u.shape[0]):
        out[i] = take_advice_row(u[i], cap[i], wish_ratio[i], full_cut[i], far_share[i],
                                 above_share[i])


@dataclass(frozen=True)
class AdviceMap:
    """The fitted map of one person (module docstring)."""

    wish_ratio: float
    """Wished speed as a share of the perceived cap [-]."""
    full_cut_mps: float
    """Cut below the wish that is taken in full [m/s]."""
    far_share: float
    """Share taken of the cut beyond ``full_cut_mps`` [-]."""
    above_share: float
    """Share taken of advice above the wish [-]."""

    def __post_init__(self) -> None:
        for name, (lo, hi) in zip(PARAM_NAMES, PARAM_BOUNDS, strict=True):
            val = getattr(self, name)
            if not (isinstance(val, int | float) and math.isfinite(val) and lo <= val <= hi):
                raise ValueError(f"AdviceMap.{name} must be a number in [{lo}, {hi}], got "
                                 f"{val!r}")

    def __call__(self, v_ref: Any, cap: Any) -> np.ndarray:
        """The advice taken [m/s] for displayed advice ``v_ref`` under perceived cap ``cap``."""
        return take_advice(v_ref, cap, self.as_array())

    def as_array(self) -> np.ndarray:
        """``(4,)`` parameters in :data:`PARAM_NAMES` order."""
        return np.array([getattr(self, k) for k in PARAM_NAMES], dtype=float)

    @classmethod
    def from_array(cls, values: Any) -> AdviceMap:
        """Inverse of :meth:`as_array`."""
        vals = [float(x) for x in np.asarray(values, dtype=float).reshape(-1)]
        if len(vals) != len(PARAM_NAMES):
            raise ValueError(f"AdviceMap needs {len(PARAM_NAMES)} values, got {len(vals)}")
        return cls(*vals)

    def to_dict(self) -> dict[str, float]:
        """Plain dict (JSON metadata of a saved model)."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> AdviceMap:
        """Inverse of :meth:`to_dict`; names the missing or unknown keys."""
        missing = set(PARAM_NAMES) - set(d)
        extra = set(d) - set(PARAM_NAMES)
        if missing or extra:
            raise ValueError(f"AdviceMap: missing keys {sorted(missing)}, unknown keys "
                             f"{sorted(extra)}")
        return cls(**{k: float(d[k]) for k in PARAM_NAMES})
