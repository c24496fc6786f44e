r"""The rules of one 40 Hz sample, written once: what happens to a car in 25 ms, whoever drives.

Every seat -- a Koopman model stepped in closed form, a synthetic person, IDM, a custom
driver object -- only commands a net tractive force. This module turns that command into
motion, violations and energy, car by car, with one implementation of each rule:

* **vehicle force limits**: the command is clipped to what the car can deliver, braking
  ``F_min = -mu m g`` and traction ``min(mu m g w_front, P_max / max(v, 1 mm/s))``
  (:func:`koopenv.drivers.human.vehicle_force_limits_n`);
* **the stop guard** (guarded seats only, :mod:`koopenv.envs.seats`): the creep floor below
  ``CREEP_SPEED_MPS`` and the braking envelope's cap ahead of a stop line or a light the
  driver decided to stop at (dilemma zone at the first yellow sample), the dwell at stop
  signs;
* **the vehicle step**: RK4 of :func:`koopenv.vehicle.step_speed` on
  ``m_eff dv/dt = F_tr - (A + B v + C v^2) - m g sin(theta)``, never negative, held at rest
  below the breakaway force; position by the trapezoid ``s += (v_k + v_{k+1}) dt / 2``;
* **lines crossed**: a stop sign passed without being served, a light passed at red;
  speeding as the integral of the speed above limit + tolerance; arrival at the route's end;
* **traffic** (a plan of leaders, :mod:`koopenv.envs.traffic`): at a period's start the
  car's leader pulls in or not (:func:`leader_enter`) and drives the period's K samples
  (:func:`leader_chunk`: IDM with highway-env's obstacles at the lines, turning off where
  planned) into the period's *track* (:func:`leader_periods`, before the cars' loops);
  then, every sample, the gap guard caps the seat's command, guarded or not, at IDM's
  interaction with the leader on the track (:func:`gap_guard_accel`); after the period
  the gaps, their statistics and the collisions (:func:`gap_period`);
* **energy (ECMS)**: the engine mode, off or on, with the smaller equivalent fuel rate
  ``mdot_f + s P_batt / Q_lhv`` among the feasible ones (:func:`koopenv.vehicle.power_flow`'s
  equations), battery current from the OCV-R model; the open-circuit voltage and SoC window
  are read at the period's start SoC (it moves < 1e-3 in a second).

:func:`chunk_period` is a whole decision period of up to :data:`CHUNK_CARS` cars of a
closed-form seat (the force commands follow from the lifted state at the period's start,
:class:`koopenv.envs.seats.KoopmanSeat`), the cars side by side through each sample;
:mod:`koopenv.envs.closed_form` runs it for a fleet, with the display before it and the
reward and observation after it, in one compiled call. Sample-by-sample seats
are asked for their commands once per sample in Python and then go through
:func:`commanded_sample`; :func:`settle_period` adds up their period. All of them call the
same :func:`sample_force`, :func:`rk4_step` and :func:`sample_motion` (:func:`car_sample` is
the three in a row) and :func:`car_energy`; every seat's leaders drive their period in
:func:`leader_chunk`.

Two shapes of the arithmetic make it fast, with the same numbers: the ECMS step and the RK4
step have no branch (``&`` and ``|`` for the conditions, selects for the clips), so their
loops -- over a period's samples, over a chunk's cars -- compile to vector instructions; and
the cars of a chunk go through each sample together, so that the chains of dependent
arithmetic of different cars overlap in the processor. Measured on the project's 2-core
machine, the code before and after alternating (koopman:17): the ECMS step on random samples
73 -> 10 ns a sample; a car's period on one thread (256 cars, best of four runs) 4.9-5.0 ->
4.2-4.6 us; ``scripts/bench_env.py``'s vector env of 1024 188-243k -> 231-344k env-steps/s
(five runs each, with the machine at one half to two thirds of its usual speed and changing
within runs; see :func:`chunk_period` for the series before its cars' state had rows of
its own).

Why numba
---------
This replaced three copies of the period (a numpy reference, a C extension for the Koopman
seats and a Python-float path for the single env) that had to agree bit for bit and were all
touched by every change of a rule. Measured prototypes on this project's 2-core machine:
numba's dispatch of a 22-array call costs 1.4 us (0.26 us for 2 arrays), a numba port of the
road sensor ran 8.3x faster than numpy at N = 54 cars and 1.2x at N = 1024; the C kernel
needed a compiler at install time and bit-equality tests against the numpy copy. With numba
the code below is the only implementation: ``NUMBA_DISABLE_JIT=1`` runs the same functions
as plain Python (the reference, slow), and the tests compare the compiled functions with
their ``py_func``. First use compiles the functions (cached in ``__pycache__`` next to this
file, or ``NUMBA_CACHE_DIR``; see the README for the cost); later processes load the cache.

The loops over cars and samples are compiled without numba's reference counting
(:data:`koopenv.jit.KERNEL`): it made dozens of opaque calls per car and sample (every array
an inlined rule binds is counted), and without them a Koopman car's period on one thread
takes 2.6-2.8 us instead of 4.7-4.9 us (1,024 cars, one machine state, the same numbers).
So these loops allocate nothing: their scratch (:func:`period_work`, :func:`chunk_work`)
comes from the compiled function that calls them.

Arithmetic follows numpy's rules where the old numpy reference defined the results: sums
over the samples of a period use numpy's pairwise summation (:func:`pairwise_sum`), the OCV
look-up is ``numpy.interp`` (:func:`interp`), the signal clock's remainder is numpy's; no
fast-math, so nothing is reassociated or fused.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from koopenv.drivers.idm import idm_accel_row, idm_interaction_row
from koopenv.drivers.person import person_row
from koopenv.drivers.road import RoadTables, sense_row
from koopenv.envs import traffic
from koopenv.envs.physics import DT_S
from koopenv.envs.traffic import (
    L_COLLISIONS,
    L_DWELL,
    L_FOLLOW_S,
    L_GAP,
    L_GAP_INT,
    L_HEADWAY,
    L_LEAVE,
    L_LI,
    L_MIN_GAP,
    L_NEXT,
    L_PRESENT,
    L_S,
    L_SI,
    L_V,
    P_ENTER,
    P_GAP,
    P_RATIO,
    P_STAY,
)
from koopenv.jit import INLINE, JIT, KERNEL
from koopenv.npscalar import np_interp, np_maximum, np_minimum
from koopenv.route.signals import signal_phase_row
from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams

CONSTANT_NAMES = (
    "DT", "A_RL", "B_RL", "C_RL", "INV_M", "M_EFF", "MG", "F_MIN", "F_ADH", "P_MAX",
    "STANDOFF", "B_ENV", "K_ENV", "EMERG", "YTHR", "STOP_ZONE", "STOPPED", "CREEP_SPEED",
    "LENGTH", "FINISH", "TOL", "INV_SV", "INV_SF", "SF",
    "REGEN_FRACTION", "INV_REGEN_FADE", "REGEN_MAX_FORCE", "REGEN_MAX_POWER", "ETA_M",
    "ETA_EVT", "AUX", "CHARGE_P", "ENG_MIN", "ENG_MAX", "GEN_EFF", "BEST_P", "WILLANS",
    "IDLE_FUEL", "FRICTION", "Q_LHV", "S_EQ", "MOTOR_MAX", "GEN_MAX", "BATT_DIS",
    "BATT_CHG", "R_BATT", "SOC_MIN", "SOC_MAX", "CAPACITY", "LEAD_LEN", "LEAD_AC", "LEAD_AMIN",
    "LEAD_AMAX", "LEAD_D0", "LEAD_T", "LEAD_DELTA", "LEAD_MARGIN", "LEAD_DWELL", "LEAD_SERVED",
    "LEAD_REST", "JAM_GAP", "FOLLOW")
"""Names of the entries of :attr:`Road.c`, in order (built by :func:`make_road`)."""

(DT, A_RL, B_RL, C_RL, INV_M, M_EFF, MG, F_MIN, F_ADH, P_MAX, STANDOFF, B_ENV, K_ENV, EMERG,
 YTHR, STOP_ZONE, STOPPED, CREEP_SPEED, LENGTH, FINISH, TOL, INV_SV, INV_SF, SF,
 REGEN_FRACTION, INV_REGEN_FADE, REGEN_MAX_FORCE, REGEN_MAX_POWER, ETA_M, ETA_EVT, AUX,
 CHARGE_P, ENG_MIN, ENG_MAX, GEN_EFF, BEST_P, WILLANS, IDLE_FUEL, FRICTION, Q_LHV, S_EQ,
 MOTOR_MAX, GEN_MAX, BATT_DIS, BATT_CHG, R_BATT, SOC_MIN, SOC_MAX, CAPACITY, LEAD_LEN, LEAD_AC,
 LEAD_AMIN, LEAD_AMAX, LEAD_D0, LEAD_T, LEAD_DELTA, LEAD_MARGIN, LEAD_DWELL, LEAD_SERVED,
 LEAD_REST, JAM_GAP, FOLLOW) = range(len(CONSTANT_NAMES))

SUM_FIELDS = ("fuel_g", "batt_j", "eqf_g", "dsoc", "ice_s", "red", "stop", "speeding_m",
              "dt_used", "gap", "collisions")
"""Columns of a period's per-car sums (:func:`chunk_period`, :func:`settle_period`):
fuel [g], battery energy [J], equivalent fuel [g], SoC change [-], engine-on time [s], red
lights run, stop signs run, speeding integral [m], time driven [s], ``int |v - v_adv| dt``
[m], collisions with the leader (:func:`gap_period`; 0 without traffic)."""
(SUM_FUEL, SUM_BATT, SUM_EQF, SUM_DSOC, SUM_ICE, SUM_RED, SUM_STOP, SUM_SPEEDING, SUM_DT,
 SUM_GAP, SUM_COLLIDE) = range(len(SUM_FIELDS))
COUNT_FIELDS = ("red", "stop", "speeding_m")
"""Columns of the running counts of a sample-by-sample period (:func:`commanded_sample`)."""
TRACK_FIELDS = ("lead_s", "lead_v", "car_s")
"""Rows of a car's *track* over a period, (3, K + 1), one column per sample instant: its
leader's front [m] (``inf``: no leader), the leader's speed [m/s] (:func:`leader_chunk`)
and the car's position [m] (written by the sample loop, read by :func:`gap_period`)."""
TR_LEAD_S, TR_LEAD_V, TR_CAR_S = range(len(TRACK_FIELDS))

