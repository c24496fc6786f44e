r"""The driver's seat: every kind of driver behind one batched interface, plus the stop guard.

The batched driver interface
----------------------------
Anything with these two methods can sit in the loop (N drivers at once, 40 Hz)::

    driver.reset(v0_mps: (N,), f0_n: (N,), *, rng: numpy.random.Generator | None = None)
    driver.step(v_adv_mps: (N,), road: koopenv.drivers.road.RoadAhead)
        -> f_tr_cmd_n: (N,)                       # the tractive-force command [N], or
        -> (v_next_mps: (N,), f_tr_next_n: (N,))  # the driver's own next speed and force

``road`` carries the measured speed ``road.v_mps``; a driver that integrates its own speed
must take it from there. Whatever the driver returns, only the force reaches the car: the
vehicle model (:mod:`koopenv.envs.physics`) makes the speed, so a driver's own speed
prediction is ignored. The env passes ``rng`` (a Generator derived from its seed) at every
reset; a deterministic driver may ignore it.

Seat specifications (``driver=`` of the env)
--------------------------------------------
The study's Koopman models (``"koopman:<id>"``, ``"koopman:population"``), its synthetic
people (``"human:<id>"``), IDM (``"idm"``), a fitted model file or object, or any object
implementing the interface above: the table and the one parser are in
:mod:`koopenv.envs.seat_specs`. Fitted models (the study's, a file, an object) are stepped in
closed form; the people and objects sample by sample.

A Koopman seat is stepped in closed form over a decision period (the advisory is constant
within it; a model with an advice map, :mod:`koopenv.drivers.advice_map`, takes the advice
through it first): from the lifted *measured* state ``psi_0 = psi(v, F)`` at the period start,
``x_k = C A^k psi_0 + C (sum_{i<k} A^i) B u`` for ``k = 1..K``, and the predicted force
``F_{k+1}`` is the command over sample ``k``. Re-lifting from the measured state every period
keeps the model's lifted state consistent with what the car actually does (after a guard
intervention too).

The stop guard
--------------
People obey stop signs and red lights whatever the advisory says; models fitted to advisory
following need not. :class:`StopGuard` clips every guarded seat's force command so the car
behaves at stops like the synthetic people of :mod:`koopenv.drivers.human`:

* a stop line at effective distance ``d`` (position less ``standoff_m``) is approached under
  the braking envelope ``v_allow(d) = sqrt(2 b max(d, 0))`` with
  ``a_stop = k (v_allow - v) - b [d > 0]``, floored at the emergency deceleration, and the
  force is ``min(F_cmd, m_eff a_stop + F_rl(v) + m g sin(theta))`` (at rest the cap is not
  below 0: the brakes hold the car);
* at a stop sign the car dwells ``dwell_s`` at rest within ``STOP_ZONE_M`` of the line, then
  the sign is served and released;
* nothing else makes a car stand: slower than ``CREEP_SPEED_MPS`` its force is at least
  ``m_eff k (v_creep - v) + F_rl(v) + m g sin(theta)`` (the braking envelope's cap still
  wins), as the people's wanted speed never drops below
  :data:`koopenv.drivers.human.MIN_TARGET_SPEED_MPS` when no stop holds them. A seated model
  that reads 0 on the display (a low advisory around a stop line, the end of the route)
  would otherwise stand there for ever;
* at the first sample a light shows yellow the driver decides (Gazis-Herman-Maradudin
  dilemma zone): stop if ``v^2 / (2 d) <= yellow_stop_decel``, else go (kept until the light
  is passed); red without a decision means stop; a stop is released at green;
* turns and lower limits: the speed stays under the speed cap (the limit, lowered at turns)
  plus the runaway margin of :mod:`koopenv.envs.fleet` (15 mph), approached under the same
  braking envelope (:func:`speed_bound_table`), wherever that bound is below the runaway
  guard's (the highest limit of the last 250 m + 15 mph). A seated model gets no preview of
  a turn or a lower limit from the advice; the people slow down for them themselves (their
  fastest turn in the stress run was 8.1 m/s above the cap), while least-squares seats
  under fast advice took turns 30 mph above it. On an open road the bound does not bind: a
  model that runs away there is the runaway guard's, truncated and flagged, not clipped.

The synthetic people obey stops themselves and are not guarded (their rolling stops are
theirs, and they are penalised as violations).
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from koopenv.drivers.koopman import KoopmanDriverModel
from koopenv.drivers.road import RoadAhead, RoadSensor
from koopenv.envs.seat_specs import is_driver_object, parse_seat
from koopenv.route import Route
from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams

FloatArray = NDArray[np.float64]

STOP_ZONE_M = 3.0
"""A car at rest within this distance of its stop line has stopped there [m] (the same
figure as :data:`koopenv.drivers.human.STOP_ZONE_M`)."""

STOPPED_MPS = 0.1
"""Speed below which a car counts as standing [m/s]."""

CREEP_SPEED_MPS = 1.5
"""Speed below which a guarded car that no stop holds creeps on [m/s] (the people's lowest
wanted speed, :data:`koopenv.drivers.human.MIN_TARGET_SPEED_MPS`)."""


def speed_bound_table(caps_mps: np.ndarray, runaway_bound_mps: np.ndarray, *,
                      margin_mps: float, decel_mps2: float) -> np.ndarray:
    """The guard's speed bound at every whole metre [m/s], ``inf`` where it does not bind.

    ``w(m) = min(c(m) + margin, sqrt(w(m + 1)^2 + 2 b))``: the cap plus the margin, and ahead
    of a lower one the braking envelope down to it at ``b`` (1 m steps); kept only where it is
    below the runaway guard's bound (module docstring).

    :param caps_mps: speed cap (the limit, lowered at turns) per whole metre [m/s]
    :param runaway_bound_mps: the runaway guard's bound per whole metre [m/s]
    :param margin_mps: allowed speed above the cap [m/s]
    :param decel_mps2: deceleration of the envelope [m/s^2]
    """
    target = np.asarray(caps_mps, dtype=float) + margin_mps
    bound = target.copy()
    step = 2.0 * decel_mps2  # v^2 gained per metre back from the lower speed
    for m in range(bound.size - 2, -1, -1):
        bound[m] = min(target[m], math.sqrt(bound[m + 1] ** 2 + step))
    binding = bound < np.asarray(runaway_bound_mps, dtype=float) - 1e-9
    return np.where(binding, bound, np.inf)


@runtime_checkable
class BatchedDriver(Protocol):
    """The batched driver interface (see the module docstring)."""

    def reset(self, v0_mps: Any, f0_n: Any, *, rng: Any = None) -> None:  # pragma: no cover
        """Start a drive from speeds ``v0_mps`` [m/s] and forces ``f0_n`` [N], (N,)."""
        ...

    def step(self, v_adv_mps: Any, road: RoadAhead) -> Any:  # pragma: no cover
        """One 40 Hz sample: the force command (N,) [N] or ``(v_next, f_next)``."""
        ...


@dataclass(frozen=True)
class GuardParams:
    """How the stop guard brings a seated driver to a stop (defaults: an average person of
    :class:`koopenv.drivers.human.HumanParams`)."""

    stop_decel_mps2: float = 2.0
    """Planned deceleration of the braking envelope [m/s^2]."""
    envelope_gain_per_s: float = 1.5
    """Feedback gain on the envelope [1/s] (``koopenv.drivers.human.STOP_ENVELOPE_GAIN_PER_S``)."""
    emergency_decel_mps2: float = 6.0
    """Hardest braking the guard commands [m/s^2]."""
    standoff_m: float = 1.0
    """Where the car stops, before the line [m]."""
    dwell_s: float = 1.2
    """Time at rest at a stop sign before going [s]."""
    yellow_stop_decel_mps2: float = 3.0
    """Dilemma-zone threshold [m/s^2]: at yellow, stop if ``v^2 / (2 d)`` is at most this."""


class StopGuard:
    """The stop guard's tables and state of N cars on one route (see module doc).

    The rule itself runs sample by sample in :func:`koopenv.envs.sample.car_sample` for every
    car, guarded or not: it clips the guarded seats' commands, and counts violations for all
    (passing a stop sign that was not served -- an unguarded car serves it by coming to rest
    at the line, see :attr:`dwell_required` -- or passing a light while it is red).

    :param route: the route
    :param n: number of cars
    :param params: guard parameters
    :param vehicle: vehicle parameters (force for an acceleration)
    """

    def __init__(self, route: Route, n: int, params: GuardParams = GuardParams(),
                 vehicle: PHEVParams = PACIFICA_HYBRID) -> None:
        self.p = params
        self.vehicle = vehicle
        self.n = n
        self.stop_pos = np.append(np.asarray(route.stop_positions_m, dtype=float), np.inf)
        self.light_pos = np.append(np.asarray(route.light_positions_m, dtype=float), np.inf)
        lights = route.traffic_lights
        self.cycle = np.array([x.cycle_s for x in lights] + [1.0])
        self.green = np.array([x.green_s for x in lights] + [1.0])
        self.yellow = np.array([x.yellow_s for x in lights] + [0.0])
        self.offset = np.array([x.offset_s for x in lights] + [0.0])
        self.dwell_required = np.full(n, params.dwell_s)
        """Time at rest that serves a stop sign, per car [s]: the guard's dwell for the cars it
        holds; 0 for the unguarded (people, who keep their own dwell), for whom a stop is
        served by coming to rest at the line at all, as the law has it."""
        self.reset(np.ones(n, dtype=bool))

    def reset(self, mask: NDArray[np.bool_]) -> None:
        """Start a drive for the cars in ``mask``.

        :param mask: (N,) bool
        """
        if not hasattr(self, "stop_idx"):
            self.stop_idx = np.zeros(self.n, dtype=np.int64)
            self.light_idx = np.zeros(self.n, dtype=np.int64)
            self.dwell = np.zeros(self.n)
            self.decision = np.zeros(self.n, dtype=np.int8)
        self.stop_idx[mask] = 0
        self.light_idx[mask] = 0
        self.dwell[mask] = 0.0
        self.decision[mask] = 0


# ------------------------------------------------------------------------------- seats
def _check_interface(driver: Any) -> None:
    if not is_driver_object(driver):
        raise TypeError(f"driver {driver!r} does not implement the batched driver interface: "
                        "it needs reset(v0_mps, f0_n, *, rng=None) and "
                        "step(v_adv_mps, road) -> f_tr_cmd_n (see koopenv.envs.seats)")


def _takes_active(driver: Any) -> bool:
    """Whether ``driver.step`` accepts ``active=`` (the rows the env steps)."""
    try:
        return "active" in inspect.signature(driver.step).parameters
    except (TypeError, ValueError):
        return False


class BatchSeat:
    """The seat of every env of a fleet for a driver stepped sample by sample.

    One driver object holds all N rows and is stepped once per 25 ms sample for the whole
    fleet (a vector env of 1024 people is one ``step`` call per sample, not 1024). A driver
    that is not ``batched`` is wrapped in :class:`RowLoopDriver` (one copy per env).

    Starting one row while the others drive on (a vector env's autoreset):

    * a driver with ``reset_rows(rows, v0_mps, f0_n, *, rngs)`` (e.g.
      :class:`koopenv.drivers.human.HumanDriver`) starts exactly those rows, each from its own
      env's Generator: the vector env then equals N single envs bit for bit;
    * otherwise the row is started on a fresh copy of the driver (``reset`` with arrays of
      shape (1,)) and its per-row state is copied in: every attribute that is an array (or a
      list of arrays) with N rows. A Generator the driver keeps is then shared by its rows, so
      the vector env is deterministic under its seed but not equal to N single envs.

    A batched driver whose ``step`` accepts ``active=`` ((N,) bool) is told which rows the env
    steps and must leave the others' state as it is; any other is stepped on all rows and the
    outputs of rows the env does not step are dropped.

    :param driver: a :class:`BatchedDriver` (deep-copied)
    :param n: number of envs
    :param guarded: whether the stop guard clips its commands
    :param name: the seat specification, for ``repr`` and ``info``
    """

    closed_form = False

    def __init__(self, driver: Any, n: int, *, guarded: bool = True,
                 name: str = "custom") -> None:
        _check_interface(driver)
        # one copy of the caller's object (RowLoopDriver makes its own per env)
        driver = (copy.deepcopy(driver) if getattr(driver, "batched", False)
                  else RowLoopDriver(driver, n))
        rows = getattr(driver, "n", n)
        if isinstance(rows, int) and rows != n:
            raise ValueError(f"driver {name}: holds {rows} rows, the env has {n} (a batched "
                             "driver with a fixed number of rows needs that many envs)")
        self.driver = driver
        self.n = n
        self.guarded = guarded
        self.name = name
        self._by_rows = callable(getattr(driver, "reset_rows", None))
        # a pristine copy to start single rows on, for drivers that cannot start rows
        self.proto = None if self._by_rows else copy.deepcopy(driver)
        self._active_kw = _takes_active(driver)
        self._started = False
        self._zeros = np.zeros(n)

    def reset_row(self, i: int, rng: np.random.Generator) -> None:
        """Start a drive from rest in env ``i``.

        :param i: env index
        :param rng: the env's Generator (the driver's noise is drawn from it)
        """
        if self._by_rows:
            self.driver.reset_rows(np.array([i]), 0.0, 0.0, rngs=[rng])
            return
        if not self._started or self.n == 1:
            self.driver.reset(self._zeros.copy(), self._zeros.copy(), rng=rng)
            self._started = True
            if self.n == 1:
                return
        fresh = copy.deepcopy(self.proto)
        fresh.reset(np.zeros(1), np.zeros(1), rng=rng)
        _copy_row(self.driver, fresh, i, self.n)

    def step(self, v_adv: FloatArray, road: RoadAhead, active: NDArray[np.bool_]) -> FloatArray:
        """One sample of every row: the force commands, shape (N,) [N].

        :param v_adv: perceived advisory [m/s], (N,)
        :param road: the road ahead of every row
        :param active: (N,) rows the env steps
        """
        if self._active_kw:
            out = self.driver.step(v_adv, road, active=active)
        else:
            out = self.driver.step(v_adv, road)
        if isinstance(out, tuple):
            out = out[1]
        f = np.asarray(out, dtype=float).reshape(-1)
        if f.shape != (self.n,):
            raise ValueError(f"seat {self.name}: step() returned shape {f.shape}, expected "
                             f"({self.n},)")
        return f  # a non-finite force is the fleet's to flag (Fleet.driver_fault)


def _copy_row(big: Any, fresh: Any, i: int, n: int) -> None:
    """Copy the state of the one-row driver ``fresh`` into row ``i`` of ``big``."""
    for name, value in vars(fresh).items():
        target = getattr(big, name, None)
        if isinstance(value, np.ndarray) and isinstance(target, np.ndarray):
            if value.shape[:1] == (1,) and target.shape[:1] == (n,):
                target[i] = value[0]
        elif isinstance(value, list | tuple) and isinstance(target, list | tuple) and \
                len(value) == len(target):
            for v_part, t_part in zip(value, target, strict=True):
                if isinstance(v_part, np.ndarray) and isinstance(t_part, np.ndarray) and \
                        v_part.shape[:1] == (1,) and t_part.shape[:1] == (n,):
                    t_part[i] = v_part[0]


class RowLoopDriver:
    """N copies of a driver that works on one row, behind the batched interface.

    Each env's copy is reset with its own Generator and stepped with arrays of shape (1,),
    so a custom driver that knows nothing of batches still sits in a vector env.

    :param driver: the one-row driver (deep-copied N times)
    :param n: number of rows
    """

    batched = True

    def __init__(self, driver: Any, n: int) -> None:
        self.copies = [copy.deepcopy(driver) for _ in range(n)]
        self.n = n
        self._fields = [f.name for f in dataclasses.fields(RoadAhead)]

    def reset(self, v0_mps: Any, f0_n: Any, *, rng: Any = None) -> None:
        """Start every row (each copy gets ``rng``)."""
        v0 = np.broadcast_to(np.asarray(v0_mps, dtype=float), (self.n,))
        f0 = np.broadcast_to(np.asarray(f0_n, dtype=float), (self.n,))
        self.reset_rows(np.arange(self.n), v0, f0, rngs=[rng] * self.n)

    def reset_rows(self, rows: Any, v0_mps: Any, f0_n: Any, *, rngs: Any) -> None:
        """Start the rows ``rows``, row ``rows[j]`` with Generator ``rngs[j]``."""
        rows = np.asarray(rows).reshape(-1)
        v0 = np.broadcast_to(np.asarray(v0_mps, dtype=float), rows.shape)
        f0 = np.broadcast_to(np.asarray(f0_n, dtype=float), rows.shape)
        for j, i in enumerate(rows.tolist()):
            self.copies[i].reset(v0[j:j + 1].copy(), f0[j:j + 1].copy(), rng=rngs[j])

    def step(self, v_adv_mps: Any, road: RoadAhead, *, active: Any = None) -> FloatArray:
        """Step the active rows' copies one by one (the others give 0)."""
        f = np.zeros(self.n)
        rows = range(self.n) if active is None else np.flatnonzero(active).tolist()
        for i in rows:
            part = RoadAhead(**{k: getattr(road, k)[i:i + 1] for k in self._fields})
            out = self.copies[i].step(np.asarray(v_adv_mps)[i:i + 1], part)
            if isinstance(out, tuple):
                out = out[1]
            f[i] = np.asarray(out, dtype=float).reshape(-1)[0]
        return f


