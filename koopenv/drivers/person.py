r"""One synthetic person's 40 Hz sample, compiled: the one implementation of the people model.

:func:`person_row` advances ONE row of a :class:`~koopenv.drivers.human.HumanDriver` by one
sample (the stages of the model are documented in :mod:`koopenv.drivers.human`): delay
buffer, attention, target (compliance, own speed, noise), speed tracking, stop signs, the
traffic-light decision, pedal lag. It is scalar code compiled with numba (``cache=True``, no
fastmath) so that other compiled code, e.g. an environment's decision period, can drive cars
sample by sample without returning to Python; :meth:`HumanDriver.step
<koopenv.drivers.human.HumanDriver.step>` loops it over the active rows (:func:`step_rows`).
With ``NUMBA_DISABLE_JIT=1`` (or through ``person_row.py_func``) the same code runs as plain
Python: the reference the compiled code is tested against. Its numbers are those of the
vectorised numpy model it replaced, bit for bit: the few numpy operations whose scalar forms
differ (``min``/``max`` with NaN, ``tanh``, ``exp``) go through :mod:`koopenv.npscalar`.

numba caches the compiled code next to each module (``__pycache__/*.nbi, *.nbc``; elsewhere if
``NUMBA_CACHE_DIR`` is set or the package folder is read-only) and checks only the source file
of each cached function: the constants read from :mod:`koopenv.drivers.human` are frozen into
the cache, so after changing one of them delete the cache (or touch this file).

**Layout.** A driver's arrays (:meth:`HumanDriver.kernel_args
<koopenv.drivers.human.HumanDriver.kernel_args>` returns them in this order, after the row
index, the perceived advisory and the road)::

    params        float64 (N, N_PARAMS)   per row, constant over a drive: columns P_*
    f             float64 (N,)            pedal state = last tractive-force command [N]
    buffer        float64 (L, N)          ring of the perceived advisory [m/s], L samples
    noise         float64 (N,)            OU perception noise [m/s]
    noise_ring    float64 (2 B, N)        standard normals, B = NOISE_BLOCK: sample k of a
                                          row's drive uses noise_ring[k % (2 B), row]
    noise_drawn   int64   (N,)            blocks of B drawn since the row's reset
    w             float64 (N,)            attention weight on the advisory [-]
    cleared_stop  float64 (N,)            position of the stop sign served last [m] (NaN)
    dwell         float64 (N,)            time at rest at the stop line [s]
    light_seen    int64   (N,)            index of the light ahead at the last sample
    decision      int8    (N,)            decision for that light (NO/STOP/GO_DECISION)
    k             int64   (N,)            samples since the row's reset
    ep_start      float64 (N, E)          inattention episode starts [s] (inf: padding)
    ep_end        float64 (N, E)          inattention episode ends [s] (-inf: padding)

Block ``j`` of a row's noise lies at ``noise_ring[(j % 2) B : (j % 2 + 1) B, row]``; a row
needs block ``k // B`` drawn before its sample ``k`` (:meth:`HumanDriver.prefetch_noise
<koopenv.drivers.human.HumanDriver.prefetch_noise>` draws them, from Python, ahead of a
compiled period of up to ``B`` samples). ``road`` is the tuple of :func:`koopenv.drivers.road.
sense_row` (the :class:`~koopenv.drivers.road.RoadAhead` fields in order).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit
from numpy.typing import NDArray

from koopenv.drivers.human import (
    ATTENTION_SHIFT_S,
    DRIVE_AXLE_WEIGHT_SHARE,
    GO_DECISION,
    MAX_DELAY_S,
    MIN_TARGET_SPEED_MPS,
    NO_DECISION,
    NOISE_BLOCK,
    POWER_LIMIT_MIN_SPEED_MPS,
    PREVIEW_MIN_SPEED_MPS,
    STOP_DECISION,
    STOP_ENVELOPE_GAIN_PER_S,
    STOP_ZONE_M,
    STOPPED_MPS,
    TYRE_ROAD_FRICTION,
    HumanParams,
)
from koopenv.jit import INLINE, JIT
from koopenv.npscalar import np_exp, np_interp, np_maximum, np_minimum, np_tanh
from koopenv.route.signals import GREEN, RED, YELLOW
from koopenv.vehicle import PHEVParams

FloatArray = NDArray[np.float64]

# ------------------------------------------------------------------- columns of ``params``
P_REACTION_DELAY = 0
"""Column: :attr:`HumanParams.reaction_delay_s` [s]."""
P_PREVIEW = 1
"""Column: :attr:`HumanParams.preview_s` [s]."""
P_SPEED_GAIN = 2
"""Column: :attr:`HumanParams.speed_gain` [-]."""
P_SPEED_OFFSET = 3
"""Column: :attr:`HumanParams.speed_offset_mps` [m/s]."""
P_TRACKING_GAIN = 4
"""Column: :attr:`HumanParams.tracking_gain_per_s` [1/s]."""
P_PREFERRED_RATIO = 5
"""Column: :attr:`HumanParams.preferred_speed_ratio` [-]."""
P_WISH_RATIO = 6
"""Column: :attr:`HumanParams.wish_speed_ratio` [-]."""
P_SLOW_TOLERANCE = 7
"""Column: :attr:`HumanParams.slow_tolerance_mps` [m/s]."""
P_FAST_TOLERANCE = 8
"""Column: :attr:`HumanParams.fast_tolerance_mps` [m/s]."""
P_LIMIT_MARGIN = 9
"""Column: :attr:`HumanParams.limit_margin_mps` [m/s]."""
P_THROTTLE_TAU = 10
"""Column: :attr:`HumanParams.throttle_tau_s` [s]."""
P_BRAKE_TAU = 11
"""Column: :attr:`HumanParams.brake_tau_s` [s]."""
P_MAX_ACCEL = 12
"""Column: :attr:`HumanParams.max_accel_mps2` [m/s^2]."""
P_MAX_DECEL = 13
"""Column: :attr:`HumanParams.max_decel_mps2` [m/s^2]."""
P_STOP_DECEL = 14
"""Column: :attr:`HumanParams.stop_decel_mps2` [m/s^2]."""
P_EMERGENCY_DECEL = 15
"""Column: :attr:`HumanParams.emergency_decel_mps2` [m/s^2]."""
P_NOISE_STD = 16
"""Column: :attr:`HumanParams.noise_std_mps` [m/s] (the noise's start value at a reset)."""
P_ROLLING_STOP = 17
"""Column: :attr:`HumanParams.rolling_stop_mps` [m/s]."""
P_STOP_DWELL = 18
"""Column: :attr:`HumanParams.stop_dwell_s` [s]."""
P_STOP_STANDOFF = 19
"""Column: :attr:`HumanParams.stop_standoff_m` [m]."""
P_YELLOW_STOP_DECEL = 20
"""Column: :attr:`HumanParams.yellow_stop_decel_mps2` [m/s^2]."""
P_INATTENTION_GAIN = 21
"""Column: :attr:`HumanParams.inattention_gain_factor` [-]."""
P_INATTENTION_PEDAL = 22
"""Column: :attr:`HumanParams.inattention_pedal_factor` [-]."""
P_FATIGUE_DELAY = 23
"""Column: :attr:`HumanParams.fatigue_delay_rate` [s/s]."""
P_FATIGUE_OFFSET = 24
"""Column: :attr:`HumanParams.fatigue_offset_rate_mps_per_s` [m/s per s]."""
P_NOISE_DECAY = 25
"""Column: the noise's decay per sample ``e^{-dt/tau_n}`` [-]."""
P_NOISE_KICK = 26
"""Column: the noise's innovation gain ``sigma_n sqrt(1 - e^{-2 dt/tau_n})`` [m/s]."""
P_THROTTLE_STEP = 27
"""Column: pedal step of an attentive person on the throttle, ``1 - e^{-dt/tau_throttle}``."""
P_BRAKE_STEP = 28
"""Column: pedal step of an attentive person on the brake, ``1 - e^{-dt/tau_brake}``."""
P_DT = 29
"""Column: the sample time ``dt`` [s]."""
P_ATTENTION_STEP = 30
"""Column: step of the attention weight per sample, ``1 - e^{-dt/ATTENTION_SHIFT_S}``."""
P_M_EFF = 31
"""Column: the vehicle's effective mass (rotating inertia included) [kg]."""
P_ROAD_LOAD_A = 32
"""Column: road-load coefficient A [N]."""
P_ROAD_LOAD_B = 33
"""Column: road-load coefficient B [N/(m/s)]."""
P_ROAD_LOAD_C = 34
"""Column: road-load coefficient C [N/(m/s)^2]."""
P_WEIGHT = 35
"""Column: the vehicle's weight ``m g`` [N]."""
P_F_ADHESION = 36
"""Column: traction limit of the driven axle ``mu m g w_front`` [N]."""
P_P_MAX = 37
"""Column: wheel-power bound on traction [W]."""
P_F_MIN = 38
"""Column: braking limit ``-mu m g`` [N]."""
N_PARAMS = 39
"""Number of columns of ``params``."""

_FIELD_COLUMNS = (
    ("reaction_delay_s", P_REACTION_DELAY), ("preview_s", P_PREVIEW),
    ("speed_gain", P_SPEED_GAIN), ("speed_offset_mps", P_SPEED_OFFSET),
    ("tracking_gain_per_s", P_TRACKING_GAIN), ("preferred_speed_ratio", P_PREFERRED_RATIO),
    ("wish_speed_ratio", P_WISH_RATIO), ("slow_tolerance_mps", P_SLOW_TOLERANCE),
    ("fast_tolerance_mps", P_FAST_TOLERANCE), ("limit_margin_mps", P_LIMIT_MARGIN),
    ("throttle_tau_s", P_THROTTLE_TAU), ("brake_tau_s", P_BRAKE_TAU),
    ("max_accel_mps2", P_MAX_ACCEL), ("max_decel_mps2", P_MAX_DECEL),
    ("stop_decel_mps2", P_STOP_DECEL), ("emergency_decel_mps2", P_EMERGENCY_DECEL),
    ("noise_std_mps", P_NOISE_STD), ("rolling_stop_mps", P_ROLLING_STOP),
    ("stop_dwell_s", P_STOP_DWELL), ("stop_standoff_m", P_STOP_STANDOFF),
    ("yellow_stop_decel_mps2", P_YELLOW_STOP_DECEL),
    ("inattention_gain_factor", P_INATTENTION_GAIN),
    ("inattention_pedal_factor", P_INATTENTION_PEDAL),
    ("fatigue_delay_rate", P_FATIGUE_DELAY),
    ("fatigue_offset_rate_mps_per_s", P_FATIGUE_OFFSET),
)
"""``HumanParams`` field -> its column of ``params``."""


def param_table(people: Sequence[HumanParams], vehicle: PHEVParams, dt_s: float) -> FloatArray:
    """The ``params`` array of :func:`person_row` for ``people`` in ``vehicle`` at ``dt_s``.

    The derived columns (noise decay and kick, pedal and attention steps) are computed here,
    once, with numpy on the whole column (the numbers the vectorised model used).

    :param people: one :class:`HumanParams` per row
    :param vehicle: the vehicle they drive
    :param dt_s: sample time [s]
    :return: float64 (N, :data:`N_PARAMS`)
    """
    table = np.zeros((len(people), N_PARAMS))
    for name, col in _FIELD_COLUMNS:
        table[:, col] = [getattr(p, name) for p in people]
    decay = np.exp(-dt_s / np.array([p.noise_tau_s for p in people], dtype=float))
    table[:, P_NOISE_DECAY] = decay
    table[:, P_NOISE_KICK] = table[:, P_NOISE_STD] * np.sqrt(1.0 - decay ** 2)
    table[:, P_THROTTLE_STEP] = 1.0 - np.exp(-dt_s / table[:, P_THROTTLE_TAU])
    table[:, P_BRAKE_STEP] = 1.0 - np.exp(-dt_s / table[:, P_BRAKE_TAU])
    table[:, P_DT] = dt_s
    table[:, P_ATTENTION_STEP] = 1.0 - math.exp(-dt_s / ATTENTION_SHIFT_S)
    weight = vehicle.mass_kg * vehicle.gravity_mps2
    table[:, P_M_EFF] = vehicle.m_eff_kg
    table[:, P_ROAD_LOAD_A] = vehicle.road_load_a_n
    table[:, P_ROAD_LOAD_B] = vehicle.road_load_b_n_per_mps
    table[:, P_ROAD_LOAD_C] = vehicle.road_load_c_n_per_mps2
    table[:, P_WEIGHT] = weight
    table[:, P_F_ADHESION] = TYRE_ROAD_FRICTION * DRIVE_AXLE_WEIGHT_SHARE * weight
    table[:, P_P_MAX] = vehicle.evt_efficiency * vehicle.engine_max_power_w \
        + vehicle.motor_max_power_w
    table[:, P_F_MIN] = -TYRE_ROAD_FRICTION * weight
    return table


# ------------------------------------------------------------------------------ perception
@njit(**INLINE)
def preview_point(s: float, v: float, preview_s: float) -> float:
    """Where a person reads the advisory: ``s + max(v, v_look) T_p`` [m].

    :param s: position [m]
    :param v: own speed [m/s]
    :param preview_s: the person's preview time ``T_p`` [s] (column :data:`P_PREVIEW`)
    """
    return s + np_maximum(v, PREVIEW_MIN_SPEED_MPS) * preview_s


@njit(**INLINE)
def preview_advisory(s_grid: FloatArray, v_grid: FloatArray, s: float, v: float,
                     preview_s: float) -> float:
    """The advisory a person perceives from a profile on a grid, read at their preview point.

    ``np.interp(preview_point(s, v, preview_s), s_grid, v_grid)``: an ``EcoProfile``'s
    ``speed_at`` for one car (end values outside the grid).

    :param s_grid: the profile's increasing distance grid [m]
    :param v_grid: the advisory speed on it [m/s]
    :param s: position [m]
    :param v: own speed [m/s]
    :param preview_s: the person's preview time [s]
    """
    return np_interp(preview_point(s, v, preview_s), s_grid, v_grid)


@njit(**JIT)
def preview_points(s: FloatArray, v: FloatArray, params: FloatArray) -> FloatArray:
    """:func:`preview_point` of every row (what :class:`HumanDriver` passes to a profile).

    :param s: positions [m], (N,)
    :param v: own speeds [m/s], (N,)
    :param params: the rows' parameters, (N, N_PARAMS)
    """
    out = np.empty(s.size)
    for i in range(s.size):
        out[i] = preview_point(s[i], v[i], params[i, P_PREVIEW])
    return out


# ------------------------------------------------------------------------- model pieces
@njit(**INLINE)
def _own_speed(ratio: float, cap: float, next_cap: float, next_cap_dist: float,
               stop_decel: float) -> float:
    """``ratio`` times the cap, lowered ahead of a lower cap (a turn) under the person's stop
    deceleration [m/s]: what they drive on their own."""
    v_next = ratio * next_cap
    ahead = math.sqrt(v_next * v_next + 2.0 * stop_decel * np_maximum(next_cap_dist, 0.0))
    return np_minimum(ratio * cap, ahead)


@njit(**INLINE)
def _comply(v_follow: float, wish: float, limit: float, d_s: float, d_f: float,
            margin: float) -> float:
    """The speed the person takes from the advice they would follow, ``v_follow`` [m/s].

    The advice is weighed against the person's wish ``v_w``: a cut ``c = v_w - v_follow >= 0``
    is taken as ``d_s tanh(c / d_s)``, a push above the wish as ``d_f tanh(-c / d_f)``; nothing
    above the posted limit plus the margin (or the wish, if higher) is taken from advice.
    """
    cut = wish - v_follow
    if cut >= 0.0:
        taken = wish - d_s * np_tanh(cut / d_s)
    else:
        taken = wish + d_f * np_tanh(-cut / d_f)
    return np_minimum(taken, np_maximum(limit + margin, wish))


@njit(**INLINE)
def _envelope_feedforward(b: float, v: float, v_allow: float, v_line: float) -> float:
    """The braking envelope's own deceleration as seen by a car at ``v`` [m/s^2].

    Along ``v_allow(d) = sqrt(v_line^2 + 2 b d)`` the envelope's speed changes at
    ``d v_allow / dt = -b v / v_allow``: ``-b`` for a car riding it, less for a slower one.
    For a line passed at speed (a rolling stop, a turn) that exact form is used, so a car at
    rest short of the line always moves on (with a constant ``-b`` a rolling stopper who came
    to rest within ``b / (2 k^2)`` of the line stayed there for ever). A full stop keeps the
    constant ``-b`` and its crisp stop: standing short of the line there is the stop itself,
    served after the dwell.
    """
    if v_line > 0.0:
        return -b * np_minimum(v / np_maximum(v_allow, 1e-9), 1.0)
    return -b


@njit(**INLINE)
def _envelope_accel(p: FloatArray, d_eff: float, v_line: float, v: float) -> float:
    """Acceleration that keeps a person under their braking envelope to a line [m/s^2].

    The line is aimed at ``v * tau_brake`` early (people know their own foot is slow); at or
    past the aimed line a full stopper stands on the brake, a rolling stopper holds the line
    speed.

    :param p: the row's parameters
    :param d_eff: distance to where the person stops [m]
    :param v_line: speed at the line [m/s] (0: a full stop)
    :param v: own speed [m/s]
    """
    b = p[P_STOP_DECEL]
    d_aim = d_eff - v * p[P_BRAKE_TAU]
    v_allow = math.sqrt(v_line * v_line + 2.0 * b * np_maximum(d_aim, 0.0))
    if d_aim > 0.0:
        return (STOP_ENVELOPE_GAIN_PER_S * (v_allow - v)
                + _envelope_feedforward(b, v, v_allow, v_line))
    if v_line > 0.0:
        return STOP_ENVELOPE_GAIN_PER_S * (v_line - v)
    return -p[P_EMERGENCY_DECEL]


@njit(**INLINE)
def _tractive_force(p: FloatArray, v: float, a: float, grade: float) -> float:
    """:func:`koopenv.vehicle.tractive_force_n` for one car [N]: ``m_eff a + F_rl(v) +
    m g sin(theta)``, with the same operations in the same order."""
    road_load = (p[P_ROAD_LOAD_A] + v * (p[P_ROAD_LOAD_B] + p[P_ROAD_LOAD_C] * v)
                 if v > 0.0 else 0.0)
    return p[P_M_EFF] * a + road_load + p[P_WEIGHT] * grade / math.sqrt(1.0 + grade * grade)


# ------------------------------------------------------------------------------ one sample
@njit(**INLINE)
def person_row(i: int, v_seen: float, road: tuple, params: FloatArray, f: FloatArray,
               buffer: FloatArray, noise: FloatArray, noise_ring: FloatArray,
               noise_drawn: NDArray[np.int64], w: FloatArray, cleared_stop: FloatArray,
               dwell: FloatArray, light_seen: NDArray[np.int64], decision: NDArray[np.int8],
               k: NDArray[np.int64], ep_start: FloatArray, ep_end: FloatArray) -> float:
    """Advance row ``i`` by one sample: perceive, decide, press the pedals.

    The state arrays (layout in the module docstring) are updated in place at index ``i``.

    :param i: the row
    :param v_seen: the advisory the person perceives now [m/s]: the shown value, or a profile
        read at the preview point (:func:`preview_advisory`)
    :param road: the car's road now, the tuple of :func:`koopenv.drivers.road.sense_row`
    :param params: the rows' parameters (N, N_PARAMS), columns ``P_*``
    :param f: pedal states [N] (the new command is written to ``f[i]``)
    :param buffer: ring buffer of the perceived advisory (L, N) [m/s]
    :param noise: OU perception noise [m/s]
    :param noise_ring: two blocks of standard normals per row (2 NOISE_BLOCK, N)
    :param noise_drawn: blocks drawn per row since its reset
    :param w: attention weights [-]
    :param cleared_stop: position of the stop sign served last [m] (NaN: none)
    :param dwell: time at rest at the stop line [s]
    :param light_seen: index of the light ahead at the last sample
    :param decision: decision for that light
    :param k: samples since each row's reset (``k[i]`` is incremented)
    :param ep_start: inattention episode starts (N, E) [s]
    :param ep_end: inattention episode ends (N, E) [s]
    :return: the tractive-force command ``F_tr`` of row ``i`` [N]
    :raises RuntimeError: if the row's noise block for this sample has not been drawn
    """
    p = params[i]
    (_, _, v, grade, limit, cap, next_cap_dist, next_cap, stop_pos, stop_dist, light_index,
     light_dist, light_phase, _) = road
    ki = k[i]
    dt = p[P_DT]
    t = ki * dt

    # perception with delay: nothing seen before the drive, the first reading fills the past
    n_buf = buffer.shape[0]
    if ki == 0:
        buffer[:, i] = v_seen
    buffer[ki % n_buf, i] = v_seen
    delay = np_minimum(p[P_REACTION_DELAY] + p[P_FATIGUE_DELAY] * t, MAX_DELAY_S)
    lag = min(int(np.rint(delay / dt)), min(ki, n_buf - 1))
    v_delayed = buffer[(ki - lag) % n_buf, i]

    # attention follows the episode indicator
    attending = 1.0
    for j in range(ep_start.shape[1]):
        if t >= ep_start[i, j] and t < ep_end[i, j]:
            attending = 0.0
    wi = w[i] + p[P_ATTENTION_STEP] * (attending - w[i])
    w[i] = wi

    # target: the advice weighed against the wish, the own speed, the perception noise
    offset = p[P_SPEED_OFFSET] + p[P_FATIGUE_OFFSET] * t
    v_follow = p[P_SPEED_GAIN] * v_delayed + offset
    v_own = _own_speed(p[P_PREFERRED_RATIO], cap, next_cap, next_cap_dist, p[P_STOP_DECEL])
    wish = _own_speed(p[P_WISH_RATIO], cap, next_cap, next_cap_dist, p[P_STOP_DECEL])
    v_taken = _comply(v_follow, wish, limit, p[P_SLOW_TOLERANCE], p[P_FAST_TOLERANCE],
                      p[P_LIMIT_MARGIN])
    if ki // NOISE_BLOCK >= noise_drawn[i]:
        raise RuntimeError("person_row: the row's noise block is not drawn "
                           "(HumanDriver.prefetch_noise)")
    xi = noise_ring[ki % (2 * NOISE_BLOCK), i]
    ni = noise[i] * p[P_NOISE_DECAY] + p[P_NOISE_KICK] * xi
    noise[i] = ni
    v_target = np_maximum(wi * v_taken + (1.0 - wi) * v_own + ni, MIN_TARGET_SPEED_MPS)

    # speed tracking, sluggish when inattentive
    gain = p[P_TRACKING_GAIN] * (wi + (1.0 - wi) * p[P_INATTENTION_GAIN])
    a_cmd = np_minimum(np_maximum(gain * (v_target - v), -p[P_MAX_DECEL]), p[P_MAX_ACCEL])

    # a mostly inattentive person still slows for a lower cap ahead (a turn), under their
    # stop envelope to their own share of it
    if next_cap < cap and wi < 0.5:
        v_line = p[P_PREFERRED_RATIO] * next_cap
        b = p[P_STOP_DECEL]
        v_allow = math.sqrt(v_line * v_line + 2.0 * b * np_maximum(next_cap_dist, 0.0))
        a_cmd = np_minimum(a_cmd, STOP_ENVELOPE_GAIN_PER_S * (v_allow - v)
                           + _envelope_feedforward(b, v, v_allow, v_line))

    # stop signs: a full stopper dwells at rest at the line, a rolling stopper passes it at
    # the line speed; a served sign is cleared
    stop_ahead = math.isfinite(stop_pos) and stop_pos != cleared_stop[i]
    d_stop = stop_dist - p[P_STOP_STANDOFF]
    rolling = p[P_ROLLING_STOP] > 0.0
    at_line = stop_ahead and not rolling and v <= STOPPED_MPS and d_stop < STOP_ZONE_M
    dwell_i = dwell[i] + dt if at_line else 0.0
    served = ((at_line and dwell_i >= p[P_STOP_DWELL])
              or (stop_ahead and rolling and d_stop <= 0.0))
    dwell[i] = dwell_i
    if served:
        cleared_stop[i] = stop_pos
    if stop_ahead and not served:
        a_cmd = np_minimum(a_cmd, _envelope_accel(p, d_stop, p[P_ROLLING_STOP], v))

    # traffic lights: the dilemma-zone decision on the first yellow sample, kept until the
    # light is passed ("go") or it turns green ("stop"); red without a decision means stop
    dec = NO_DECISION if light_index != light_seen[i] else decision[i]
    light_seen[i] = light_index
    if light_phase == GREEN and dec == STOP_DECISION:
        dec = NO_DECISION
    d_light = light_dist - p[P_STOP_STANDOFF]
    if light_phase == YELLOW and dec == NO_DECISION and light_index >= 0:
        needed = v * v / (2.0 * np_maximum(d_light, 0.1))
        dec = STOP_DECISION if needed <= p[P_YELLOW_STOP_DECEL] else GO_DECISION
    if light_phase == RED and dec == NO_DECISION and light_index >= 0:
        dec = STOP_DECISION
    decision[i] = dec
    if dec == STOP_DECISION:
        a_cmd = np_minimum(a_cmd, _envelope_accel(p, d_light, 0.0, v))

    a_cmd = np_maximum(a_cmd, -p[P_EMERGENCY_DECEL])
    if not v > 0.0:  # a car at rest is held by its brakes: no backward force is commanded
        a_cmd = np_maximum(a_cmd, 0.0)

    # pedals: the force for the acceleration, within what the car delivers, lagged
    f_min = p[P_F_MIN]
    f_max = np_minimum(p[P_F_ADHESION], p[P_P_MAX] / np_maximum(v, POWER_LIMIT_MIN_SPEED_MPS))
    f_des = np_minimum(np_maximum(_tractive_force(p, v, a_cmd, grade), f_min), f_max)
    if f_des >= 0.0:
        tau, step = p[P_THROTTLE_TAU], p[P_THROTTLE_STEP]
    else:
        tau, step = p[P_BRAKE_TAU], p[P_BRAKE_STEP]
    scale = wi + (1.0 - wi) * p[P_INATTENTION_PEDAL]
    if scale != 1.0:  # sluggish feet: the attentive step is precomputed (numpy's exp)
        step = 1.0 - np_exp(-dt / (tau * scale))
    fi = np_minimum(np_maximum(f[i] + step * (f_des - f[i]), f_min), f_max)
    f[i] = fi
    k[i] = ki + 1
    return fi


@njit(**JIT)
def step_rows(rows: NDArray[np.int64], v_seen: FloatArray, road_cols: tuple,
              params: FloatArray, f: FloatArray, buffer: FloatArray, noise: FloatArray,
              noise_ring: FloatArray, noise_drawn: NDArray[np.int64], w: FloatArray,
              cleared_stop: FloatArray, dwell: FloatArray, light_seen: NDArray[np.int64],
              decision: NDArray[np.int8], k: NDArray[np.int64], ep_start: FloatArray,
              ep_end: FloatArray) -> None:
    """:func:`person_row` for each row of ``rows``, one sample (what ``HumanDriver.step``
    runs).

    :param rows: the rows that drive this sample
    :param v_seen: perceived advisory of every row [m/s], (N,)
    :param road_cols: the :class:`~koopenv.drivers.road.RoadAhead` fields as (N,) arrays, in
        field order (float64; ``light_index`` and ``light_phase`` int64)
    :param params: and the rest: the driver's arrays (:meth:`HumanDriver.kernel_args`)
    """
    (t, s, v, grade, limit, cap, next_cap_dist, next_cap, stop_pos, stop_dist, light_index,
     light_dist, light_phase, ttc) = road_cols
    for r in range(rows.size):
        i = rows[r]
        road = (t[i], s[i], v[i], grade[i], limit[i], cap[i], next_cap_dist[i], next_cap[i],
                stop_pos[i], stop_dist[i], light_index[i], light_dist[i], light_phase[i],
                ttc[i])
        person_row(i, v_seen[i], road, params, f, buffer, noise, noise_ring, noise_drawn, w,
                   cleared_stop, dwell, light_seen, decision, k, ep_start, ep_end)