PARALLEL_MIN_CARS = 1024
"""Batches at least this large are split over numba's threads (``NUMBA_NUM_THREADS``);
smaller ones run on one thread. On 2 cores with another process busy on one of them, two
threads made batches of 64-512 cars 2-3x slower than one (a thread that loses its core stalls
the others at the end of every period), for at most 1.4x on an idle machine. Every car is
computed alone, so the results do not depend on the thread count."""

CHUNK_CARS = 16
"""Cars per task of a parallel batch. numba's OpenMP and work-queue threading layers hand
each thread an equal, contiguous share of the tasks beforehand (with 2 threads, the first
half and the second half; ``numba.set_parallel_chunksize`` does not change that), so a thread
that loses its core holds up the whole period."""


class Road(NamedTuple):
    """A route, its vehicle and the stop guard as the compiled rules read them (one per
    fleet, :func:`make_road`). Tables end with a sentinel at infinity (no further line).

    The functions called from Python take it as a plain tuple (``tuple(road)``) and rebuild
    it inside: numba types a plain tuple of arrays in about 1.5 us, a named one in 120 us.
    """

    c: np.ndarray
    """Constants, :data:`CONSTANT_NAMES` order."""
    grade: np.ndarray
    """Grade at every whole metre [-] (linear in between, :attr:`slope`)."""
    slope: np.ndarray
    """Grade change to the next metre [1/m]."""
    limits: np.ndarray
    """Posted speed limit at every whole metre [m/s]."""
    bound: np.ndarray
    """The guard's speed bound at every whole metre [m/s], ``inf`` where none
    (:func:`koopenv.envs.seats.speed_bound_table`)."""
    stop_pos: np.ndarray
    """Stop-sign positions [m], then ``inf``."""
    light_pos: np.ndarray
    """Traffic-light positions [m], then ``inf``."""
    cycle: np.ndarray
    """Cycle of each light [s] (sentinel 1)."""
    green: np.ndarray
    """Green time of each light [s] (sentinel 1)."""
    yellow: np.ndarray
    """Yellow time of each light [s] (sentinel 0)."""
    offset: np.ndarray
    """Offset of each light's cycle [s] (sentinel 0)."""
    lead_target: np.ndarray
    """Speed a leader's wanted ratio applies to at every whole metre [m/s]
    (:mod:`koopenv.envs.traffic`)."""
    ocv_soc: np.ndarray
    """SoC break points of the open-circuit-voltage table [-]."""
    ocv_v: np.ndarray
    """Open-circuit voltage at those points [V]."""
    expo: np.ndarray
    """Exponents ``(a, b)`` of the lifted observables ``v^a F^b`` of the closed-form seats,
    (n_obs, 2) int64 (empty for other seats)."""


def make_road(*, grade: np.ndarray, slope: np.ndarray, limits: np.ndarray,
              stop_pos: np.ndarray, light_pos: np.ndarray, cycle: np.ndarray,
              green: np.ndarray, yellow: np.ndarray, offset: np.ndarray, length_m: float,
              finish_zone_m: float, tolerance_mps: float, guard: object,
              equivalence_factor: float, vehicle: PHEVParams = PACIFICA_HYBRID,
              lifting: object | None = None, bound: np.ndarray | None = None,
              lead_target: np.ndarray | None = None) -> Road:
    """The :class:`Road` of one fleet.

    :param grade: grade per whole metre [-]
    :param slope: grade change per metre [1/m]
    :param limits: posted limit per whole metre [m/s]
    :param stop_pos: stop-sign positions then ``inf`` [m]
    :param light_pos: light positions then ``inf`` [m]
    :param cycle: light cycles [s] (with the sentinel)
    :param green: green times [s]
    :param yellow: yellow times [s]
    :param offset: cycle offsets [s]
    :param length_m: route length [m]
    :param finish_zone_m: a car at rest this close to the end has arrived [m]
    :param tolerance_mps: speeding tolerance [m/s]
    :param guard: the stop guard's :class:`koopenv.envs.seats.GuardParams`
    :param equivalence_factor: ECMS equivalence factor ``s`` [-]
    :param vehicle: vehicle parameters
    :param lifting: the closed-form seats' template (``exponents``, ``include_constant``,
        ``inv_sv``, ``inv_sf``, ``sf``; :class:`koopenv.envs.seats.KoopmanSeat`), or None
    :param bound: the guard's speed bound per whole metre [m/s] (None: nowhere)
    :param lead_target: the leaders' target speed per whole metre [m/s] (None: the limits)
    """
    from koopenv.drivers.human import DRIVE_AXLE_WEIGHT_SHARE, TYRE_ROAD_FRICTION
    from koopenv.drivers.idm import STOP_MARGIN_M
    from koopenv.envs.seats import CREEP_SPEED_MPS, STOP_ZONE_M, STOPPED_MPS

    veh = vehicle
    weight = veh.mass_kg * veh.gravity_mps2
    values = {
        "DT": DT_S, "A_RL": veh.road_load_a_n, "B_RL": veh.road_load_b_n_per_mps,
        "C_RL": veh.road_load_c_n_per_mps2, "INV_M": 1.0 / veh.m_eff_kg, "M_EFF": veh.m_eff_kg,
        "MG": weight, "F_MIN": -TYRE_ROAD_FRICTION * weight,
        "F_ADH": TYRE_ROAD_FRICTION * DRIVE_AXLE_WEIGHT_SHARE * weight,
        "P_MAX": veh.evt_efficiency * veh.engine_max_power_w + veh.motor_max_power_w,
        "STANDOFF": guard.standoff_m, "B_ENV": guard.stop_decel_mps2,
        "K_ENV": guard.envelope_gain_per_s, "EMERG": guard.emergency_decel_mps2,
        "YTHR": guard.yellow_stop_decel_mps2, "STOP_ZONE": STOP_ZONE_M, "STOPPED": STOPPED_MPS,
        "CREEP_SPEED": CREEP_SPEED_MPS, "LENGTH": length_m, "FINISH": length_m - finish_zone_m,
        "TOL": tolerance_mps,
        "INV_SV": getattr(lifting, "inv_sv", 1.0), "INV_SF": getattr(lifting, "inv_sf", 1.0),
        "SF": getattr(lifting, "sf", 1.0),
        "REGEN_FRACTION": veh.regen_fraction, "INV_REGEN_FADE": 1.0 / veh.regen_fade_speed_mps,
        "REGEN_MAX_FORCE": veh.regen_max_force_n, "REGEN_MAX_POWER": veh.regen_max_power_w,
        "ETA_M": veh.motor_efficiency, "ETA_EVT": veh.evt_efficiency, "AUX": veh.aux_power_w,
        "CHARGE_P": veh.engine_charge_power_w, "ENG_MIN": veh.engine_min_power_w,
        "ENG_MAX": veh.engine_max_power_w, "GEN_EFF": veh.generator_efficiency,
        "BEST_P": veh.engine_best_power_w, "WILLANS": veh.engine_willans_efficiency,
        "IDLE_FUEL": veh.engine_idle_fuel_power_w, "FRICTION": veh.engine_speed_friction_w,
        "Q_LHV": veh.fuel_lhv_j_per_g, "S_EQ": equivalence_factor,
        "MOTOR_MAX": veh.motor_max_power_w, "GEN_MAX": veh.generator_max_power_w,
        "BATT_DIS": veh.battery_max_discharge_w, "BATT_CHG": veh.battery_max_charge_w,
        "R_BATT": veh.battery_resistance_ohm, "SOC_MIN": veh.soc_min, "SOC_MAX": veh.soc_max,
        "CAPACITY": veh.battery_capacity_as,
        "LEAD_LEN": traffic.LEADER_LENGTH_M, "LEAD_AC": traffic.LEADER.comfort_acc_max_mps2,
        "LEAD_AMIN": traffic.LEADER.comfort_acc_min_mps2,
        "LEAD_AMAX": traffic.LEADER.acc_max_mps2, "LEAD_D0": traffic.LEADER.distance_wanted_m,
        "LEAD_T": traffic.LEADER.time_wanted_s, "LEAD_DELTA": traffic.LEADER.delta,
        "LEAD_MARGIN": STOP_MARGIN_M, "LEAD_DWELL": traffic.LEADER_DWELL_S,
        "LEAD_SERVED": traffic.LEADER_SERVED_M, "LEAD_REST": traffic.LEADER_AT_REST_MPS,
        "JAM_GAP": traffic.JAM_GAP_M, "FOLLOW": traffic.FOLLOW_RANGE_M,
    }
    if lifting is None:
        expo = np.zeros((0, 2), dtype=np.int64)
    else:
        expo = np.array(lifting.exponents, dtype=np.int64).reshape(-1, 2)
        if lifting.include_constant:
            expo = np.vstack([expo, np.zeros((1, 2), dtype=np.int64)])

    def table(x: object) -> np.ndarray:
        return np.ascontiguousarray(x, dtype=float)

    return Road(c=np.array([values[name] for name in CONSTANT_NAMES]), grade=table(grade),
                slope=table(slope), limits=table(limits),
                bound=table(np.full(np.shape(limits), np.inf) if bound is None else bound),
                stop_pos=table(stop_pos),
                light_pos=table(light_pos), cycle=table(cycle), green=table(green),
                yellow=table(yellow), offset=table(offset),
                lead_target=table(limits if lead_target is None else lead_target),
                ocv_soc=table(veh.battery_ocv_soc), ocv_v=table(veh.battery_ocv_v),
                expo=np.ascontiguousarray(expo))


@functools.lru_cache(maxsize=8)
def vehicle_road(vehicle: PHEVParams, equivalence_factor: float) -> Road:
    """A :class:`Road` for the energy rules alone (no grade, limits or lines): what
    :func:`energy_of_samples` needs of a vehicle.

    :param vehicle: vehicle parameters
    :param equivalence_factor: ECMS ``s``
    """
    from koopenv.envs.seats import GuardParams

    one, zero, inf = np.ones(1), np.zeros(1), np.full(1, np.inf)
    return make_road(grade=zero, slope=zero, limits=inf, stop_pos=inf, light_pos=inf,
                     cycle=one, green=one, yellow=zero, offset=zero, length_m=math.inf,
                     finish_zone_m=0.0, tolerance_mps=0.0, guard=GuardParams(),
                     equivalence_factor=equivalence_factor, vehicle=vehicle)


