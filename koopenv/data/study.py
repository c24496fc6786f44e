"""The synthetic human-subject study: N synthetic people drive the route following the advisory.

``generate_study(n_drivers=18, seed=0)`` stands in for the paper's 18-subject simulator
campaign (3.4 h at 40 Hz): every person of :func:`koopenv.drivers.human.study_population`
drives the default route in the PHEV from rest, following the eco-driving DP advisory
(:func:`koopenv.advisory.solve_eco_driving`), all of them stepped together at 40 Hz:

1. each step a :class:`~koopenv.drivers.road.RoadSensor` reports the road to every driver and
   the batched :class:`~koopenv.drivers.human.HumanDriver` returns their tractive forces;
2. :func:`koopenv.vehicle.step_speed` advances the speeds (RK4, never negative) and the
   positions advance by the trapezoid ``s += (v_k + v_{k+1}) dt / 2``;
3. a driver is done on reaching the end of the route (or, where a stop sign ends it, at rest
   within :data:`FINISH_ZONE_M` of the end); the arrival state is the log's last row, and done
   drivers are frozen (masked) while the others go on.

Energy is accounted afterwards, per driver, with the vehicle's powertrain model under a
charge-depleting rule: the engine is on only where the electric path cannot meet the demand
(``power_flow(..., ice_on=False).feasible`` false while driving) or the battery is at its
minimum. The SoC follows ``SoC_{k+1} = SoC_k + dt * soc_rate(P_batt(SoC_k), SoC_k)`` from 0.40
(the paper's initial SoC); since the power flow depends on the SoC only through the
open-circuit voltage, the recursion is solved by fixed-point (Picard) sweeps over the whole
trace, each one vectorised, until the SoC trace stops changing (to 1e-12); that limit is the
same forward-Euler trace a step-by-step loop would give. Fuel is the running sum of the fuel
rate times ``dt``. The driver never depends on the SoC, so this split is exact.

A :class:`Study` is a read-only mapping ``driver_id -> DataFrame`` in the log schema of
:mod:`koopenv.data.schema`, with ``meta`` (seed, route, sample rate, schema version, advisory
parameters) and, for synthetic studies, each driver's :class:`HumanParams`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from koopenv.data.schema import COLUMN_NAMES, DT_S, SAMPLE_RATE_HZ, SCHEMA_VERSION
from koopenv.drivers.human import HumanDriver, HumanParams, SpeedProfile, study_population
from koopenv.drivers.road import RoadSensor
from koopenv.progress import progress_bar
from koopenv.route import Route, mps_to_mph
from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams, power_flow, soc_rate_per_s, step_speed

FloatArray = NDArray[np.float64]

SOC0 = 0.40
"""Initial state of charge of every drive [-] (the paper's 40 %)."""

FINISH_ZONE_M = 5.0
"""A car at rest within this distance of the route's end, where a stop sign ends the route,
has finished [m] (people stop before the line)."""

MAX_DRIVE_S = 3600.0
"""Longest drive simulated before giving up [s]; a person still on the road then is a bug."""

STOPPED_MPS = 0.1
"""Speed at or below which a car counts as stopped in the summary [m/s]."""

SIGNAL_WINDOW_M = 150.0
"""Half-width of the stretch around a traffic light where a stop at it drives the speed
instead of the advisory [m]: braking from 45 mph at 1.5 m/s^2 takes ~135 m, pulling away to
it at 2 m/s^2 ~100 m."""

SIGNAL_HELD_MPS = 2.0
"""A driver slower than this within 40 m before a light was held by it [m/s]."""

STOP_SIGN_APPROACH_M = 80.0
"""Stretch before a stop sign where the stop, not the advisory, drives the speed [m]: braking
from 30 mph at 1.5 m/s^2 takes ~60 m, plus the reaction. Chosen by the residual of a person's
own control law on their logs (study driver 4 without noise, delay or inattention: the
approaches hold 10 % of the samples and 82 % of the squared residual; cutting 80 or 150 m
gave the same fit)."""

KINEMATIC_ACCEL_MPS2 = 1.0
"""Acceleration bound of the kinematic stand-in advisory [m/s^2] (gentle eco-style urban
acceleration; Treiber & Kesting, *Traffic Flow Dynamics*, 2013, Table 11.2: 1-2 m/s^2)."""

KINEMATIC_DECEL_MPS2 = 1.2
"""Deceleration bound of the kinematic stand-in advisory [m/s^2] (early, regeneration-friendly
braking; same source)."""


# ------------------------------------------------------------------- stand-in advisory
@dataclass(frozen=True, eq=False)
class KinematicProfile:
    """A simple advisory: the speed cap with acceleration limits, zero at each stop sign.

    Not optimal; a cheap, deterministic stand-in for the DP profile in tests and quick looks.
    """

    s: FloatArray
    """Distance grid [m]."""
    v: FloatArray
    """Advisory speed at the grid points [m/s]."""
    params: dict[str, Any]
    """How it was built (for the study metadata)."""

    def speed_at(self, s_m: ArrayLike) -> FloatArray:
        """Advisory speed [m/s] at positions ``s_m`` [m] (linear interpolation).

        :param s_m: positions [m]
        """
        return np.interp(s_m, self.s, self.v)


def kinematic_profile(route: Route, *, speed_ratio: float = 0.95,
                      accel_mps2: float = KINEMATIC_ACCEL_MPS2,
                      decel_mps2: float = KINEMATIC_DECEL_MPS2,
                      ds_m: float = 2.0) -> KinematicProfile:
    """Build a :class:`KinematicProfile` with the advisory's forward-backward sweep
    (:func:`koopenv.advisory.kinematic_profile`): ``speed_ratio`` times the cap, from rest to
    rest at every stop sign, acceleration within ``[-decel, accel]``.

    :param route: the route
    :param speed_ratio: fraction of the speed cap cruised at, in (0, 1]
    :param accel_mps2: largest acceleration [m/s^2] (> 0)
    :param decel_mps2: largest deceleration [m/s^2] (> 0)
    :param ds_m: grid step [m]
    """
    from koopenv.advisory import kinematic_profile as sweep

    n = max(int(math.ceil(route.length_m / ds_m)), 1)
    grid = np.linspace(0.0, route.length_m, n + 1)
    v = sweep(route, grid, fraction=speed_ratio, a_accel_mps2=accel_mps2,
              a_decel_mps2=-decel_mps2)
    params = {"kind": "kinematic", "speed_ratio": speed_ratio, "accel_mps2": accel_mps2,
              "decel_mps2": decel_mps2, "ds_m": ds_m}
    return KinematicProfile(s=grid, v=np.asarray(v, dtype=float), params=params)


def profile_meta(profile: Any) -> dict[str, Any]:
    """JSON-friendly description of an advisory profile for the study metadata.

    Uses, in order, a ``params`` mapping, a dataclass ``config``, or a ``meta`` mapping of the
    profile; always records its type.

    :param profile: the advisory profile
    """
    meta: dict[str, Any] = {"type": type(profile).__name__}
    for attr in ("params", "meta"):
        value = getattr(profile, attr, None)
        if isinstance(value, Mapping):
            # the vehicle is recorded once, in the study's own metadata
            meta.update(_jsonable({k: v for k, v in value.items() if k != "vehicle"}))
    config = getattr(profile, "config", None)
    if config is not None and dataclasses.is_dataclass(config):
        meta.update(_jsonable(dataclasses.asdict(config)))
    if hasattr(profile, "J"):
        meta["J"] = float(profile.J)
    return meta


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist() if obj.size <= 64 else f"<array shape {obj.shape}>"
    if isinstance(obj, str | int | float | bool) or obj is None:
        return obj
    if dataclasses.is_dataclass(obj):
        return type(obj).__name__
    return repr(obj)


# ---------------------------------------------------------------------------- the Study
class Study(Mapping[int, pd.DataFrame]):
    """Trip key -> that trip's 40 Hz log (a DataFrame in the log schema).

    In a study of one trip per driver (the paper's: every person drives the DP advice once)
    the keys are the driver ids. A study of several trips per driver (an identification
    protocol, :func:`koopenv.data.record_trips`, a person's own logs) numbers its trips
    1..M and says in :attr:`trips` who drove each and under which advice;
    :meth:`trip_keys` finds a driver's trips either way.

    :param logs: mapping key (>= 1) -> log
    :param meta: study metadata (seed, route name, sample rate, schema version, advisory ...)
    :param params: each driver's :class:`HumanParams`, for synthetic studies
    :param route: the route driven (signal-aware metrics need it)
    :param trips: one row per key: ``key``, ``driver_id``, ``advisor`` (name of the advice
        shown) and ``seed`` (episode seed, or -1); None: key = driver id
    :param protocol: the identification trips of the same people (a :class:`Study` with
        ``trips``), if the study was generated with a protocol
    """

    def __init__(self, logs: Mapping[int, pd.DataFrame], meta: Mapping[str, Any] | None = None,
                 params: Mapping[int, HumanParams] | None = None,
                 route: Route | None = None, trips: pd.DataFrame | None = None,
                 protocol: Study | None = None) -> None:
        self._logs = {int(k): logs[k] for k in sorted(logs)}
        self.meta: dict[str, Any] = dict(meta or {})
        self.params: dict[int, HumanParams] = dict(params or {})
        self.route = route
        if trips is not None:
            trips = trips.sort_values("key").reset_index(drop=True)
            if sorted(trips["key"].tolist()) != list(self._logs):
                raise ValueError("Study: trips must have one row per log key")
        self.trips = trips
        self.protocol = protocol

    def trip_keys(self, driver_id: int) -> list[int]:
        """Keys of the trips of driver ``driver_id`` (in key order)."""
        if self.trips is None:
            return [driver_id] if driver_id in self._logs else []
        return [int(k) for k in self.trips.loc[self.trips.driver_id == driver_id, "key"]]

    @property
    def driver_ids(self) -> list[int]:
        """The drivers of the study, in order."""
        if self.trips is None:
            return list(self._logs)
        return sorted({int(x) for x in self.trips.driver_id})

    def __getitem__(self, driver_id: int) -> pd.DataFrame:
        return self._logs[driver_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._logs)

    def __len__(self) -> int:
        return len(self._logs)

    def __repr__(self) -> str:
        return (f"Study({len(self)} drivers, {self.total_duration_s / 3600.0:.2f} h, "
                f"route={self.meta.get('route_name')!r}, seed={self.meta.get('seed')!r})")

    @property
    def total_duration_s(self) -> float:
        """Sum of all drivers' trip times [s]."""
        return float(sum(trip_time_s(df) for df in self._logs.values()))

    def save(self, directory: str | os.PathLike[str]) -> None:
        """Write the study atomically (see :func:`koopenv.data.io.save_study`).

        :param directory: the study folder to create or replace
        """
        from koopenv.data.io import save_study

        save_study(self, directory)

    def summary(self) -> pd.DataFrame:
        """Per-driver summary table (see :func:`summarize_log`), one row per driver."""
        return pd.DataFrame([summarize_log(df, self.route) for df in self._logs.values()])

    def equals(self, other: Study) -> bool:
        """Same drivers with identical logs (values and dtypes) and equal metadata."""
        return (list(self) == list(other) and self.meta == other.meta
                and all(self[k].equals(other[k]) for k in self))


# ------------------------------------------------------------------------------ metrics
def trip_time_s(df: pd.DataFrame) -> float:
    """Trip time of a log [s]: from its first to its last (arrival) sample."""
    t = df["t_s"].to_numpy()
    return float(t[-1] - t[0])


def compliance_rmse_mps(df: pd.DataFrame, mask: ArrayLike | None = None) -> float:
    """RMSE of the speed against the advisory [m/s], over the samples in ``mask`` (all).

    :param df: a log
    :param mask: boolean selection of samples
    """
    err = df["v_mps"].to_numpy() - df["v_ref_mps"].to_numpy()
    if mask is not None:
        err = err[np.asarray(mask, dtype=bool)]
    return float(np.sqrt(np.mean(err * err)))


def signal_stop_mask(df: pd.DataFrame, route: Route, *, window_m: float = SIGNAL_WINDOW_M,
                     held_mps: float = SIGNAL_HELD_MPS, keep_departures: bool = False
                     ) -> NDArray[np.bool_]:
    """Samples where a stop at a traffic light, not the advisory, set the speed.

    The advisory is a function of distance and knows nothing of signal phases, so a driver
    waiting at a red is far from it through no fault of compliance. A light *held* a driver if
    their speed fell below ``held_mps`` within 40 m before it; the samples within
    ``window_m`` either side of such a light (braking, waiting, pulling away) are marked.

    :param df: a log
    :param route: the route it was driven on
    :param window_m: half-width of the marked stretch [m]
    :param held_mps: speed below which the light held the driver [m/s]
    :param keep_departures: leave the pull-away unmarked: only the samples up to the last one
        below ``held_mps`` before the light are marked. From there on the driver accelerates
        towards the advice, which is how a surrogate must launch when it meets a red light
    """
    s = df["s_m"].to_numpy()
    v = df["v_mps"].to_numpy()
    mask = np.zeros(s.shape, dtype=bool)
    index = np.arange(len(s))
    for pos in route.light_positions_m:
        approach = (s >= pos - 40.0) & (s <= pos)
        held = approach & (v < held_mps)
        if held.any():
            near = np.abs(s - pos) <= window_m
            mask |= near & (index <= index[held][-1]) if keep_departures else near
    return mask


def stop_sign_mask(df: pd.DataFrame, route: Route, *,
                   approach_m: float = STOP_SIGN_APPROACH_M) -> NDArray[np.bool_]:
    """Samples on the approach to a stop sign: within ``approach_m`` before its line.

    A person there follows their stop envelope, a function of the distance to the line, not
    the advisory; a seated model need not learn it (the seat's stop guard drives it), and
    the one-step fit of a model without the distance in its state is pulled towards a force
    that persists. The pull-away after the line is kept, as :func:`signal_stop_mask` keeps
    it with ``keep_departures``.

    :param df: a log
    :param route: the route it was driven on
    :param approach_m: length of the stretch before each line [m]
    """
    s = df["s_m"].to_numpy(dtype=float)
    mask = np.zeros(s.shape, dtype=bool)
    for pos in route.stop_positions_m:
        mask |= (s >= pos - approach_m) & (s <= pos)
    return mask


FOLLOWING_TIME_GAP_S = 3.0
"""A driver whose gap to the vehicle ahead is under ``FOLLOWING_STANDSTILL_M`` plus this much
time at their speed is following it [s]: 1.5x the widest headway of the study's people
(2 s, :data:`koopenv.envs.traffic.HEADWAY_RANGE_S`). Design choice."""
FOLLOWING_STANDSTILL_M = 10.0
"""The gap within which a driver at rest is following the vehicle ahead [m]: five times the
gap guard's jam gap (2 m), a queue at a light or a stop sign."""


def following_mask(df: pd.DataFrame, *, time_gap_s: float = FOLLOWING_TIME_GAP_S,
                   standstill_m: float = FOLLOWING_STANDSTILL_M) -> NDArray[np.bool_]:
    """Samples where a vehicle ahead, not the advisory, may have set the speed: the log's
    ``lead_gap_m`` (optional, :data:`koopenv.data.schema.OPTIONAL_COLUMNS`) under
    ``standstill_m + time_gap_s * v``. None without the column.

    :param df: a log
    :param time_gap_s: time gap of following [s]
    :param standstill_m: gap of following at rest [m]
    """
    if "lead_gap_m" not in df.columns:
        return np.zeros(len(df), dtype=bool)
    gap = df["lead_gap_m"].to_numpy(dtype=float)
    v = df["v_mps"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(gap) & (gap < standstill_m + time_gap_s * v)


def count_stops(v_mps: ArrayLike, stopped_mps: float = STOPPED_MPS) -> int:
    """Number of times a speed trace comes to rest (falls to ``stopped_mps`` from above).

    :param v_mps: speed trace [m/s]
    :param stopped_mps: stopped threshold [m/s]
    """
    v = np.asarray(v_mps, dtype=float)
    stopped = v <= stopped_mps
    return int(np.count_nonzero(stopped[1:] & ~stopped[:-1]))


def summarize_log(df: pd.DataFrame, route: Route | None = None,
                  vehicle: PHEVParams = PACIFICA_HYBRID) -> dict[str, Any]:
    """Trip time, compliance RMSE, energy, acceleration extremes and stops of one log.

    ``rmse_mph`` is the compliance RMSE of the speed against the advisory outside the stretches
    where a traffic-light stop set the speed (:func:`signal_stop_mask`; all samples when no
    route is given); ``rmse_all_mph`` counts every sample. Battery energy is the SoC drop
    times the nominal capacity (energy at nominal voltage).

    :param df: a log in the schema
    :param route: the route driven (for the signal-aware RMSE)
    :param vehicle: the vehicle (battery capacity)
    """
    a = df["a_mps2"].to_numpy()
    soc = df["soc"].to_numpy()
    following = None if route is None else ~signal_stop_mask(df, route)
    return {
        "driver_id": int(df["driver_id"].iloc[0]),
        "trip_time_s": trip_time_s(df),
        "rmse_mph": float(mps_to_mph(compliance_rmse_mps(df, following))),
        "rmse_all_mph": float(mps_to_mph(compliance_rmse_mps(df))),
        "fuel_g": float(df["fuel_g"].iloc[-1]),
        "battery_kwh": float((soc[0] - soc[-1]) * vehicle.battery_capacity_kwh),
        "max_accel_mps2": float(a.max()),
        "min_accel_mps2": float(a.min()),
        "stops": count_stops(df["v_mps"].to_numpy()),
        "ice_on_share": float(df["ice_on"].mean()),
    }


# ------------------------------------------------------------------------------- energy
def compute_energy(v_mps: ArrayLike, f_tr_n: ArrayLike, *, soc0: float = SOC0,
                   dt_s: float = DT_S, vehicle: PHEVParams = PACIFICA_HYBRID,
                   tol: float = 1e-12, max_sweeps: int = 50) -> dict[str, FloatArray]:
    """SoC, cumulative fuel and engine state along a drive (charge-depleting rule).

    Row ``k`` uses the state and force of sample ``k`` over ``[t_k, t_{k+1})``; ``soc[k]`` and
    ``fuel_g[k]`` are the values at ``t_k`` (so ``soc[0] = soc0`` and ``fuel_g[0] = 0``).
    Usable for real logs that lack the energy channels.

    :param v_mps: speed trace [m/s]
    :param f_tr_n: tractive force trace [N]
    :param soc0: initial SoC [-]
    :param dt_s: sample interval [s]
    :param vehicle: the vehicle
    :param tol: convergence tolerance of the SoC sweeps [-]
    :param max_sweeps: most fixed-point sweeps
    :return: ``soc``, ``fuel_g``, ``ice_on`` (bool), ``p_batt_w``, ``fuel_rate_gps``
    :raises RuntimeError: if the sweeps do not converge
    """
    v = np.asarray(v_mps, dtype=float)
    f = np.asarray(f_tr_n, dtype=float)
    soc = np.full(v.shape, float(soc0))
    driving = f * v > 0.0
    for _ in range(max_sweeps):
        electric = power_flow(f, v, False, soc, vehicle)
        ice = (~electric.feasible & driving) | (soc <= vehicle.soc_min)
        flow = power_flow(f, v, ice, soc, vehicle)
        rate = soc_rate_per_s(flow.p_batt_w, soc, vehicle)
        new = soc0 + dt_s * np.concatenate([[0.0], np.cumsum(rate[:-1])])
        converged = float(np.max(np.abs(new - soc))) <= tol
        soc = new
        if converged:
            break
    else:
        raise RuntimeError(f"compute_energy: SoC sweeps did not converge in {max_sweeps}")
    fuel = dt_s * np.concatenate([[0.0], np.cumsum(flow.fuel_rate_gps[:-1])])
    return {"soc": soc, "fuel_g": fuel, "ice_on": ice, "p_batt_w": flow.p_batt_w,
            "fuel_rate_gps": flow.fuel_rate_gps}


# --------------------------------------------------------------------------- simulation
def simulate_drivers(params: Sequence[HumanParams], route: Route, profile: SpeedProfile, *,
                     seed: int = 0, vehicle: PHEVParams = PACIFICA_HYBRID,
                     max_drive_s: float = MAX_DRIVE_S,
                     progress: bool = False) -> list[dict[str, FloatArray]]:
    """Drive all people at once from rest to the end of the route; motion only.

    :param params: the people
    :param route: the route
    :param profile: the advisory along distance
    :param seed: seed of the drivers' noise
    :param vehicle: the vehicle
    :param max_drive_s: give up after this drive time [s]
    :param progress: show a tqdm bar of the distance driven
    :return: per driver, arrays ``t_s, s_m, v_mps, f_tr_n, v_ref_mps, a_mps2, grade``
    :raises RuntimeError: if someone has not finished after ``max_drive_s``
    """
    n = len(params)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4E4F4953]))
    driver = HumanDriver(params, advisory=profile, vehicle=vehicle, dt_s=DT_S)
    driver.reset(np.zeros(n), np.zeros(n), rng=rng)
    sensor = RoadSensor(route)
    length = route.length_m
    ends_at_stop = bool(route.stop_signs) and route.stop_signs[-1].position_m >= length - 1e-9
    s, v = np.zeros(n), np.zeros(n)
    active = np.ones(n, dtype=bool)
    recording = active.copy()
    n_rows = np.zeros(n, dtype=np.int64)
    cap = 1 << 15
    rec = np.empty((6, cap, n))  # s, v, f, v_ref, grade, v_next
    bar = progress_bar(total=round(n * length), unit="m", desc="driving", disable=not progress,
               leave=False)
    shown = 0.0
    max_steps = int(max_drive_s / DT_S)
    for k in range(max_steps):
        road = sensor.sense(k * DT_S, s, v)
        v_ref = np.asarray(profile.speed_at(s), dtype=float)
        f = driver.step(v_ref, road)
        v_next = step_speed(v, f, road.grade, DT_S, vehicle)
        s_next = s + 0.5 * (v + v_next) * DT_S
        if k == cap:
            cap *= 2
            rec = np.concatenate([rec, np.empty_like(rec)], axis=1)
        rec[:, k] = (s, v, f, v_ref, road.grade, v_next)
        n_rows[recording] = k + 1
        done = s_next >= length
        if ends_at_stop:
            done |= (s_next >= length - FINISH_ZONE_M) & (v_next <= 0.0)
        arriving = active & done  # their next row is the arrival state, then they freeze
        active &= ~done
        moving = active | arriving
        s = np.where(moving, s_next, s)
        v = np.where(moving, v_next, v)
        recording = moving
        if progress and k % 400 == 0:
            driven = float(np.where(active, s, length).sum())
            bar.update(round(driven - shown))
            shown = round(driven)
        if not recording.any():
            break
    else:
        raise RuntimeError(f"simulate_drivers: drivers {list(np.flatnonzero(active) + 1)} "
                           f"did not finish within {max_drive_s} s")
    bar.update(round(n * length) - round(shown))
    bar.close()
    out = []
    for i in range(n):
        m = int(n_rows[i])
        s_i, v_i, f_i, vr_i, g_i, vn_i = (rec[j, :m, i].copy() for j in range(6))
        out.append({"t_s": DT_S * np.arange(m), "s_m": s_i, "v_mps": v_i, "f_tr_n": f_i,
                    "v_ref_mps": vr_i, "a_mps2": (vn_i - v_i) / DT_S, "grade": g_i})
    return out


