r"""A decision step of closed-form seats in one compiled call.

The Koopman seats (:class:`koopenv.envs.seats.KoopmanSeat`) need nothing from Python during
a period: their force commands follow from the lifted state at its start. So for them the
whole step -- the display (:func:`koopenv.envs.bookkeeping.display_row`), the advice map
(:func:`~koopenv.envs.bookkeeping.taken_row`), an inattentive spell's blend, the K samples
(:func:`koopenv.envs.sample.chunk_period`), the period's totals and reward
(:func:`~koopenv.envs.bookkeeping.settle_row`) and the observation
(:func:`~koopenv.envs.bookkeeping.observe_row`) -- runs car by car in one numba call,
:func:`closed_form_step`. Every rule is the row function of its own module, the same one the
batch functions of those modules loop over, so this module adds an order of calls, not a
second implementation. The step reproduces the separate calls it replaced bit for bit (the
committed results, ``tests/agents/test_committed_results.py``, and the JIT-off reference,
``tests/envs/test_sample.py``); ``tests/envs/test_closed_form.py`` checks the observation it
makes against the fleet's, masks, and the parallel path against the serial one.

Why one call
------------
Before it, a step made five compiled calls (display, advice map, period, settlement,
observation), each unboxing its arrays again, with numpy glue between them. Measured on the
project's 2-core machine, old and new code alternating in one machine state
(``scripts/bench_env.py``'s measurements): a single env's ``step`` with its actions drawn
beforehand 62-64 -> 38.5-39 us; Gymnasium's ``benchmark_step`` against CartPole-v1
0.103-0.107x -> 0.127-0.135x (the harness's ``Box.sample`` alone costs about three CartPole
steps: an env that does nothing with koopenv's spaces reaches 0.33-0.36x); a vector env of
1024 on one thread 180k -> 182k env-steps/s (the samples dominate there). The fleet's state
arrays keep their identity for the fleet's life (they are updated in place), so the fleet
binds them once (:func:`bind_state`) and a step passes only its inputs and outputs; numba
still unboxes every array on each call, the price of keeping the state as named arrays that
the people's and the driver objects' paths share. The serial step is compiled without
reference counting (:data:`koopenv.jit.KERNEL`; its scratch is bound with the state, made
once by :func:`step_scratch`), which also spares the unboxing an owner record per array: a
call of its 62 arguments that does nothing costs 5.6 us so, against 8.3 us counted (the two
tuples of the route's tables are 2.4 us of it).

Left outside: the online model's RLS update (numpy, between the settlement and the
observation) and the observation noise (drawn from each env's Generator in Python); with
either, the step stops before the observation and :meth:`koopenv.envs.fleet.Fleet.observe`
makes it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from koopenv.drivers.road import RoadTables
from koopenv.envs import sample
from koopenv.envs.bookkeeping import (
    display_row,
    observe_row,
    settle_row,
    taken_row,
    traffic_columns_row,
)
from koopenv.envs.sample import CHUNK_CARS, Road, chunk_period, chunk_work
from koopenv.jit import JIT, KERNEL

STATE_NAMES = ("tables", "sensor_tables", "prof_s", "prof_v", "preview_m", "absolute",
               "offset_range", "preview_s", "mapped", "advice", "rows", "gains", "s", "v", "f",
               "t", "clock", "soc", "arrived", "stop_idx", "light_idx", "dwell", "dwell_req",
               "decision", "guarded", "lead", "track", "v_adv", "fuel_g", "batt_j",
               "eqf_g", "ice_s", "n_red", "n_stop", "speeding_s", "cost", "compliance", "runaway",
               "recent_limit", "weights", "extra", "length", "low", "high", "scratch")
"""The arguments :func:`bind_state` binds, in the kernels' order (see :func:`closed_form_step`
for each)."""


@njit(**KERNEL)
def _step_cars(lo, hi, road, sensor, prof_s, prof_v, preview_m, absolute, offset_range, preview_s,
               mapped, advice, rows, gains, S, V, F, T, clock, soc, arrived, SI, LI, DW, dwell_req,
               DEC, guarded, LEAD, TRACK, v_adv, fuel_g, batt_j, eqf_g, ice_s, n_red, n_stop,
               speeding_s, cost, compliance, runaway, recent_limit, weights, extra, length, low,
               high, action, mask, blend, w, own, observe, u, VS, FS, DTS, SUMS, reward, terms,
               terminated, truncated, obs, scratch) -> int:
    """Cars ``lo .. hi - 1``'s step; returns how many ran away in it. One loop for the serial
    step (all cars) and each task of the parallel one (a chunk): a call per car passing ~60
    arrays cost about a fifth of the step's time. Compiled without reference counting
    (:data:`koopenv.jit.KERNEL`), so its scratch comes from the caller (:func:`step_scratch`)."""
    work, lanes, lane, ilane, flags, cols = scratch
    ran = 0
    for c0 in range(lo, hi, CHUNK_CARS):  # the cars of a chunk drive their samples together
        c1 = min(hi, c0 + CHUNK_CARS)
        for i in range(c0, c1):
            if mask[i]:
                v_adv[i] = display_row(sensor, prof_s, prof_v, action[i], S[i], V[i], absolute,
                                       offset_range, preview_s)
            taken = taken_row(sensor, v_adv[i], S[i], mapped[i], advice[i])
            u[i] = w[i] * taken + (1.0 - w[i]) * own[i] if blend else taken
        chunk_period(road, c0, c1, mask, u, v_adv, rows, gains, S, V, F, T, clock, soc, arrived,
                     SI, LI, DW, dwell_req, DEC, guarded, LEAD, TRACK, VS, FS, DTS, SUMS, work,
                     lanes, lane, ilane, flags)
        for i in range(c0, c1):
            ran += settle_row(i, SUMS, mask, VS, S, T, soc, fuel_g, batt_j, eqf_g, ice_s, n_red,
                              n_stop, speeding_s, cost, compliance, arrived, runaway,
                              recent_limit, weights, reward, terms, terminated, truncated)
            if observe:
                if TRACK.shape[1]:
                    traffic_columns_row(LEAD[i], V[i], extra[i])
                observe_row(obs, i, road, sensor, prof_s, prof_v, preview_m, S, V, F, soc, T,
                            v_adv, SI, LI, clock, extra, length, weights[5], low, high, cols)
    return ran


@njit(**JIT)
def step_scratch(k: int, n_obs: int, obs_dim: int) -> tuple:
    """:func:`_step_cars`' scratch for periods of ``k`` samples, ``n_obs`` observables and
    observations of ``obs_dim`` columns: :func:`koopenv.envs.sample.chunk_work`'s and a row
    of observation columns. The serial step's is bound with the fleet's state
    (:func:`bind_state`); each task of the parallel one makes its own."""
    work, lanes, lane, ilane, flags = chunk_work(k, n_obs)
    return work, lanes, lane, ilane, flags, np.empty(obs_dim)


@njit(**KERNEL)
def _step_serial(tables, sensor_tables, prof_s, prof_v, preview_m, absolute, offset_range,
                 preview_s, mapped, advice, rows, gains, S, V, F, T, clock, soc, arrived, SI, LI,
                 DW, dwell_req, DEC, guarded, LEAD, TRACK, v_adv, fuel_g, batt_j, eqf_g,
                 ice_s, n_red, n_stop, speeding_s, cost, compliance, runaway, recent_limit, weights,
                 extra, length, low, high, scratch, action, mask, blend, w, own, observe, u, VS,
                 FS, DTS, SUMS, reward, terms, terminated, truncated, obs) -> int:
    road = Road(*tables)
    return _step_cars(0, mask.shape[0], road, RoadTables(*sensor_tables), prof_s, prof_v,
                      preview_m, absolute, offset_range, preview_s, mapped, advice, rows, gains, S,
                      V, F, T, clock, soc, arrived, SI, LI, DW, dwell_req, DEC, guarded, LEAD,
                      TRACK, v_adv, fuel_g, batt_j, eqf_g, ice_s, n_red, n_stop, speeding_s, cost,
                      compliance, runaway, recent_limit, weights, extra, length, low, high, action,
                      mask, blend, w, own, observe, u, VS, FS, DTS, SUMS, reward, terms, terminated,
                      truncated, obs, scratch)


@njit(parallel=True, **JIT)
def _step_parallel(tables, sensor_tables, prof_s, prof_v, preview_m, absolute, offset_range,
                   preview_s, mapped, advice, rows, gains, S, V, F, T, clock, soc, arrived, SI, LI,
                   DW, dwell_req, DEC, guarded, LEAD, TRACK, v_adv, fuel_g, batt_j, eqf_g,
                   ice_s, n_red, n_stop, speeding_s, cost, compliance, runaway, recent_limit,
                   weights, extra, length, low, high, scratch, action, mask, blend, w, own, observe,
                   u, VS, FS, DTS, SUMS, reward, terms, terminated, truncated, obs) -> int:
    road = Road(*tables)
    sensor = RoadTables(*sensor_tables)
    n = mask.shape[0]
    n_chunks = (n + CHUNK_CARS - 1) // CHUNK_CARS
    ran = 0
    for b in prange(n_chunks):  # chunks of cars, shared out evenly (sample.CHUNK_CARS)
        own_scratch = step_scratch(DTS.shape[1], road.expo.shape[0], obs.shape[1])
        ran += _step_cars(b * CHUNK_CARS, min(n, (b + 1) * CHUNK_CARS), road, sensor, prof_s,
                          prof_v, preview_m, absolute, offset_range, preview_s, mapped, advice,
                          rows, gains, S, V, F, T, clock, soc, arrived, SI, LI, DW, dwell_req, DEC,
                          guarded, LEAD, TRACK, v_adv, fuel_g, batt_j, eqf_g, ice_s, n_red,
                          n_stop, speeding_s, cost, compliance, runaway, recent_limit, weights,
                          extra, length, low, high, action, mask, blend, w, own, observe, u, VS, FS,
                          DTS, SUMS, reward, terms, terminated, truncated, obs, own_scratch)
    return ran


def bind_state(**state) -> tuple:
    """The fleet's part of :func:`closed_form_step`'s arguments, bound once.

    :param state: exactly the names of :data:`STATE_NAMES` (``tables`` is
        ``tuple(fleet.road)``, ``sensor_tables`` ``tuple(RoadSensor.tables)``); arrays are
        kept, not copied, so the fleet must update them in place
    :raises TypeError: on a missing or unknown name
    """
    if set(state) != set(STATE_NAMES):
        missing, unknown = set(STATE_NAMES) - set(state), set(state) - set(STATE_NAMES)
        raise TypeError(f"bind_state: missing {sorted(missing)}, unknown {sorted(unknown)}")
    return tuple(state[name] for name in STATE_NAMES)


def closed_form_step(state: tuple, action, mask, blend: bool, w, own, observe: bool, u, vs, fs,
                     dts, sums, reward, terms, terminated, truncated, obs) -> int:
    """One decision step of N closed-form seats, the state updated in place.

    A car in ``mask`` is shown ``v_adv`` for its action; its model takes the advice through
    its map (where ``mapped``), blended towards ``own`` by ``w`` where ``blend``; its force
    commands over the period are ``(rows_i @ psi(v, F) + gains_i u / s_v) s_F`` from the
    lifted measured state at the period's start; then every sample goes through
    :func:`koopenv.envs.sample.car_sample`, the period's energy through
    :func:`~koopenv.envs.sample.car_energy`, its totals, reward and end through
    :func:`koopenv.envs.bookkeeping.settle_row`, and, with ``observe``, the car's
    observation through :func:`~koopenv.envs.bookkeeping.observe_row`. Cars outside ``mask``
    keep their state (a zero period, reward 0) and are observed as they are.

    The bound ``state`` (:func:`bind_state`), by name: ``tables`` the fleet's
    :class:`~koopenv.envs.sample.Road` as a tuple; ``sensor_tables`` the caps'
    :class:`~koopenv.drivers.road.RoadTables`; ``prof_s``, ``prof_v`` the DP profile's
    positions [m] and speeds [m/s]; ``preview_m`` the distances of the observation's DP
    preview [m]; ``absolute`` (``action_mode == "absolute"``), ``offset_range`` [m/s] and
    ``preview_s`` [s] as in :func:`koopenv.envs.bookkeeping.display`; ``mapped`` (N,) bool,
    whose model takes advice through a map, ``advice`` (N, 4) the maps' parameters; ``rows``
    (N, K, n_obs) force rows of each car's model, ``gains`` (N, K) its input gains; ``s``
    positions [m], ``v`` [m/s], ``f`` [N], ``t`` [s], ``clock`` each episode's signal-clock
    start [s], ``soc``, ``arrived``, ``stop_idx`` / ``light_idx`` the next stop sign / light,
    ``dwell`` time at rest at the line [s], ``dwell_req`` the dwell that serves a stop sign
    [s], ``decision`` the light decision (int8), ``guarded`` whether the stop guard clips the
    commands, ``lead`` the leaders' state (:mod:`koopenv.envs.traffic`), ``track`` the cars'
    tracks of the period, their leaders driven already (:func:`koopenv.envs.sample.
    leader_periods`; :data:`~koopenv.envs.sample.TRACK_FIELDS`, (N, 3, K + 1); no rows
    without traffic), ``v_adv`` the advisory shown [m/s]; the episodes' totals ``fuel_g`` ...
    ``compliance``, ``runaway``, ``recent_limit`` and ``weights`` as
    :func:`koopenv.envs.bookkeeping.settle` takes them;
    ``extra`` (N, 0), or with traffic (N, 2) scratch for the observation's traffic columns
    (:func:`koopenv.envs.bookkeeping.traffic_columns_row`); ``length`` the route length [m],
    ``low`` / ``high`` the observation's bounds; ``scratch`` the serial step's
    (:func:`step_scratch`; the parallel step's tasks make their own).

    :param state: :func:`bind_state`'s tuple
    :param action: (N,) actions in [-1, 1]
    :param mask: (N,) bool, cars to step
    :param blend: whether a drift spell's blend is on; ``w`` (N,) the attention weight,
        ``own`` (N,) the own speed [m/s] (any (N,) arrays without ``blend``)
    :param observe: also write the observations into ``obs``
    :param u: out, the input each model was driven by [m/s], (N,)
    :param vs: out, speeds at the K + 1 sample instants (N, K + 1); ``fs`` forces likewise
    :param dts: out, sample durations (N, K)
    :param sums: out, (N, len(SUM_FIELDS))
    :param reward: out, (N,); ``terms`` (n_terms, N) its terms; ``terminated`` and
        ``truncated`` (N,) bool
    :param obs: out, (N, obs_dim) float32, written only with ``observe``
    :return: number of cars that ran away in this step (flagged in ``runaway``)
    """
    # read at call time: sample owns the threshold (the thread-split test lowers it)
    run = _step_parallel if mask.shape[0] >= sample.PARALLEL_MIN_CARS else _step_serial
    return int(run(*state, action, mask, blend, w, own, observe, u, vs, fs, dts, sums, reward,
                   terms, terminated, truncated, obs))