# ----------------------------------------------------------------------- numpy's sums
@njit(**INLINE)
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:
    """``a[lo:lo + n].sum()`` for ``n <= 128`` in numpy's order (8 running sums)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


PAIRWISE_DEPTH = 64
"""Frames of :func:`pairwise_sum`'s stack: the halving of ``n`` down to blocks of 128 is
``log2(n / 128) + 1 < 64`` deep for any array."""


@njit(**JIT)
def pairwise_sum(a: np.ndarray, lo: int, n: int, stack: np.ndarray) -> float:
    """``a[lo:lo + n].sum()`` in numpy's pairwise order: blocks of at most 128, halves
    (rounded down to a multiple of 8) added as ``left + right``.

    The halving is walked with an explicit stack, not recursion (numba's cache does not
    reload recursive functions safely), kept in the caller's scratch so that the function
    allocates nothing (the kernels are compiled without reference counting,
    :data:`koopenv.jit.KERNEL`).

    :param stack: scratch, (4, :data:`PAIRWISE_DEPTH`): each frame's start, length, whether
        its left half is summed, and that half's sum
    """
    if n <= 128:
        return _block_sum(a, lo, n)
    depth = 0
    stack[0, 0], stack[1, 0], stack[2, 0] = lo, n, 0.0
    result = 0.0
    returned = False
    while depth >= 0:
        lo_, n_ = int(stack[0, depth]), int(stack[1, depth])
        half = n_ // 2
        half -= half % 8
        if returned:  # a child's sum is in result
            if stack[2, depth] == 0.0:  # the left half: now the right one
                stack[3, depth] = result
                stack[2, depth] = 1.0
                returned = False
                depth += 1
                stack[0, depth], stack[1, depth], stack[2, depth] = lo_ + half, n_ - half, 0.0
            else:
                result = stack[3, depth] + result
                depth -= 1
            continue
        if n_ <= 128:
            result = _block_sum(a, lo_, n_)
            returned = True
            depth -= 1
            continue
        depth += 1
        stack[0, depth], stack[1, depth], stack[2, depth] = lo_, half, 0.0
    return result


@njit(**INLINE)
def row_sum(a: np.ndarray, stack: np.ndarray) -> float:
    """``a.sum()`` of a 1-D array as numpy's ``sum(axis=1)`` adds one row (``stack``:
    :func:`pairwise_sum`'s scratch)."""
    return 0.0 + pairwise_sum(a, 0, a.shape[0], stack)


@njit(**INLINE)
def light_phase(road: Road, li: int, t_sig: float) -> tuple[int, float]:
    """Phase (0 green, 1 yellow, 2 red) and time to change [s] of light ``li`` at signal time
    ``t_sig`` [s] (green for ever past the last light; the clock of
    :func:`koopenv.route.signals.signal_phase_row`)."""
    if li >= road.light_pos.shape[0] - 1:
        return 0, math.inf
    return signal_phase_row(t_sig, road.cycle[li], road.green[li], road.yellow[li],
                            road.offset[li])


PHASE_HOLD_EPS_S = 1e-6
"""How long before the predicted end of a light's phase :func:`light_phase_until` stops
vouching for it [s]: far above the rounding of a signal time (about 1e-13 s at 1,000 s),
far below a sample (25 ms)."""


@njit(**INLINE)
def light_phase_until(road: Road, li: int, t_sig: float) -> tuple[int, float]:
    """:func:`light_phase` of light ``li`` at signal time ``t_sig`` [s], and the signal time
    before which it is still the phase [s]: the phase's end, less :data:`PHASE_HOLD_EPS_S`.

    A car's signal time only grows, and the phase it computes changes only where ``t_sig -
    offset`` passes a phase's edge, so a phase read at ``t_sig`` is the one
    :func:`light_phase` gives at any later time before that bound, to the bit. The
    closed-form period (:func:`chunk_period`) and the leaders (:func:`leader_chunk`) read it
    so once and again only past the bound or at the next light (:func:`held_phase`): the
    phase's remainder (a call of C's ``fmod``) at every sample was an eighth of a Koopman
    car's period."""
    phase, ttc = light_phase(road, li, t_sig)
    return phase, t_sig + ttc - PHASE_HOLD_EPS_S


@njit(**INLINE)
def held_phase(road: Road, li: int, t_sig: float, phase: int, until: float,
               phase_li: int) -> tuple[int, float, int]:
    """The phase of light ``li`` at signal time ``t_sig`` [s] from the one held since it was
    last read (``phase`` of light ``phase_li``, good before ``until``): read anew
    (:func:`light_phase_until`) only past that bound or at another light. Returns ``(phase,
    until, phase_li)`` to hold on; ``phase_li = -1`` holds nothing."""
    if li != phase_li or not t_sig < until:
        phase, until = light_phase_until(road, li, t_sig)
    return phase, until, li


@njit(**INLINE)
def grade_force(road: Road, s: float) -> float:
    """``m g sin(theta)`` at ``s`` [N] (grade from the 1 m table)."""
    n = road.grade.shape[0]
    gi = int(s)
    gi = 0 if gi < 0 else (gi if gi < n else n - 1)
    g = road.grade[gi] + (s - gi) * road.slope[gi]
    return road.c[MG] * g / math.sqrt(1.0 + g * g)


# ---------------------------------------------------------------------------- the vehicle
@njit(**INLINE)
def _accel(b_rl: float, c_rl: float, inv_m: float, na: float, v: float) -> float:
    return (na - v * (b_rl + c_rl * v)) * inv_m


@njit(**INLINE)
def rk4_speed(c: np.ndarray, v: float, net: float) -> float:
    """Speed after one sample [m/s] from ``v`` under the net force ``F_tr - m g sin(theta)``
    [N] (:func:`koopenv.vehicle.step_speed`: RK4, never negative, held at rest below the
    breakaway force): :func:`rk4_step` with the vehicle's constants from ``c``."""
    return rk4_step(c[DT], c[A_RL], c[B_RL], c[C_RL], c[INV_M], v, net)


@njit(**INLINE)
def rk4_step(dt: float, a_rl: float, b_rl: float, c_rl: float, inv_m: float, v: float,
             net: float) -> float:
    """:func:`rk4_speed` on the constants themselves: the sample [s], the road load's
    ``A`` [N], ``B`` [N s/m], ``C`` [N s^2/m^2] and ``1 / m_eff`` [1/kg].

    Without a branch (the stages are computed for a car held at rest too, then dropped), so
    that a loop of it over the cars of a chunk compiles to vector instructions
    (:func:`chunk_period`); the loop passes the constants in as numbers, read once before
    it: read from ``c`` inside it, they might have been changed by the loop's own stores as
    far as the compiler could tell, and it stayed scalar."""
    na = net - a_rl
    v0 = v if v > 0.0 else 0.0
    k1 = _accel(b_rl, c_rl, inv_m, na, v0)
    vs = k1 * (0.5 * dt) + v0
    vs = vs if vs > 0.0 else 0.0
    k2 = _accel(b_rl, c_rl, inv_m, na, vs)
    vs = k2 * (0.5 * dt) + v0
    vs = vs if vs > 0.0 else 0.0
    k3 = _accel(b_rl, c_rl, inv_m, na, vs)
    vs = k3 * dt + v0
    vs = vs if vs > 0.0 else 0.0
    k4 = _accel(b_rl, c_rl, inv_m, na, vs)
    out = v0 + ((((k1 + k2 * 2.0) + k3 * 2.0) + k4) * (dt / 6.0))
    out = out if out > 0.0 else 0.0
    return 0.0 if ((v <= 0.0) & (net <= a_rl)) else out


@njit(**INLINE)
def deliverable(c: np.ndarray, v: float, f_cmd: float) -> float:
    """The command clipped to what the car can deliver at ``v`` [N]."""
    f_hi = c[P_MAX] / (v if v > 1e-3 else 1e-3)
    f_hi = c[F_ADH] if c[F_ADH] < f_hi else f_hi
    return c[F_MIN] if f_cmd < c[F_MIN] else (f_hi if f_cmd > f_hi else f_cmd)


# ------------------------------------------------------------------------------ one sample
@njit(**INLINE)
def envelope_cap(c: np.ndarray, d: float, v: float, f_rl: float, fg: float) -> float:
    """The braking envelope's force cap [N] for a stop point ``d`` ahead [m]: track
    ``sqrt(2 b d)`` with gain ``k`` while braking at ``b``, at most the emergency
    deceleration; at rest the brakes hold the car (the stop guard's rule)."""
    v_allow = math.sqrt(2.0 * c[B_ENV] * np_maximum(d, 0.0))
    acc = c[K_ENV] * (v_allow - v) - (c[B_ENV] if d > 0.0 else 0.0)
    acc = np_maximum(acc, -c[EMERG])
    cap = c[M_EFF] * acc + f_rl + fg
    if not v > 0.0 and cap < 0.0:
        cap = 0.0
    return cap


@njit(**INLINE)
def road_load(c: np.ndarray, v: float) -> float:
    """``A + B v + C v^2`` [N] of a moving car, 0 at rest."""
    return c[A_RL] + v * (c[B_RL] + c[C_RL] * v) if v > 0.0 else 0.0


@njit(**INLINE)
def gap_guard_constants(c: np.ndarray) -> tuple:
    """:func:`gap_guard_accel`'s constants from the vehicle's ``c``: IDM's comfortable
    acceleration and deceleration [m/s^2], the jam gap plus a leader's length [m] and the
    emergency deceleration [m/s^2]. A loop over samples reads them once before it: loads
    from ``c`` in the loop are not hoisted (the loop's stores might alias it), nor then the
    guard's square root, and the cap cost a Koopman car with a leader about 1 us a period."""
    return c[LEAD_AC], c[LEAD_AMIN], c[JAM_GAP] + c[LEAD_LEN], c[EMERG]


