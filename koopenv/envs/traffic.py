r"""Traffic: lead vehicles on the route, what the seat sees of them, and the episode's plan.

With ``traffic=True`` (:class:`koopenv.envs.config.EnvConfig`) a car may have a leader in
its lane. This module owns the *facts* of traffic -- the leaders' parameters, the layout of
their state, how an episode's leaders are drawn, what the observation shows of them -- and
:mod:`koopenv.envs.sample` owns the *rules* of a 25 ms sample with a leader (every rule of a
sample lives there, for every seat):

* **the leader** is highway-env's Intelligent Driver Model, ``IDMVehicle.acceleration``
  with its class constants (:class:`koopenv.drivers.idm.IDMParams`: ``a = 3 m/s^2``,
  ``b = 5 m/s^2``, ``d0 = 5 m + 5 m`` length, ``T = 1.5 s``, ``delta = 4``, command clipped
  to ``+-6 m/s^2``), integrated as highway-env's ``Vehicle.step`` does (position with the
  speed at the sample's start, then ``v <- max(v + a dt, 0)``) at the env's 40 Hz. Its
  wanted speed is drawn per leader as a fraction of the road's speed cap ahead
  (:data:`WANTED_RATIO`), read on the cap's braking envelope at :data:`TARGET_DECEL_MPS2`
  (:func:`koopenv.envs.seats.speed_bound_table`), so a leader slows before a turn instead
  of in it.
* **stops for the leader** are highway-env obstacles: a stopped virtual vehicle placed so
  IDM halts at the line (:func:`koopenv.drivers.idm.stop_line_gap_m`) at every stop sign
  until the leader has stood :data:`LEADER_DWELL_S` there, at a red light, and at a yellow
  light it can still stop for at IDM's comfortable deceleration ``b``.
* **the seat's gap guard** caps every seat's force command, guarded or not, at IDM's
  interaction with the leader: highway-env's ``IDMVehicle.acceleration`` without a free-road
  limit, ``a_c [1 - (d*/d)^2]`` with ``d* = s0 + T_h v + v (v - v_l) / (2 sqrt(a_c b))``,
  the jam gap :data:`JAM_GAP_M` and the seat's time headway ``T_h`` (drawn per person,
  :func:`person_headway_s`), and at most the stop guard's emergency deceleration. Behind a
  steady leader a car that wants to go faster settles at the bumper gap ``s0 + T_h v``; the
  synthetic people, who do not model a leader themselves, follow by it with their own
  headway. A bumper gap turning negative is a collision: counted in :data:`LEAD_FIELDS`
  (``info["traffic"]``, ``info["violations"]``) and priced in the reward
  (``EnvConfig.collision_penalty``); ``scripts/traffic.py`` and the tests count them.
* **entry and leaving**: a leader pulls in ahead of the car at the start of the first
  decision period after the car passed the plan's entry point (a gap of
  :data:`ENTRY_GAP_M` plus the car's own headway distance, at the car's speed), drives
  until it has covered :data:`STAY_M` and turns off (or reaches the route's end); the next
  one pulls in after :data:`FREE_M` of free road. The plan is drawn at reset from the
  episode's seed (:func:`draw_plan`).

Why the leader is not highway-env's own ``IDMVehicle`` object: stepping a Python vehicle
object costs tens of microseconds a sample, so a vector env of 1,024 cars would run at a
few hundred env-steps per second against 300k+ without traffic; the leader runs compiled, a
period ahead of the car's samples (:func:`koopenv.envs.sample.leader_period`), with
highway-env's formula and constants
(``tests/envs/test_traffic.py`` checks the compiled acceleration against
``IDMVehicle.acceleration`` on a highway-env road, and a leader's trip against highway-env's
integration).
"""

from __future__ import annotations

import math
import re

import numpy as np

from koopenv.drivers.idm import IDMParams

LEAD_FIELDS = ("present", "s", "v", "stop_idx", "light_idx", "dwell", "next", "leave_at",
               "headway", "gap", "collisions", "min_gap", "follow_s", "gap_int")
