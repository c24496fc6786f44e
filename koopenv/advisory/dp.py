"""Eco-driving dynamic programme in the distance domain (the paper's eqs. 13-17).

Problem
    Over ``N = L / ds`` distance steps choose, at every step, an acceleration ``a_k`` and an
    engine mode ``ICE_k`` in {off, on} to minimise::

        J = sum_k (gamma * mdot_eqf,k / mdot_norm + (1 - gamma)) * dt_k   (+ terminal penalty)

    with states speed ``v_k`` and state of charge ``xi_k``, subject to
    ``0 <= v_k <= v_max(s_k)`` (speed limits and turn caps, ``v = 0`` at every stop sign and at
    both ends of the route), ``a_min <= a_k <= a_max``, the SoC staying on the grid
    ``[xi_lo, xi_hi]`` and ``xi_N >= soc_final_min``. The step model (constant acceleration,
    ``dt = 2 ds / (v_k + v_{k+1})``, powertrain at the mean speed) is
    :func:`koopenv.advisory.cost.step_physics`; both-zero steps are forbidden (a standstill has
    no duration in the distance domain).

Traffic lights are ignored: a (v, SoC) programme has no time state and cannot know a
signal's phase. The advisory drives through every light; the people and agents downstream
stop at red.

Speed grid: uniform in kinetic energy
    Nodes ``E_i = i * dE`` with ``E = v^2`` and ``dE = v_top^2 / (Nv - 1)`` (``v_top`` the
    highest speed cap on the route, so that cap is a node). Then ``a = (E_j - E_i) / (2 ds)``
    depends only on the index shift ``j - i``: zero acceleration is exact at every speed,
    the acceleration quantum ``dE / (2 ds)`` is the same at every speed, and only the shifts
    ``-floor(2 ds |a_min| / dE) .. floor(2 ds a_max / dE)`` are reachable. A grid uniform in
    ``v`` instead quantises acceleration as ``v dv / ds``: at 20 m/s with ``dv = 0.5`` the
    smallest non-zero acceleration is 5 m/s^2 and the optimum never reaches the limit. At each
    grid point the feasible nodes are ``0 .. floor(v_max(s_k)^2 / dE)``; a cap that is not a
    node is met by the node just below it (at most ``dE / (2 v)`` below in speed).

Transitions as shifts
    A transition is a pair (shift, ICE). Its stage cost depends on (i, shift, ICE) and on the
    step's grade, not on SoC (the battery terminal power does not depend on SoC in
    :func:`koopenv.vehicle.power_flow`); its SoC change ``dxi`` depends on SoC through the
    open-circuit voltage and is evaluated at every SoC grid node. These tables are built once
    per distinct (quantised) grade, never per step. Grades are quantised to ``grade_quantum``.

SoC update as a fractional shift
    On the uniform SoC grid the cost-to-go after a transition is ``J_{k+1}(j + d)`` with
    ``d = dxi / dxi_grid``. For ``|d| < 1`` linear interpolation is
    ``J(j) + d * (J(j) - J(j-1))`` for ``d < 0`` and ``J(j) + d * (J(j+1) - J(j))`` for
    ``d >= 0``: whole rows of ``J_{k+1}`` enter as slices, so one candidate costs a handful of
    vectorised operations over (rows, SoC). Rows with ``|d| >= 1`` (rare: slow steps with the
    engine charging) are interpolated exactly with integer offset plus weight. Below the grid
    the cost-to-go rises by ``SOC_WALL_PENALTY`` per node (a steep soft wall); above it the
    cost-to-go is held flat (a fuller battery is never worse).

Terminal constraint
    ``J_N(xi) = SOC_WALL_PENALTY * max(0, soc_final_min - xi) / dxi_grid``: zero at and above
    ``soc_final_min`` (which is a grid node), a steep linear penalty below.

Backward recursion and forward pass
    The recursion keeps one cost-to-go array of (speed nodes, SoC nodes) at a time and stores
    the arg-min as one small unsigned integer per (step, feasible speed node, SoC node) (the
    candidate code ``ICE * n_shifts + shift_index``; only the rows ``0 .. top_k`` of each step
    exist, so the policy is stored as one flat array of these bands). The policy of a long
    route would not fit in memory (1.7 GB for 200 km), so only the steps from the start of the
    route that fit in ``POLICY_BUDGET_BYTES`` keep theirs from the backward pass; beyond, the
    pass stores the cost-to-go at every ``POLICY_BLOCK_STEPS``-th step instead, and the
    forward pass re-runs the backward steps of one block at a time from its checkpoint into a
    reused buffer. The recomputed steps see the very same arrays, so the policy and the
    solution are bit-identical to a dense one; the price is one more backward step for each
    step beyond the budget. The forward pass starts at rest with ``soc0`` and
    follows the stored policy of the SoC node at or just *below* the SoC predicted by the
    DP's own tables: acting as if the battery held slightly less keeps a binding final-SoC
    constraint met (the nearest node undershot it by ~0.05 node in tests). The profile is
    then priced by :func:`koopenv.advisory.cost.evaluate_profile_cost` with its engine modes
    (the cheaper one per step would never be worse, but the DP's modes respect SoC), so the
    reported ``J``, SoC and times are those of the continuous model. ``J_dp`` (the value
    function at the start) is kept for comparison.

Resolution (defaults) and what it costs
    ``ds = 2 m``; ``dE ~ 1 m^2/s^2`` (406 speed nodes up to 45 mph, acceleration quantum
    0.25 m/s^2, shifts -10..+6 for ``a`` in [-2.5, 1.5] m/s^2: the reachable bounds are
    -2.498 and +1.499 m/s^2); SoC spacing 0.005 over ``[soc_final_min - 0.01, soc0 + 0.05]``
    (41 nodes). On the 7.4 km default route: 3,700 steps, a 42 MB policy (the bands; 62 MB
    dense), ~90 MB peak traced memory, ~150 MB peak resident and ~3 s on one core, no step
    recomputed. The default route tiled to 200 km (100,000 steps, 21 grades): a 143 MB policy
    store (the first 12,268 steps kept, one 8.5 MB block buffer, 171 checkpoints of < 70 kB),
    ~250 MB peak resident, and about 1.7 times the CPU time of one pass (~2 min on one core)
    since 88 % of the steps are recomputed; the dense policy took 1.66 GB and 1.7 GB resident.
    ``scripts/bench_dp.py`` (``--tile-km 200``) prints the figures.
    Feasibility of a transition (power limits) is checked at the representative SoC
    ``(soc0 + soc_final_min) / 2``; the stage cost does not depend on SoC.

Not modelled: the engine has no start cost and no minimum on-time, so where the ICE is
worth using at all the optimum may pulse it (on at its efficient load, off, on ...); the
value function is held in float32 (rounding ~1e-4 on ``J ~ 1e3``).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopenv.advisory.cost import (
    DP_EQUIVALENCE_FACTOR,
    V_NORM_MPS,
    evaluate_profile_cost,
    reference_mdot_norm,
    step_physics,
)
from koopenv.advisory.profile import EcoProfile
from koopenv.progress import progress_bar
from koopenv.vehicle import PACIFICA_HYBRID, PHEVParams, soc_rate_per_s

INFEASIBLE_COST = np.float32(1.0e9)
"""Cost-to-go of a state from which no admissible control sequence exists [cost units]."""
SOC_WALL_PENALTY = 1.0e5
"""Cost per SoC grid node below the grid or below ``soc_final_min`` at the end [cost units].
Large against any trip cost (~1e3) so the soft wall acts as a constraint."""
POLICY_BUDGET_BYTES = 128 * 2**20
"""Most memory the stored policy may take before the solver recomputes instead [bytes].
128 MiB holds the policy of ~24 km of the default route's mix (the 7.4 km default route needs
42 MB, so it is solved in one backward pass) and keeps a 200 km solve at ~250 MB resident."""
POLICY_BLOCK_STEPS = 512
"""Distance steps per recomputed block of the policy [steps]. One block's policy (~8 MB at 406
speed and 41 SoC nodes) is held at a time; the checkpointed cost-to-go is one (speed, SoC)
array per block, so shorter blocks cost more checkpoints and longer ones a larger buffer."""


@dataclass(frozen=True)
class DPConfig:
    """Parameters of the eco-driving programme (variants via ``dataclasses.replace``)."""

    gamma: float = 0.5
    """Fuel-versus-time weight in [0, 1] (the paper's 0.5): 1 prices fuel only, 0 time only."""
    soc0: float = 0.40
    """Initial state of charge [-] (the paper's 40 %)."""
    soc_final_min: float = 0.26
    """Lowest admissible final state of charge [-] (the paper's 26 %)."""
    ds_m: float = 2.0
    """Distance step [m] (the paper's 2 m). The route length is split into
    ``round(L / ds_m)`` equal steps, so the step used is ``L / round(L / ds_m)``."""
    a_min_mps2: float = -2.5
    """Most negative acceleration [m/s^2]: comfortable braking (~0.25 g), within the
    ~3.4 m/s^2 that AASHTO's Green Book takes as comfortable for most drivers."""
    a_max_mps2: float = 1.5
    """Largest acceleration [m/s^2]: brisk but comfortable urban acceleration (EPA's US06
    peaks at ~3.8 m/s^2, the UDDS at ~1.5 m/s^2)."""
    dv2_m2ps2: float = 1.0
    """Target spacing of the kinetic-energy speed grid ``dE`` in ``v^2`` [m^2/s^2]. The used
    spacing is ``v_top^2 / ceil(v_top^2 / dv2)``; the acceleration quantum is ``dE / (2 ds)``
    (0.25 m/s^2 at the defaults) and 45 mph needs 406 nodes."""
    dsoc: float = 0.005
    """SoC grid spacing [-] (0.5 % = 80 Wh of the 16 kWh pack)."""
    soc_grid_below: float = 0.01
    """How far the SoC grid extends below ``soc_final_min`` [-] (rounded up to whole nodes), so
    that the terminal wall is resolved."""
    soc_grid_above: float = 0.05
    """How far the SoC grid extends above ``soc0`` [-] (clipped at the vehicle's ``soc_max``);
    above the grid the cost-to-go is held flat."""
    mdot_norm_gps: float | None = None
    """Normalising fuel rate [g/s]; ``None``: the equivalent fuel rate of cruising at
    ``v_norm_mps`` on the level in electric mode (:func:`reference_mdot_norm`)."""
    v_norm_mps: float = V_NORM_MPS
    """Reference cruise speed for the default ``mdot_norm_gps`` [m/s] (35 mph)."""
    equivalence_factor: float | None = DP_EQUIVALENCE_FACTOR
    """Equivalence factor ``s`` [-] pricing battery energy in the stage cost;
    ``None`` takes the vehicle's charge-sustaining ECMS value. Default
    :data:`DP_EQUIVALENCE_FACTOR`."""
    grade_quantum: float = 5.0e-4
    """Grades are rounded to multiples of this [-] before building transition tables
    (0.05 % grade = 12 N on the Pacifica, ~3 % of its road load at 35 mph)."""

    def __post_init__(self) -> None:
        _check_range("gamma", self.gamma, 0.0, 1.0)
        _check_range("soc0", self.soc0, 0.0, 1.0)
        _check_range("soc_final_min", self.soc_final_min, 0.0, 1.0)
        if self.soc_final_min > self.soc0:
            raise ValueError(
                f"soc_final_min={self.soc_final_min!r} > soc0={self.soc0!r}: the advisory is a "
                "charge-depleting plan and cannot require ending above its start")
        for name in ("ds_m", "a_max_mps2", "dv2_m2ps2", "dsoc", "v_norm_mps", "grade_quantum"):
            _check_positive(name, getattr(self, name))
        for name in ("soc_grid_below", "soc_grid_above"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
        if not (math.isfinite(self.a_min_mps2) and self.a_min_mps2 < 0.0):
            raise ValueError(f"a_min_mps2 must be finite and < 0, got {self.a_min_mps2!r}")
        if self.mdot_norm_gps is not None:
            _check_positive("mdot_norm_gps", self.mdot_norm_gps)
        if self.equivalence_factor is not None:
            _check_positive("equivalence_factor", self.equivalence_factor)
        quantum = min(self.a_max_mps2, -self.a_min_mps2) * 2.0 * self.ds_m
        if self.dv2_m2ps2 > quantum:
            raise ValueError(
                f"dv2_m2ps2={self.dv2_m2ps2!r} is coarser than one acceleration step allows "
                f"(2 ds min(a_max, -a_min) = {quantum:g} m^2/s^2); the vehicle could not "
                "change speed")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all fields."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: dict[str, Any], base: DPConfig | None = None) -> DPConfig:
        """Build a configuration from a mapping, overriding ``base`` (default: the defaults).

        :param d: field name -> value; unknown keys raise ``ValueError`` listing valid keys
        :param base: configuration to override
        """
        unknown = sorted(set(d) - set(cls.field_names()))
        if unknown:
            raise ValueError(f"unknown DPConfig keys {unknown}; valid keys: "
                             f"{list(cls.field_names())}")
        return dataclasses.replace(base if base is not None else cls(), **d)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-friendly dict."""
        return dataclasses.asdict(self)


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_range(name: str, value: float, lo: float, hi: float) -> None:
    if not (_is_number(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {value!r}")


def _check_positive(name: str, value: float) -> None:
    if not (_is_number(value) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


# ------------------------------------------------------------------------------------ grids
@dataclass(frozen=True)
class DPGrid:
    """Discretisation of one problem: distance, kinetic-energy and SoC grids."""

    s_m: np.ndarray
    """Distance grid points [m], ``N + 1`` of them."""
    ds_m: float
    """Distance step [m]."""
    v_max_mps: np.ndarray
    """Upper speed bound at each grid point [m/s] (0 at stops and at both ends)."""
    de: float
    """Kinetic-energy node spacing ``dE`` [m^2/s^2]."""
    n_v: int
    """Number of speed nodes."""
    top: np.ndarray
    """Highest feasible speed node at each grid point (int)."""
    shifts: np.ndarray
    """Admissible node shifts, ordered 0, -1, +1, -2, ... (ties go to the gentler one)."""
    soc: np.ndarray
    """SoC grid nodes [-]."""
    i_req: int
    """Index of the SoC node equal to ``soc_final_min``."""
    grades: np.ndarray
    """Distinct quantised grades [-]."""
    grade_index: np.ndarray
    """Per step: index into ``grades``."""

    @property
    def v_nodes_mps(self) -> np.ndarray:
        """Speed of every node [m/s]."""
        return np.sqrt(np.arange(self.n_v) * self.de)

    @property
    def n_steps(self) -> int:
        """Number of distance steps."""
        return self.s_m.size - 1


def build_grid(route, config: DPConfig, vehicle: PHEVParams = PACIFICA_HYBRID) -> DPGrid:
    """Discretise ``route`` for the programme (see the module docstring).

    :param route: a :class:`koopenv.route.Route`
    :param config: programme parameters
    :param vehicle: vehicle parameters (for the SoC window)
    """
    n_steps = max(1, round(route.length_m / config.ds_m))
    s = np.linspace(0.0, route.length_m, n_steps + 1)
    ds = route.length_m / n_steps
    v_max = np.array(route.max_speed_profile(s), dtype=float)
    v_max[0] = v_max[-1] = 0.0
    v_top = float(v_max.max())
    if v_top <= 0.0:
        raise ValueError("route has no step where the speed cap is positive")
    n_v = int(math.ceil(v_top**2 / config.dv2_m2ps2 - 1e-9)) + 1
    de = v_top**2 / (n_v - 1)
    # a cap that is a node (up to rounding) must keep its node
    top = np.floor(v_max**2 / de + 1e-6).astype(np.int64)
    top = np.minimum(top, n_v - 1)
    k_lo = -int(math.floor(2.0 * ds * -config.a_min_mps2 / de + 1e-9))
    k_hi = int(math.floor(2.0 * ds * config.a_max_mps2 / de + 1e-9))
    if k_lo > -1 or k_hi < 1:
        raise ValueError(f"the speed grid (dE = {de:g} m^2/s^2) leaves no acceleration step "
                         f"within [{config.a_min_mps2}, {config.a_max_mps2}] m/s^2 at "
                         f"ds = {ds:g} m; refine dv2_m2ps2")
    shifts = sorted(range(k_lo, k_hi + 1), key=lambda k: (abs(k), k))
    soc, i_req = _soc_grid(config, vehicle)
    mid = s[:-1] + 0.5 * ds
    q = config.grade_quantum
    g = np.round(np.asarray(route.grade_at(mid), dtype=float) / q) * q
    grades, grade_index = np.unique(g, return_inverse=True)
    return DPGrid(s_m=s, ds_m=ds, v_max_mps=v_max, de=de, n_v=n_v, top=top,
                  shifts=np.array(shifts, dtype=np.int64), soc=soc, i_req=i_req,
                  grades=grades, grade_index=grade_index.reshape(-1))


def _soc_grid(config: DPConfig, vehicle: PHEVParams) -> tuple[np.ndarray, int]:
    """Uniform SoC grid with ``soc_final_min`` on a node; returns (nodes, its index)."""
    d = config.dsoc
    lo_limit = max(vehicle.soc_min, 0.0)
    if config.soc_final_min < lo_limit:
        raise ValueError(f"soc_final_min={config.soc_final_min!r} lies below the vehicle's "
                         f"usable window (soc_min={vehicle.soc_min!r})")
    if not config.soc0 < vehicle.soc_max:
        raise ValueError(f"soc0={config.soc0!r} must be below the vehicle's soc_max="
                         f"{vehicle.soc_max!r}")
    n_below = int(math.ceil(config.soc_grid_below / d - 1e-9))
    n_below = min(n_below, int(math.floor((config.soc_final_min - lo_limit) / d + 1e-9)))
    hi = min(vehicle.soc_max, config.soc0 + config.soc_grid_above)
    n_above = int(math.ceil((hi - config.soc_final_min) / d - 1e-9))
    n_above = max(n_above, 1)
    nodes = config.soc_final_min + d * np.arange(-n_below, n_above + 1)
    return nodes, n_below


# ------------------------------------------------------------------------ transition tables
@dataclass(frozen=True)
class TransitionTable:
    """Stage costs and SoC shifts of every (candidate, speed node) for one grade.

    Candidate ``c = ice * n_shifts + m`` applies shift ``grid.shifts[m]`` with the engine
    ``on`` if ``ice``.
    """

    stage: np.ndarray
    """(n_cand, n_v) float32 stage cost; ``INFEASIBLE_COST`` where not admissible."""
    d: np.ndarray
    """(n_cand, n_v, n_soc) float32 SoC change in grid nodes."""
    runs: tuple[tuple[tuple[int, int, int], ...], ...]
    """Per candidate, contiguous row runs ``(lo, hi_inclusive, kind)`` of admissible rows;
    kind 0: d < 0 everywhere, 1: d >= 0 everywhere, 2: some |d| >= 1 (exact interpolation)."""


def build_table(grade: float, grid: DPGrid, config: DPConfig, vehicle: PHEVParams,
                mdot_norm: float) -> TransitionTable:
    """Transition table for one grade.

    :param grade: road grade [-]
    :param grid: the discretisation
    :param config: programme parameters
    :param vehicle: vehicle parameters
    :param mdot_norm: normalising fuel rate [g/s]
    """
    ns = grid.shifts.size
    rows = np.arange(grid.n_v)
    nxt = rows[None, :] + grid.shifts[:, None]                  # (ns, n_v)
    valid = (nxt >= 0) & (nxt < grid.n_v)
    e0 = np.broadcast_to(rows * grid.de, nxt.shape)
    e1 = np.clip(nxt, 0, grid.n_v - 1) * grid.de
    ice = np.array([False, True])[:, None, None]
    soc_rep = float(np.clip(0.5 * (config.soc0 + config.soc_final_min),
                            grid.soc[0], grid.soc[-1]))
    phys = step_physics(np.sqrt(e0), np.sqrt(e1), grid.ds_m, grade, ice, soc_rep, vehicle,
                        config.equivalence_factor)
    ok = phys.feasible & valid[None]
    cost = (config.gamma * phys.mdot_eqf_gps / mdot_norm + (1.0 - config.gamma)) * np.where(
        ok, phys.dt_s, 0.0)
    stage = np.where(ok, cost, INFEASIBLE_COST).reshape(2 * ns, grid.n_v).astype(np.float32)
    dsoc_rate = soc_rate_per_s(phys.p_batt_w[..., None], grid.soc, vehicle)  # (2, ns, n_v, n_soc)
    dt = np.where(ok, phys.dt_s, 0.0)[..., None]
    d = (dsoc_rate * dt / config.dsoc).reshape(2 * ns, grid.n_v, grid.soc.size)
    d = d.astype(np.float32)
    return TransitionTable(stage=stage, d=d, runs=_row_runs(ok.reshape(2 * ns, -1), d))


def _row_runs(ok: np.ndarray, d: np.ndarray) -> tuple[tuple[tuple[int, int, int], ...], ...]:
    kind = np.where(np.abs(d).max(axis=2) >= 1.0, 2, np.where(d[:, :, 0] < 0.0, 0, 1))
    kind = np.where(ok, kind, -1)
    out = []
    for row in kind:
        runs = []
        edges = np.flatnonzero(np.diff(row)) + 1
        for lo, hi in zip(np.r_[0, edges], np.r_[edges, row.size], strict=True):
            if row[lo] >= 0:
                runs.append((int(lo), int(hi) - 1, int(row[lo])))
        out.append(tuple(runs))
    return tuple(out)


# --------------------------------------------------------------------------- the recursion
def _slopes(j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backward and forward differences along SoC with the wall below and flat above."""
    down = np.empty_like(j)
    down[:, 1:] = j[:, 1:] - j[:, :-1]
    down[:, 0] = -SOC_WALL_PENALTY
    up = np.empty_like(j)
    up[:, :-1] = down[:, 1:]
    up[:, -1] = 0.0
    return down, up


def _exact_shift(jn: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``J(j + d)`` row by row by linear interpolation, with the wall below and flat above."""
    n = jn.shape[1]
    x = np.arange(n)[None, :] + d
    xc = np.clip(x, 0.0, n - 1.0)
    i0 = np.minimum(np.floor(xc).astype(np.int64), n - 2)
    w = xc - i0
    r = np.arange(jn.shape[0])[:, None]
    val = (1.0 - w) * jn[r, i0] + w * jn[r, i0 + 1]
    return (val + SOC_WALL_PENALTY * np.maximum(-x, 0.0)).astype(jn.dtype)


def _backward_step(jn, tab, grid, top_k, top_next, policy_k):
    """One Bellman update ``J_k = min_c stage_c + J_{k+1}(next)``.

    :param jn: cost-to-go ``J_{k+1}``, (top_next + 1, n_soc) float32
    :param tab: transition table of step ``k``'s grade
    :param grid: the discretisation
    :param top_k: highest feasible speed node at step ``k``
    :param top_next: highest feasible speed node at step ``k + 1``
    :param policy_k: (top_k + 1, n_soc) array that receives the arg-min codes, or ``None``
        where the decisions are not kept (they are recomputed later)
    :return: ``J_k``, (top_k + 1, n_soc) float32
    """
    n_soc = jn.shape[1]
    jk = np.full((top_k + 1, n_soc), INFEASIBLE_COST, dtype=np.float32)
    down, up = _slopes(jn)
    tmp = np.empty_like(jk)
    better = np.empty(jk.shape, dtype=bool)
    ns = grid.shifts.size
    for c, runs in enumerate(tab.runs):
        sh = int(grid.shifts[c % ns])
        for lo, hi, kind in runs:
            lo = max(lo, -sh)
            hi = min(hi, top_k, top_next - sh)
            if hi < lo:
                continue
            nxt = slice(lo + sh, hi + sh + 1)
            t = tmp[: hi - lo + 1]
            if kind == 2:
                t[...] = _exact_shift(jn[nxt], tab.d[c, lo:hi + 1])
            else:
                np.multiply(tab.d[c, lo:hi + 1], (down if kind == 0 else up)[nxt], out=t)
                t += jn[nxt]
            t += tab.stage[c, lo:hi + 1, None]
            m = better[: hi - lo + 1]
            np.less(t, jk[lo:hi + 1], out=m)
            np.copyto(jk[lo:hi + 1], t, where=m)
            if policy_k is not None:
                np.copyto(policy_k[lo:hi + 1], c, where=m)
    return jk


@dataclass(frozen=True)
class DPSolution:
    """Raw result of :func:`solve_dp`: node path, engine modes and the value at the start."""

    grid: DPGrid
    """The discretisation."""
    nodes: np.ndarray
    """Speed node at every grid point (int)."""
    ice_on: np.ndarray
    """Engine mode per step."""
    j_dp: float
    """Value function at (rest, ``soc0``) by interpolation on the SoC grid."""
    mdot_norm_gps: float
    """Normalising fuel rate used [g/s]."""
    policy_bytes: int
    """Memory of the stored policy: the kept bands plus the block buffer [bytes]."""
    recomputed_steps: int = 0
    """Distance steps whose backward step was run a second time (the policy beyond
    ``POLICY_BUDGET_BYTES``)."""


def solve_dp(route, config: DPConfig = DPConfig(), vehicle: PHEVParams = PACIFICA_HYBRID, *,
             progress: bool = False, policy_budget_bytes: int = POLICY_BUDGET_BYTES,
             block_steps: int = POLICY_BLOCK_STEPS) -> DPSolution:
    """Run the backward recursion and the forward pass (no caching, no pricing).

    The solution does not depend on ``policy_budget_bytes`` or ``block_steps``: they only
    trade memory for recomputation (see the module docstring).

    :param route: a :class:`koopenv.route.Route`
    :param config: programme parameters
    :param vehicle: vehicle parameters
    :param progress: show a tqdm bar over the distance steps
    :param policy_budget_bytes: most memory for the policy kept from the backward pass
        [bytes]; the steps beyond it are recomputed block by block in the forward pass
    :param block_steps: distance steps per recomputed block
    :raises ValueError: if no admissible profile exists on the grid, or on a negative budget
        or a block of fewer than one step
    """
    if not (isinstance(policy_budget_bytes, numbers.Integral) and policy_budget_bytes >= 0):
        raise ValueError(f"policy_budget_bytes must be an integer >= 0, got "
                         f"{policy_budget_bytes!r}")
    if not (isinstance(block_steps, numbers.Integral) and block_steps >= 1):
        raise ValueError(f"block_steps must be an integer >= 1, got {block_steps!r}")
    grid = build_grid(route, config, vehicle)
    mdot_norm = config.mdot_norm_gps
    if mdot_norm is None:
        mdot_norm = reference_mdot_norm(vehicle, config.v_norm_mps, config.soc0,
                                        config.equivalence_factor)
    tables = [build_table(float(g), grid, config, vehicle, mdot_norm) for g in grid.grades]
    n_cand = 2 * grid.shifts.size
    code_dtype = np.dtype(np.uint8 if n_cand <= 255 else np.uint16)
    store = _PolicyStore(grid, tables, code_dtype, int(policy_budget_bytes), int(block_steps))
    jn = _terminal_cost(grid)
    n = grid.n_steps
    for k in progress_bar(range(n - 1, -1, -1), total=n, disable=not progress,
                          desc="eco-driving DP", unit="step", leave=False):
        if k + 1 in store.checkpoints:
            store.checkpoints[k + 1] = jn.copy()
        jn = _backward_step(jn, tables[grid.grade_index[k]], grid, int(grid.top[k]),
                            int(grid.top[k + 1]), store.kept_rows(k))
    j_start = float(np.interp(config.soc0, grid.soc, jn[0].astype(float)))
    if j_start >= 0.5 * INFEASIBLE_COST:
        raise ValueError("no admissible speed profile on this grid: check stop spacing against "
                         "the acceleration bounds and the speed caps")
    nodes, ice = _forward(store.rows, tables, grid, config)
    return DPSolution(grid=grid, nodes=nodes, ice_on=ice, j_dp=j_start, mdot_norm_gps=mdot_norm,
                      policy_bytes=store.nbytes, recomputed_steps=store.recomputed_steps)


def _terminal_cost(grid: DPGrid) -> np.ndarray:
    """``J_N`` at rest, (1, n_soc) float32: the wall below ``soc_final_min``, 0 above."""
    jn = SOC_WALL_PENALTY * np.maximum(grid.i_req - np.arange(grid.soc.size), 0)
    return jn.astype(np.float32)[None, :]


class _PolicyStore:
    """The policy as flat per-step bands, kept up to a memory budget, recomputed beyond.

    Step ``k`` owns the rows ``0 .. top_k`` (its feasible speed nodes) times all SoC nodes,
    at ``offsets[k]`` of a flat array. Steps ``0 .. k_keep - 1`` (from the start of the route,
    whose bands fit in the budget) keep the policy written by the backward pass. The steps
    from ``k_keep`` on are cut into blocks at ``bounds``; the backward pass records the
    cost-to-go at each block's upper end in ``checkpoints`` (the terminal one is rebuilt), and
    :meth:`rows` re-runs a block's backward steps into ``buffer`` when the forward pass enters
    it. Blocks are entered in increasing order, so each is recomputed once.
    """

    def __init__(self, grid: DPGrid, tables, dtype: np.dtype, budget_bytes: int,
                 block_steps: int) -> None:
        self.grid = grid
        self.tables = tables
        n = grid.n_steps
        n_soc = grid.soc.size
        sizes = (grid.top[:-1].astype(np.int64) + 1) * n_soc
        self.offsets = np.concatenate([[0], np.cumsum(sizes)])
        # the largest k whose bands [0, k) fit in the budget
        self.k_keep = int(np.searchsorted(self.offsets, budget_bytes // dtype.itemsize,
                                          side="right")) - 1
        self.k_keep = min(max(self.k_keep, 0), n)
        self.kept = np.zeros(int(self.offsets[self.k_keep]), dtype=dtype)
        self.bounds = (list(range(self.k_keep, n, block_steps)) + [n]) if self.k_keep < n else []
        # J_{b} at each block's upper end b; filled during the backward pass (not J_n: rebuilt)
        self.checkpoints: dict[int, np.ndarray | None] = {b: None for b in self.bounds[1:-1]}
        biggest = max((int(self.offsets[b1] - self.offsets[b0])
                       for b0, b1 in zip(self.bounds[:-1], self.bounds[1:], strict=True)),
                      default=0)
        self.buffer = np.zeros(biggest, dtype=dtype)
        self.block = -1            # index of the block now in ``buffer``
        self.recomputed_steps = 0

    @property
    def nbytes(self) -> int:
        """Memory of the kept bands and the block buffer [bytes]."""
        return int(self.kept.nbytes + self.buffer.nbytes)

    def _band(self, flat: np.ndarray, k: int, base: int) -> np.ndarray:
        lo = int(self.offsets[k]) - base
        hi = int(self.offsets[k + 1]) - base
        return flat[lo:hi].reshape(int(self.grid.top[k]) + 1, self.grid.soc.size)

    def kept_rows(self, k: int) -> np.ndarray | None:
        """Where the backward pass writes step ``k``'s policy; ``None`` beyond the budget."""
        return self._band(self.kept, k, 0) if k < self.k_keep else None

    def rows(self, k: int) -> np.ndarray:
        """Step ``k``'s policy, (top_k + 1, n_soc); recomputes its block when entered."""
        if k < self.k_keep:
            return self._band(self.kept, k, 0)
        b = int(np.searchsorted(self.bounds, k, side="right")) - 1
        lo, hi = self.bounds[b], self.bounds[b + 1]
        if b != self.block:
            self._recompute(lo, hi)
            self.block = b
        return self._band(self.buffer, k, int(self.offsets[lo]))

    def _recompute(self, lo: int, hi: int) -> None:
        grid = self.grid
        base = int(self.offsets[lo])
        # codes of states no candidate reaches stay 0, as in a freshly zeroed dense policy
        self.buffer[: int(self.offsets[hi]) - base] = 0
        jn = _terminal_cost(grid) if hi == grid.n_steps else self.checkpoints.pop(hi)
        for k in range(hi - 1, lo - 1, -1):
            jn = _backward_step(jn, self.tables[grid.grade_index[k]], grid, int(grid.top[k]),
                                int(grid.top[k + 1]), self._band(self.buffer, k, base))
        self.recomputed_steps += hi - lo


def _forward(policy_rows, tables, grid: DPGrid, config: DPConfig
             ) -> tuple[np.ndarray, np.ndarray]:
    """Follow the policy from rest at ``soc0``, tracking SoC with the DP's own tables.

    :param policy_rows: ``k -> (top_k + 1, n_soc)`` policy codes of step ``k``, asked for in
        increasing ``k``
    :param tables: transition tables, one per distinct grade
    :param grid: the discretisation
    :param config: programme parameters
    """
    n = grid.n_steps
    ns = grid.shifts.size
    nodes = np.zeros(n + 1, dtype=np.int64)
    ice = np.zeros(n, dtype=bool)
    x = (config.soc0 - grid.soc[0]) / config.dsoc          # SoC in grid-node units
    i = 0
    n_soc = grid.soc.size
    for k in range(n):
        j = min(max(int(math.floor(x + 1e-6)), 0), n_soc - 1)
        c = int(policy_rows(k)[i, j])
        tab = tables[grid.grade_index[k]]
        if tab.stage[c, i] >= 0.5 * INFEASIBLE_COST:
            raise RuntimeError(f"DP policy leads to an inadmissible step at s = {grid.s_m[k]} m")
        x += float(np.interp(x, np.arange(n_soc), tab.d[c, i]))
        i += int(grid.shifts[c % ns])
        nodes[k + 1] = i
        ice[k] = c >= ns
    return nodes, ice


def solve_eco_driving_uncached(route, config: DPConfig = DPConfig(),
                               vehicle: PHEVParams = PACIFICA_HYBRID, *,
                               progress: bool = False) -> EcoProfile:
    """Solve the programme and price its profile with the continuous model (no cache).

    :param route: a :class:`koopenv.route.Route`
    :param config: programme parameters
    :param vehicle: vehicle parameters
    :param progress: show a tqdm bar over the distance steps
    """
    t0 = time.perf_counter()
    sol = solve_dp(route, config, vehicle, progress=progress)
    grid = sol.grid
    v = np.minimum(np.sqrt(sol.nodes * grid.de), grid.v_max_mps)
    priced = evaluate_profile_cost(route, grid.s_m, v, vehicle=vehicle, gamma=config.gamma,
                                   soc0=config.soc0, mdot_norm_gps=sol.mdot_norm_gps,
                                   ice_on=sol.ice_on,
                                   equivalence_factor=config.equivalence_factor)
    meta = {
        "route_name": route.name,
        "route_fingerprint": route.fingerprint(),
        "config": config.to_dict(),
        "vehicle": vehicle.to_dict(),
        "mdot_norm_gps": sol.mdot_norm_gps,
        "J_dp": sol.j_dp,
        "grid": {"n_steps": grid.n_steps, "ds_m": grid.ds_m, "n_v": grid.n_v,
                 "dE_m2ps2": grid.de, "n_soc": int(grid.soc.size),
                 "soc_lo": float(grid.soc[0]), "soc_hi": float(grid.soc[-1]),
                 "shifts": [int(x) for x in grid.shifts], "n_grades": int(grid.grades.size),
                 "a_quantum_mps2": grid.de / (2.0 * grid.ds_m),
                 "policy_bytes": sol.policy_bytes,
                 "recomputed_steps": sol.recomputed_steps},
        "solve_time_s": time.perf_counter() - t0,
    }
    return EcoProfile(s=grid.s_m, v=v, soc=priced.soc, t=priced.t_s, a=priced.a_mps2,
                      ice_on=priced.ice_on, p_engine_w=priced.p_engine_w,
                      p_motor_w=priced.p_motor_w, p_batt_w=priced.p_batt_w,
                      fuel_rate_gps=priced.fuel_rate_gps, mdot_eqf_gps=priced.mdot_eqf_gps,
                      v_max=grid.v_max_mps, J=priced.J, meta=meta)


def solve_eco_driving(
    route,
    *,
    vehicle: PHEVParams = PACIFICA_HYBRID,
    gamma: float | None = None,
    soc0: float | None = None,
    soc_final_min: float | None = None,
    ds: float | None = None,
    config: DPConfig | None = None,
    progress: bool = False,
    cache: bool = True,
    disk_cache: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
    **options: Any,
) -> EcoProfile:
    """Eco-driving advisory profile for ``route`` (the paper's DP), cached.

    Parameters left ``None`` come from ``config`` (default :class:`DPConfig`: ``gamma = 0.5``,
    ``soc0 = 0.40``, ``soc_final_min = 0.26``, ``ds = 2 m``); ``options`` set any other
    :class:`DPConfig` field by name (e.g. ``a_max_mps2=1.2``, ``dv2_m2ps2=0.5``).

    :param route: a :class:`koopenv.route.Route`
    :param vehicle: vehicle parameters
    :param gamma: fuel-versus-time weight in [0, 1]
    :param soc0: initial state of charge [-]
    :param soc_final_min: lowest admissible final state of charge [-]
    :param ds: distance step [m]
    :param config: base configuration
    :param progress: show a tqdm bar over the distance steps while solving
    :param cache: look up / store the solution (memory and, with ``disk_cache``, disk)
    :param disk_cache: also use the on-disk cache (``$KOOPENV_CACHE_DIR/dp`` or
        ``~/.cache/koopenv/dp``, or ``cache_dir``)
    :param cache_dir: folder of the on-disk cache
    :raises ValueError: on invalid parameters (unknown option names are listed) or an
        infeasible problem
    """
    named = {"gamma": gamma, "soc0": soc0, "soc_final_min": soc_final_min, "ds_m": ds}
    overrides = {k: v for k, v in named.items() if v is not None}
    overrides.update(options)
    cfg = DPConfig.from_dict(overrides, base=config)
    if not cache:
        return solve_eco_driving_uncached(route, cfg, vehicle, progress=progress)
    from koopenv.advisory.cache import cache_key, cached_solve

    return cached_solve(
        cache_key(route, vehicle, cfg),
        lambda: solve_eco_driving_uncached(route, cfg, vehicle, progress=progress),
        use_disk=disk_cache, cache_dir=cache_dir)
