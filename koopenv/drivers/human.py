r"""Synthetic humans: a batch of people following a speed advisory in the PHEV, at 40 Hz.

These people stand in for the 18 participants of the paper's driving-simulator study. A person
is not a linear filter; each step (``dt = 0.025 s``) every driver in the batch goes through the
same stages, in one compiled per-row kernel (:func:`koopenv.drivers.person.person_row`, the one
implementation of a person's sample; this module holds the parameters, the population and the
batched :class:`HumanDriver` around it):

**Perception with preview and delay.** The driver reads the advisory *ahead* of the car, at
``s + max(v, v_look) * T_p`` (preview time ``T_p``; ``v_look`` = :data:`PREVIEW_MIN_SPEED_MPS`
so that a standing driver still looks a few metres up the road). What is read enters a ring
buffer and is acted on ``tau_r`` seconds later (reaction delay, per driver, rounded to whole
samples). Without a profile (e.g. an agent that shows a single number) the
shown value itself is what is perceived.

**Personal target.** ``v_follow = g v_seen(t - tau_r(t)) + b(t)``: gain ``g`` and offset
``b`` on the advisory; the target adds ``n``, an Ornstein-Uhlenbeck perception noise on the
speed error,
``n_{k+1} = n_k e^{-dt/tau_n} + sigma_n sqrt(1 - e^{-2 dt/tau_n}) xi_k`` (stationary std
``sigma_n``, correlation time ``tau_n``). **Fatigue** lets the delay and the offset drift
linearly with the time on the road, ``tau_r(t) = tau_r + r_tau t``, ``b(t) = b + r_b t``.

**Compliance.** People weigh advice against what they want. Each person has a wish
``v_w = r_w v_cap(s)`` (:attr:`HumanParams.wish_speed_ratio` of the cap, lowered ahead of a
lower cap as their own speed is); from the advice they would follow, ``v_follow``, they take

``v_taken = v_w - d_s tanh(c / d_s)`` for a cut ``c = v_w - v_follow >= 0`` (slower advice),
``v_taken = v_w + d_f tanh(-c / d_f)`` for faster advice, and never more than the posted
limit plus a margin ``m`` (or their wish, if higher).

A small change of advice is taken in full (``tanh x ~ x``); the share taken falls as the
advice moves away from the wish and the speed given up saturates at ``d_s`` below and ``d_f``
above it. This is the qualitative picture of the field and simulator studies of advisory
systems: compliance with an advised or limit speed is high when it is close to the speed the
driver would choose and falls as the gap grows (advisory intelligent speed adaptation: Lai &
Carsten, "What benefit does Intelligent Speed Adaptation deliver: a close examination of its
effect on vehicle speeds", *Accident Analysis & Prevention* 48, 2012, where advisory and
voluntary ISA cut speeding mostly on the roads where drivers already drove near the limit;
variable speed limits: Hellinga & Mandelzys, *J. Transportation Engineering* 137(4), 2011,
who model compliance as a share that falls with the advised reduction; eco-driving support:
Jamson, Hibberd & Merat, *Transportation Research Part C* 58, 2015, where drivers followed
advice partly and less so when it conflicted with their own goals); drivers do not follow
advice to speed (ISA studies report compliance with limits, never speeding on advice), and slow
advice on an empty road is the case drivers most often override. The tolerances are drawn per
person by style (:data:`COMPLIANCE_TABLE`, :data:`LIMIT_MARGIN_MPS`); their numeric values are
assumptions in the range those studies suggest (a few mph of cut taken, 10-20 mph not).

**Inattention.** Inside an episode the driver ignores the advisory and drifts to an own
speed ``v_own = rho * v_cap(s)`` (the speed cap of the road, lowered ahead of a lower cap so
that turns are still taken), with a sluggish response (tracking gain and pedal speed scaled
down). An attention weight ``w`` in [0, 1] follows the episode indicator with time constant
:data:`ATTENTION_SHIFT_S`, so attention leaves and comes back smoothly:
``v_target = w v_taken + (1 - w) v_own + n``.

**Speed tracking.** ``a_track = k (v_target - v)`` clipped to the person's comfort limits
``[-a_brake, a_max]``.

**Stops.** Stop signs and red lights are obeyed whatever the advisory says. For a stop line
at effective distance ``d`` (the sign's position less the person's standoff) with line speed
``v_line`` (0 for a full stop, a few mph for a rolling stop) the person keeps under the
braking envelope ``v_allow(d) = sqrt(v_line^2 + 2 b_s max(d, 0))`` of their comfortable stopping
deceleration ``b_s``, with ``a_stop = k_s (v_allow - v) - b_s [d > 0]`` (feedforward of the
envelope's own deceleration plus feedback :data:`STOP_ENVELOPE_GAIN_PER_S`); the command is
``min(a_track, a_stop)``, never below the person's emergency deceleration. A full stopper
dwells ``T_dwell`` at rest at the line, then goes; a rolling stopper passes the line at
``v_line``.

**Traffic lights: the dilemma zone.** On the first step a light shows yellow the person
decides (Gazis, Herman & Maradudin, *Oper. Res.* 8(1), 1960): stop if the deceleration
needed to stop at the line, ``v^2 / (2 d)``, is at most their yellow-stop threshold, else go.
A "go" is kept until the light is passed (the only way a red is ever crossed); a "stop" is
released at green. Red without a decision means stop.

**Pedals and the vehicle.** The acceleration command is turned into the net wheel force
that would produce it (:func:`koopenv.vehicle.tractive_force_n`), clipped to what the vehicle
can deliver (:func:`vehicle_force_limits_n`), and passed through a first-order pedal lag
with separate throttle and brake time constants,
``F_{k+1} = F_k + (1 - e^{-dt/tau}) (F_des - F_k)``. The output is that tractive-force
command; :func:`koopenv.vehicle.step_speed` turns it into motion (speed stays >= 0).

Population distributions for :func:`sample_population` are documented at
:data:`STYLE_TABLE` and :func:`sample_population`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopenv.drivers.road import RoadAhead
from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams

FloatArray = NDArray[np.float64]

DT_S = 0.025
"""Driver/vehicle sample time [s] (40 Hz, the study's rate; DESIGN.md)."""

PREVIEW_MIN_SPEED_MPS = 3.0
"""Speed used for the preview distance when slower [m/s]: a person at rest still looks
``3 m/s * T_p`` up the road. Assumption of this model."""

MIN_TARGET_SPEED_MPS = 1.5
"""Lowest speed a driver wants when nothing makes them stop [m/s]; keeps a person from waiting
forever behind a zero in the advisory after a stop line. Assumption of this model."""

STOP_ENVELOPE_GAIN_PER_S = 1.5
"""Feedback gain on the braking envelope of a stop [1/s]. Assumption: a 0.7 s correction time,
fast enough to settle on the line within a car length."""


STOP_ZONE_M = 3.0
"""A car at rest within this distance of its stop line has stopped there [m] (its dwell
runs). Assumption: about half a car length."""

STOPPED_MPS = 1e-3
"""Speed below which a person's car is at rest for the dwell at a stop sign [m/s]."""

ATTENTION_SHIFT_S = 2.0
"""Time constant for attention to leave or return to the advisory [s]. Assumption: visual
attention switches within a glance, re-engaging with a task takes a few seconds."""

NOISE_BLOCK = 1024
"""Samples of perception noise a row draws from its Generator at once [-] (one call per
25.6 s of driving instead of one per sample). A row holds two blocks, the current and the
next, so that compiled code can run up to this many samples without drawing
(:meth:`HumanDriver.prefetch_noise`)."""

MAX_DELAY_S = 3.0
"""Longest reaction delay the ring buffer holds [s] (fatigue included)."""

TYRE_ROAD_FRICTION = 0.9
"""Peak tyre-road friction coefficient on dry asphalt [-] (Wong, *Theory of Ground Vehicles*,
4th ed., Table 1.4: 0.8-0.9). Bounds braking force and traction at low speed."""

DRIVE_AXLE_WEIGHT_SHARE = 0.61
"""Share of the vehicle weight on the driven (front) axle [-] (FASTSim's Pacifica file,
shared/reference/pacifica_hybrid.md)."""

POWER_LIMIT_MIN_SPEED_MPS = 1e-3
"""Speed at which the power bound on traction is evaluated when slower [m/s]: keeps
``P_max / v`` finite at rest (adhesion bounds it there anyway)."""

NO_DECISION, STOP_DECISION, GO_DECISION = 0, 1, 2
"""Traffic-light decision codes of a driver for the light ahead."""

STYLES = ("cautious", "average", "assertive")
"""Driving styles a person is drawn from."""


# --------------------------------------------------------------------------------- params
@dataclass(frozen=True)
class HumanParams:
    """One synthetic person. Defaults are an average, experienced driver."""

    style: str = "average"
    """Driving style the person was drawn from: ``cautious``, ``average`` or ``assertive``."""
    experience_years: float = 10.0
    """Years of driving experience [yr] (novice < 3, experienced > 10); informs the draws."""
    reaction_delay_s: float = 0.75
    """Perception-reaction delay on the advisory [s] at the start of the drive."""
    preview_s: float = 1.0
    """Preview time [s]: the advisory is read at ``s + max(v, 3 m/s) * preview_s``."""
    speed_gain: float = 1.0
    """Gain on the (previewed, delayed) advisory [-]."""
    speed_offset_mps: float = 0.0
    """Personal offset on the advisory [m/s] at the start of the drive."""
    tracking_gain_per_s: float = 0.6
    """Speed-tracking gain ``k`` [1/s]: desired acceleration per m/s of speed error."""
    preferred_speed_ratio: float = 1.0
    """Own speed when not attending to the advisory, as a fraction of the speed cap [-]."""
    wish_speed_ratio: float = 1.0
    """The speed the attentive person wants on a free road, as a fraction of the speed cap
    [-]: what advice is weighed against (see *Compliance* in the module docstring)."""
    slow_tolerance_mps: float = 6.0
    """How far below their wish a person lets advice take them, at most [m/s]: advice
    ``c`` below the wish is taken as ``d_s tanh(c / d_s)`` (> 0)."""
    fast_tolerance_mps: float = 2.0
    """How far above their wish a person lets advice take them, at most [m/s] (> 0)."""
    limit_margin_mps: float = 1.0
    """Highest speed above the posted limit that the person takes from advice [m/s]."""
    throttle_tau_s: float = 0.3
    """Pedal lag of the tractive force while driving (throttle) [s]."""
    brake_tau_s: float = 0.2
    """Pedal lag of the tractive force while braking [s]."""
    max_accel_mps2: float = 2.0
    """Comfort limit on acceleration [m/s^2]."""
    max_decel_mps2: float = 3.0
    """Comfort limit on braking in ordinary speed tracking [m/s^2] (> 0)."""
    stop_decel_mps2: float = 2.0
    """Comfortable deceleration planned for a stop (braking envelope) [m/s^2] (> 0)."""
    emergency_decel_mps2: float = 6.0
    """Hardest braking the person applies when a stop demands it [m/s^2] (> 0)."""
    noise_std_mps: float = 0.3
    """Stationary std of the OU perception noise on the speed error [m/s]."""
    noise_tau_s: float = 3.0
    """Correlation time of the perception noise [s]."""
    rolling_stop_mps: float = 0.0
    """Speed at a stop-sign line [m/s]: 0 is a full stop, > 0 a rolling stop."""
    stop_dwell_s: float = 1.2
    """Time at rest at a stop sign before going [s] (full stoppers)."""
    stop_standoff_m: float = 1.0
    """Where the person stops, before the sign's or light's position [m]."""
    yellow_stop_decel_mps2: float = 3.0
    """Dilemma-zone threshold [m/s^2]: at yellow, stop if ``v^2 / (2 d)`` is at most this."""
    inattention_start_s: tuple[float, ...] = ()
    """Start times of inattention episodes, time into the drive [s]."""
    inattention_duration_s: tuple[float, ...] = ()
    """Durations of those episodes [s] (same length as the starts)."""
    inattention_gain_factor: float = 0.4
    """Factor on the tracking gain while inattentive (sluggish) [-]."""
    inattention_pedal_factor: float = 2.0
    """Factor on the pedal time constants while inattentive (sluggish) [-]."""
    fatigue_delay_rate: float = 0.0
    """Growth of the reaction delay per second of driving [s/s]."""
    fatigue_offset_rate_mps_per_s: float = 0.0
    """Drift of the speed offset per second of driving [m/s per s]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "inattention_start_s",
                           tuple(float(x) for x in self.inattention_start_s))
        object.__setattr__(self, "inattention_duration_s",
                           tuple(float(x) for x in self.inattention_duration_s))
        self._validate()

    def _validate(self) -> None:
        if self.style not in STYLES:
            raise ValueError(f"HumanParams.style: {self.style!r} is not one of {STYLES}")
        for name in (f.name for f in dataclasses.fields(self)):
            value = getattr(self, name)
            values = value if isinstance(value, tuple) else (value,)
            if name != "style" and not all(math.isfinite(float(x)) for x in values):
                raise ValueError(f"HumanParams.{name}: must be finite, got {value!r}")
        positive = ("preview_s", "speed_gain", "tracking_gain_per_s", "preferred_speed_ratio",
                    "wish_speed_ratio", "slow_tolerance_mps", "fast_tolerance_mps",
                    "throttle_tau_s", "brake_tau_s", "max_accel_mps2", "max_decel_mps2",
                    "stop_decel_mps2", "emergency_decel_mps2", "noise_tau_s",
                    "yellow_stop_decel_mps2", "inattention_gain_factor",
                    "inattention_pedal_factor")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"HumanParams.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("experience_years", "noise_std_mps", "rolling_stop_mps", "stop_dwell_s",
                     "stop_standoff_m", "fatigue_delay_rate", "limit_margin_mps"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"HumanParams.{name}: must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.reaction_delay_s <= MAX_DELAY_S:
            raise ValueError(f"HumanParams.reaction_delay_s: must be in [0, {MAX_DELAY_S}] s, "
                             f"got {self.reaction_delay_s!r}")
        if self.emergency_decel_mps2 < max(self.max_decel_mps2, self.stop_decel_mps2):
            raise ValueError("HumanParams.emergency_decel_mps2: must be >= max_decel_mps2 and "
                             f"stop_decel_mps2, got {self.emergency_decel_mps2!r}")
        if len(self.inattention_start_s) != len(self.inattention_duration_s):
            raise ValueError("HumanParams.inattention_duration_s: needs one duration per start "
                             f"({len(self.inattention_start_s)} starts, "
                             f"{len(self.inattention_duration_s)} durations)")
        if any(d <= 0.0 for d in self.inattention_duration_s):
            raise ValueError("HumanParams.inattention_duration_s: durations must be > 0, got "
                             f"{self.inattention_duration_s!r}")
        if any(t < 0.0 for t in self.inattention_start_s):
            raise ValueError("HumanParams.inattention_start_s: starts must be >= 0, got "
                             f"{self.inattention_start_s!r}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> HumanParams:
        """Build from a mapping (e.g. a manifest entry); unknown keys are an error.

        :param d: field name -> value (lists accepted for the tuple fields)
        :raises ValueError: on unknown keys (listing the valid ones) or invalid values
        """
        valid = cls.field_names()
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise ValueError(f"unknown HumanParams keys {unknown}; valid keys: {list(valid)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-friendly dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    def inattentive_at(self, t_s: ArrayLike) -> NDArray[np.bool_]:
        """Whether the person is inside an inattention episode at drive time(s) ``t_s``.

        :param t_s: time(s) into the drive [s]
        """
        t = np.asarray(t_s, dtype=float)
        out = np.zeros(t.shape, dtype=bool)
        for start, dur in zip(self.inattention_start_s, self.inattention_duration_s,
                              strict=True):
            out |= (t >= start) & (t < start + dur)
        return out


# ------------------------------------------------------------------------ vehicle limits
def vehicle_force_limits_n(v_mps: ArrayLike,
                           vehicle: PHEVParams = PACIFICA_HYBRID) -> tuple[FloatArray, FloatArray]:
    """Lowest and highest net wheel force the vehicle can produce at speed ``v`` [N].

    Traction: the powertrain's wheel-power bound of :func:`koopenv.vehicle.power_flow`
    (``eta_evt P_eng,max + P_motor,max``, engine on) over speed, and at low speed the
    adhesion of the driven axle, ``mu m g w_front``. Braking: friction brakes on all wheels
    up to adhesion, ``-mu m g``; regeneration is part of it (the powertrain model splits the
    braking power into regenerative and friction shares).

    :param v_mps: speed [m/s]
    :param vehicle: vehicle parameters
    :return: ``(f_min_n, f_max_n)``
    """
    v = np.asarray(v_mps, dtype=float)
    weight = vehicle.mass_kg * vehicle.gravity_mps2
    p_max = vehicle.evt_efficiency * vehicle.engine_max_power_w + vehicle.motor_max_power_w
    f_adhesion = TYRE_ROAD_FRICTION * DRIVE_AXLE_WEIGHT_SHARE * weight
    f_max = np.minimum(f_adhesion, p_max / np.maximum(v, POWER_LIMIT_MIN_SPEED_MPS))
    f_min = np.full_like(f_max, -TYRE_ROAD_FRICTION * weight)
    return f_min, f_max


# -------------------------------------------------------------------------------- driver
class SpeedProfile(Protocol):
    """Anything with an advisory speed along distance (e.g. ``EcoProfile``)."""

    def speed_at(self, s_m: ArrayLike) -> FloatArray:  # pragma: no cover - protocol
        """Advisory speed [m/s] at positions ``s_m`` [m]."""
        ...


class HumanDriver:
    """A batch of N synthetic people; ``step`` advances all of them by one 40 Hz sample.

    Every row is a drive of its own: its own clock (time since its reset), memories and noise
    stream, so :meth:`reset_rows` starts some rows while the others drive on (a vector env's
    autoreset), and row ``i`` of a batch is bit for bit the same person driven alone with the
    same Generator. Each row is advanced by :func:`koopenv.drivers.person.person_row`;
    compiled code can call it itself with :meth:`kernel_args`.

    :param params: one :class:`HumanParams` per driver
    :param advisory: the advisory along distance (``speed_at(s)``); with it each person reads
        the advisory at their preview point; without it the shown value passed to ``step`` is
        what they perceive (no preview is possible)
    :param vehicle: the vehicle they drive (force limits, force for an acceleration)
    :param dt_s: sample time [s]
    :param seed: seed of the noise Generator used when ``reset`` gets no ``rng``
    """

    batched = True
    """Steps all its rows in one call (the env's batched driver interface)."""

    def __init__(self, params: Sequence[HumanParams], *, advisory: SpeedProfile | None = None,
                 vehicle: PHEVParams = PACIFICA_HYBRID, dt_s: float = DT_S,
                 seed: int | None = 0) -> None:
        self.params = tuple(params)
        if not self.params:
            raise ValueError("HumanDriver: needs at least one HumanParams")
        if not dt_s > 0.0:
            raise ValueError(f"HumanDriver: dt_s must be > 0, got {dt_s!r}")
        self.advisory = advisory
        self.vehicle = vehicle
        self.dt_s = float(dt_s)
        self.seed = seed
        self._table = _person().param_table(self.params, vehicle, self.dt_s)
        self._episodes = _episode_table(self.params)
        self._buffer_len = int(math.ceil(MAX_DELAY_S / self.dt_s)) + 2
        self._cols = np.arange(self.n)
        self._started = False

    @property
    def n(self) -> int:
        """Number of drivers in the batch."""
        return len(self.params)

    @property
    def attention(self) -> FloatArray:
        """Current attention weight on the advisory, in [0, 1], per driver."""
        return self._w.copy()

    @property
    def light_decision(self) -> NDArray[np.int8]:
        """Current decision for the light ahead (0 none, 1 stop, 2 go), per driver."""
        return self._decision.copy()

    @property
    def time_s(self) -> FloatArray:
        """Drive time of each row [s] (its steps since its reset times ``dt_s``)."""
        return self._k * self.dt_s

    def reset(self, v0_mps: ArrayLike, f0_n: ArrayLike, *,
              rng: np.random.Generator | None = None) -> None:
        """Start a drive for every row: clear memories, set the pedal state, draw the noise.

        Each row's noise comes from its own stream, spawned from ``rng`` in row order
        (:meth:`reset_rows` with the spawned Generators).

        :param v0_mps: initial speeds [m/s], (N,) (kept for the interface; perception starts
            on the first step)
        :param f0_n: initial tractive forces [N], (N,): the pedal state
        :param rng: noise Generator; default ``np.random.default_rng(seed)``
        """
        rng = rng if rng is not None else np.random.default_rng(self.seed)
        self.reset_rows(self._cols, v0_mps, f0_n, rngs=[rng] * self.n)

    def reset_rows(self, rows: ArrayLike, v0_mps: ArrayLike, f0_n: ArrayLike, *,
                   rngs: Sequence[np.random.Generator]) -> None:
        """Start a drive for the rows ``rows`` only; the other rows drive on.

        :param rows: row indices, (M,)
        :param v0_mps: initial speeds [m/s], scalar or (M,)
        :param f0_n: initial tractive forces [N], scalar or (M,)
        :param rngs: one Generator per row; each row's noise stream is seeded by one draw
            from it, so the caller's Generator is advanced by exactly one draw per row
        """
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        m = rows.size
        v0 = np.broadcast_to(np.asarray(v0_mps, dtype=float), (m,))
        if np.any(v0 < 0.0) or not np.all(np.isfinite(v0)):
            raise ValueError("HumanDriver.reset: v0_mps must be finite and >= 0")
        if len(rngs) != m:
            raise ValueError(f"HumanDriver.reset_rows: {len(rngs)} Generators for {m} rows")
        if not self._started:
            # allocated once: kernel_args() hands these very arrays to compiled code
            n = self.n
            self._f = np.zeros(n)
            self._buffer = np.zeros((self._buffer_len, n))
            self._noise = np.zeros(n)
            self._noise_ring = np.zeros((2 * NOISE_BLOCK, n))
            self._noise_drawn = np.zeros(n, dtype=np.int64)
            self._w = np.ones(n)
            self._cleared_stop = np.full(n, np.nan)
            self._dwell = np.zeros(n)
            self._light_seen = np.full(n, -2, dtype=np.int64)
            self._decision = np.zeros(n, dtype=np.int8)
            self._k = np.zeros(n, dtype=np.int64)
            self._rngs: list[np.random.Generator | None] = [None] * n
            self._started = True
        self._f[rows] = np.broadcast_to(np.asarray(f0_n, dtype=float), (m,))
        self._buffer[:, rows] = 0.0
        noise_std = self._table[:, _person().P_NOISE_STD]
        for i, rng in zip(rows.tolist(), rngs, strict=True):
            own = np.random.default_rng(int(rng.integers(2 ** 63)))
            self._rngs[i] = own
            self._noise[i] = noise_std[i] * own.standard_normal()
        self._noise_drawn[rows] = 0
        self._w[rows] = 1.0
        self._cleared_stop[rows] = np.nan
        self._dwell[rows] = 0.0
        self._light_seen[rows] = -2
        self._decision[rows] = 0
        self._k[rows] = 0

    def prefetch_noise(self, rows: ArrayLike, samples_ahead: int) -> None:
        """Draw the noise blocks the rows ``rows`` need for their next ``samples_ahead``
        samples (from Python, before compiled code runs them without a Generator).

        A row draws its blocks of :data:`NOISE_BLOCK` standard normals from its own Generator
        in order, whenever they are drawn, so drawing ahead changes no number. ``step`` calls
        this itself for one sample.

        :param rows: row indices, (M,)
        :param samples_ahead: samples to cover, 1 to :data:`NOISE_BLOCK` (a row holds the
            current block and the next one)
        :raises ValueError: if ``samples_ahead`` is outside that range
        :raises RuntimeError: before :meth:`reset`
        """
        if not self._started:
            raise RuntimeError("HumanDriver.prefetch_noise: call reset() first")
        if not 1 <= samples_ahead <= NOISE_BLOCK:
            raise ValueError(f"HumanDriver.prefetch_noise: samples_ahead must be in [1, "
                             f"{NOISE_BLOCK}], got {samples_ahead!r}")
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        needed = (self._k[rows] + (samples_ahead - 1)) // NOISE_BLOCK + 1  # blocks, counted
        short = self._noise_drawn[rows] < needed
        if not short.any():
            return
        for i, n_blocks in zip(rows[short].tolist(), needed[short].tolist(), strict=True):
            while self._noise_drawn[i] < n_blocks:
                # block j overwrites block j - 2, which the row has passed
                first = int(self._noise_drawn[i] % 2) * NOISE_BLOCK
                self._noise_ring[first:first + NOISE_BLOCK, i] = \
                    self._rngs[i].standard_normal(NOISE_BLOCK)
                self._noise_drawn[i] += 1

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The driver's arrays for :func:`koopenv.drivers.person.person_row`, in its order.

        ``(params, f, buffer, noise, noise_ring, noise_drawn, w, cleared_stop, dwell,
        light_seen, decision, k, ep_start, ep_end)``; call ``person_row(i, v_seen, road,
        *kernel_args())``. Layout and units: :mod:`koopenv.drivers.person`. These are the
        driver's own state arrays (allocated at the first reset, never replaced), updated in
        place by the kernel; draw the noise first (:meth:`prefetch_noise`).

        :raises RuntimeError: before :meth:`reset`
        """
        if not self._started:
            raise RuntimeError("HumanDriver.kernel_args: call reset() first")
        start, end = self._episodes
        return (self._table, self._f, self._buffer, self._noise, self._noise_ring,
                self._noise_drawn, self._w, self._cleared_stop, self._dwell, self._light_seen,
                self._decision, self._k, start, end)

    # ----------------------------------------------------------------------------- step
    def step(self, v_adv_mps: ArrayLike, road: RoadAhead, *,
             active: NDArray[np.bool_] | None = None) -> FloatArray:
        """One sample: perceive, decide, press the pedals.

        :param v_adv_mps: advisory speed shown now [m/s], (N,)
        :param road: what each driver perceives of the road (see :class:`RoadAhead`)
        :param active: (N,) rows that drive this sample; the others' state stays as it is
            (their output is their last force). Default: all
        :return: tractive-force command ``F_tr`` [N], (N,)
        :raises ValueError: if ``road`` or ``active`` is not one value per row
        """
        if not self._started:
            raise RuntimeError("HumanDriver.step: call reset() first")
        n = self.n
        if active is None:
            rows = self._cols
        else:
            act = np.asarray(active, dtype=bool)
            if act.shape != (n,):
                raise ValueError(f"HumanDriver.step: active must have shape ({n},), got "
                                 f"{act.shape}")
            rows = self._cols if act.all() else np.flatnonzero(act)
        road_cols = _road_columns(road, n)
        v_seen = self._perceive(v_adv_mps, road_cols)
        self.prefetch_noise(rows, 1)
        _person().step_rows(rows, v_seen, road_cols, *self.kernel_args())
        return self._f.copy()

    def _perceive(self, v_adv_mps: ArrayLike, road_cols: tuple[np.ndarray, ...]) -> FloatArray:
        """What each row perceives of the advisory now, (N,) float64."""
        if self.advisory is None:
            seen = np.asarray(v_adv_mps, dtype=float)
        else:
            look = _person().preview_points(road_cols[1], road_cols[2], self._table)
            seen = np.asarray(self.advisory.speed_at(look), dtype=float)
        return np.ascontiguousarray(np.broadcast_to(seen, (self.n,)))


def _person() -> ModuleType:
    """The kernel module :mod:`koopenv.drivers.person` (it imports this module's constants, so
    it is imported on first use, not at the top; not kept on the driver, which must pickle)."""
    from koopenv.drivers import person

    return person


_ROAD_INT_FIELDS = ("light_index", "light_phase")
_ROAD_FIELDS = tuple(f.name for f in dataclasses.fields(RoadAhead))


def _road_columns(road: RoadAhead, n: int) -> tuple[np.ndarray, ...]:
    """The fields of ``road`` as contiguous (n,) arrays in field order (ints as int64).

    :raises ValueError: if a field does not hold one value per row
    """
    cols = []
    for name in _ROAD_FIELDS:
        x = np.ascontiguousarray(getattr(road, name),
                                 dtype=np.int64 if name in _ROAD_INT_FIELDS else np.float64)
        if x.shape != (n,):
            raise ValueError(f"HumanDriver.step: road.{name} must have shape ({n},), got "
                             f"{x.shape}")
        cols.append(x)
    return tuple(cols)


def _episode_table(params: Sequence[HumanParams]) -> tuple[FloatArray, FloatArray]:
    """Inattention episodes as padded (N, K) start and end arrays (padding never matches)."""
    k = max([len(p.inattention_start_s) for p in params] + [1])
    start = np.full((len(params), k), np.inf)
    end = np.full((len(params), k), -np.inf)
    for i, p in enumerate(params):
        for j, (t0, dur) in enumerate(zip(p.inattention_start_s, p.inattention_duration_s,
                                          strict=True)):
            start[i, j], end[i, j] = t0, t0 + dur
    return start, end


# ---------------------------------------------------------------------------- population
STYLE_SHARES = {"cautious": 0.30, "average": 0.45, "assertive": 0.25}
"""Share of each driving style in the population [-]. Assumption: three-cluster driving-style
segmentations of naturalistic and simulator data typically put a quarter to a third of drivers
in each of the calm and the aggressive clusters (e.g. Constantinescu et al., *Transport* 25(3),
2010; Sagberg et al., *Human Factors* 57(7), 2015, review)."""

STYLE_TABLE: dict[str, dict[str, tuple[float, float]]] = {
    # field: (mean, std) of a normal truncated to the bounds of _BOUNDS
    "reaction_delay_s": {"cautious": (0.85, 0.15), "average": (0.75, 0.15),
                         "assertive": (0.65, 0.12)},
    "speed_gain": {"cautious": (0.96, 0.025), "average": (1.00, 0.025),
                   "assertive": (1.04, 0.025)},
    "speed_offset_mps": {"cautious": (-0.6, 0.4), "average": (0.0, 0.4),
                         "assertive": (0.8, 0.4)},
    "tracking_gain_per_s": {"cautious": (0.5, 0.1), "average": (0.6, 0.1),
                            "assertive": (0.8, 0.12)},
    "preferred_speed_ratio": {"cautious": (0.95, 0.04), "average": (1.02, 0.04),
                              "assertive": (1.10, 0.04)},
    "max_accel_mps2": {"cautious": (1.5, 0.25), "average": (2.0, 0.25),
                       "assertive": (2.5, 0.25)},
    "max_decel_mps2": {"cautious": (2.5, 0.3), "average": (3.0, 0.3), "assertive": (3.4, 0.3)},
    "stop_decel_mps2": {"cautious": (1.5, 0.2), "average": (1.9, 0.25),
                        "assertive": (2.4, 0.25)},
    "yellow_stop_decel_mps2": {"cautious": (3.5, 0.3), "average": (3.0, 0.3),
                               "assertive": (2.5, 0.3)},
    "stop_dwell_s": {"cautious": (2.0, 0.5), "average": (1.2, 0.4), "assertive": (0.7, 0.3)},
}
"""Style-dependent normal distributions ``(mean, std)`` per field, truncated to ``_BOUNDS``.

Sources and reasoning (means of the *average* style; the other styles shift them):

* reaction delay 0.75 s: expected-event perception-brake time of alert drivers, Green,
  "How long does it take to stop?", *Transportation Human Factors* 2(3), 2000 (0.7-0.75 s);
  novices add 0.15 s (see :func:`sample_population`).
* comfortable acceleration 1-3 m/s^2 (falling with speed): Bokare & Maurya, *Transportation
  Research Procedia* 25, 2017 (passenger cars); Treiber & Kesting, *Traffic Flow Dynamics*,
  2013, Table 11.2 (comfortable 1-2 m/s^2 accel, 1.5-2 m/s^2 decel).
* braking: AASHTO *Green Book* (2018) takes 3.4 m/s^2 as the deceleration most drivers
  manage comfortably for an unexpected stop; planned stops are gentler (~2 m/s^2, Treiber &
  Kesting).
* yellow-light threshold ~3 m/s^2: the ITE yellow-change interval uses a 3.05 m/s^2
  (10 ft/s^2) deceleration (ITE, *Traffic Engineering Handbook*); cautious drivers brake
  harder to stop, assertive ones go sooner.
* speed gain and offset, own-speed ratio: assumptions; free-flow speeds on urban arterials sit
  near or a few mph above the limit, cautious drivers below. Chosen so that per-driver
  compliance RMSE spreads over a few mph as a following-the-advisory study would show.
* dwell at stop signs ~1-2 s and stop/roll behaviour: assumptions in the range of stop-sign
  observation studies, where many drivers do not come to a full stop.
"""

_BOUNDS = {
    "reaction_delay_s": (0.4, 1.5), "speed_gain": (0.9, 1.1), "speed_offset_mps": (-2.0, 2.0),
    "tracking_gain_per_s": (0.3, 1.2), "preferred_speed_ratio": (0.85, 1.2),
    "max_accel_mps2": (1.0, 3.0), "max_decel_mps2": (2.0, 4.0), "stop_decel_mps2": (1.0, 3.0),
    "yellow_stop_decel_mps2": (2.0, 4.5), "stop_dwell_s": (0.3, 3.5),
    "preview_s": (0.3, 2.5), "noise_std_mps": (0.05, 1.0), "noise_tau_s": (1.0, 8.0),
    "throttle_tau_s": (0.12, 0.8), "brake_tau_s": (0.08, 0.6),
}
"""Truncation bounds of the sampled fields (same units as the fields)."""

ROLLING_STOP_SHARE = {"cautious": 0.1, "average": 0.3, "assertive": 0.6}
"""Probability that a person of a style rolls through stop signs [-]. Assumption: stop-sign
observation studies report that a majority of drivers do not stop fully when no cross
traffic is present; in a simulator that asks them to follow an advisory, fewer roll."""

INATTENTION_SHARE = 0.25
"""Probability that a person has one inattention episode during the drive [-] (assumption;
secondary-task engagement is frequent in naturalistic driving, Klauer et al., NHTSA DOT HS
810 594, 2006)."""


COMPLIANCE_TABLE: dict[str, dict[str, tuple[float, float]]] = {
    "slow_tolerance_mps": {"cautious": (7.0, 1.5), "average": (5.0, 1.5),
                           "assertive": (3.5, 1.0)},
    "fast_tolerance_mps": {"cautious": (1.0, 0.4), "average": (2.0, 0.5),
                           "assertive": (3.0, 0.6)},
}
"""Style-dependent ``(mean, std)`` of the compliance tolerances, truncated to
``_COMPLIANCE_BOUNDS`` [m/s] (see *Compliance* in the module docstring for the sources).

The values are assumptions of this model chosen inside what the literature reports
qualitatively: advice a few mph below the wanted speed is mostly taken, advice 10-20 mph
below it mostly not; cautious people go slower on advice more readily and faster less
readily than assertive ones."""

_COMPLIANCE_BOUNDS = {"slow_tolerance_mps": (2.0, 10.0), "fast_tolerance_mps": (0.3, 5.0)}
"""Truncation bounds of the compliance tolerances [m/s]."""

LIMIT_MARGIN_MPS = {"cautious": (0.0, 0.5), "average": (0.5, 1.5), "assertive": (1.0, 2.5)}
"""Range (uniform) of the speed above the posted limit a person takes from advice, per style
[m/s] (0-5.6 mph; assumption: the usual enforcement tolerance of a few mph)."""


def _truncated_normal(rng: np.random.Generator, mean: float, std: float,
                      bounds: tuple[float, float]) -> float:
    """One draw from a normal truncated to ``bounds`` (rejection, then clip as a backstop)."""
    lo, hi = bounds
    for _ in range(100):
        x = rng.normal(mean, std)
        if lo <= x <= hi:
            return float(x)
    return float(np.clip(mean, lo, hi))


def _draw_experience(rng: np.random.Generator) -> float:
    """Years of experience: 25 % novices (0.5-3), 35 % intermediate (3-10), 40 % experienced
    (10-40), uniform within each band (assumption: a university-town simulator pool)."""
    band = rng.choice(3, p=[0.25, 0.35, 0.40])
    lo, hi = ((0.5, 3.0), (3.0, 10.0), (10.0, 40.0))[band]
    return float(rng.uniform(lo, hi))


def sample_person(rng: np.random.Generator, style: str | None = None, *,
                  compliance_rng: np.random.Generator | None = None) -> HumanParams:
    """Draw one person (see :func:`sample_population` for the distributions).

    :param rng: the Generator to draw from
    :param style: force a style; default: drawn with :data:`STYLE_SHARES`
    :param compliance_rng: Generator of the compliance fields (:data:`COMPLIANCE_TABLE`);
        default ``rng``, after the other draws
    """
    if style is None:
        style = str(rng.choice(list(STYLE_SHARES), p=list(STYLE_SHARES.values())))
    if style not in STYLES:
        raise ValueError(f"style: {style!r} is not one of {STYLES}")
    years = _draw_experience(rng)
    novice = float(np.clip((3.0 - years) / 2.5, 0.0, 1.0))      # 1 at 0.5 yr, 0 from 3 yr
    expert = float(np.clip((years - 10.0) / 20.0, 0.0, 1.0))    # 0 up to 10 yr, 1 at 30 yr
    draw = {name: _truncated_normal(rng, *table[style], _BOUNDS[name])
            for name, table in STYLE_TABLE.items()}
    draw["reaction_delay_s"] = min(draw["reaction_delay_s"] + 0.15 * novice, 1.5)
    # experience: longer preview, less noise, quicker feet
    draw["preview_s"] = _truncated_normal(rng, 0.8 + 0.5 * expert, 0.25, _BOUNDS["preview_s"])
    draw["noise_std_mps"] = _truncated_normal(rng, 0.30 * (1.0 + 0.5 * novice), 0.08,
                                              _BOUNDS["noise_std_mps"])
    draw["noise_tau_s"] = _truncated_normal(rng, 3.0, 1.0, _BOUNDS["noise_tau_s"])
    draw["throttle_tau_s"] = _truncated_normal(rng, 0.30 + 0.10 * novice, 0.07,
                                               _BOUNDS["throttle_tau_s"])
    draw["brake_tau_s"] = _truncated_normal(rng, 0.20 + 0.08 * novice, 0.05,
                                            _BOUNDS["brake_tau_s"])
    rolls = rng.random() < ROLLING_STOP_SHARE[style]
    draw["rolling_stop_mps"] = float(rng.uniform(0.9, 2.0)) if rolls else 0.0
    draw["stop_standoff_m"] = float(rng.uniform(0.5, 2.5))
    draw["emergency_decel_mps2"] = float(rng.uniform(5.5, 7.0))
    if rng.random() < INATTENTION_SHARE:
        draw["inattention_start_s"] = (float(rng.uniform(60.0, 500.0)),)
        draw["inattention_duration_s"] = (float(rng.uniform(8.0, 40.0)),)
    draw["inattention_gain_factor"] = float(rng.uniform(0.3, 0.6))
    draw["inattention_pedal_factor"] = float(rng.uniform(1.5, 2.5))
    # time on task: up to ~0.15 s more delay and +-0.3 m/s offset drift per 10 minutes
    draw["fatigue_delay_rate"] = float(rng.uniform(0.0, 2.5e-4))
    draw["fatigue_offset_rate_mps_per_s"] = float(rng.normal(0.0, 5e-4))
    draw.update(_draw_compliance(rng if compliance_rng is None else compliance_rng, style))
    # attentive, a person wants what they drive on their own
    draw["wish_speed_ratio"] = draw["preferred_speed_ratio"]
    return HumanParams(style=style, experience_years=years, **draw)


def _draw_compliance(rng: np.random.Generator, style: str) -> dict[str, float]:
    """The compliance fields of one person (:data:`COMPLIANCE_TABLE`)."""
    out = {name: _truncated_normal(rng, *table[style], _COMPLIANCE_BOUNDS[name])
           for name, table in COMPLIANCE_TABLE.items()}
    out["limit_margin_mps"] = float(rng.uniform(*LIMIT_MARGIN_MPS[style]))
    return out


def sample_population(n: int, seed: int = 0) -> tuple[HumanParams, ...]:
    """Draw ``n`` diverse people, deterministically from ``seed``.

    Each person: a style from :data:`STYLE_SHARES`; years of experience from three bands
    (novice / intermediate / experienced); the style-dependent fields from the truncated
    normals of :data:`STYLE_TABLE`; experience lengthens preview (0.8 s novice to 1.3 s at 30
    years) and shortens delay, noise and pedal lags; rolling stoppers with
    :data:`ROLLING_STOP_SHARE` (line speed 0.9-2.0 m/s, 2-4.5 mph); one inattention episode
    (8-40 s, starting 60-500 s into the drive) with probability :data:`INATTENTION_SHARE`;
    fatigue drift of the delay (0-0.15 s per 10 min) and offset (std 0.3 m/s per 10 min).

    :param n: number of people (>= 1)
    :param seed: seed of the Generator
    """
    if n < 1:
        raise ValueError(f"sample_population: n must be >= 1, got {n!r}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x48554D]))
    # compliance from a stream of its own: the other fields are those of the population
    # drawn before compliance was modelled
    compliance = np.random.default_rng(np.random.SeedSequence([seed, 0x434F4D]))
    return tuple(sample_person(rng, compliance_rng=compliance) for _ in range(n))


DRIVER_18_EPISODE_S = (515.0, 115.0)
"""Driver 18's inattention episode (start, duration) [s]: it covers 515-630 s of the drive,
where the paper's Driver 18 drifts away from the advisory."""


DRIVER_18_OWN_SPEED_RATIO = 0.55
"""Driver 18's own speed while inattentive, as a fraction of the cap [-]. Distracted drivers
slow down (compensatory speed reduction; Caird et al., *Accident Analysis & Prevention* 71,
2014 and 2018 meta-analyses of phone use while driving); how much is calibrated here to the
paper's data: with 0.55 the offline Koopman model's speed error inside the episode at a 50 s
horizon is 11.7 mph on the default study (the paper's Table I: 12.57 mph). With 0.8 it was
5.8 mph, a driver much closer to the advisory than the paper's."""


def study_population(n: int = 18, seed: int = 0) -> tuple[HumanParams, ...]:
    """The study's people: :func:`sample_population`, with the paper's two test drivers set.

    Driver 17 (index 16) follows the advisory well: an experienced, attentive, low-noise
    average driver with unit gain and no offset. Driver 18 (index 17) has an inattention
    episode covering 515-630 s of its drive (:data:`DRIVER_18_EPISODE_S`), during which it
    drifts down to its own, lower speed (:data:`DRIVER_18_OWN_SPEED_RATIO`) with a sluggish
    response; outside it an average follower; no other episode. Fewer than 17/18 people:
    unchanged.

    :param n: number of people
    :param seed: seed of the population draw
    """
    people = list(sample_population(n, seed))
    if n >= 17:
        people[16] = dataclasses.replace(
            people[16], style="average", experience_years=max(people[16].experience_years, 12.0),
            reaction_delay_s=0.6, preview_s=1.1, speed_gain=1.0, speed_offset_mps=0.0,
            tracking_gain_per_s=0.8, noise_std_mps=0.12, throttle_tau_s=0.25, brake_tau_s=0.18,
            inattention_start_s=(), inattention_duration_s=(), fatigue_delay_rate=0.0,
            fatigue_offset_rate_mps_per_s=0.0, wish_speed_ratio=1.0, slow_tolerance_mps=9.0,
            fast_tolerance_mps=3.0, limit_margin_mps=0.5)
    if n >= 18:
        start, duration = DRIVER_18_EPISODE_S
        # an average follower (so that the drive outlasts the episode, as the paper's did),
        # keeping the rest of the sampled person
        people[17] = dataclasses.replace(
            people[17], style="average", speed_gain=0.99, speed_offset_mps=-0.2,
            tracking_gain_per_s=0.6, reaction_delay_s=0.8, noise_std_mps=0.3,
            inattention_start_s=(start,), inattention_duration_s=(duration,),
            preferred_speed_ratio=DRIVER_18_OWN_SPEED_RATIO, inattention_gain_factor=0.35,
            inattention_pedal_factor=2.0)
    return tuple(people)