def _log_frame(trace: Mapping[str, FloatArray], energy: Mapping[str, FloatArray],
               driver_id: int) -> pd.DataFrame:
    cols = {**trace, "soc": energy["soc"], "fuel_g": energy["fuel_g"],
            "ice_on": np.asarray(energy["ice_on"], dtype=bool),
            "driver_id": np.full(trace["t_s"].size, driver_id, dtype=np.int64)}
    return pd.DataFrame({name: cols[name] for name in COLUMN_NAMES})


def generate_study(n_drivers: int = 18, seed: int = 0, route: Route | None = None, *,
                   profile: SpeedProfile | None = None,
                   params: Sequence[HumanParams] | None = None,
                   vehicle: PHEVParams = PACIFICA_HYBRID, soc0: float = SOC0,
                   protocol: Any = None, progress: bool = False) -> Study:
    """Generate the synthetic human-subject study: one 40 Hz log per driver.

    Deterministic by ``seed`` (population draw and noise come from independent streams of
    it).

    :param n_drivers: number of people (ids 1..n)
    :param seed: seed of the population and the noise
    :param route: the route (default: :meth:`Route.default`)
    :param profile: the advisory (default: ``solve_eco_driving(route, vehicle=vehicle,
        soc0=soc0)``, the paper's DP)
    :param params: the people (default: :func:`study_population(n_drivers, seed)`)
    :param vehicle: the vehicle
    :param soc0: initial SoC [-]
    :param protocol: an :class:`koopenv.data.protocol.IdentificationProtocol`: every person
        also drives its trips (in the environment, all people at once), kept in the
        returned study's :attr:`Study.protocol`; None: the paper's DP trips only
    :param progress: show a progress bar
    """
    route = Route.default() if route is None else route
    if profile is None:
        from koopenv.advisory import solve_eco_driving

        profile = solve_eco_driving(route, vehicle=vehicle, soc0=soc0)
    people = tuple(study_population(n_drivers, seed) if params is None else params)
    if len(people) != n_drivers:
        raise ValueError(f"generate_study: got {len(people)} HumanParams for "
                         f"n_drivers={n_drivers}")
    traces = simulate_drivers(people, route, profile, seed=seed, vehicle=vehicle,
                              progress=progress)
    logs = {}
    for i, trace in enumerate(traces):
        energy = compute_energy(trace["v_mps"], trace["f_tr_n"], soc0=soc0, vehicle=vehicle)
        logs[i + 1] = _log_frame(trace, energy, i + 1)
    meta = {
        "schema_version": SCHEMA_VERSION, "sample_rate_hz": SAMPLE_RATE_HZ, "dt_s": DT_S,
        "seed": int(seed), "n_drivers": int(n_drivers), "route_name": route.name,
        "route_length_m": route.length_m, "route_fingerprint": route.fingerprint(),
        "soc0": float(soc0), "vehicle": _jsonable(vehicle.to_dict()),
        "advisory": profile_meta(profile), "source": "synthetic",
        "generator": "koopenv.data.generate_study",
    }
    params_by_id = {i + 1: p for i, p in enumerate(people)}
    ident = None
    if protocol is not None:
        ident = record_protocol(params_by_id, protocol, route=route, profile=profile,
                                soc0=soc0, progress=progress)
        meta["protocol"] = protocol.to_dict()
    return Study(logs, meta, params_by_id, route=route, protocol=ident)


def record_protocol(people: Mapping[int, HumanParams], protocol: Any, *,
                    route: Route | None = None, profile: SpeedProfile | None = None,
                    soc0: float = SOC0, progress: bool = False) -> Study:
    """Every person's identification trips (:mod:`koopenv.data.protocol`), recorded in the
    environment with all people in one vector env.

    :param people: driver id -> the person
    :param protocol: the :class:`~koopenv.data.protocol.IdentificationProtocol`
    :param route: the route
    :param profile: the DP profile the advice is relative to (default: the env's)
    :param soc0: initial SoC [-]
    :param progress: show a progress bar
    :return: a :class:`Study` of the trips, with its ``trips`` table
    """
    from koopenv.data.recording import record_rows

    rows, ids = [], []
    for i in people:
        for advisor, seed in protocol.trips(i):
            rows.append((advisor, seed))
            ids.append(i)

    def seat(n: int, idx: list[int]) -> HumanDriver:
        return HumanDriver([people[ids[j]] for j in idx], vehicle=PACIFICA_HYBRID)

    return record_rows(seat, rows, route=route, driver_ids=ids, progress=progress,
                       meta={"protocol": protocol.to_dict()}, profile=profile, soc0=soc0)