"""Columns of a car's leader state (:attr:`koopenv.envs.fleet.Fleet.lead`, float64):
whether a leader is there (0/1), its front's position [m] and speed [m/s], its next stop
sign and light (indices into the route's tables), its time at rest at a stop line [s], the
plan's next leader (index), where it turns off [m]; the seat's time headway [s]; the
bumper-to-bumper gap after the last sample [m] (``inf`` without a leader), collisions this
episode (a gap turning negative), the smallest gap seen [m], time spent following within
:data:`FOLLOW_RANGE_M` [s] and the integral of the gap over that time [m s]."""
(L_PRESENT, L_S, L_V, L_SI, L_LI, L_DWELL, L_NEXT, L_LEAVE, L_HEADWAY, L_GAP, L_COLLISIONS,
 L_MIN_GAP, L_FOLLOW_S, L_GAP_INT) = range(len(LEAD_FIELDS))

PLAN_FIELDS = ("enter_at", "gap", "stay", "ratio")
"""Columns of an episode's leader plan (one row per leader, in order): the car's position at
which the leader pulls in [m], its gap ahead of the car's front then, beyond the car's own
headway distance [m], how far it drives before it turns off [m], its wanted speed as a
fraction of the speed cap [-]."""
P_ENTER, P_GAP, P_STAY, P_RATIO = range(len(PLAN_FIELDS))

LEADER = IDMParams()
"""The leaders' IDM: highway-env's ``IDMVehicle`` constants (:mod:`koopenv.drivers.idm`)."""
LEADER_LENGTH_M = 5.0
"""Length of a lead vehicle [m] (highway-env's ``Vehicle.LENGTH``); positions are fronts,
so the leader's rear is this far behind its position."""
LEADER_DWELL_S = 1.2
"""Time a leader stands at a stop sign before going [s] (the stop guard's
:attr:`koopenv.envs.seats.GuardParams.dwell_s`)."""
LEADER_SERVED_M = 2.0
"""Distance to a stop line within which a leader at rest is standing at it [m]
(:attr:`koopenv.drivers.idm.IDMDriver.stop_reached_m`)."""
LEADER_AT_REST_MPS = 0.1
"""Speed below which a leader is at rest [m/s] (as :class:`koopenv.drivers.idm.IDMDriver`)."""
JAM_GAP_M = 2.0
"""Bumper-to-bumper gap the gap guard keeps at rest [m] (the IDM paper's jam distance
``s0 = 2 m``, Treiber, Hennecke & Helbing 2000)."""
DEFAULT_HEADWAY_S = 1.5
"""Time headway of a seat that is not a study person's [s] (highway-env's
``IDMVehicle.TIME_WANTED``)."""
HEADWAY_RANGE_S = (1.0, 2.0)
"""Range of the people's time headways [s], drawn uniformly per person. People keep a
roughly constant *time* headway across speeds (Taieb-Maimon & Shinar 2001, "Minimum and
comfortable driving headways: reality versus perception", Human Factors 43(1)); observed
car-following headways lie between 1 and 2 s with a lower limit near 1 s (Ayres, Li,
Schleuning & Young 2001, "Preferred time-headway of highway drivers", IEEE ITSC); the range
brackets the IDM's calibrated ``T = 1.6 s`` (Treiber, Hennecke & Helbing 2000) and
highway-env's 1.5 s. Urban, slower driving tends to longer headways (Zhu et al., naturalistic
car-following in China), so the upper end is the less certain one. A lab with headway data
for its subjects replaces it."""
WANTED_RATIO = (0.85, 1.05)
"""Range of a leader's wanted speed as a fraction of the speed cap [-], drawn per leader:
from a leader well below the limit to one slightly above it."""
ENTRY_GAP_M = (10.0, 60.0)
"""Range of a new leader's gap ahead of the car beyond the car's headway distance [m]."""
STAY_M = (400.0, 2500.0)
"""Range of the distance a leader drives before it turns off [m]."""
FREE_M = (100.0, 1200.0)
"""Range of the car's travel between a leader turning off and the next pulling in [m]."""
FIRST_ENTRY_M = (0.0, 300.0)
"""Range of the car's position at which the first leader pulls in [m]."""
TARGET_DECEL_MPS2 = 2.0
"""Deceleration of the envelope a leader's wanted speed is read on ahead of a lower cap
[m/s^2] (the stop guard's planned deceleration)."""
FOLLOW_RANGE_M = 100.0
"""A car with a leader within this gap is following it [m] (gap statistics, the
observation's scale)."""
GAP_SCALE_M = FOLLOW_RANGE_M
"""Scale of the observed gap [m] (no leader, or one farther: 1)."""
REL_SPEED_SCALE_MPS = 40.0
"""Scale of the observed relative speed [m/s] (the observation's speed scale)."""