class _IDMRoad:
    """The road as IDM sees it: a virtual stopped leader at the next stop line (if any)."""

    def __init__(self, road: RoadAhead, gap: FloatArray) -> None:
        self.grade = road.grade
        self.gap_m = gap
        self.lead_speed_mps = np.zeros_like(gap)


class IDMSeatDriver:
    """IDM with the advisory (capped at the speed cap) as desired speed; the stop guard does
    the stopping, so IDM drives a free road. It keeps no state across samples (the speed is
    read from ``road``), so starting a row is a no-op."""

    batched = True

    def __init__(self, dt: float) -> None:
        from koopenv.drivers.idm import IDMDriver

        self.idm = IDMDriver(dt=dt)

    def reset(self, v0_mps, f0_n, *, rng=None) -> None:
        self.idm.reset(v0_mps, f0_n, rng=rng)

    def reset_rows(self, rows, v0_mps, f0_n, *, rngs) -> None:
        """Nothing to start: the IDM seat reads its state from the road every sample."""

    def step(self, v_adv_mps, road):
        self.idm.v_mps = np.array(road.v_mps, dtype=float)
        desired = np.maximum(np.minimum(v_adv_mps, road.cap_mps), 0.0)
        return self.idm.step(desired, _IDMRoad(road, np.full(road.n, np.inf)))