@njit(**INLINE)
def gap_guard_accel(guard_c: tuple, s_l: float, v_l: float, headway: float, s: float,
                    v: float) -> float:
    """The gap guard's acceleration cap [m/s^2] on a car at ``s`` [m], ``v`` [m/s] behind a
    leader whose front is at ``s_l`` [m] (``inf``: none, no cap) driving at ``v_l`` [m/s]:
    IDM's acceleration with no free-road limit (highway-env's ``IDMVehicle.acceleration``,
    :func:`koopenv.drivers.idm.idm_interaction_row`), desired gap
    ``s0 + T_h v + v dv / (2 sqrt(a b))`` with the jam gap ``s0`` and the seat's headway
    ``T_h = headway`` [s], at least minus the emergency deceleration
    (:mod:`koopenv.envs.traffic`; ``guard_c`` is :func:`gap_guard_constants`).
    :func:`car_sample` turns it into a force cap."""
    if s_l == math.inf:
        return math.inf
    ac, amin, reach, emerg = guard_c
    dist = s_l - s  # front to front: the leader's gap plus its length
    acc = ac - idm_interaction_row(v, dist, v_l, ac, amin, reach, headway)
    return np_maximum(acc, -emerg)


@njit(**INLINE)
def _first_after(pos: np.ndarray, start: int, s: float) -> int:
    """Index of the first of the sorted ``pos`` (from ``start``) beyond ``s``."""
    i = start
    while pos[i] <= s:
        i += 1
    return i


@njit(**INLINE)
def leader_enter(road: Road, lead: np.ndarray, plan: np.ndarray, s: float, v: float,
                 si: int, li: int) -> None:
    """The plan's next leader pulls in ahead of a car at ``s`` [m], ``v`` [m/s] (next lines
    ``si``, ``li``) if the car has none and is past the leader's entry point: a gap of the
    plan's plus the car's headway distance ahead, at the car's speed."""
    c = road.c
    k = int(lead[L_NEXT])
    if lead[L_PRESENT] != 0.0 or k >= plan.shape[0] or s < plan[k, P_ENTER]:
        return
    s_l = s + plan[k, P_GAP] + lead[L_HEADWAY] * v + c[LEAD_LEN]
    if s_l >= c[LENGTH]:  # no road left for it
        lead[L_NEXT] = k + 1.0
        return
    lead[L_PRESENT] = 1.0
    lead[L_S] = s_l
    lead[L_V] = v
    lead[L_SI] = _first_after(road.stop_pos, si, s_l)
    lead[L_LI] = _first_after(road.light_pos, li, s_l)
    lead[L_DWELL] = 0.0
    lead[L_LEAVE] = s_l + plan[k, P_STAY]


@njit(**JIT)
def leader_work() -> tuple:
    """Scratch of :func:`leader_chunk`: its leaders' position, speed, dwell, the signal time
    their light's phase holds until, signal time, wanted-speed ratio and turn-off point (7,
    CHUNK_CARS); their next stop sign, next light, that light's phase, the light the phase is
    of, whether they drive (0 no, 1 yes, 2 turned off in the period) and their plan row (6,
    CHUNK_CARS)."""
    return np.zeros((7, CHUNK_CARS)), np.zeros((6, CHUNK_CARS), dtype=np.int64)


@njit(**INLINE)
def leader_chunk(road: Road, lo: int, hi: int, started, LEAD, PLAN, S, V, T, clock, SI, LI,
                 TRACK, fl, il) -> None:
    """The leaders of cars ``lo .. hi - 1`` (at most :data:`CHUNK_CARS`) over a decision
    period, before the cars drive it (arguments as :func:`leader_periods`'; ``fl``, ``il``
    :func:`leader_work`'s scratch): for each car in ``started``, entry at the period's start
    (:func:`leader_enter`), then the K samples, the leader's front and speed at every sample
    instant onto the car's track (:data:`TRACK_FIELDS`, (3, K + 1)), and the car's position
    at the start (the car's loop writes the later ones).

    Each sample a leader present turns off where planned (:data:`koopenv.envs.traffic.
    PLAN_FIELDS`), or drives by IDM towards its wanted speed with highway-env's obstacles
    at the lines (a stop sign until served, a red light, a yellow one it can still stop for
    comfortably), integrated as highway-env does.

    A leader does not depend on its car once it is in, so it runs ahead of the car's loop;
    only entry looks at the car, hence at a period's start (a leader that turned off is
    followed by the next one a period later at the soonest). The chunk's leaders drive their
    samples together, as the cars of :func:`chunk_period` do: a leader's sample waits on its
    last one (a division and a power in IDM's acceleration), so one leader at a time left the
    processor idle. A light's phase is read once a phase (:func:`light_phase_until`), and the
    constants before the loop (loads from ``road.c`` in it are not hoisted: the track's stores
    might alias them). Measured on one thread, 1024 cars in traffic, old and new code
    alternating: a leader's period 1.9-2.1 -> 1.7-1.8 us with the phase and the constants read
    once, 1.9 -> 1.0-1.1 us with the chunk's leaders together; the numbers the same to the
    bit.
    """
    m = hi - lo
    k = TRACK.shape[2] - 1
    c = road.c
    for g in range(m):
        i = lo + g
        il[4, g] = 0
        if not started[i]:
            continue
        lead = LEAD[i]
        leader_enter(road, lead, PLAN[i], S[i], V[i], SI[i], LI[i])
        TRACK[i, TR_CAR_S, 0] = S[i]
        if lead[L_PRESENT] == 0.0:
            for j in range(k + 1):
                TRACK[i, TR_LEAD_S, j] = math.inf
                TRACK[i, TR_LEAD_V, j] = 0.0
            continue
        nxt = int(lead[L_NEXT])
        fl[0, g], fl[1, g], fl[2, g] = lead[L_S], lead[L_V], lead[L_DWELL]
        fl[3, g], fl[4, g] = -math.inf, T[i] + clock[i]
        fl[5, g], fl[6, g] = PLAN[i, nxt, P_RATIO], lead[L_LEAVE]
        il[0, g], il[1, g], il[2, g], il[3, g] = int(lead[L_SI]), int(lead[L_LI]), 0, -1
        il[4, g], il[5, g] = 1, nxt
    stop_pos, light_pos, target = road.stop_pos, road.light_pos, road.lead_target
    n_target = target.shape[0]
    dt, length = c[DT], c[LENGTH]
    rest, served, dwell_s = c[LEAD_REST], c[LEAD_SERVED], c[LEAD_DWELL]
    ac, amin, amax, d0 = c[LEAD_AC], c[LEAD_AMIN], c[LEAD_AMAX], c[LEAD_D0]
    t_w, delta, margin = c[LEAD_T], c[LEAD_DELTA], c[LEAD_MARGIN]
    for j in range(k + 1):
        for g in range(m):
            if il[4, g] != 1:
                continue
            i = lo + g
            s_l, v_l = fl[0, g], fl[1, g]
            TRACK[i, TR_LEAD_S, j] = s_l
            TRACK[i, TR_LEAD_V, j] = v_l
            if j == k:
                continue
            if s_l >= fl[6, g] or s_l >= length:  # it turns off (or the route ends)
                LEAD[i, L_PRESENT] = 0.0
                LEAD[i, L_NEXT] = il[5, g] + 1.0
                for r in range(j + 1, k + 1):
                    TRACK[i, TR_LEAD_S, r] = math.inf
                    TRACK[i, TR_LEAD_V, r] = 0.0
                il[4, g] = 2
                continue
            lsi, lli, dwell, t_sig = il[0, g], il[1, g], fl[2, g], fl[4, g]
            d_stop = stop_pos[lsi] - s_l
            if v_l < rest and d_stop < served:
                dwell += dt
                if dwell >= dwell_s:
                    lsi += 1
                    dwell = 0.0
                    d_stop = stop_pos[lsi] - s_l
            else:
                dwell = 0.0
            phase, fl[3, g], il[3, g] = held_phase(road, lli, t_sig, il[2, g], fl[3, g],
                                                   il[3, g])
            il[2, g] = phase
            d_light = light_pos[lli] - s_l
            halt = phase == 2 or (phase == 1 and d_light > v_l * v_l / (-2.0 * amin))
            d_line = np_minimum(d_stop, d_light if halt else math.inf)
            gap = d_line + d0 - margin if d_line < math.inf else math.inf
            idx = int(s_l)
            idx = 0 if idx < 0 else (idx if idx < n_target else n_target - 1)
            acc = idm_accel_row(v_l, fl[5, g] * target[idx], gap, 0.0, ac, amin, d0, t_w,
                                delta)
            acc = np_minimum(np_maximum(acc, -amax), amax)
            s_l = s_l + v_l * dt
            v_l = np_maximum(v_l + acc * dt, 0.0)
            if s_l > stop_pos[lsi]:
                lsi += 1
                dwell = 0.0
            if s_l > light_pos[lli]:
                lli += 1
            fl[0, g], fl[1, g], fl[2, g], fl[4, g] = s_l, v_l, dwell, t_sig + dt
            il[0, g], il[1, g] = lsi, lli
    for g in range(m):
        if il[4, g]:
            i = lo + g
            LEAD[i, L_S], LEAD[i, L_V], LEAD[i, L_DWELL] = fl[0, g], fl[1, g], fl[2, g]
            LEAD[i, L_SI], LEAD[i, L_LI] = il[0, g], il[1, g]


@njit(**JIT)
def leader_period(road: Road, lead: np.ndarray, plan: np.ndarray, s: float, v: float,
                  si: int, li: int, t_sig: float, track: np.ndarray) -> None:
    """One car's leader over a decision period (:func:`leader_chunk` for one car at ``s``
    [m], ``v`` [m/s], next lines ``si``, ``li``, signal time ``t_sig`` [s] at the period's
    start): ``lead`` (len(LEAD_FIELDS),) updated, ``plan`` the episode's leaders, ``track``
    (3, K + 1) written."""
    fl, il = leader_work()
    leader_chunk(road, 0, 1, np.ones(1, dtype=np.bool_), lead.reshape((1, lead.shape[0])),
                 plan.reshape((1, plan.shape[0], plan.shape[1])), np.array([s]), np.array([v]),
                 np.array([t_sig]), np.zeros(1), np.array([si]), np.array([li]),
                 track.reshape((1, track.shape[0], track.shape[1])), fl, il)