TRAFFIC_OBS_NAMES = ("leader_gap", "leader_relative_speed")
"""Observation columns appended with ``traffic=True`` (after the online model's)."""
TRAFFIC_OBS_LOW = (0.0, -1.0)
"""Their lower bounds (the upper ones are 1)."""

_PERSON_SEAT = re.compile(r"^(?:human|koopman):(\d+)$")


def plan_rows(length_m: float) -> int:
    """Rows of an episode's plan on a route of ``length_m`` [m]: enough leaders for the
    whole route at the shortest stay and free stretch."""
    return int(math.ceil(length_m / (STAY_M[0] + FREE_M[0]))) + 1


def draw_plan(rng: np.random.Generator, length_m: float) -> np.ndarray:
    """An episode's leaders, (rows, len(PLAN_FIELDS)) (:data:`PLAN_FIELDS`).

    Entry points follow one another: the first at :data:`FIRST_ENTRY_M`, each later one
    the previous entry plus its stay and a free stretch (the car's position then, roughly;
    a leader that turns off later than planned delays the next one, which pulls in as soon
    as the car is past its entry point and no leader is there).

    :param rng: the episode's traffic Generator
    :param length_m: route length [m]
    """
    rows = plan_rows(length_m)
    plan = np.empty((rows, len(PLAN_FIELDS)))
    plan[:, P_GAP] = rng.uniform(*ENTRY_GAP_M, rows)
    plan[:, P_STAY] = rng.uniform(*STAY_M, rows)
    plan[:, P_RATIO] = rng.uniform(*WANTED_RATIO, rows)
    free = rng.uniform(*FREE_M, rows)
    first = rng.uniform(*FIRST_ENTRY_M)
    plan[:, P_ENTER] = first + np.concatenate([[0.0], np.cumsum(plan[:-1, P_STAY]
                                                                 + free[:-1])])
    return plan


def person_headway_s(seat_name: str, study_seed: int) -> float:
    """The time headway of the seat's person [s]: drawn once per study person (the same for
    ``human:<id>`` and its surrogate ``koopman:<id>``), :data:`DEFAULT_HEADWAY_S` for other
    seats.

    :param seat_name: the seat's specification (``Fleet.driver_name``)
    :param study_seed: seed of the study
    """
    match = _PERSON_SEAT.match(seat_name)
    if match is None:
        return DEFAULT_HEADWAY_S
    rng = np.random.default_rng([study_seed, int(match.group(1)), 0x7EAD])
    return float(rng.uniform(*HEADWAY_RANGE_S))


def empty_lead(n: int) -> np.ndarray:
    """Leader state of ``n`` cars with no leader (:data:`LEAD_FIELDS`)."""
    lead = np.zeros((n, len(LEAD_FIELDS)))
    clear_lead(lead, np.ones(n, dtype=bool))
    return lead


def clear_lead(lead: np.ndarray, rows: np.ndarray, headway_s: float = DEFAULT_HEADWAY_S) -> None:
    """Start ``rows`` of ``lead`` with no leader, nothing counted and the headway given."""
    lead[rows] = 0.0
    lead[rows, L_GAP] = lead[rows, L_MIN_GAP] = np.inf
    lead[rows, L_HEADWAY] = headway_s
