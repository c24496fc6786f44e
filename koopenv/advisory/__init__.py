"""koopenv.advisory: the eco-driving dynamic programme that produces the advisory profile.

``solve_eco_driving(route, ...)`` solves the paper's distance-domain DP (states speed and SoC,
controls acceleration and engine on/off, stage cost ``(gamma mdot_eqf / mdot_norm + 1 - gamma)
dt``) and returns an :class:`EcoProfile`; solutions are cached in memory and on disk.
:func:`evaluate_profile_cost` prices any speed profile with the same cost and vehicle model.
"""

from koopenv.advisory.cache import cache_info, clear_memory_cache, default_cache_dir
from koopenv.advisory.cost import (
    DP_EQUIVALENCE_FACTOR,
    V_NORM_MPS,
    ProfileCost,
    StepPhysics,
    evaluate_profile_cost,
    reference_mdot_norm,
    stage_cost,
    step_physics,
)
from koopenv.advisory.dp import (
    DPConfig,
    DPGrid,
    build_grid,
    solve_dp,
    solve_eco_driving,
    solve_eco_driving_uncached,
)
from koopenv.advisory.profile import (
    FORMAT_VERSION,
    EcoProfile,
    format_summary,
    kinematic_profile,
    profile_summary,
)

__all__ = [
    "FORMAT_VERSION",
    "DP_EQUIVALENCE_FACTOR",
    "V_NORM_MPS",
    "DPConfig",
    "DPGrid",
    "EcoProfile",
    "ProfileCost",
    "StepPhysics",
    "build_grid",
    "cache_info",
    "clear_memory_cache",
    "default_cache_dir",
    "evaluate_profile_cost",
    "format_summary",
    "kinematic_profile",
    "profile_summary",
    "reference_mdot_norm",
    "solve_dp",
    "solve_eco_driving",
    "solve_eco_driving_uncached",
    "stage_cost",
    "step_physics",
]