class KoopmanSeat:
    """A Koopman model in the seat, stepped in closed form per decision period.

    :param model: a fitted :class:`koopenv.drivers.koopman.KoopmanDriverModel`
    :param k_steps: samples per decision period
    :param name: seat specification
    """

    closed_form = True
    guarded = True

    def __init__(self, model: Any, k_steps: int, *, name: str = "koopman") -> None:
        self.model = model
        self.name = name
        self.k_steps = k_steps
        self.force_rows, self.force_gain = model.period_plan(k_steps)
        if not (np.all(np.isfinite(self.force_rows)) and np.all(np.isfinite(self.force_gain))):
            raise ValueError(f"driver {name}: the model's operator has non-finite entries "
                             "(a diverged fit?); refit it, a seat would drive NaN forces")
        lift = model.lifting
        self.exponents = tuple((int(a), int(b)) for a, b in lift.exponents)
        self.include_constant = bool(lift.include_constant)
        self.inv_sv = 1.0 / lift.speed_scale
        self.inv_sf = 1.0 / lift.force_scale
        self.sf = lift.force_scale
        amap = getattr(model, "advice_map_", None)
        self.advice_params = None if amap is None else amap.as_array()
        """The model's advice map (:mod:`koopenv.drivers.advice_map`) as ``(4,)`` parameters,
        applied by the fleet to the advice before the period; None: the advice as shown."""