@njit(**INLINE)
def gap_period(c: np.ndarray, lead: np.ndarray, track: np.ndarray, dts: np.ndarray) -> float:
    """The bumper-to-bumper gaps after the period's samples driven (``dts > 0``) from the
    car's ``track``, with their statistics into ``lead``: a gap turning negative is a
    collision, the smallest gap, time following and the gap's integral over it; the last
    gap stays in ``lead`` (``inf`` without a leader). Returns the period's collisions."""
    hits = 0.0
    for j in range(dts.shape[0]):
        dt = dts[j]
        if not dt > 0.0:
            continue
        s_l = track[TR_LEAD_S, j + 1]
        if s_l == math.inf:
            lead[L_GAP] = math.inf
            continue
        gap = s_l - c[LEAD_LEN] - track[TR_CAR_S, j + 1]
        if gap < 0.0 and not lead[L_GAP] < 0.0:
            hits += 1.0
        lead[L_GAP] = gap
        lead[L_MIN_GAP] = np_minimum(lead[L_MIN_GAP], gap)
        if gap < c[FOLLOW]:
            lead[L_FOLLOW_S] += dt
            lead[L_GAP_INT] += gap * dt
    lead[L_COLLISIONS] += hits
    return hits


@njit(**INLINE)
def sample_force(road: Road, f_cmd: float, s: float, v: float, phase: int, si: int,
                 li: int, dwell: float, dec: int, guarded: bool, dwell_req: float,
                 a_cap: float = math.inf):
    """The first half of :func:`car_sample`: the force the car applies in the sample (limits,
    stop guard, gap guard) and the guard's state after it.

    :param phase: the phase of light ``li`` at the sample's start (:func:`light_phase`)

    :return: ``(f, fg, si, dwell, dec)``: the force applied [N], the grade force
        ``m g sin(theta)`` at ``s`` [N], the next stop sign, the dwell [s], the light decision
    """
    c = road.c
    dt = c[DT]
    fg = grade_force(road, s)
    f_cmd = deliverable(c, v, f_cmd)
    # the stop guard: serve a stop sign after the dwell, then the light's decision
    d_stop = road.stop_pos[si] - s - c[STANDOFF]
    at_line = v < c[STOPPED] and d_stop < c[STOP_ZONE]
    dwell = dwell + dt if at_line else 0.0
    if at_line and dwell >= dwell_req:
        si += 1
        dwell = 0.0
        d_stop = road.stop_pos[si] - s - c[STANDOFF]
    d_light = road.light_pos[li] - s - c[STANDOFF]
    if phase == 0 and dec == 1:
        dec = 0
    if phase == 1 and dec == 0:
        dec = 1 if v * v <= 2.0 * c[YTHR] * np_maximum(d_light, 0.1) else 2
    if phase == 2 and dec == 0:
        dec = 1
    if li >= road.light_pos.shape[0] - 1:
        dec = 0
    d = np_minimum(d_stop, d_light if dec == 1 else math.inf)
    n_lim = road.limits.shape[0]
    f_rl = road_load(c, v)
    if guarded:  # the creep floor, then the braking envelope's caps
        if v < c[CREEP_SPEED]:
            floor = c[M_EFF] * (c[K_ENV] * (c[CREEP_SPEED] - v)) + f_rl + fg
            f_cmd = np_maximum(f_cmd, floor)
        if d < math.inf:
            f_cmd = np_minimum(f_cmd, envelope_cap(c, d, v, f_rl, fg))
        # turns and lower limits: follow the bound down, read at the first whole metre past
        # the sample's end (the table's metres and the sample's travel would otherwise lag)
        ib = int(s + v * dt) + 1
        ib = 0 if ib < 0 else (ib if ib < n_lim else n_lim - 1)
        v_bound = road.bound[ib]
        if v_bound < math.inf:
            ahead = road.bound[ib + 1] if ib + 1 < n_lim else v_bound
            dv_ds = ahead - v_bound if ahead < math.inf else 0.0
            acc = np_maximum(c[K_ENV] * (v_bound - v) + v * dv_ds, -c[EMERG])
            cap = c[M_EFF] * acc + f_rl + fg
            if cap < f_cmd:
                f_cmd = cap
    if a_cap < math.inf:  # the gap guard, every seat
        cap = c[M_EFF] * a_cap + f_rl + fg
        if not v > 0.0 and cap < 0.0:
            cap = 0.0
        if cap < f_cmd:
            f_cmd = cap
    return f_cmd, fg, si, dwell, dec


@njit(**INLINE)
def sample_motion(road: Road, s: float, v: float, v_new: float, t: float, clk: float, si: int,
                  li: int, dwell: float, dec: int):
    """The second half of :func:`car_sample`, after the vehicle step from ``v`` to ``v_new``
    [m/s]: the position, lines crossed, speeding, arrival.

    :return: ``(s, si, li, dwell, dec, ran_stop, ran_red, speeding_m, arrived)`` after the
        sample
    """
    c = road.c
    dt = c[DT]
    n_lim = road.limits.shape[0]
    idx = int(s)
    idx = 0 if idx < 0 else (idx if idx < n_lim else n_lim - 1)
    s_new = s + (0.5 * dt) * (v + v_new)
    ran_stop = False
    ran_red = False
    if s_new > road.stop_pos[si]:
        si += 1
        dwell = 0.0
        ran_stop = True
    if s_new > road.light_pos[li]:
        ran_red = light_phase(road, li, (t + clk) + dt)[0] == 2
        li += 1
        dec = 0
    excess = 0.5 * (v + v_new) - road.limits[idx] - c[TOL]
    speeding = excess * dt if excess > 0.0 else 0.0
    arrived = s_new >= c[LENGTH] or (s_new >= c[FINISH] and v_new < c[STOPPED])
    return s_new, si, li, dwell, dec, ran_stop, ran_red, speeding, arrived


@njit(**INLINE)
def car_sample(road: Road, f_cmd: float, s: float, v: float, t: float, clk: float, si: int,
               li: int, dwell: float, dec: int, guarded: bool, dwell_req: float,
               a_cap: float = math.inf):
    """One car, one sample: limits, stop guard, gap guard (:func:`sample_force`), vehicle
    (:func:`rk4_speed`), lines crossed, speeding, arrival (:func:`sample_motion`).

    :param f_cmd: the driver's force command [N]
    :param s: position [m]
    :param v: speed [m/s]
    :param t: time since the episode's start [s]
    :param clk: the signal clock's start [s] (signal time is ``t + clk``)
    :param si: index of the next stop sign
    :param li: index of the next light
    :param dwell: time at rest at the current stop line [s]
    :param dec: light decision (0 none, 1 stop, 2 go)
    :param guarded: whether the stop guard clips the command
    :param dwell_req: time at rest that serves a stop sign [s]
    :param a_cap: the gap guard's acceleration cap [m/s^2] (:func:`gap_guard_accel`;
        ``inf``: no leader), applied as the force ``m_eff a_cap`` plus road load and grade
        (at rest, no less than 0: the brakes hold the car)
    :return: ``(s, v, f, si, li, dwell, dec, ran_stop, ran_red, speeding_m, arrived)`` after
        the sample (``f`` the force applied [N], ``speeding_m`` the sample's excess speed
        integral [m])
    """
    f, fg, si, dwell, dec = sample_force(road, f_cmd, s, v, light_phase(road, li, t + clk)[0],
                                         si, li, dwell, dec, guarded, dwell_req, a_cap)
    v_new = rk4_speed(road.c, v, f - fg)
    s_new, si, li, dwell, dec, ran_stop, ran_red, speeding, arrived = sample_motion(
        road, s, v, v_new, t, clk, si, li, dwell, dec)
    return s_new, v_new, f, si, li, dwell, dec, ran_stop, ran_red, speeding, arrived


# ------------------------------------------------------------------------------ the energy
@njit(**INLINE)
def _battery_ok(c: np.ndarray, p: float, u2: float, low: bool, high: bool) -> bool:
    """Whether the battery can deliver ``p`` [W] (power limits, OCV-R discriminant, SoC
    window). Written with ``&`` and ``|`` (no short circuit, so no branch), as the rest of
    :func:`sample_energy`: the loop over a period's samples then compiles to vector
    instructions, 8 samples at a time (the ECMS step took 60 ns a sample, 8 ns so, with the
    same numbers)."""
    return ((p <= c[BATT_DIS]) & (p >= -c[BATT_CHG]) & (u2 - (4.0 * c[R_BATT]) * p >= 0.0)
            & ((not low) | (p <= 0.0)) & ((not high) | (p >= 0.0)))


@njit(**INLINE)
def sample_energy(c: np.ndarray, f: float, v: float, u_oc: float, low: bool, high: bool):
    """ECMS at one sample: ``(fuel rate [g/s], battery power [W], engine on, battery
    current [A])`` for the force ``f`` [N] at the mean speed ``v`` [m/s].

    :param u_oc: open-circuit voltage [V]
    :param low: the SoC is at or below its window
    :param high: the SoC is at or above its window
    """
    q, eta_m, eta_evt = c[Q_LHV], c[ETA_M], c[ETA_EVT]
    kk = c[S_EQ] / q
    u2 = u_oc * u_oc
    p_wheel = f * v
    p_trac = np_maximum(p_wheel, 0.0)
    p_regen = np_minimum(p_wheel, 0.0) * c[REGEN_FRACTION]
    speed = abs(v)
    fade = np_minimum(speed * c[INV_REGEN_FADE], 1.0)
    limit = np_minimum(speed * c[REGEN_MAX_FORCE] * fade, c[REGEN_MAX_POWER])
    p_regen = np_maximum(p_regen, -limit)
    # a sample either drives or brakes, so the motor's electric power is
    # p_trac / eta_m + p_regen eta_m (one of the two terms is zero)
    regen_elec = p_regen * eta_m
    pb_off = ((p_trac / eta_m) + regen_elec) + c[AUX]
    p_eng = np_minimum(np_maximum(p_trac / eta_evt + c[CHARGE_P], c[ENG_MIN]), c[ENG_MAX])
    p_ice_wheel = np_minimum(p_eng * eta_evt, p_trac)
    p_drive_on = p_trac - p_ice_wheel
    p_gen = (p_eng - p_ice_wheel / eta_evt) * c[GEN_EFF]
    pb_on = (((p_drive_on / eta_m) + regen_elec) - p_gen) + c[AUX]
    x = p_eng / c[BEST_P]
    fuel_on = (p_eng / c[WILLANS] + c[IDLE_FUEL] + (x * c[FRICTION]) * x) / q
    ok_off = (p_trac <= c[MOTOR_MAX]) & _battery_ok(c, pb_off, u2, low, high)
    ok_on = ((p_drive_on <= c[MOTOR_MAX]) & (p_gen <= c[GEN_MAX])
             & _battery_ok(c, pb_on, u2, low, high))
    # the engine runs where only it is feasible, where it is cheaper, or where neither is
    on = (((pb_on * kk + fuel_on) < pb_off * kk) & ok_on) | (not ok_off)
    p_batt = pb_on if on else pb_off
    disc = math.sqrt(np_maximum(u2 - p_batt * (4.0 * c[R_BATT]), 0.0)) + u_oc
    return (fuel_on * 1.0 if on else fuel_on * 0.0), p_batt, on, (p_batt * 2.0) / disc


