"""koopenv.data: the synthetic human-subject study, the log schema, reading and writing logs.

- :mod:`~koopenv.data.schema`: the 40 Hz log columns (SI units in the names), validation and
  resampling of real logs (``docs/log_schema.md`` documents it for labs with their own data).
- :mod:`~koopenv.data.study`: :func:`generate_study` (18 synthetic people follow the DP
  advisory on the default route), :class:`Study`, per-driver metrics, energy accounting.
- :mod:`~koopenv.data.io`: :func:`save_study` / :func:`load_study` (Parquet + manifest,
  atomic) and :func:`load_logs` (CSV or Parquet in the schema).
"""

from koopenv.data.io import load_logs, load_study, read_log, save_study
from koopenv.data.schema import (
    COLUMN_NAMES,
    COLUMNS,
    DT_S,
    OPTIONAL_COLUMNS,
    SAMPLE_RATE_HZ,
    SCHEMA_VERSION,
    Column,
    LogValidationError,
    ResampleWarning,
    conform_log,
    resample_log,
    validate_log,
)
from koopenv.data.study import (
    SOC0,
    KinematicProfile,
    Study,
    compliance_rmse_mps,
    compute_energy,
    count_stops,
    following_mask,
    generate_study,
    kinematic_profile,
    signal_stop_mask,
    simulate_drivers,
    stop_sign_mask,
    summarize_log,
    trip_time_s,
)

__all__ = [
    "COLUMNS",
    "COLUMN_NAMES",
    "DT_S",
    "OPTIONAL_COLUMNS",
    "SAMPLE_RATE_HZ",
    "SCHEMA_VERSION",
    "SOC0",
    "Column",
    "KinematicProfile",
    "LogValidationError",
    "ResampleWarning",
    "Study",
    "compliance_rmse_mps",
    "compute_energy",
    "conform_log",
    "count_stops",
    "following_mask",
    "generate_study",
    "kinematic_profile",
    "load_logs",
    "load_study",
    "read_log",
    "resample_log",
    "save_study",
    "signal_stop_mask",
    "stop_sign_mask",
    "simulate_drivers",
    "summarize_log",
    "trip_time_s",
    "validate_log",
]