def make_seat(spec: Any, *, k_steps: int, dt: float, route: Route,
              vehicle: PHEVParams = PACIFICA_HYBRID, study_seed: int = 0, n: int = 1) -> Any:
    """Build the seat for a ``driver=`` specification (see the module docstring).

    :param spec: seat string or a driver object (deep-copied, so envs do not share state)
    :param n: number of envs the seat serves (the sample-by-sample seats hold all of them)
    :param k_steps: samples per decision period
    :param dt: sample time [s]
    :param route: the route
    :param vehicle: vehicle parameters
    :param study_seed: seed of the study the models come from
    :raises ValueError: on an unknown specification
    """
    from koopenv.drivers.human import HumanDriver
    from koopenv.envs import models

    seat = parse_seat(spec)
    kind = seat.kind
    if kind == "model":  # a lab's own fit: the closed-form seat
        if not seat.obj.is_fitted:
            raise ValueError("driver: the KoopmanDriverModel is not fitted; call fit() first")
        return KoopmanSeat(_faithful(copy.deepcopy(seat.obj), seat.name), k_steps,
                           name=seat.name)
    if kind == "model_file":
        return KoopmanSeat(_faithful(KoopmanDriverModel.load(seat.path), seat.name), k_steps,
                           name=seat.name)
    if kind == "people":  # people obey stops themselves: not guarded
        return BatchSeat(seat.obj, n, guarded=False, name=seat.name)
    if kind == "object":
        return BatchSeat(seat.obj, n, guarded=True, name=seat.name)
    if kind == "population":
        ids = models.study_driver_ids(study_seed)
        return PopulationSeat([KoopmanSeat(models.koopman_driver(i, route=route, seed=study_seed),
                                           k_steps, name=f"koopman:{i}") for i in ids])
    if kind == "koopman":
        return KoopmanSeat(models.koopman_driver(seat.driver_id, route=route, seed=study_seed),
                           k_steps, name=seat.name)
    if kind == "human":
        params = models.human_params(seat.driver_id, seed=study_seed)
        return BatchSeat(HumanDriver([params] * n, vehicle=vehicle, dt_s=dt), n, guarded=False,
                         name=seat.name)
    return BatchSeat(IDMSeatDriver(dt), n, guarded=True, name="idm")


