"""Backward-facing (kinematic) simulation of a speed trace, and the EPA cycles.

Given samples ``(t_k, v_k, grade_k)``, each interval ``[t_k, t_k+1]`` is driven at the mean
speed ``v = (v_k + v_k+1) / 2`` with the constant acceleration ``a = (v_k+1 - v_k) / dt``,
which needs the wheel force ``F_tr = m_eff a + F_rl(v) + m g sin(theta)``
(:func:`~koopenv.vehicle.longitudinal.tractive_force_n`, grade at the interval mean). The
powertrain (:func:`~koopenv.vehicle.powertrain.power_flow`) turns that into fuel and battery
power for the chosen engine state, and the SoC is integrated with explicit Euler at the
interval start: ``SoC_k+1 = SoC_k + dt dSoC/dt(P_batt, SoC_k)``.

Energy-management strategies (the engine state per interval; engine power when on follows
the ICE-on rule of :mod:`~koopenv.vehicle.powertrain`):

``"cd"`` (charge depleting, electric first)
    The engine runs only where the electric path cannot meet the demand (motor or battery
    limit) or the battery is at ``soc_min``; there it charges by the ICE-on rule and the car
    returns to electric driving as soon as it can (a thermostat at the SoC floor).
``"cs"`` (charge sustaining, ECMS)
    Per interval the engine state with the smaller equivalent fuel rate
    ``mdot_f + s_k P_batt / Q_lhv`` among the feasible ones is chosen, with
    ``s_k = s_0 + k_soc (SoC_0 - SoC_k)`` (SoC feedback). ``s_0`` is found by a vectorised
    bracketing search so that the trace ends at its starting SoC (33 candidates in [0, 8]
    simulated at once, then up to three refinements of the bracket where the final SoC
    crosses the start), the "optimal constant s" of offline ECMS (Onori, Serrao & Rizzoni,
    *Hybrid Electric Vehicles: Energy Management Strategies*, 2016); ``equivalence_factor``
    fixes ``s_0`` instead. With the defaults the EPA cycles end within 0.03 % SoC of the start.

Fuel economy and MPGe are quoted at the edge: miles, US gallons of gasoline (density
``fuel_density_kg_per_l``), and 33.7 kWh per gallon equivalent (EPA). ``mpge`` counts the
net battery energy at the battery terminals; ``mpge_wall`` divides it by the charger
efficiency (the label convention; only meaningful for charge-depleting runs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopenv.units import METRES_PER_MILE
from koopenv.vehicle.longitudinal import tractive_force_n
from koopenv.vehicle.params import (
    J_PER_KWH,
    KWH_PER_GALLON_EQUIVALENT,
    LITRES_PER_US_GALLON,
    PACIFICA_HYBRID,
    PHEVParams,
)
from koopenv.vehicle.powertrain import PowerFlow, battery_feasible, power_flow, soc_rate_per_s

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

EPA_CYCLES = ("udds", "hwfet", "us06")
"""Names of the shipped EPA dynamometer schedules."""
STRATEGIES = ("cd", "cs")
"""Energy-management strategies of :func:`simulate_cycle`."""
DEFAULT_SOC0_CS = 0.25
"""Default starting SoC of a charge-sustaining run [-] (near the bottom of the window, where a
PHEV sustains charge after depletion)."""
SOC_FEEDBACK_GAIN = 10.0
"""Default SoC feedback gain ``k_soc`` of the ECMS [-]: s rises by 0.1 per 1 % SoC deficit."""
_SEARCH_CANDIDATES = 33
_SEARCH_ROUNDS = 4


@dataclass(frozen=True)
class CycleResult:
    """Outcome of :func:`simulate_cycle`. Sample traces have length N, interval traces N - 1."""

    strategy: str
    """Energy-management strategy ("cd" or "cs")."""
    fuel_g: float
    """Fuel used [g]."""
    battery_kwh: float
    """Net energy out of the battery terminals [kWh] (negative if it was charged)."""
    battery_chem_kwh: float
    """Net chemical energy out of the battery, terminal energy plus ohmic loss [kWh]."""
    distance_m: float
    """Distance driven [m]."""
    duration_s: float
    """Duration of the trace [s]."""
    soc0: float
    """Starting SoC [-]."""
    final_soc: float
    """SoC at the end [-]."""
    mpg: float
    """Fuel economy [mi/US gal] (inf without fuel)."""
    mpge: float
    """Miles per gallon equivalent, battery energy at the terminals, 33.7 kWh/gal [mi/gal]."""
    mpge_wall: float
    """As ``mpge`` with battery energy divided by the charger efficiency [mi/gal]."""
    battery_wh_per_mi: float
    """Net battery terminal energy per mile [Wh/mi]."""
    equivalence_factor: float
    """ECMS ``s_0`` used [-] (nan for "cd")."""
    n_infeasible: int
    """Intervals where no engine state met every power limit (demand met on paper)."""
    energy_j: dict[str, float] = field(repr=False)
    """Energy totals [J]: wheel, wheel_positive, fuel, batt_chem, batt_terminal, loss_engine,
    loss_drive, loss_batt, aux, brake."""
    t_s: FloatArray = field(repr=False)
    """Sample times [s] (N)."""
    v_mps: FloatArray = field(repr=False)
    """Sample speeds [m/s] (N)."""
    soc: FloatArray = field(repr=False)
    """SoC at the samples [-] (N)."""
    f_tr_n: FloatArray = field(repr=False)
    """Wheel force per interval [N] (N - 1)."""
    ice_on: BoolArray = field(repr=False)
    """Engine state per interval (N - 1)."""
    feasible: BoolArray = field(repr=False)
    """Power-limit feasibility per interval (N - 1)."""
    p_wheel_w: FloatArray = field(repr=False)
    """Wheel power per interval [W] (N - 1)."""
    p_engine_w: FloatArray = field(repr=False)
    """Engine power per interval [W] (N - 1)."""
    p_motor_w: FloatArray = field(repr=False)
    """Traction-motor power at the wheels per interval [W] (N - 1)."""
    p_batt_w: FloatArray = field(repr=False)
    """Battery terminal power per interval [W] (N - 1)."""
    p_brake_w: FloatArray = field(repr=False)
    """Friction-brake power per interval [W] (N - 1)."""
    fuel_rate_gps: FloatArray = field(repr=False)
    """Fuel rate per interval [g/s] (N - 1)."""


def load_epa_cycle(name: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Load a shipped EPA schedule as ``(t_s, v_mps, grade)``.

    :param name: "udds", "hwfet" or "us06" (case-insensitive).
    """
    key = name.lower()
    if key not in EPA_CYCLES:
        raise ValueError(f"unknown EPA cycle {name!r}; valid names: {list(EPA_CYCLES)}")
    path = resources.files("koopenv.vehicle").joinpath("data", "cycles", f"{key}.csv")
    with path.open("r") as fh:
        header = fh.readline().strip().split(",")
        data = np.loadtxt(fh, delimiter=",", ndmin=2)
    cols = {c: i for i, c in enumerate(header)}
    return (data[:, cols["cycSecs"]].astype(float), data[:, cols["cycMps"]].astype(float),
            data[:, cols["cycGrade"]].astype(float))