@njit(**INLINE)
def car_energy(road: Road, tf: np.ndarray, tv: np.ndarray, tdt: np.ndarray, soc: float,
               work: np.ndarray, sums: np.ndarray) -> None:
    """A car's period energy into ``sums`` (:data:`SUM_FIELDS` fuel..ice) from its samples.

    :param tf: applied force of each sample [N], (K,)
    :param tv: mean speed of each sample [m/s], (K,)
    :param tdt: duration of each sample [s] (0 after the car arrived), (K,)
    :param soc: SoC at the period's start [-]
    :param work: scratch, :func:`period_work`'s
    """
    c = road.c
    u_oc = np_interp(soc, road.ocv_soc, road.ocv_v)
    low = soc <= c[SOC_MIN]
    high = soc >= c[SOC_MAX]
    for j in range(tf.shape[0]):
        fuel, p_batt, on, current = sample_energy(c, tf[j], tv[j], u_oc, low, high)
        dt = tdt[j]
        work[0, j] = fuel * dt
        work[1, j] = (1.0 if on else 0.0) * dt
        work[2, j] = p_batt * dt
        work[3, j] = current * dt
    k = tf.shape[0]
    stack = work[W_STACK:]
    fuel_g = row_sum(work[0, :k], stack)
    batt_j = row_sum(work[2, :k], stack)
    sums[SUM_FUEL] = fuel_g
    sums[SUM_BATT] = batt_j
    sums[SUM_EQF] = fuel_g + (c[S_EQ] / c[Q_LHV]) * batt_j
    sums[SUM_DSOC] = -row_sum(work[3, :k], stack) / c[CAPACITY]
    sums[SUM_ICE] = row_sum(work[1, :k], stack)


@njit(**JIT)
def energy_of_samples(tables: tuple, f: np.ndarray, v: np.ndarray, dt: np.ndarray,
                      soc: np.ndarray, out: np.ndarray) -> None:
    """:func:`car_energy` of every row of ``(N, K)`` samples into ``out`` (N, 5).

    :param tables: ``tuple(road)`` of a :class:`Road`
    """
    road = Road(*tables)
    work = period_work(f.shape[1], 1)
    sums = np.empty(len(SUM_FIELDS))
    for i in range(f.shape[0]):
        car_energy(road, f[i], v[i], dt[i], soc[i], work, sums)
        out[i, :] = sums[:5]


# ------------------------------------------------------------------------- a whole period
@njit(**INLINE)
def _power(x: float, n: int) -> float:
    """``x ** n`` as repeated products ``x, x x, (x x) x, ...`` (1 for ``n = 0``)."""
    if n == 0:
        return 1.0
    p = x
    for _ in range(1, n):
        p = p * x
    return p


@njit(**INLINE)
def lift_scaled(road: Road, v: float, f: float, psi: np.ndarray) -> None:
    """The scaled observables ``v^a F^b`` of a measured state into ``psi`` (n_obs,)."""
    vs = v * road.c[INV_SV]
    fs = f * road.c[INV_SF]
    for j in range(road.expo.shape[0]):
        a, b = road.expo[j, 0], road.expo[j, 1]
        if a:
            psi[j] = _power(vs, a) * _power(fs, b) if b else _power(vs, a)
        else:
            psi[j] = _power(fs, b) if b else 1.0


@njit(**INLINE)
def _idle_period(i, v, f, VS, FS, DTS, SUMS) -> None:
    """Car ``i`` is not stepped (not in the mask, or arrived): it holds its state for the
    period, which lasts 0 s and adds nothing."""
    VS[i, 0] = v
    FS[i, 0] = f
    for j in range(DTS.shape[1]):
        VS[i, j + 1] = v
        FS[i, j + 1] = f
        DTS[i, j] = 0.0
    SUMS[i, :] = 0.0


@njit(**INLINE)
def _hold_sample(i, j, v, f, VS, FS, DTS, tf, tv) -> None:
    """Sample ``j`` of car ``i`` after it arrived: no time, no energy, the state held."""
    VS[i, j + 1] = v
    FS[i, j + 1] = f
    tf[j] = 0.0
    tv[j] = 0.0
    DTS[i, j] = 0.0


@njit(**INLINE)
def _trace_sample(i, j, f, v, v_new, dt, VS, FS, DTS) -> float:
    """Sample ``j`` of car ``i``, from ``v`` to ``v_new`` [m/s] under the force ``f`` [N] for
    ``dt`` [s], into the period's traces; returns its mean speed [m/s] (the energy's)."""
    DTS[i, j] = dt
    VS[i, j + 1] = v_new
    FS[i, j + 1] = f
    return 0.5 * (v + v_new)


@njit(**INLINE)
def _drive_sample(road, i, j, f_cmd, s, v, t, clk, si, li, dwell, dec, guarded, dwell_req,
                  VS, FS, DTS, tf, tv, a_cap):
    """Sample ``j`` of car ``i`` under the command ``f_cmd`` (:func:`car_sample`, the gap
    guard's cap ``a_cap``), recorded in the period's arrays; returns ``(s, v, f, t, si, li,
    dwell, dec, ran_stop, ran_red, speeding_m, arrived)`` after it."""
    dt = road.c[DT]
    s_new, v_new, f, si, li, dwell, dec, ran_stop, ran_red, exc, done = car_sample(
        road, f_cmd, s, v, t, clk, si, li, dwell, dec, guarded, dwell_req, a_cap)
    tf[j] = f
    tv[j] = _trace_sample(i, j, f, v, v_new, dt, VS, FS, DTS)
    return s_new, v_new, f, t + dt, si, li, dwell, dec, ran_stop, ran_red, exc, done


@njit(**INLINE)
def _traffic_sample(road, i, j, f_cmd, s, v, t, clk, si, li, dwell, dec, guarded, dwell_req,
                    VS, FS, DTS, tf, tv, traffic_on, track, headway):
    """:func:`_drive_sample` behind the leader on the car's ``track`` (the gap guard's cap,
    :func:`gap_guard_accel`, with the seat's ``headway``), the car's position written onto
    the track; without traffic (``traffic_on`` false) no cap and the track untouched.

    One call of :func:`_drive_sample` for both cases: with one per branch the loop body was
    inlined twice and the Koopman seats' period ran 1.4x slower without traffic."""
    cap = (gap_guard_accel(gap_guard_constants(road.c), track[TR_LEAD_S, j],
                           track[TR_LEAD_V, j], headway, s, v) if traffic_on else math.inf)
    out = _drive_sample(road, i, j, f_cmd, s, v, t, clk, si, li, dwell, dec, guarded,
                        dwell_req, VS, FS, DTS, tf, tv, cap)
    if traffic_on:
        track[TR_CAR_S, j + 1] = out[0]
    return out


@njit(**INLINE)
def _track_hits(road, traffic_on, lead, track, dts) -> float:
    """With traffic, the period's gaps and collisions (:func:`gap_period`); 0 without."""
    return gap_period(road.c, lead, track, dts) if traffic_on else 0.0


