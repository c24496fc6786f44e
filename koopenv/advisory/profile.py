"""The advisory speed profile: arrays along distance, queries, storage, summary.

An :class:`EcoProfile` holds the dynamic programme's answer on its distance grid
``s_0 = 0 < s_1 < ... < s_N = L``. Point quantities (``s``, ``v``, ``soc``, ``t``, ``v_max``)
have ``N + 1`` entries; step quantities (``a``, ``ice_on``, powers, fuel rates) have ``N`` and
hold over ``[s_k, s_{k+1}]``. Arrays are read-only: a profile may be shared by a cache.

Storage: one ``.npz`` file (no pickle) with the arrays and a JSON string ``meta_json`` holding
the metadata and ``format_version``; written atomically (temporary file, then ``os.replace``).

Also here: :func:`kinematic_profile`, the hand-made comparison profiles (follow a fraction of
the cap, or a constant speed, with bounded acceleration and braking, stopping at every stop
sign), and :func:`profile_summary` (trip time, fuel, battery energy, MPGe, final SoC).
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from koopenv.atomic import write_atomic
from koopenv.fileio import read_npz
from koopenv.units import METRES_PER_MILE
from koopenv.vehicle.params import (
    J_PER_KWH,
    KWH_PER_GALLON_EQUIVALENT,
    LITRES_PER_US_GALLON,
    PACIFICA_HYBRID,
    PHEVParams,
)

FORMAT_VERSION = 1
"""Version of the saved-profile layout; :meth:`EcoProfile.load` refuses any other."""

POINT_FIELDS = ("s", "v", "soc", "t", "v_max")
"""Arrays with one entry per grid point."""
STEP_FIELDS = ("a", "ice_on", "p_engine_w", "p_motor_w", "p_batt_w", "fuel_rate_gps",
               "mdot_eqf_gps")
"""Arrays with one entry per distance step."""


def _frozen(a: ArrayLike, dtype: Any) -> np.ndarray:
    arr = np.array(a, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class EcoProfile:
    """Eco-driving advisory profile along distance (SI units)."""

    s: np.ndarray
    """Grid positions [m] (N + 1)."""
    v: np.ndarray
    """Advisory speed [m/s] (N + 1); 0 at the start, at every stop sign and at the end."""
    soc: np.ndarray
    """Battery state of charge [-] (N + 1)."""
    t: np.ndarray
    """Time since the start [s] (N + 1)."""
    v_max: np.ndarray
    """Upper speed bound the programme obeyed [m/s] (N + 1)."""
    a: np.ndarray
    """Acceleration per step [m/s^2] (N)."""
    ice_on: np.ndarray
    """Engine on per step (N)."""
    p_engine_w: np.ndarray
    """Engine brake power per step [W] (N)."""
    p_motor_w: np.ndarray
    """Traction-motor mechanical power per step [W] (N); negative when regenerating."""
    p_batt_w: np.ndarray
    """Battery terminal power per step [W] (N); positive when discharging."""
    fuel_rate_gps: np.ndarray
    """Fuel mass flow per step [g/s] (N)."""
    mdot_eqf_gps: np.ndarray
    """Equivalent fuel rate per step [g/s] (N)."""
    J: float
    """Total cost of the profile, priced by :func:`koopenv.advisory.evaluate_profile_cost`."""
    meta: dict[str, Any] = field(default_factory=dict)
    """JSON-serialisable metadata: route, vehicle, configuration, grid, ``J_dp``, timing."""

    def __post_init__(self) -> None:
        for name in POINT_FIELDS + STEP_FIELDS:
            dtype = bool if name == "ice_on" else float
            object.__setattr__(self, name, _frozen(getattr(self, name), dtype))
        n = self.s.size
        for name in POINT_FIELDS:
            if getattr(self, name).shape != (n,):
                raise ValueError(f"EcoProfile.{name} must have shape ({n},), got "
                                 f"{getattr(self, name).shape}")
        for name in STEP_FIELDS:
            if getattr(self, name).shape != (n - 1,):
                raise ValueError(f"EcoProfile.{name} must have shape ({n - 1},), got "
                                 f"{getattr(self, name).shape}")
        object.__setattr__(self, "J", float(self.J))
        json.dumps(self.meta, allow_nan=True)  # fail now, not at save time

    @property
    def J_dp(self) -> float | None:
        """Value function of the programme at the start (its own estimate of ``J``)."""
        return self.meta.get("J_dp")

    def speed_at(self, s_m: ArrayLike) -> np.ndarray:
        """Advisory speed [m/s] at positions ``s_m`` [m], linear between grid points and
        clamped to the end values outside the route.

        :param s_m: position(s) [m]
        """
        out = np.interp(np.asarray(s_m, dtype=float), self.s, self.v)
        return out[()] if np.ndim(s_m) == 0 else out

    # ------------------------------------------------------------------------------ storage
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the profile as one ``.npz`` (arrays + JSON metadata), atomically.

        :param path: destination file; its folder is created if missing
        :return: the path written
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format_version": FORMAT_VERSION, "J": self.J, "meta": self.meta}
        buf = io.BytesIO()
        arrays = {name: getattr(self, name) for name in POINT_FIELDS + STEP_FIELDS}
        np.savez(buf, meta_json=np.array(json.dumps(meta)), **arrays)
        return write_atomic(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> EcoProfile:
        """Read a profile written by :meth:`save` (never unpickles).

        :param path: ``.npz`` file
        :raises FileNotFoundError: no such file
        :raises ValueError: naming the file: not a profile (empty, text, ``.npy``, truncated
            or damaged: :func:`koopenv.fileio.read_npz`), unreadable metadata, missing
            arrays, arrays of inconsistent shapes, or another format version
        """
        path = Path(path)
        data = read_npz(path, "EcoProfile", required=("meta_json",))
        try:
            meta = json.loads(str(data.pop("meta_json")))
        except ValueError as e:
            raise ValueError(f"{path}: EcoProfile meta_json is not valid JSON ({e})") from e
        if not isinstance(meta, dict):
            raise ValueError(f"{path}: EcoProfile meta_json is not a JSON object")
        version = meta.get("format_version")
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: EcoProfile format_version {version!r} is not supported "
                             f"(this koopenv reads version {FORMAT_VERSION}); re-run the solver")
        gaps = [f"{what} missing: {names}" for what, names in
                (("arrays", sorted(set(POINT_FIELDS + STEP_FIELDS) - set(data))),
                 ("metadata keys", sorted({"J", "meta"} - set(meta)))) if names]
        if gaps:
            raise ValueError(f"{path}: EcoProfile {'; '.join(gaps)}")
        try:
            return cls(J=meta["J"], meta=meta["meta"],
                       **{k: data[k] for k in POINT_FIELDS + STEP_FIELDS})
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: not a consistent EcoProfile ({e})") from e


def profile_summary(profile: EcoProfile, vehicle: PHEVParams = PACIFICA_HYBRID) -> dict[str, float]:
    """Trip figures of a profile in report units.

    MPGe counts the battery's terminal energy at 33.7 kWh per gallon (no charger losses) plus
    the fuel: ``miles / (fuel_gal + battery_kwh / 33.7)``.

    :param profile: the profile
    :param vehicle: vehicle parameters (fuel density)
    :return: dict with trip_time_s, distance_km, mean_speed_mph, fuel_g, eq_fuel_g, battery_kwh,
        mpge, soc0, final_soc, ice_on_fraction, J
    """
    dt = np.diff(profile.t)
    fuel_g = float(np.sum(profile.fuel_rate_gps * dt))
    battery_kwh = float(np.sum(profile.p_batt_w * dt)) / J_PER_KWH
    gallons = fuel_g / 1000.0 / vehicle.fuel_density_kg_per_l / LITRES_PER_US_GALLON
    gallons_eq = gallons + battery_kwh / KWH_PER_GALLON_EQUIVALENT
    distance = float(profile.s[-1] - profile.s[0])
    miles = distance / METRES_PER_MILE
    trip = float(profile.t[-1])
    return {
        "trip_time_s": trip,
        "distance_km": distance / 1000.0,
        "mean_speed_mph": miles / (trip / 3600.0) if trip > 0 else 0.0,
        "fuel_g": fuel_g,
        "eq_fuel_g": float(np.sum(profile.mdot_eqf_gps * dt)),
        "battery_kwh": battery_kwh,
        "mpge": miles / gallons_eq if gallons_eq > 0 else float("inf"),
        "soc0": float(profile.soc[0]),
        "final_soc": float(profile.soc[-1]),
        "ice_on_fraction": float(np.sum(dt[profile.ice_on]) / trip) if trip > 0 else 0.0,
        "J": profile.J,
    }


def format_summary(summary: dict[str, float]) -> str:
    """The trip summary as aligned lines in report units.

    :param summary: from :func:`profile_summary`
    """
    return "\n".join([
        f"trip time      {summary['trip_time_s']:8.1f} s "
        f"(mean {summary['mean_speed_mph']:.1f} mph)",
        f"fuel           {summary['fuel_g']:8.1f} g",
        f"battery        {summary['battery_kwh']:8.3f} kWh (net out of the terminals)",
        f"equiv. fuel    {summary['eq_fuel_g']:8.1f} g",
        f"MPGe           {summary['mpge']:8.1f}",
        f"SoC            {100 * summary['soc0']:8.1f} % -> {100 * summary['final_soc']:.1f} %",
        f"engine on      {100 * summary['ice_on_fraction']:8.1f} % of the time",
        f"cost J         {summary['J']:8.2f}",
    ])


def kinematic_profile(
    route,
    s_m: ArrayLike,
    *,
    fraction: float = 1.0,
    v_const_mps: float | None = None,
    a_accel_mps2: float = 1.0,
    a_decel_mps2: float = -1.5,
) -> np.ndarray:
    """A hand-made speed profile: follow ``fraction`` of the speed cap (or a constant speed
    below the cap), accelerating at ``a_accel`` and braking at ``a_decel``, from rest at the
    start to rest at every stop sign and at the end.

    Built by the classic forward-backward sweep on the grid:
    ``v_{k+1} <= sqrt(v_k^2 + 2 a_accel ds)`` forwards and
    ``v_k <= sqrt(v_{k+1}^2 - 2 a_decel ds)`` backwards, so every step's constant acceleration
    ``(v_{k+1}^2 - v_k^2) / (2 ds)`` lies within ``[a_decel, a_accel]``.

    :param route: a :class:`koopenv.route.Route`
    :param s_m: strictly increasing grid [m] spanning the route
    :param fraction: share of the speed cap to follow, in (0, 1]
    :param v_const_mps: if given, follow ``min(v_const, cap)`` instead
    :param a_accel_mps2: acceleration [m/s^2] (> 0)
    :param a_decel_mps2: braking deceleration [m/s^2] (< 0)
    :return: speeds [m/s] on the grid
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    if not (a_accel_mps2 > 0.0 and a_decel_mps2 < 0.0):
        raise ValueError("need a_accel_mps2 > 0 and a_decel_mps2 < 0")
    s = np.asarray(s_m, dtype=float)
    target = fraction * np.asarray(route.max_speed_profile(s), dtype=float)
    if v_const_mps is not None:
        target = np.minimum(target, v_const_mps)
    target[0] = target[-1] = 0.0
    v2 = target**2
    ds = np.diff(s)
    for k in range(ds.size):
        v2[k + 1] = min(v2[k + 1], v2[k] + 2.0 * a_accel_mps2 * ds[k])
    for k in range(ds.size - 1, -1, -1):
        v2[k] = min(v2[k], v2[k + 1] - 2.0 * a_decel_mps2 * ds[k])
    return np.sqrt(v2)
