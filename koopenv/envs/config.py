"""Configuration of the speed-advisory environment: one frozen dataclass.

``gym.make("koopenv/SpeedAdvisory-v0", **kwargs)`` maps its keyword arguments onto
:class:`EnvConfig` with :meth:`EnvConfig.from_kwargs`; an unknown key or a value of the wrong
type is an error that lists the valid keys and their types. Variants with
``dataclasses.replace``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from dataclasses import dataclass
from typing import Any

ACTION_MODES = ("offset", "absolute")
"""Ways an action becomes the displayed advisory (see the env docstring)."""
MAX_DECISION_PERIOD_S = 60.0
"""Longest decision period [s]: advice held for more than a minute is no longer advice to a
driver in town, and each period's samples are held in memory per env."""
MAX_TIME_S = 1.0e6
"""Longest episode time limit [s] (11.6 days: the longest route, 1,000 km, at 1 m/s)."""
MAX_PENALTY = 1.0e6
"""Largest penalty weight [cost units per event, or per m of speeding]: far beyond any
weighting of a trip whose cost is ~600 units, and small enough that a penalised episode's
reward stays finite."""
MIN_RLS_FORGETTING = 0.1
"""Smallest RLS forgetting factor [-]: below it the covariance grows more than 10x per block,
the estimate keeps no memory, and ``P0 / lambda`` overflows at the extreme (the paper's 0.9)."""
MIN_MDOT_NORM_GPS = 1.0e-3
"""Smallest normalising fuel rate [g/s] (the DP's is about 0.5-1 g/s): smaller makes the fuel
term of the reward overflow."""


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a SpeedAdvisory episode (SI units)."""

    route: Any = None
    """The route: None (the default synthetic commute), a :class:`koopenv.route.Route`, or a
    path to a route JSON file."""
    driver: Any = "koopman:17"
    """Who sits in the seat: ``"koopman:<id>"``, ``"koopman:population"``, ``"human:<id>"``,
    ``"idm"``, a fitted model file (``.npz``) or :class:`koopenv.drivers.KoopmanDriverModel`,
    ``"package.module:Class"``, or an object implementing the batched driver interface
    (:mod:`koopenv.envs.seat_specs`). Default: the Koopman model of
    study driver 17, the study's attentive, low-noise driver who follows the advisory well (the
    paper's test driver)."""
    profile: Any = None
    """The advisory profile the action is relative to: None (the eco-driving DP,
    :func:`koopenv.advisory.solve_eco_driving`, cached) or any object with ``speed_at(s)``."""
    study_seed: int = 0
    """Seed of the synthetic study the seated models come from [-]."""
    decision_period_s: float = 1.0
    """Advisory decision period, one env step [s]; a whole number of 0.025 s samples."""
    action_mode: str = "offset"
    """``"offset"``: ``v_adv = clip(v_dp(s_look) + a * offset_range_mps, 0, cap)``;
    ``"absolute"``: ``v_adv = (a + 1) / 2 * cap``."""
    offset_range_mps: float = 5.0
    """Largest offset of the advisory from the DP profile [m/s] (offset mode)."""
    preview_s: float = 1.0
    """Look-ahead of the DP reference [s]: ``s_look = s + max(v, 3 m/s) * preview_s``."""
    gamma: float = 0.5
    """Fuel-versus-time weight of the stage cost [-] (the DP's)."""
    mdot_norm_gps: float | None = None
    """Normalising fuel rate of the stage cost [g/s]; None: the DP's
    (:func:`koopenv.advisory.reference_mdot_norm`)."""
    red_light_penalty: float = 20.0
    """Penalty per red light run [cost units = s]."""
    stop_sign_penalty: float = 20.0
    """Penalty per stop sign passed without stopping [cost units = s]."""
    speeding_penalty: float = 0.5
    """Penalty per (m/s above the limit + tolerance) per second [cost units per m]."""
    collision_penalty: float = 100.0
    """Penalty per collision with the leader (``traffic=True``; a bumper gap turning
    negative) [cost units = s]: five red lights. Design choice; the gap guard makes
    collisions rare (none in the safety runs of ``scripts/traffic.py``), the term makes an
    advisor that provokes one pay for it."""
    speeding_tolerance_mps: float = 0.5
    """Speed above the posted limit that is not yet speeding [m/s]."""
    max_time_s: float = 1500.0
    """Time limit of an episode [s]; the episode truncates there."""
    soc0: float = 0.40
    """Initial state of charge [-] (the DP's)."""
    random_signal_phase: bool = True
    """Draw the signal clocks' start uniformly in [0, longest cycle) each episode."""
    online_model: bool = False
    """Run the advisory's own driver model (population Koopman + RLS) and put its prediction
    and recent error into the observation."""
    rls_forgetting: float = 0.9
    """RLS forgetting factor per block [-] (the paper's lambda; the online model takes one
    block per decision period, 1 s by default)."""
    drift: bool = False
    """The seated driver has an inattentive spell during the episode (attention to the display
    fades out and back; the driver drifts to an own speed). A seat's advice map applies to the
    advice; the own speed is blended in after it, as what the driver wants."""
    drift_duration_s: tuple = (60.0, 120.0)
    """Range of the spell's duration [s] (driver 18's lasts 115 s)."""
    drift_start_s: tuple = (60.0, 400.0)
    """Range of the spell's start [s]."""
    traffic: bool = False
    """Lead vehicles on the route (:mod:`koopenv.envs.traffic`): IDM leaders pull in ahead
    of the car and turn off again, drawn from the episode's seed; every seat keeps its gap
    (the gap guard) and the observation gains the gap and relative speed to the leader."""
    obs_noise_mps: float = 0.0
    """Std of Gaussian noise on the observed speed [m/s] (sensor noise)."""
    seed: int | None = None
    """Seed used at the first reset when ``reset`` gets none."""

    def __post_init__(self) -> None:
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"EnvConfig.action_mode: {self.action_mode!r} is not one of "
                             f"{ACTION_MODES}")
        for name in ("study_seed", "seed"):
            value = getattr(self, name)
            if isinstance(value, numbers.Integral) and not isinstance(value, bool):
                value = int(value)  # numpy integers: Gymnasium seeds Python ints only
                object.__setattr__(self, name, value)
            if value is not None and not 0 <= value < 2 ** 63:
                raise ValueError(f"EnvConfig.{name}: must be in [0, 2**63), got {value!r}")
        k = self.decision_period_s / 0.025
        if not (math.isfinite(k) and k >= 1 and abs(k - round(k)) < 1e-9
                and self.decision_period_s <= MAX_DECISION_PERIOD_S):
            raise ValueError("EnvConfig.decision_period_s: must be a whole number >= 1 of "
                             f"0.025 s samples, at most {MAX_DECISION_PERIOD_S:g} s, got "
                             f"{self.decision_period_s!r}")
        for name in ("offset_range_mps", "max_time_s", "preview_s", "speeding_tolerance_mps",
                     "red_light_penalty", "stop_sign_penalty", "speeding_penalty",
                     "collision_penalty", "obs_noise_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"EnvConfig.{name}: must be finite and >= 0, got {value!r}")
        if not self.decision_period_s <= self.max_time_s <= MAX_TIME_S:
            raise ValueError(f"EnvConfig.max_time_s: must be at least one decision period and "
                             f"at most {MAX_TIME_S:g} s, got {self.max_time_s!r}")
        for name in ("red_light_penalty", "stop_sign_penalty", "speeding_penalty",
                     "collision_penalty"):
            if getattr(self, name) > MAX_PENALTY:
                raise ValueError(f"EnvConfig.{name}: must be at most {MAX_PENALTY:g}, got "
                                 f"{getattr(self, name)!r}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"EnvConfig.gamma: must be in [0, 1], got {self.gamma!r}")
        if not 0.0 < self.soc0 < 1.0:
            raise ValueError(f"EnvConfig.soc0: must be in (0, 1), got {self.soc0!r}")
        if not MIN_RLS_FORGETTING <= self.rls_forgetting <= 1.0:
            raise ValueError(f"EnvConfig.rls_forgetting: must be in [{MIN_RLS_FORGETTING:g}, 1],"
                             f" got {self.rls_forgetting!r}")
        for name in ("drift_duration_s", "drift_start_s"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ValueError(f"EnvConfig.{name}: need finite 0 <= low <= high, got "
                                 f"{(lo, hi)!r}")
        if self.mdot_norm_gps is not None and not MIN_MDOT_NORM_GPS <= self.mdot_norm_gps < \
                math.inf:
            raise ValueError(f"EnvConfig.mdot_norm_gps: must be finite and >= "
                             f"{MIN_MDOT_NORM_GPS:g}, got {self.mdot_norm_gps!r}")

    @property
    def substeps(self) -> int:
        """Samples of 0.025 s per decision period."""
        return int(round(self.decision_period_s / 0.025))

    @classmethod
    def field_types(cls) -> dict[str, str]:
        """Field name -> annotated type, as written in the class."""
        return {f.name: str(f.type) for f in dataclasses.fields(cls)}

    @classmethod
    def from_kwargs(cls, base: EnvConfig | None = None, **kwargs: Any) -> EnvConfig:
        """Config from ``gym.make`` keyword arguments (``config=`` may pass a whole one).

        :param base: config to override (default: the defaults)
        :raises TypeError: on an unknown key or a value of the wrong type, listing the valid
            keys with their types
        """
        types = cls.field_types()
        unknown = sorted(set(kwargs) - set(types))
        if unknown:
            raise TypeError(f"unknown SpeedAdvisory-v0 argument(s) {unknown}; valid keys: "
                            + ", ".join(f"{k}: {t}" for k, t in types.items()))
        for key, value in kwargs.items():
            problem = _type_problem(key, value)
            if problem:
                raise TypeError(f"SpeedAdvisory-v0 argument {key}={value!r}: {problem}; valid "
                                "keys: " + ", ".join(f"{k}: {t}" for k, t in types.items()))
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
        return dataclasses.replace(base if base is not None else cls(), **values)


_FLOATS = {"decision_period_s", "offset_range_mps", "preview_s", "gamma", "red_light_penalty",
           "stop_sign_penalty", "speeding_penalty", "collision_penalty",
           "speeding_tolerance_mps", "max_time_s", "soc0", "rls_forgetting", "obs_noise_mps"}
_BOOLS = {"random_signal_phase", "online_model", "drift", "traffic"}


def _type_problem(key: str, value: Any) -> str | None:
    """Why ``value`` does not fit field ``key`` (None if it does)."""
    is_bool = isinstance(value, bool | __import__("numpy").bool_)
    if key in _FLOATS:
        ok = isinstance(value, numbers.Real) and not is_bool
        return None if ok else f"expected a number, got {type(value).__name__}"
    if key == "mdot_norm_gps":
        ok = value is None or (isinstance(value, numbers.Real) and not is_bool)
        return None if ok else f"expected a number or None, got {type(value).__name__}"
    if key in _BOOLS:
        return None if is_bool else f"expected a bool, got {type(value).__name__}"
    if key in ("study_seed",):
        ok = isinstance(value, numbers.Integral) and not is_bool
        return None if ok else f"expected an int, got {type(value).__name__}"
    if key == "seed":
        ok = value is None or (isinstance(value, numbers.Integral) and not is_bool)
        return None if ok else f"expected an int or None, got {type(value).__name__}"
    if key == "action_mode":
        return None if isinstance(value, str) else f"expected a str, got {type(value).__name__}"
    if key in ("drift_duration_s", "drift_start_s"):
        ok = (isinstance(value, tuple | list) and len(value) == 2
              and all(isinstance(x, numbers.Real) for x in value))
        return None if ok else "expected a pair (low, high) of numbers"
    if key == "route":
        from koopenv.route import Route

        ok = value is None or isinstance(value, Route | str | os.PathLike)
        return None if ok else f"expected None, a Route or a path, got {type(value).__name__}"
    if key == "driver":
        from koopenv.drivers.koopman import KoopmanDriverModel
        from koopenv.envs.seat_specs import SEAT_KINDS, is_driver_object

        ok = isinstance(value, str | os.PathLike | KoopmanDriverModel) or is_driver_object(value)
        return None if ok else (f"expected one of {', '.join(SEAT_KINDS)}; got "
                                f"{type(value).__name__}")
    if key == "profile":
        ok = value is None or callable(getattr(value, "speed_at", None))
        return None if ok else f"expected None or an object with speed_at(s), got " \
                               f"{type(value).__name__}"
    return None