def _validated_trace(
    t_s: ArrayLike, v_mps: ArrayLike, grade: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    if t.ndim != 1 or v.ndim != 1:
        raise ValueError(f"t_s and v_mps must be 1-D, got shapes {t.shape} and {v.shape}")
    if t.shape != v.shape:
        raise ValueError(f"t_s and v_mps differ in length: {t.size} vs {v.size}")
    g = np.zeros_like(t) if grade is None else np.asarray(grade, dtype=float)
    if g.ndim == 0:
        g = np.full_like(t, float(g))
    if g.shape != t.shape:
        raise ValueError(f"grade and t_s differ in length: {g.size} vs {t.size}")
    if t.size < 2:
        raise ValueError(f"need at least 2 samples, got {t.size}")
    for name, arr in (("t_s", t), ("v_mps", v), ("grade", g)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
    if np.any(np.diff(t) <= 0.0):
        k = int(np.argmax(np.diff(t) <= 0.0))
        raise ValueError(f"t_s must be strictly increasing; t[{k}]={t[k]} >= t[{k + 1}]={t[k + 1]}")
    if np.any(v < 0.0):
        k = int(np.argmax(v < 0.0))
        raise ValueError(f"v_mps must be >= 0; v[{k}]={v[k]}")
    return t, v, g


def _run_strategy(
    strategy: str,
    dt: FloatArray,
    off: PowerFlow,
    on: PowerFlow,
    soc0: float,
    s0: FloatArray,
    gain: float,
    vehicle: PHEVParams,
) -> tuple[FloatArray, BoolArray]:
    """Integrate SoC for a batch of ECMS factors ``s0`` (C,); returns soc (N, C), ice (N-1, C)."""
    n = dt.size
    soc = np.empty((n + 1, s0.size))
    ice = np.empty((n, s0.size), dtype=bool)
    soc[0] = soc0
    q = vehicle.fuel_lhv_j_per_g
    for k in range(n):
        sk = soc[k]
        ok_off = off.drive_feasible[k] & battery_feasible(off.p_batt_w[k], sk, vehicle)
        if strategy == "cd":
            on_k = ~ok_off
        else:
            ok_on = on.drive_feasible[k] & battery_feasible(on.p_batt_w[k], sk, vehicle)
            s = s0 + gain * (soc0 - sk)
            cost_off = np.where(ok_off, s * (off.p_batt_w[k] / q), np.inf)
            cost_on = np.where(ok_on, on.fuel_rate_gps[k] + s * (on.p_batt_w[k] / q), np.inf)
            # with neither feasible the engine is on: it relieves the battery most
            on_k = (cost_on < cost_off) | ~(ok_on | ok_off)
        pb = np.where(on_k, on.p_batt_w[k], off.p_batt_w[k])
        ice[k] = on_k
        soc[k + 1] = sk + dt[k] * soc_rate_per_s(pb, sk, vehicle)
    return soc, ice


def _search_equivalence_factor(
    dt: FloatArray, off: PowerFlow, on: PowerFlow, soc0: float, gain: float, vehicle: PHEVParams
) -> tuple[float, FloatArray, BoolArray]:
    """Find s0 whose run ends closest to soc0 (bracketing grid search, refined)."""
    lo, hi = 0.0, 8.0
    best: tuple[float, float, FloatArray, BoolArray] | None = None
    for _ in range(_SEARCH_ROUNDS):
        cand = np.linspace(lo, hi, _SEARCH_CANDIDATES)
        soc, ice = _run_strategy("cs", dt, off, on, soc0, cand, gain, vehicle)
        err = soc[-1] - soc0
        i = int(np.argmin(np.abs(err)))
        if best is None or abs(err[i]) < best[0]:
            best = (abs(err[i]), float(cand[i]), soc[:, i].copy(), ice[:, i].copy())
        # final SoC rises with s0: refine between the last candidate below and the first above
        above = np.nonzero(err > 0.0)[0]
        if above.size == 0 or above[0] == 0 or err[i] == 0.0:
            break
        lo, hi = float(cand[above[0] - 1]), float(cand[above[0]])
    assert best is not None
    return best[1], best[2], best[3]


def simulate_cycle(
    t_s: ArrayLike,
    v_mps: ArrayLike,
    grade: ArrayLike | None = None,
    *,
    vehicle: PHEVParams = PACIFICA_HYBRID,
    soc0: float | None = None,
    strategy: str = "cs",
    equivalence_factor: float | None = None,
    soc_feedback_gain: float = SOC_FEEDBACK_GAIN,
) -> CycleResult:
    """Drive a speed trace backwards through the PHEV model (see module docstring).

    :param t_s: sample times [s], strictly increasing.
    :param v_mps: speeds [m/s], >= 0, same length.
    :param grade: road grade [-] per sample (scalar or array; default flat).
    :param vehicle: vehicle parameters.
    :param soc0: starting SoC [-]; default ``vehicle.soc_max`` for "cd", 0.25 for "cs".
    :param strategy: "cd" (charge depleting) or "cs" (charge sustaining, ECMS).
    :param equivalence_factor: fixed ECMS ``s_0`` for "cs"; ``None`` searches the value that
        ends at ``soc0``.
    :param soc_feedback_gain: ECMS SoC feedback ``k_soc`` [-] for "cs".
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; valid strategies: {list(STRATEGIES)}")
    t, v, g = _validated_trace(t_s, v_mps, grade)
    if soc0 is None:
        soc0 = vehicle.soc_max if strategy == "cd" else DEFAULT_SOC0_CS
    if not 0.0 <= soc0 <= 1.0:
        raise ValueError(f"soc0 must be in [0, 1], got {soc0}")

    dt = np.diff(t)
    v_mid = 0.5 * (v[:-1] + v[1:])
    f_tr = tractive_force_n(v_mid, np.diff(v) / dt, 0.5 * (g[:-1] + g[1:]), vehicle)
    off = power_flow(f_tr, v_mid, False, 0.5, vehicle)
    on = power_flow(f_tr, v_mid, True, 0.5, vehicle)

    if strategy == "cd":
        s_used = float("nan")
        soc, ice = _run_strategy("cd", dt, off, on, soc0, np.zeros(1), 0.0, vehicle)
        soc, ice = soc[:, 0], ice[:, 0]
    elif equivalence_factor is not None:
        s_used = float(equivalence_factor)
        soc, ice = _run_strategy("cs", dt, off, on, soc0, np.array([s_used]), soc_feedback_gain,
                                 vehicle)
        soc, ice = soc[:, 0], ice[:, 0]
    else:
        s_used, soc, ice = _search_equivalence_factor(dt, off, on, soc0, soc_feedback_gain,
                                                      vehicle)
    return _summarise(strategy, t, v, dt, v_mid, f_tr, ice, soc, s_used, vehicle)


def _summarise(
    strategy: str,
    t: FloatArray,
    v: FloatArray,
    dt: FloatArray,
    v_mid: FloatArray,
    f_tr: FloatArray,
    ice: BoolArray,
    soc: FloatArray,
    s_used: float,
    vehicle: PHEVParams,
) -> CycleResult:
    pf = power_flow(f_tr, v_mid, ice, soc[:-1], vehicle)

    def total(p: FloatArray) -> float:
        return float(np.dot(p, dt))

    energy = {
        "wheel": total(pf.p_wheel_w),
        "wheel_positive": total(np.maximum(pf.p_wheel_w, 0.0)),
        "fuel": total(pf.p_fuel_w),
        "batt_chem": total(pf.p_batt_chem_w),
        "batt_terminal": total(pf.p_batt_w),
        "loss_engine": total(pf.p_loss_engine_w),
        "loss_drive": total(pf.p_loss_drive_w),
        "loss_batt": total(pf.p_loss_batt_w),
        "aux": total(pf.p_aux_w),
        "brake": total(pf.p_brake_w),
    }
    fuel_g = total(pf.fuel_rate_gps)
    distance = total(v_mid)
    miles = distance / METRES_PER_MILE
    gallons = fuel_g / 1000.0 / vehicle.fuel_density_kg_per_l / LITRES_PER_US_GALLON
    batt_kwh = energy["batt_terminal"] / J_PER_KWH
    gal_batt = batt_kwh / KWH_PER_GALLON_EQUIVALENT

    def per_gallon(gal: float) -> float:
        return miles / gal if gal > 0.0 else float("inf")

    return CycleResult(
        strategy=strategy,
        fuel_g=fuel_g,
        battery_kwh=batt_kwh,
        battery_chem_kwh=energy["batt_chem"] / J_PER_KWH,
        distance_m=distance,
        duration_s=float(t[-1] - t[0]),
        soc0=float(soc[0]),
        final_soc=float(soc[-1]),
        mpg=per_gallon(gallons),
        mpge=per_gallon(gallons + gal_batt),
        mpge_wall=per_gallon(gallons + gal_batt / vehicle.charger_efficiency),
        battery_wh_per_mi=batt_kwh * 1000.0 / miles if miles > 0 else float("nan"),
        equivalence_factor=s_used,
        n_infeasible=int(np.count_nonzero(~pf.feasible)),
        energy_j=energy,
        t_s=t,
        v_mps=v,
        soc=soc,
        f_tr_n=f_tr,
        ice_on=ice,
        feasible=pf.feasible,
        p_wheel_w=pf.p_wheel_w,
        p_engine_w=pf.p_engine_w,
        p_motor_w=pf.p_motor_w,
        p_batt_w=pf.p_batt_w,
        p_brake_w=pf.p_brake_w,
        fuel_rate_gps=pf.fuel_rate_gps,
    )