class UnfaithfulModelWarning(UserWarning):
    """A seated model's own fidelity figures (``fidelity_``) say it failed a check."""


def _faithful(model: Any, name: str) -> Any:
    """The model, after warning if its ``fidelity_`` metadata (``scripts/personalise.py``)
    records a failed runaway check or a failed closed-loop comparison with its person."""
    import warnings

    fid = getattr(model, "fidelity_", None) or {}
    failed = [k for k, bad in (("runaway check", fid.get("runaway_ok") is False),
                               ("closed-loop fidelity against the person",
                                fid.get("against_person", {}).get("passed") is False)) if bad]
    if failed:
        warnings.warn(f"{name}: the seated model failed its {' and '.join(failed)} "
                      f"(fidelity_ = {fid}); an advisor trained on it may not help the person",
                      UnfaithfulModelWarning, stacklevel=4)
    return model


class PopulationSeat:
    """One of several Koopman seats, drawn uniformly at every reset.

    :param seats: the candidate :class:`KoopmanSeat` s
    """

    closed_form = True
    guarded = True

    def __init__(self, seats: list[KoopmanSeat]) -> None:
        if not seats:
            raise ValueError("koopman:population: no study drivers")
        self.seats = seats
        self.current = seats[0]
        self.name = "koopman:population"

    def draw(self, rng: np.random.Generator) -> KoopmanSeat:
        """Seat a new driver for the episode."""
        self.current = self.seats[int(rng.integers(len(self.seats)))]
        return self.current


def road_sensor(route: Route) -> RoadSensor:
    """A :class:`RoadSensor` for the route (what generic seats perceive)."""
    return RoadSensor(route)


def attention_weight(w: float | FloatArray, attending: Any, period_s: float) -> Any:
    """Attention weight after one period, relaxing to ``attending`` with 2 s time constant
    (:data:`koopenv.drivers.human.ATTENTION_SHIFT_S`)."""
    from koopenv.drivers.human import ATTENTION_SHIFT_S

    return w + (1.0 - math.exp(-period_s / ATTENTION_SHIFT_S)) * (attending - w)