@njit(**KERNEL)
def chunk_period(road, lo, hi, mask, u, v_adv, rows, gains, S, V, F, T, clock, soc, arrived, SI,
                 LI, DW, dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, work, lanes,
                 lane, ilane, flags) -> None:
    """The period of cars ``lo .. hi - 1`` (at most :data:`CHUNK_CARS`) of a closed-form seat:
    commands from each car's lifted state, K samples, energy. The arrays are those of
    :func:`koopenv.envs.closed_form.closed_form_step` (``LEAD`` (N, len(LEAD_FIELDS)) the
    leaders' state, :mod:`koopenv.envs.traffic`; ``TRACK`` (N, 3, K + 1) the cars' tracks
    with their leaders driven (:func:`leader_periods`), the car's positions written,
    :data:`TRACK_FIELDS`; no rows without traffic); ``work``, ``lanes``, ``lane``, ``ilane``
    and ``flags`` are :func:`chunk_work`'s scratch.

    The cars go through each sample together, in three loops over the chunk: the forces
    (:func:`sample_force`), the vehicle step (:func:`rk4_step` on constants read once, a loop
    the compiler turns into vector instructions), the motion (:func:`sample_motion`); each
    car's numbers are those of :func:`car_sample` run car after car. A car's samples form one
    chain of dependent arithmetic (RK4's four stages, then the next sample's guard), so car
    after car the processor mostly waited on it; side by side, the cars' chains overlap. Measured on
    the project's 2-core machine, one machine state: 79 -> 50 ns a sample with the guard.

    During the period a car's state lives in the chunk's own rows, written back to the
    fleet's arrays at its end: written there every sample, the state of cars of neighbouring
    chunks shared cache lines (16 cars' ``int8`` decisions are 16 bytes), and the threads of
    a parallel step slowed each other down: a vector env of 1024 ran 251-334k env-steps/s
    against 309-380k for the code before the chunks, alternating in one series; with the
    chunk's own rows 231-344k against 188-243k."""
    k = DTS.shape[1]
    n_obs = road.expo.shape[0]
    c = road.c
    dt = c[DT]
    psi = work[4, :n_obs]
    gap = work[8, :k]
    plan, tf, tv = lanes[0], lanes[1], lanes[2]
    red, stops, speeding, net, v_new, a_cap, s, v, f, t, dw, clk, req, until = lane
    si, li, dec, phase, phase_li = ilane
    started, active, guard = flags[0], flags[1], flags[2]
    m = hi - lo
    for g in range(m):  # the chunk's cars' state into the chunk's own rows (see above)
        i = lo + g
        started[g] = mask[i] and not arrived[i]
        active[g] = started[g]
        if not started[g]:
            _idle_period(i, V[i], F[i], VS, FS, DTS, SUMS)
            continue
        s[g], v[g], f[g], t[g], dw[g] = S[i], V[i], F[i], T[i], DW[i]
        clk[g], req[g], guard[g] = clock[i], dwell_req[i], guarded[i]
        si[g], li[g], dec[g] = SI[i], LI[i], DEC[i]
        phase_li[g] = -1  # no phase read yet this period
        VS[i, 0] = v[g]
        FS[i, 0] = f[g]
        lift_scaled(road, v[g], f[g], psi)
        us = u[i] * c[INV_SV]
        for j in range(k):  # rows @ psi_0, summed over the observables in order
            acc = rows[i, j, 0] * psi[0]
            for o in range(1, n_obs):
                acc = acc + rows[i, j, o] * psi[o]
            plan[g, j] = (acc + us * gains[i, j]) * c[SF]
        red[g] = 0.0
        stops[g] = 0.0
        speeding[g] = 0.0
    traffic_on = TRACK.shape[1] > 0
    a_cap[:] = math.inf
    a_rl, b_rl, c_rl, inv_m = c[A_RL], c[B_RL], c[C_RL], c[INV_M]  # rk4_step's, read once
    guard_c = gap_guard_constants(c)
    for j in range(k):
        if traffic_on:  # the gap guard's caps, in a loop of their own (in the forces' loop
            for g in range(m):  # they made it slower without traffic too)
                i = lo + g
                a_cap[g] = gap_guard_accel(guard_c, TRACK[i, TR_LEAD_S, j],
                                           TRACK[i, TR_LEAD_V, j],
                                           LEAD[i, L_HEADWAY], s[g], v[g])
        for g in range(m):
            if not active[g]:
                net[g] = 0.0
                continue
            t_sig = t[g] + clk[g]
            phase[g], until[g], phase_li[g] = held_phase(road, li[g], t_sig, phase[g],
                                                         until[g], phase_li[g])
            f[g], fg, si[g], dw[g], dec[g] = sample_force(road, plan[g, j], s[g], v[g], phase[g],
                                                          si[g], li[g], dw[g], dec[g], guard[g],
                                                          req[g], a_cap[g])
            tf[g, j] = f[g]
            net[g] = f[g] - fg
        for g in range(m):  # vector instructions: no branch, no call, no load from c
            v_new[g] = rk4_step(dt, a_rl, b_rl, c_rl, inv_m, v[g], net[g])
        for g in range(m):
            i = lo + g
            if not active[g]:  # arrived in the period (a car that idles was written above)
                if started[g]:
                    _hold_sample(i, j, v[g], f[g], VS, FS, DTS, tf[g], tv[g])
                continue
            v0, v1 = v[g], v_new[g]
            s1, si[g], li[g], dw[g], dec[g], ran_stop, ran_red, exc, done = sample_motion(
                road, s[g], v0, v1, t[g], clk[g], si[g], li[g], dw[g], dec[g])
            tv[g, j] = _trace_sample(i, j, f[g], v0, v1, dt, VS, FS, DTS)
            if traffic_on:
                TRACK[i, TR_CAR_S, j + 1] = s1
            s[g], v[g], t[g] = s1, v1, t[g] + dt
            red[g], stops[g], speeding[g], active[g] = _tally(red[g], stops[g], speeding[g],
                                                              ran_stop, ran_red, exc, done,
                                                              arrived, i)
    for g in range(m):
        i = lo + g
        if started[g]:
            S[i], V[i], F[i], T[i], DW[i] = s[g], v[g], f[g], t[g], dw[g]
            SI[i], LI[i], DEC[i] = si[g], li[g], dec[g]
            _settle_car(road, i, tf[g], tv[g], soc[i], v_adv[i], red[g], stops[g], speeding[g],
                        _track_hits(road, traffic_on, LEAD[i], TRACK[i], DTS[i]), VS, DTS,
                        SUMS, gap, work)


@njit(**INLINE)
def _tally(red, stops, speeding, ran_stop, ran_red, exc, done, arrived, i):
    """A sample's red light, stop sign and speeding added to the period's; car ``i`` marked
    arrived when ``done``; returns ``(red, stops, speeding, drives_on)``."""
    if done:
        arrived[i] = True
    return (red + (1.0 if ran_red else 0.0), stops + (1.0 if ran_stop else 0.0),
            speeding + exc, not done)


@njit(**INLINE)
def _settle_car(road, i, tf, tv, soc, v_adv, red, stops, speeding, hits, VS, DTS, SUMS, gap,
                work) -> None:
    """Car ``i``'s sums of the period (:data:`SUM_FIELDS`; ``hits`` its collisions)."""
    k = DTS.shape[1]
    car_energy(road, tf, tv, DTS[i], soc, work, SUMS[i])
    for j in range(k):  # compliance: |v - v_adv| over the samples
        gap[j] = abs(VS[i, j + 1] - v_adv) * DTS[i, j]
    SUMS[i, SUM_DT] = row_sum(DTS[i], work[W_STACK:])
    SUMS[i, SUM_GAP] = row_sum(gap, work[W_STACK:])
    SUMS[i, SUM_RED] = red
    SUMS[i, SUM_STOP] = stops
    SUMS[i, SUM_SPEEDING] = speeding
    SUMS[i, SUM_COLLIDE] = hits


W_STACK = 9
"""The first of the four rows of :func:`period_work` that are :func:`pairwise_sum`'s stack."""


@njit(**JIT)
def period_work(k: int, n_obs: int) -> np.ndarray:
    """Scratch rows for a car's period of ``k`` samples (:func:`car_energy`'s, the lifted
    state, the compliance gaps, from row :data:`W_STACK` :func:`pairwise_sum`'s stack)."""
    return np.zeros((W_STACK + 4, max(k, n_obs, PAIRWISE_DEPTH)))


@njit(**JIT)
def chunk_work(k: int, n_obs: int):
    """Scratch of :func:`chunk_period` for ``k`` samples: ``(work, lanes, lane, ilane,
    flags)``: a car's :func:`period_work`; each car's force plan, applied forces and mean
    speeds (3, CHUNK_CARS, k); its red lights, stop signs, speeding, net force, next speed,
    gap guard's cap, position, speed, force, time, dwell, signal clock and required dwell
    and the signal time its light's phase holds until (14, CHUNK_CARS); its next stop sign,
    next light, light decision, that light's phase and the light the phase is of (5,
    CHUNK_CARS); whether it started the period, still drives and is guarded (3,
    CHUNK_CARS)."""
    return (period_work(k, n_obs), np.zeros((3, CHUNK_CARS, k)), np.zeros((14, CHUNK_CARS)),
            np.zeros((5, CHUNK_CARS), dtype=np.int64),
            np.zeros((3, CHUNK_CARS), dtype=np.bool_))


@njit(**KERNEL)
def _leader_cars(tables, lo, hi, started, LEAD, PLAN, S, V, T, clock, SI, LI, TRACK, fl,
                 il) -> None:
    """The leaders of cars ``lo .. hi - 1``, chunk by chunk (:func:`leader_chunk`); compiled
    without reference counting (:data:`koopenv.jit.KERNEL`), its scratch from the caller."""
    road = Road(*tables)
    for c0 in range(lo, hi, CHUNK_CARS):
        leader_chunk(road, c0, min(hi, c0 + CHUNK_CARS), started, LEAD, PLAN, S, V, T, clock,
                     SI, LI, TRACK, fl, il)


@njit(**JIT)
def _leaders_serial(tables, started, LEAD, PLAN, S, V, T, clock, SI, LI, TRACK) -> None:
    fl, il = leader_work()
    _leader_cars(tables, 0, started.shape[0], started, LEAD, PLAN, S, V, T, clock, SI, LI,
                 TRACK, fl, il)


