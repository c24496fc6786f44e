"""The compiled decision period of Koopman seats (``koopenv/envs/_kernel.c``).

A Koopman seat's force commands over a period follow in closed form from the lifted state at
its start (:class:`koopenv.envs.seats.KoopmanSeat`), so the whole period -- commands, force
limits, stop guard, RK4 vehicle steps, lines crossed, speeding and the ECMS energy of every
sample -- can run without calling back into Python. ``_kernel.c`` does that, car by car and
sample by sample, with the operations of the numpy reference (:meth:`Fleet._plan`,
:meth:`Fleet._integrate`, :func:`koopenv.envs.physics.period_energy`) in the same order, so
both give the same bits (``tests/envs/test_kernel.py``). The numpy code stays the
specification and runs every other seat (people, IDM, custom drivers).

The extension is built by ``pip install`` (``setup.py``); where it could not be built the env
falls back to the numpy path with a warning, slower but the same. Built with OpenMP, a batch
of 1024 or more cars (a vector env) is split over ``OMP_NUM_THREADS`` threads, in chunks as
threads come free; smaller batches run on one thread, because on a machine where another
process holds a core two threads made them 2-3x slower than one (``_kernel.c``,
``PARALLEL_MIN_CARS``). On a shared machine set ``OMP_WAIT_POLICY=PASSIVE`` (threads sleep
instead of spinning while they wait) or ``OMP_NUM_THREADS=1``. Every car is computed alone,
so the results do not depend on the thread count.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from koopenv.envs.fleet import Fleet

try:
    from koopenv.envs import _kernel
except ImportError as exc:  # pragma: no cover - exercised only without a compiler
    _kernel = None
    _IMPORT_ERROR: ImportError | None = exc
else:
    _IMPORT_ERROR = None

SUM_FIELDS = ("fuel_g", "batt_j", "eqf_g", "dsoc", "ice_s", "red", "stop", "speeding_m",
              "dt_used", "gap")
"""Columns of the kernel's per-car sums, in order (``N_SUMS`` of ``_kernel.c``)."""

_warned = False


def available() -> bool:
    """Whether the compiled kernel could be imported."""
    return _kernel is not None


def threads() -> int:
    """Threads a large batch of cars is split over (``OMP_NUM_THREADS``; 1 without OpenMP or
    without the kernel)."""
    return int(_kernel.threads()) if _kernel is not None else 1


def warn_unavailable() -> None:
    """Warn once that Koopman seats run on the (slower) numpy path because the compiled
    kernel is not built, and how to build it."""
    global _warned
    if not _warned:
        _warned = True
        text = ("koopenv's compiled kernel (the C extension koopenv/envs/_kernel.c) is not "
                "built, so Koopman seats run on the numpy reference path: same results, but a "
                "single env is 60-80x slower. To build it, install a C compiler (gcc) and "
                "reinstall from the repository root: `pip install -e .`, or `make setup`.")
        if _IMPORT_ERROR is not None:
            err = f"{type(_IMPORT_ERROR).__name__}: {_IMPORT_ERROR}"
            why = (" (it names a circular import only because the compiled module is missing)"
                   if "circular import" in str(_IMPORT_ERROR) else "")
            text += f" Import error{why}: {err}"
        warnings.warn(text, RuntimeWarning, stacklevel=3)


def constants(fleet: Fleet) -> np.ndarray:
    """The kernel's constants of ``fleet`` in the order of ``_kernel.CONSTANTS``."""
    from koopenv.advisory import DP_EQUIVALENCE_FACTOR
    from koopenv.envs.fleet import FINISH_ZONE_M
    from koopenv.envs.seats import CREEP_SPEED_MPS, STOP_ZONE_M, STOPPED_MPS

    veh, gp, kt = fleet.vehicle, fleet.guard.p, fleet.template
    values: dict[str, float] = {
        "DT": fleet.dt, "A_RL": veh.road_load_a_n, "B_RL": veh.road_load_b_n_per_mps,
        "C_RL": veh.road_load_c_n_per_mps2, "INV_M": 1.0 / veh.m_eff_kg, "M_EFF": veh.m_eff_kg,
        "MG": veh.mass_kg * veh.gravity_mps2, "F_MIN": fleet._f_min, "F_ADH": fleet._f_adh,
        "P_MAX": fleet._p_max, "STANDOFF": gp.standoff_m, "B_ENV": gp.stop_decel_mps2,
        "K_ENV": gp.envelope_gain_per_s, "EMERG": gp.emergency_decel_mps2,
        "YTHR": gp.yellow_stop_decel_mps2, "STOP_ZONE": STOP_ZONE_M, "STOPPED": STOPPED_MPS,
        "CREEP_SPEED": CREEP_SPEED_MPS,
        "LENGTH": fleet.length, "FINISH": fleet.length - FINISH_ZONE_M,
        "TOL": fleet.cfg.speeding_tolerance_mps, "INV_SV": kt.inv_sv, "INV_SF": kt.inv_sf,
        "SF": kt.sf,
        "REGEN_FRACTION": veh.regen_fraction, "INV_REGEN_FADE": 1.0 / veh.regen_fade_speed_mps,
        "REGEN_MAX_FORCE": veh.regen_max_force_n, "REGEN_MAX_POWER": veh.regen_max_power_w,
        "ETA_M": veh.motor_efficiency, "ETA_EVT": veh.evt_efficiency, "AUX": veh.aux_power_w,
        "CHARGE_P": veh.engine_charge_power_w, "ENG_MIN": veh.engine_min_power_w,
        "ENG_MAX": veh.engine_max_power_w, "GEN_EFF": veh.generator_efficiency,
        "BEST_P": veh.engine_best_power_w, "WILLANS": veh.engine_willans_efficiency,
        "IDLE_FUEL": veh.engine_idle_fuel_power_w, "FRICTION": veh.engine_speed_friction_w,
        "Q_LHV": veh.fuel_lhv_j_per_g, "S_EQ": DP_EQUIVALENCE_FACTOR,
        "MOTOR_MAX": veh.motor_max_power_w, "GEN_MAX": veh.generator_max_power_w,
        "BATT_DIS": veh.battery_max_discharge_w, "BATT_CHG": veh.battery_max_charge_w,
        "R_BATT": veh.battery_resistance_ohm, "SOC_MIN": veh.soc_min, "SOC_MAX": veh.soc_max,
        "CAPACITY": veh.battery_capacity_as,
    }
    missing = set(_kernel.CONSTANTS) ^ set(values)
    if missing:  # pragma: no cover - a kernel and wrapper out of step
        raise RuntimeError(f"kernel constants out of step with kernel.py: {sorted(missing)}")
    return np.array([values[name] for name in _kernel.CONSTANTS], dtype=float)


def make_road(fleet: Fleet) -> Any:
    """The kernel's tables of ``fleet`` (route, guard, battery, lifting), built once."""
    g, veh = fleet.guard, fleet.vehicle
    expo = np.array(fleet.template.exponents, dtype=np.int64).reshape(-1, 2)
    if fleet.template.include_constant:
        expo = np.vstack([expo, np.zeros((1, 2), dtype=np.int64)])
    tables = [fleet._grade_tab, fleet._grade_slope, fleet._grid_limit, g.stop_pos, g.light_pos,
              g.cycle, g.green, g.yellow, g.offset, np.asarray(veh.battery_ocv_soc, dtype=float),
              np.asarray(veh.battery_ocv_v, dtype=float)]
    tables = [np.ascontiguousarray(x, dtype=float) for x in tables]
    return _kernel.Road(constants(fleet), *tables, np.ascontiguousarray(expo), fleet.k)
