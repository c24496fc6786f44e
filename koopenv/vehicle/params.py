"""Parameters of the 2017 Chrysler Pacifica Hybrid (plug-in hybrid minivan).

Every field carries its unit in brackets and its source. Figures marked *EPA TCL* come from
the EPA Test Car List, model year 2022 (same eFlite powertrain as 2017), test vehicle
N9RUE0658, as summarised in ``reference/pacifica_hybrid.md``. Figures marked *assumption*
are not published for this vehicle; the docstring gives the reasoning. Figures marked
*calibrated* are physically defensible efficiencies or loads (see "Calibration").

Calibration. Three physically defensible figures were chosen once, for all cycles, from the
plausible ranges stated at each field: ``engine_willans_efficiency`` 0.42 (range 0.40-0.45),
``motor_efficiency`` 0.87 (0.85-0.92) and ``aux_power_w`` 800 W (0.3-1 kW). With them the
charge-sustaining fuel economy lands within +8 % of the EPA raw results on the UDDS, HWFET and
US06 (``python scripts/validate_vehicle.py``). The model is still slightly optimistic on the
UDDS; it has no cold start (the FTP figure includes one) and no engine start costs.
Not fitted but decisive for the urban figure: ``regen_fraction`` 0.8 and the regeneration
fade below ``regen_fade_speed_mps`` are stated assumptions, added because a model that
recovers every braking joule down to standstill was 35 % optimistic on the UDDS.

Variants are made with :func:`dataclasses.replace` or :meth:`PHEVParams.from_dict`, e.g.
``dataclasses.replace(PACIFICA_HYBRID, aux_power_w=1500.0)`` for an air-conditioned trip.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from koopenv.units import MPS_PER_MPH

LBF_TO_N = 4.4482216152605
"""Newtons per pound-force [N/lbf] (exact by definition of the lbf)."""
LB_TO_KG = 0.45359237
"""Kilograms per pound [kg/lb] (exact)."""
LITRES_PER_US_GALLON = 3.785411784
"""Litres per US liquid gallon [L/gal] (exact)."""
KWH_PER_GALLON_EQUIVALENT = 33.7
"""Energy of one gallon gasoline-equivalent [kWh/gal], the EPA MPGe convention."""
J_PER_KWH = 3.6e6
"""Joules per kilowatt-hour [J/kWh] (exact)."""


@dataclass(frozen=True)
class PHEVParams:
    """Longitudinal, powertrain and battery parameters of a power-split plug-in hybrid.

    Defaults describe the Pacifica Hybrid (``PACIFICA_HYBRID``). SI units throughout.
    """

    # --- body and road load -------------------------------------------------------------
    mass_kg: float = 5250.0 * LB_TO_KG
    """Equivalent test weight [kg]: 5,250 lb = 2,381 kg (EPA TCL). Used for inertia and grade."""
    rotating_inertia_factor: float = 1.03
    """Rotating-inertia factor [-]: m_eff = factor * mass. Assumption: 3 % is the usual
    allowance for wheels, tyres, half-shafts and the eVT's rotating parts of a front-drive car
    (FASTSim's default wheel-inertia term gives 2-4 % for a 2.4 t vehicle; the reference note
    uses 1.03). The EPA dynamometer sets inertia from the test weight alone, so this only
    lengthens the effective mass in the ODE."""
    road_load_a_n: float = 31.40 * LBF_TO_N
    """Road-load coefficient A [N] = 31.40 lbf (EPA TCL target coefficient)."""
    road_load_b_n_per_mps: float = 0.4851 * LBF_TO_N / MPS_PER_MPH
    """Road-load coefficient B [N/(m/s)] = 0.4851 lbf/mph (EPA TCL target coefficient)."""
    road_load_c_n_per_mps2: float = 0.02263 * LBF_TO_N / MPS_PER_MPH**2
    """Road-load coefficient C [N/(m/s)^2] = 0.02263 lbf/mph^2 (EPA TCL target coefficient)."""
    gravity_mps2: float = 9.80665
    """Standard gravity [m/s^2] (CGPM 1901)."""

    # --- engine (3.6 L Pentastar V6, Atkinson cycle) -------------------------------------
    engine_max_power_w: float = 164.0e3
    """Rated engine power [W]: 220 hp = 164 kW (EPA TCL)."""
    engine_willans_efficiency: float = 0.42
    """Marginal (Willans-line) efficiency of the engine along its optimal operating line [-]:
    fuel power rises by 1/e per watt of brake power. Calibrated (see module docstring) within
    the physical range: Willans slopes of spark-ignition engines are ~0.4-0.45 (Guzzella &
    Sciarretta, *Vehicle Propulsion Systems*, ch. 4). With the idle and speed-friction terms
    below, 0.42 gives a peak brake efficiency of 38.3 % at 60 kW (36.5 % at rated power),
    inside the 38-41 % that makers quote for production hybrid Atkinson engines (Toyota:
    38.5 % for the 1.8 L 2ZR-FXE, 41 % for the 2.5 L A25A-FXS)."""
    engine_idle_fuel_power_w: float = 7.0e3
    """Willans-line intercept [W]: fuel power at zero brake power (friction and pumping at the
    low-speed end of the operating line). Assumption: 7 kW = 0.16 g/s, the hot-idle
    consumption of a 3.6 L V6 (~0.8 L/h)."""
    engine_speed_friction_w: float = 7.0e3
    """Fuel power for the rise of engine speed (and friction) along the operating line at the
    efficiency-optimal load [W]: the fuel power carries a term
    ``engine_speed_friction_w * (P / engine_best_power_w)^2``. Assumption: friction mean
    effective pressure grows with speed, so an eVT engine asked for more power runs faster and
    loses efficiency; the quadratic term places the efficiency peak at ``engine_best_power_w``
    (d/dP of fuel/P is zero there when this equals ``engine_idle_fuel_power_w``)."""
    engine_best_power_w: float = 60.0e3
    """Brake power of peak efficiency along the operating line [W]. Assumption: ~35-40 % of
    rated power, where spark-ignition maps typically have their best-BSFC island (moderate
    speed, high load)."""
    engine_min_power_w: float = 30.0e3
    """ICE-on operating rule, minimum engine load [W]: when on, the engine never runs below
    this load (surplus charges the battery). Assumption: half the peak-efficiency load, where
    this Willans curve is still within 1 point of its peak (37.4 % vs 38.3 %)."""
    engine_charge_power_w: float = 5.0e3
    """ICE-on operating rule, extra charging power [W] added on top of the wheel demand.
    Assumption: a small constant charging bias, so that an ICE-on period always refills."""

    # --- electric drive (two motors in the eFlite eVT) -----------------------------------
    motor_max_power_w: float = 90.0e3
    """Electric traction limit at the wheels [W]: ~90 kW motor A (press, weak source)."""
    generator_max_power_w: float = 65.0e3
    """Generator (motor B) electrical limit [W]: ~65 kW (press, weak source)."""
    regen_max_power_w: float = 60.0e3
    """Regenerative braking power limit at the wheels [W]. Assumption: below both motor
    ratings and the battery charge limit; the friction brakes take the rest."""
    regen_max_force_n: float = 6000.0
    """Regenerative braking force limit at the wheels [N] (motor torque limit). Assumption:
    ~0.25 g of the test weight, the usual blended-braking share before friction brakes join;
    it also fades regeneration to zero at standstill (P = F v)."""
    regen_fade_speed_mps: float = 2.5
    """Speed below which the regenerative force limit fades linearly to zero [m/s].
    Assumption: hybrids hand braking over to the friction brakes below ~5-10 km/h, where the
    motor's back-EMF is low and a smooth stop needs the hydraulic brakes."""
    regen_fraction: float = 0.8
    """Share of the braking power demanded from regeneration before its limits [-] (brake
    blending). Assumption: production blended-brake systems leave part of every stop to the
    friction brakes (front/rear split, stability and pedal-feel constraints); 0.8 sits in the
    commonly quoted 70-90 % capture range for hybrids on urban cycles."""
    motor_efficiency: float = 0.87
    """Motor plus inverter (and reduction gear) efficiency [-], constant, both directions.
    Calibrated (see module docstring) within the physical range: permanent-magnet traction
    drives reach 0.94-0.96 at their best point, and cycle averages of 0.85-0.92 are usual
    because city driving spends much time at low torque where efficiency is poorer."""
    evt_efficiency: float = 0.92
    """Engine-to-wheel efficiency of the eVT [-] when engine power drives the wheels: a mix of
    the mechanical path (~0.97) and the electric path through the two motors (~0.85).
    Assumption: ~65 % mechanical share, typical of power-split transmissions at city loads."""
    generator_efficiency: float = 0.92
    """Engine-shaft-to-DC-bus efficiency of the generator path [-] for surplus engine power.
    Assumption: motor B plus inverter near its best-efficiency region."""
    aux_power_w: float = 800.0
    """Auxiliary electrical load [W] (12 V DC/DC, pumps, fans, controllers), drawn from the
    battery at all times. Calibrated (see module docstring) within the physical range:
    0.3-1 kW with climate control off, as on the EPA dynamometer tests; a PHEV's coolant
    pumps and battery thermal management sit at the upper end."""

    # --- battery (16 kWh LG Chem Li-ion) -------------------------------------------------
    battery_capacity_kwh: float = 16.0
    """Nominal battery energy [kWh] (press). SoC is a fraction of the Ah capacity that
    ``battery_capacity_kwh / battery_nominal_voltage_v`` defines."""
    battery_nominal_voltage_v: float = 355.2
    """Nominal pack voltage [V]. Assumption: 96 NMC cells in series at 3.7 V."""
    battery_ocv_soc: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    """SoC breakpoints of the open-circuit-voltage table [-]."""
    battery_ocv_v: tuple[float, ...] = (
        326.4, 340.8, 347.5, 352.3, 356.2, 360.0, 367.7, 375.4, 385.9, 393.6, 401.3
    )
    """Pack open-circuit voltage at the breakpoints [V]. Assumption: a generic NMC cell curve
    (3.40 V empty to 4.18 V full, 3.75 V at half charge) times 96 cells."""
    battery_resistance_ohm: float = 0.12
    """Pack internal resistance [Ohm]. Assumption: ~1.1 mOhm per 45 Ah pouch cell times 96
    plus busbars and contactors; constant over SoC and temperature."""
    battery_max_discharge_w: float = 120.0e3
    """Battery discharge power limit at the terminals [W]. Assumption: ~7.5C, enough for
    electric driving at the motor limit plus auxiliaries."""
    battery_max_charge_w: float = 70.0e3
    """Battery charge power limit at the terminals [W]. Assumption: ~4.4C."""
    soc_min: float = 0.15
    """Lowest usable SoC [-]: charge-depleting driving ends and charge sustaining starts here.
    Assumption: window 15-95 % = 12.8 kWh usable, inside the 10-13 kWh estimate of the
    reference note and consistent with the 33 mi EPA range."""
    soc_max: float = 0.95
    """Highest usable SoC [-] (see ``soc_min``)."""
    charger_efficiency: float = 0.88
    """Wall-to-battery charging efficiency [-], used only to quote MPGe at the wall.
    Assumption: typical level-2 on-board charger plus battery charge losses."""

    # --- fuel and energy management ------------------------------------------------------
    fuel_lhv_j_per_kg: float = 42.7e6
    """Lower heating value of EPA test gasoline (E0 tier 2 / E10 tier 3 mean) [J/kg]
    (reference note: 42.6-43.0 MJ/kg)."""
    fuel_density_kg_per_l: float = 0.745
    """Gasoline density [kg/L] (reference note)."""
    equivalence_factor: float = 2.7
    """Default ECMS equivalence factor s [-] in mdot_eqf = mdot_f + s * P_batt / Q_lhv.
    It prices one joule from the battery as s joules of fuel. Chosen as the charge-sustaining
    value found by ``simulate_cycle(..., strategy="cs")`` on the UDDS (2.72, rounded; HWFET
    2.63, US06 2.45), i.e. about 1 / (engine efficiency x electric round-trip efficiency);
    ECMS literature for hybrids uses values of the same order, ~2.5-3 (Onori, Serrao &
    Rizzoni, *Hybrid Electric Vehicles: Energy Management Strategies*, 2016)."""

    @property
    def m_eff_kg(self) -> float:
        """Effective mass for acceleration [kg]: mass times the rotating-inertia factor."""
        return self.mass_kg * self.rotating_inertia_factor

    @property
    def battery_capacity_as(self) -> float:
        """Battery charge capacity [A s] = nominal energy / nominal voltage."""
        return self.battery_capacity_kwh * J_PER_KWH / self.battery_nominal_voltage_v

    @property
    def fuel_lhv_j_per_g(self) -> float:
        """Lower heating value per gram [J/g]."""
        return self.fuel_lhv_j_per_kg / 1000.0

    def __post_init__(self) -> None:
        if len(self.battery_ocv_soc) != len(self.battery_ocv_v) or len(self.battery_ocv_v) < 2:
            raise ValueError(
                "battery_ocv_soc and battery_ocv_v must have the same length (>= 2), got "
                f"{len(self.battery_ocv_soc)} and {len(self.battery_ocv_v)}"
            )
        soc_pts = self.battery_ocv_soc
        if any(b <= a for a, b in zip(soc_pts, soc_pts[1:], strict=False)):
            raise ValueError("battery_ocv_soc must be strictly increasing")
        if not 0.0 <= self.soc_min < self.soc_max <= 1.0:
            raise ValueError(
                f"need 0 <= soc_min < soc_max <= 1, got {self.soc_min}, {self.soc_max}"
            )
        for name in ("motor_efficiency", "evt_efficiency", "generator_efficiency",
                     "engine_willans_efficiency", "charger_efficiency", "regen_fraction"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {value}")
        for name in ("mass_kg", "rotating_inertia_factor", "battery_capacity_kwh",
                     "battery_nominal_voltage_v", "fuel_lhv_j_per_kg", "engine_best_power_w",
                     "regen_fade_speed_mps"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all configurable fields."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: dict[str, Any], base: PHEVParams | None = None) -> PHEVParams:
        """Build parameters from a mapping, starting from ``base`` (default: the Pacifica).

        :param d: field name -> value; unknown keys raise ``ValueError`` listing valid keys.
        :param base: parameters to override (default ``PACIFICA_HYBRID``).
        """
        valid = cls.field_names()
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise ValueError(f"unknown PHEVParams keys {unknown}; valid keys: {list(valid)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return dataclasses.replace(base if base is not None else cls(), **values)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-friendly dict (tuples become lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }


PACIFICA_HYBRID = PHEVParams()
"""The 2017 Chrysler Pacifica Hybrid with the defaults above."""