@njit(parallel=True, **JIT)
def _leaders_parallel(tables, started, LEAD, PLAN, S, V, T, clock, SI, LI, TRACK) -> None:
    n = started.shape[0]
    for b in prange((n + CHUNK_CARS - 1) // CHUNK_CARS):  # chunks, shared out evenly
        fl, il = leader_work()
        _leader_cars(tables, b * CHUNK_CARS, min(n, (b + 1) * CHUNK_CARS), started, LEAD, PLAN,
                     S, V, T, clock, SI, LI, TRACK, fl, il)


def leader_periods(tables, started, LEAD, PLAN, S, V, T, clock, SI, LI, TRACK) -> None:
    """The leaders of a period, before the cars' samples (:func:`leader_chunk` over the cars
    in ``started``), for every seat kind: the cars' loops (:func:`chunk_period`,
    :func:`person_period`, :func:`commanded_sample`) then read the tracks. Batches of
    :data:`PARALLEL_MIN_CARS` or more are split over numba's threads, as the cars are.

    :param tables: ``tuple(road)`` of a :class:`Road`
    :param started: (N,) bool, cars active at the period's start
    :param LEAD: (N, len(LEAD_FIELDS)) the leaders' state, updated; ``PLAN`` the episodes'
        leaders (:mod:`koopenv.envs.traffic`)
    :param TRACK: out, (N, 3, K + 1) the cars' tracks (:data:`TRACK_FIELDS`)
    """
    run = _leaders_parallel if started.shape[0] >= PARALLEL_MIN_CARS else _leaders_serial
    run(tables, started, LEAD, PLAN, S, V, T, clock, SI, LI, TRACK)


@njit(**KERNEL)
def commanded_sample(tables, j, f_cmd, active, S, V, F, T, clock, SI, LI, DW, DEC, guarded,
                     dwell_req, arrived, LEAD, TRACK, VS, FS, DTS, TF, TV, counts) -> int:
    """Sample ``j`` of a period of sample-by-sample seats, given every car's command.

    Cars not ``active`` keep their state (their sample lasts 0 s); a car that arrives is
    marked in ``arrived`` and dropped from ``active``.

    :param tables: ``tuple(road)`` of a :class:`Road`
    :param f_cmd: (N,) force commands [N]
    :param active: (N,) bool, updated
    :param LEAD: (N, len(LEAD_FIELDS)) the leaders' state (the headways)
    :param TRACK: (N, 3, K + 1) the cars' tracks (:func:`leader_periods`), the car's
        position written; (N, 0, K + 1) without traffic
    :param TF: out, applied forces (N, K); ``TV`` mean speeds (N, K)
    :param counts: (N, 3) running :data:`COUNT_FIELDS` of the period
    :return: number of cars that passed a light
    """
    road = Road(*tables)
    traffic_on = TRACK.shape[1] > 0
    crossed = 0
    for i in range(active.shape[0]):
        if not active[i]:
            _hold_sample(i, j, V[i], F[i], VS, FS, DTS, TF[i], TV[i])
            continue
        out = _traffic_sample(road, i, j, f_cmd[i], S[i], V[i], T[i], clock[i], SI[i], LI[i],
                              DW[i], DEC[i], guarded[i], dwell_req[i], VS, FS, DTS, TF[i],
                              TV[i], traffic_on, TRACK[i], LEAD[i, L_HEADWAY])
        crossed += _store_car(out, i, S, V, F, T, SI, LI, DW, DEC, counts, active, arrived)
    return crossed


@njit(**INLINE)
def _store_car(out, i, S, V, F, T, SI, LI, DW, DEC, counts, active, arrived) -> int:
    """Car ``i``'s state after a sample (``out`` of :func:`_drive_sample`) into the fleet's
    arrays, its counts added up; returns whether it passed a light."""
    li0 = LI[i]
    S[i], V[i], F[i], T[i], SI[i], LI[i], DW[i], DEC[i] = out[:8]
    counts[i, 0], counts[i, 1], counts[i, 2], active[i] = _tally(
        counts[i, 0], counts[i, 1], counts[i, 2], out[8], out[9], out[10], out[11], arrived,
        i)
    return 1 if LI[i] != li0 else 0


@njit(**JIT)
def settle_period(tables, started, TF, TV, DTS, soc, v_adv, counts, LEAD, TRACK, VS,
                  SUMS) -> None:
    """The sums (:data:`SUM_FIELDS`) of a period of sample-by-sample seats, with traffic
    the gaps and collisions (:func:`gap_period`).

    :param tables: ``tuple(road)`` of a :class:`Road`
    :param started: (N,) bool, cars that were active at the period's start (others: zeros)
    :param LEAD: the leaders' state, updated; ``TRACK`` as for :func:`commanded_sample`
    """
    k = DTS.shape[1]
    _settle_cars(Road(*tables), started, TF, TV, DTS, soc, v_adv, counts, LEAD, TRACK, VS, SUMS,
                 np.empty(k), period_work(k, 1))


@njit(**KERNEL)
def _settle_cars(road, started, TF, TV, DTS, soc, v_adv, counts, LEAD, TRACK, VS, SUMS, gap,
                 work) -> None:
    """:func:`settle_period`'s loop over the cars (``gap``, ``work``: its scratch)."""
    for i in range(started.shape[0]):
        if not started[i]:
            SUMS[i, :] = 0.0
            continue
        hits = _track_hits(road, TRACK.shape[1] > 0, LEAD[i], TRACK[i], DTS[i])
        _settle_car(road, i, TF[i], TV[i], soc[i], v_adv[i], counts[i, 0], counts[i, 1],
                    counts[i, 2], hits, VS, DTS, SUMS, gap, work)


# ------------------------------------------------------------------- people, compiled too
@njit(**INLINE)
def _person_command(sensor, i, t_sig, s, v, u, params, pf, buffer, noise, noise_ring,
                    noise_drawn, w, cleared_stop, dwell_p, light_seen, decision, kk, ep_start,
                    ep_end) -> float:
    """Person ``i``'s force command for a sample [N]: the road as they see it
    (:func:`koopenv.drivers.road.sense_row`), then :func:`koopenv.drivers.person.person_row`."""
    seen = sense_row(sensor, t_sig, s, v)
    f_cmd = person_row(i, u, seen, params, pf, buffer, noise, noise_ring, noise_drawn, w,
                       cleared_stop, dwell_p, light_seen, decision, kk, ep_start, ep_end)
    if not math.isfinite(f_cmd):  # never seen (tests/drivers: people are finite); a kernel
        f_cmd = 0.0               # bug then coasts rather than poison the car
    return f_cmd


@njit(**JIT)
def _person_car(road, sensor, i, mask, u, v_adv, S, V, F, T, clock, soc, arrived, SI, LI, DW,
                dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, params, pf, buffer,
                noise, noise_ring, noise_drawn, w, cleared_stop, dwell_p, light_seen, decision, kk,
                ep_start, ep_end, work) -> bool:
    """Person ``i``'s period (each sample: the road, the person's command, the car); returns
    whether the car passed a light."""
    k = DTS.shape[1]
    tf, tv, gap, track = work[6, :k], work[7, :k], work[8, :k], TRACK[i]
    s, v, f, t = S[i], V[i], F[i], T[i]
    if not mask[i] or arrived[i]:
        _idle_period(i, v, f, VS, FS, DTS, SUMS)
        return False
    VS[i, 0] = v
    FS[i, 0] = f
    si, li, li0, dw, dec = SI[i], LI[i], LI[i], DW[i], DEC[i]
    red = 0.0
    stops = 0.0
    speeding = 0.0
    active = True
    traffic_on = TRACK.shape[1] > 0
    headway = LEAD[i, L_HEADWAY]
    for j in range(k):
        if not active:
            _hold_sample(i, j, v, f, VS, FS, DTS, tf, tv)
            continue
        f_cmd = _person_command(sensor, i, t + clock[i], s, v, u[i], params, pf, buffer,
                                noise, noise_ring, noise_drawn, w, cleared_stop, dwell_p,
                                light_seen, decision, kk, ep_start, ep_end)
        s, v, f, t, si, li, dw, dec, ran_stop, ran_red, exc, done = _traffic_sample(
            road, i, j, f_cmd, s, v, t, clock[i], si, li, dw, dec, guarded[i],
            dwell_req[i], VS, FS, DTS, tf, tv, traffic_on, track, headway)
        red, stops, speeding, active = _tally(red, stops, speeding, ran_stop, ran_red,
                                              exc, done, arrived, i)
    _settle_car(road, i, tf, tv, soc[i], v_adv[i], red, stops, speeding,
                _track_hits(road, traffic_on, LEAD[i], track, DTS[i]), VS, DTS, SUMS, gap, work)
    S[i], V[i], F[i], T[i] = s, v, f, t
    SI[i], LI[i], DW[i], DEC[i] = si, li, dw, dec
    return li != li0


@njit(**KERNEL)
def _person_cars(lo, hi, road, sensor, mask, u, v_adv, S, V, F, T, clock, soc, arrived, SI, LI,
                 DW, dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, params, pf, buffer,
                 noise, noise_ring, noise_drawn, w, cleared_stop, dwell_p, light_seen, decision,
                 kk, ep_start, ep_end, work) -> int:
    """People ``lo .. hi - 1``'s periods (:func:`_person_car`); returns how many passed a
    light. One loop for the serial kernel (all cars) and each task of the parallel one (a
    chunk), compiled without reference counting (:data:`koopenv.jit.KERNEL`; ``work``, the
    scratch, from the caller)."""
    crossed = 0
    for i in range(lo, hi):
        crossed += _person_car(road, sensor, i, mask, u, v_adv, S, V, F, T, clock, soc, arrived, SI,
                               LI, DW, dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS,
                               SUMS, params, pf, buffer, noise, noise_ring, noise_drawn, w,
                               cleared_stop, dwell_p, light_seen, decision, kk, ep_start, ep_end,
                               work)
    return crossed


@njit(**JIT)
def _person_serial(tables, sensor_tables, mask, u, v_adv, S, V, F, T, clock, soc, arrived, SI, LI,
                   DW, dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, params, pf,
                   buffer, noise, noise_ring, noise_drawn, w, cleared_stop, dwell_p, light_seen,
                   decision, kk, ep_start, ep_end) -> int:
    return _person_cars(0, mask.shape[0], Road(*tables), RoadTables(*sensor_tables), mask, u,
                        v_adv, S, V, F, T, clock, soc, arrived, SI, LI, DW, dwell_req, DEC,
                        guarded, LEAD, TRACK, VS, FS, DTS, SUMS, params, pf, buffer, noise,
                        noise_ring, noise_drawn, w, cleared_stop, dwell_p, light_seen, decision,
                        kk, ep_start, ep_end, period_work(DTS.shape[1], 1))


@njit(parallel=True, **JIT)
def _person_parallel(tables, sensor_tables, mask, u, v_adv, S, V, F, T, clock, soc, arrived, SI, LI,
                     DW, dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, params, pf,
                     buffer, noise, noise_ring, noise_drawn, w, cleared_stop, dwell_p, light_seen,
                     decision, kk, ep_start, ep_end) -> int:
    road = Road(*tables)
    sensor = RoadTables(*sensor_tables)
    n = mask.shape[0]
    n_chunks = (n + CHUNK_CARS - 1) // CHUNK_CARS
    crossed = 0
    for b in prange(n_chunks):  # chunks of cars, shared out evenly (CHUNK_CARS)
        crossed += _person_cars(b * CHUNK_CARS, min(n, (b + 1) * CHUNK_CARS), road, sensor, mask,
                                u, v_adv, S, V, F, T, clock, soc, arrived, SI, LI, DW, dwell_req,
                                DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, params, pf, buffer,
                                noise, noise_ring, noise_drawn, w, cleared_stop, dwell_p,
                                light_seen, decision, kk, ep_start, ep_end,
                                period_work(DTS.shape[1], 1))
    return crossed


def person_period(road: Road, people: object, sensor_tables: tuple, mask, u, v_adv, s, v, f,
                  t, clock, soc, arrived, stop_idx, light_idx, dwell, dwell_req, decision,
                  guarded, lead, track, vs, fs, dts, sums) -> int:
    """One decision period of N synthetic people (:class:`koopenv.drivers.human.HumanDriver`
    rows shown the advisory itself, no profile), compiled: each sample the car's road
    (:func:`koopenv.drivers.road.sense_row`), the person's command
    (:func:`koopenv.drivers.person.person_row`), then :func:`car_sample`; the same numbers as
    stepping the driver object sample by sample (:meth:`Fleet._period_by_sample
    <koopenv.envs.fleet.Fleet._period_by_sample>`).

    :param people: the seat's :class:`~koopenv.drivers.human.HumanDriver` (one row per car)
    :param sensor_tables: ``tuple(RoadSensor.tables)``
    Other parameters: as :func:`koopenv.envs.closed_form.closed_form_step`.
    """
    rows = np.flatnonzero(mask & ~arrived)
    if rows.size:
        people.prefetch_noise(rows, dts.shape[1])
    run = _person_parallel if mask.shape[0] >= PARALLEL_MIN_CARS else _person_serial
    return int(run(tuple(road), sensor_tables, mask, u, v_adv, s, v, f, t, clock,
                              soc, arrived, stop_idx, light_idx, dwell, dwell_req, decision,
                              guarded, lead, track, vs, fs, dts, sums, *people.kernel_args()))
