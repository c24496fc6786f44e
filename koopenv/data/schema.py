"""The driving-log schema: columns, units, dtypes, sample rate, and validation of real logs.

One log is one driver's drive, sampled at a constant 40 Hz (``dt = 0.025 s``). Row ``k`` holds
the state at ``t_k`` and the force applied over ``[t_k, t_{k+1})``:

==============  =======  =======  ========================================================
column          unit     dtype    meaning
==============  =======  =======  ========================================================
``t_s``         s        float64  time since the start of the drive, strictly increasing
``s_m``         m        float64  distance travelled along the route
``v_mps``       m/s      float64  vehicle speed (>= 0)
``f_tr_n``      N        float64  net tractive force at the wheels (+ drive, - braking)
``v_ref_mps``   m/s      float64  advisory (reference) speed shown to the driver (>= 0)
``a_mps2``      m/s^2    float64  acceleration, ``(v_{k+1} - v_k) / dt``
``grade``       -        float64  road grade, rise/run
``soc``         -        float64  battery state of charge, fraction in [0, 1]
``fuel_g``      g        float64  fuel used since the start of the drive (cumulative)
``ice_on``      -        bool     engine running
``driver_id``   -        int64    driver number (>= 1), constant within a log
==============  =======  =======  ========================================================

Optional columns (:data:`OPTIONAL_COLUMNS`), checked when present: ``lead_gap_m`` [m],
the bumper-to-bumper gap to the vehicle ahead in the lane, NaN (or +inf) where there is none
(:func:`koopenv.data.study.following_mask` cuts the samples spent following out of the
fit). Further columns are allowed and kept. :func:`validate_log` checks a table against the schema
and raises :class:`LogValidationError` (a ``ValueError``) naming the file, the column and the
row; :func:`conform_log` additionally resamples a log of another *constant* rate to 40 Hz
(with a :class:`ResampleWarning`). Rules:

* every required column present (extra columns are kept);
* no NaN or infinity in any required column;
* ``t_s`` strictly increasing (a repeated or decreasing time is "non-monotonic");
* constant sample interval: each step within :data:`INTERVAL_RTOL` of the median step. A step
  of 1.5 median intervals or more is a *gap*, any other off-interval step *irregular
  sampling*; both are errors
  (the Koopman fit needs uniform samples; interpolating across a gap would invent data);
* median interval other than 0.025 s: resampled to 40 Hz on ``t_0 + k dt`` within the log's
  span: linear interpolation for continuous columns, previous value (zero-order hold) for
  ``ice_on``, the constant for ``driver_id``; only within :data:`RESAMPLE_FACTOR_MAX` of
  0.025 s either way (1 Hz to 1.6 kHz): further out the times are almost surely not seconds;
* numbers, not dates or durations, in every required column;
* plausible values (:data:`RANGES`, with their reasons at the constants):
  ``v_mps`` and ``v_ref_mps`` in [0, :data:`SPEED_MAX_MPS`], ``|grade|`` <=
  :data:`GRADE_MAX`, ``soc`` in [0, 1]; ``fuel_g`` non-decreasing within the trip (one log)
  up to :data:`FUEL_DECREASE_TOL_G`;
* ``driver_id`` a constant integer >= 1, ``ice_on`` boolean (or 0/1).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

SCHEMA_VERSION = 1
"""Version of the log schema and the study manifest; bumped on any incompatible change."""

SAMPLE_RATE_HZ = 40.0
"""Sample rate of every log [Hz] (the paper's simulator rate)."""

DT_S = 1.0 / SAMPLE_RATE_HZ
"""Sample interval [s]."""

INTERVAL_RTOL = 0.01
"""Relative tolerance on each sample interval against the log's median interval [-]."""

GAP_FACTOR = 1.5
"""A step at least this many times the median interval is reported as a gap (missing samples);
other off-interval steps as irregular sampling [-]."""

RATE_RTOL = 1e-6
"""Relative difference of the median interval from ``DT_S`` above which a log is resampled."""

# ------------------------------------------------------------------ plausibility bounds
# A value outside these is not driving but a unit mistake or a broken channel; loading it
# would fit a driver model to it silently, so it is an error naming the file and the column.
RESAMPLE_FACTOR_MAX = 40.0
"""Largest ratio [-] of a log's median sample interval to ``DT_S``, either way, that is
resampled: logs from 1 Hz to 1.6 kHz. Slower than 1 Hz cannot show a driver's response (about
1 s reaction time) and interpolating would invent it; beyond both ends are mostly times in
another unit (milliseconds read as seconds: 1000x, a 30k-row log "resampled" to 30M rows;
minutes: 1/60x)."""

SPEED_MAX_MPS = 70.0
"""Highest plausible ``v_mps`` and ``v_ref_mps`` [m/s] (252 km/h, 157 mph): above any car in
a driving study on public roads; a larger value is a unit mistake (km/h, mm/s) or a sensor
fault."""

GRADE_MAX = 0.3
"""Largest plausible ``|grade|`` [-] (rise/run, 30 %): steeper than the steepest streets
(design limits are about 0.10-0.15); a larger value is mostly percent given for a fraction
(5 for 5 %)."""

FUEL_DECREASE_TOL_G = 1e-3
"""How far cumulative ``fuel_g`` [g] may step back from one row to the next as rounding (1 mg,
far below a fuel meter's resolution). Fuel used only grows within a trip (one log): a larger
decrease is a reset, two trips merged, or fuel *remaining* given for fuel used."""

FORCE_MAX_N = 1.0e5
"""Largest plausible ``|f_tr_n|`` [N]: ten times what a 2.5 t car's tyres can transmit
(friction 1.0 x m g ~ 25 kN); a larger value is another unit (mN) or a fault."""

ACCEL_MAX_MPS2 = 50.0
"""Largest plausible ``|a_mps2|`` [m/s^2] (5 g; a car brakes at under 1.2 g): a larger value
is another unit or a differentiated glitch."""

FUEL_MAX_G = 1.0e6
"""Largest plausible cumulative ``fuel_g`` [g] (a tonne of fuel): a larger value is another
unit (mg) or a fault."""

DRIVER_ID_MAX = 2**53
"""Largest ``driver_id`` [-]: every integer up to it is exact as a float, as the check reads
it, and fits the schema's int64."""

RANGES: dict[str, tuple[float, float, str]] = {
    "v_mps": (0.0, SPEED_MAX_MPS, "a speed in m/s, >= 0"),
    "v_ref_mps": (0.0, SPEED_MAX_MPS, "a speed in m/s, >= 0"),
    "grade": (-GRADE_MAX, GRADE_MAX, "a fraction, rise/run, not percent"),
    "soc": (0.0, 1.0, "a fraction, not percent"),
    "f_tr_n": (-FORCE_MAX_N, FORCE_MAX_N, "a force in N"),
    "a_mps2": (-ACCEL_MAX_MPS2, ACCEL_MAX_MPS2, "an acceleration in m/s^2"),
    "fuel_g": (0.0, FUEL_MAX_G, "fuel used since the start, in g"),
}
"""Plausible closed range ``(low, high, hint)`` of columns, in the columns' units (the
schema's table); the hint goes into the error."""


@dataclass(frozen=True)
class Column:
    """One column of the log schema."""

    name: str
    """Column name (SI unit in the suffix)."""
    unit: str
    """Unit, for documentation."""
    dtype: str
    """numpy dtype of the column: ``float64``, ``bool`` or ``int64``."""
    description: str
    """What the column holds."""


COLUMNS: tuple[Column, ...] = (
    Column("t_s", "s", "float64", "time since the start of the drive"),
    Column("s_m", "m", "float64", "distance travelled along the route"),
    Column("v_mps", "m/s", "float64", "vehicle speed"),
    Column("f_tr_n", "N", "float64", "net tractive force at the wheels (+ drive, - braking)"),
    Column("v_ref_mps", "m/s", "float64", "advisory (reference) speed shown to the driver"),
    Column("a_mps2", "m/s^2", "float64", "acceleration (v[k+1] - v[k]) / dt"),
    Column("grade", "-", "float64", "road grade, rise/run"),
    Column("soc", "-", "float64", "battery state of charge"),
    Column("fuel_g", "g", "float64", "cumulative fuel used"),
    Column("ice_on", "-", "bool", "engine running"),
    Column("driver_id", "-", "int64", "driver number (>= 1)"),
)
"""The required columns, in their canonical order."""

COLUMN_NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
"""Names of the required columns, in order."""

OPTIONAL_COLUMNS: tuple[Column, ...] = (
    Column("lead_gap_m", "m", "float64", "bumper-to-bumper gap to the vehicle ahead in the "
           "lane; NaN (or +inf) where there is none"),
)
"""Columns a log may have, checked when present (kept after the required ones)."""

_DTYPES = {c.name: c.dtype for c in COLUMNS + OPTIONAL_COLUMNS}


class LogValidationError(ValueError):
    """A log does not follow the schema; names the file, the column and the row."""

    def __init__(self, source: str, column: str | None, row: int | None, problem: str) -> None:
        self.source, self.column, self.row, self.problem = source, column, row, problem
        where = f"column {column!r}" if column is not None else "table"
        at = f", row {row}" if row is not None else ""
        super().__init__(f"{source}: {where}{at}: {problem}")


class ResampleWarning(UserWarning):
    """A log at another constant sample rate was resampled to 40 Hz."""


def _fail(source: str, column: str | None, row: int | None, problem: str) -> None:
    raise LogValidationError(source, column, row, problem)


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _check_columns(df: pd.DataFrame, source: str) -> None:
    missing = [name for name in COLUMN_NAMES if name not in df.columns]
    if missing:
        _fail(source, missing[0], None,
              f"missing (required columns: {', '.join(COLUMN_NAMES)}; missing: "
              f"{', '.join(missing)})")
    if len(df) < 2:
        _fail(source, None, None, f"needs at least 2 rows, has {len(df)}")


def _check_values(df: pd.DataFrame, source: str) -> None:
    """NaN/inf, dtypes and plausible ranges of the required columns."""
    for name in COLUMN_NAMES:
        col = df[name]
        if pd.api.types.is_datetime64_any_dtype(col) or pd.api.types.is_timedelta64_dtype(col):
            # a Parquet date column would pass the number test below as nanoseconds since
            # 1970 and fail later with a TypeError: refuse it here, by name
            expect = "seconds since the start of the drive" if name == "t_s" else "numbers"
            _fail(source, name, None, f"holds {col.dtype} values (dates or durations); give "
                  f"{expect} as plain numbers")
        if col.isna().any():
            _fail(source, name, _first(col.isna().to_numpy()), "NaN / missing value")
        if name != "ice_on" and pd.api.types.is_bool_dtype(col):  # True would read as 1
            _fail(source, name, None, "holds booleans; give numbers")
        if _DTYPES[name] == "float64":
            values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
            bad = ~np.isfinite(values)
            if bad.any():
                _fail(source, name, _first(bad), f"not a finite number: {col.iloc[_first(bad)]!r}")
    fuel_steps = np.diff(df["fuel_g"].to_numpy(dtype=float))
    bad = fuel_steps < -FUEL_DECREASE_TOL_G
    if bad.any():
        k = _first(bad) + 1
        _fail(source, "fuel_g", k, f"cumulative fuel decreases by {-fuel_steps[k - 1]:.6g} g "
              f"from row {k - 1} to {k}; fuel used since the start never decreases within a "
              f"trip (tolerance {FUEL_DECREASE_TOL_G:g} g)")
    for name, (lo, hi, hint) in RANGES.items():
        values = df[name].to_numpy(dtype=float)
        bad = (values < lo) | (values > hi)
        if bad.any():
            k = _first(bad)
            _fail(source, name, k, f"{values[k]:.6g} outside the plausible [{lo:g}, {hi:g}] "
                  f"({hint})")
    ice = df["ice_on"].to_numpy()
    if ice.dtype != bool:
        bad = ~np.isin(ice, (0, 1))
        if bad.any():
            _fail(source, "ice_on", _first(bad), f"{ice[_first(bad)]!r} is not boolean / 0 / 1")
    ids = df["driver_id"].to_numpy()
    # text such as "abc" becomes NaN here and fails the integer test below
    as_float = pd.to_numeric(df["driver_id"], errors="coerce").to_numpy(dtype=float)
    bad = (~np.isfinite(as_float) | (as_float != np.round(as_float)) | (as_float < 1)
           | (as_float > DRIVER_ID_MAX))
    if bad.any():
        _fail(source, "driver_id", _first(bad), f"{ids[_first(bad)]!r} is not an integer >= 1 "
              f"(and <= 2**53)")
    bad = as_float != as_float[0]
    if bad.any():
        _fail(source, "driver_id", _first(bad), f"changes from {ids[0]!r} to "
              f"{ids[_first(bad)]!r}; one log holds one driver")


def _check_optional(df: pd.DataFrame, source: str) -> None:
    """The optional columns present: numbers; ``lead_gap_m`` >= 0 where there is a vehicle
    ahead (NaN or +inf where there is none)."""
    if "lead_gap_m" not in df.columns:
        return
    col = df["lead_gap_m"]
    if (pd.api.types.is_bool_dtype(col) or pd.api.types.is_datetime64_any_dtype(col)
            or pd.api.types.is_timedelta64_dtype(col)):
        _fail(source, "lead_gap_m", None, f"holds {col.dtype} values; give the gap in m "
              "(NaN where no vehicle is ahead)")
    values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
    text = col.notna().to_numpy() & np.isnan(values)
    if text.any():
        _fail(source, "lead_gap_m", _first(text), f"not a number: {col.iloc[_first(text)]!r}")
    bad = (values < 0.0) | (values == -np.inf)
    if bad.any():
        _fail(source, "lead_gap_m", _first(bad), f"{values[_first(bad)]:.6g} m: a gap is "
              ">= 0 (bumper to bumper; a negative one is a collision or a gap measured front "
              "to front)")


ACCEL_WINDOW_S = 0.1
"""Shortest span over which the acceleration a log's speeds and times imply is checked
against :data:`ACCEL_MAX_MPS2` [s]: long enough that a quantised speed sampled at a kHz
(0.1 km/h steps) stays far below the bound, short enough that minutes given as seconds
(60x the acceleration) are caught."""


def _check_implied_acceleration(df: pd.DataFrame, source: str, *,
                                window_s: float = ACCEL_WINDOW_S, note: str = "") -> None:
    """Speed changes over ``window_s`` no car makes: times in another unit (the speeds then
    change 60 or 1000 times too fast), or a jump in ``v_mps``. Run after the sample-interval
    check (sorted, uniform times).

    :param window_s: the span of the check (at least one sample)
    :param note: appended to the message (e.g. that the log was resampled)
    """
    t = df["t_s"].to_numpy(dtype=float)
    v = df["v_mps"].to_numpy(dtype=float)
    step = float(np.median(np.diff(t)))
    lag = min(max(1, int(np.ceil(window_s / step - 1e-9))), t.size - 1)
    implied = np.abs(v[lag:] - v[:-lag]) / (t[lag:] - t[:-lag])
    bad = implied > ACCEL_MAX_MPS2
    if bad.any():
        k = _first(bad)
        _fail(source, "t_s", k + lag, f"v_mps changes by {abs(v[k + lag] - v[k]):.3g} m/s in "
              f"{t[k + lag] - t[k]:.3g} s from row {k} to {k + lag} (|a| = {implied[k]:.3g} "
              f"m/s^2, above the plausible {ACCEL_MAX_MPS2:g}){note}: are the times in "
              f"seconds? (or v_mps jumps there)")


def sample_interval_s(df: pd.DataFrame, source: str = "<log>") -> float:
    """The log's constant sample interval [s], checking monotonic time and uniform sampling.

    :param df: a log with a ``t_s`` column
    :param source: name used in errors (the file)
    :raises LogValidationError: non-monotonic time, a median interval beyond
        :data:`RESAMPLE_FACTOR_MAX` of ``DT_S`` (times not in seconds), a gap or irregular
        sampling
    """
    t = df["t_s"].to_numpy(dtype=float)
    steps = np.diff(t)
    bad = steps <= 0.0
    if bad.any():
        k = _first(bad) + 1
        _fail(source, "t_s", k, f"time not strictly increasing ({t[k - 1]!r} s then {t[k]!r} s)")
    median = float(np.median(steps))
    factor = median / DT_S
    if not 1.0 / RESAMPLE_FACTOR_MAX <= factor <= RESAMPLE_FACTOR_MAX:
        ms = 1.0 / RESAMPLE_FACTOR_MAX <= factor / 1000.0 <= RESAMPLE_FACTOR_MAX
        _fail(source, "t_s", None, f"median sample interval {median:.6g} s ({1.0 / median:.6g} "
              f"Hz) is {factor:.6g} x the schema's {DT_S} s, beyond the resampled range "
              f"({1.0 / (RESAMPLE_FACTOR_MAX * DT_S):g} to "
              f"{RESAMPLE_FACTOR_MAX / DT_S:g} Hz): times must be seconds since the start"
              + ("; if they are milliseconds, divide t_s by 1000" if ms else ""))
    off = np.abs(steps - median) > INTERVAL_RTOL * median
    if off.any():
        k = _first(off) + 1
        kind = "gap" if steps[k - 1] >= GAP_FACTOR * median else "irregular sampling"
        _fail(source, "t_s", k, f"{kind}: step {steps[k - 1]:.6g} s from row {k - 1} to {k}, "
              f"the log's interval is {median:.6g} s (uniform sampling required)")
    return median


def _coerce(df: pd.DataFrame) -> pd.DataFrame:
    """Required columns to their schema dtypes and canonical order, extras after them."""
    out = df.copy()
    for name in COLUMN_NAMES:
        out[name] = out[name].astype(_DTYPES[name])
    for col in OPTIONAL_COLUMNS:
        if col.name in out.columns:
            out[col.name] = pd.to_numeric(out[col.name]).astype(col.dtype)
    extras = [c for c in out.columns if c not in COLUMN_NAMES]
    return out[list(COLUMN_NAMES) + extras].reset_index(drop=True)


def validate_log(df: pd.DataFrame, source: str = "<log>") -> pd.DataFrame:
    """Check a 40 Hz log against the schema; return it with the schema's dtypes and order.

    :param df: the log
    :param source: name used in errors (the file)
    :raises LogValidationError: missing column, NaN, bad value, non-monotonic time, gap,
        irregular sampling, or a sample rate other than 40 Hz
    """
    _check_columns(df, source)
    _check_values(df, source)
    _check_optional(df, source)
    dt = sample_interval_s(df, source)
    if abs(dt - DT_S) > RATE_RTOL * DT_S:
        _fail(source, "t_s", None, f"sample interval {dt:.6g} s is not {DT_S} s "
              f"({SAMPLE_RATE_HZ:g} Hz); use conform_log / load_logs to resample")
    _check_implied_acceleration(df, source)
    return _coerce(df)


def resample_log(df: pd.DataFrame, dt_s: float = DT_S) -> pd.DataFrame:
    """Resample a uniformly sampled, validated log onto ``t_0 + k dt_s`` within its span.

    Continuous (float) columns by linear interpolation, ``ice_on`` by zero-order hold,
    ``driver_id`` as its constant; other numeric extras linearly, non-numeric extras dropped.
    ``a_mps2`` is recomputed as ``(v_{k+1} - v_k) / dt`` on the new grid (the last row keeps
    the interpolated value).

    :param df: the log (schema dtypes)
    :param dt_s: new sample interval [s]
    """
    t = df["t_s"].to_numpy(dtype=float)
    n = int(np.floor((t[-1] - t[0]) / dt_s + 1e-9)) + 1
    t_new = t[0] + dt_s * np.arange(n)
    out = {"t_s": t_new}
    hold = np.clip(np.searchsorted(t, t_new + 1e-9 * dt_s, side="right") - 1, 0, t.size - 1)
    for name in df.columns:
        if name == "t_s":
            continue
        col = df[name]
        if name == "ice_on" or col.dtype == bool:
            out[name] = col.to_numpy()[hold]
        elif name == "driver_id":
            out[name] = np.full(n, col.iloc[0], dtype=np.int64)
        elif pd.api.types.is_numeric_dtype(col):
            out[name] = np.interp(t_new, t, col.to_numpy(dtype=float))
    if "a_mps2" in out and "v_mps" in out and n > 1:
        # keep the schema's definition of the acceleration on the new grid
        a = out["a_mps2"]
        a[:-1] = np.diff(out["v_mps"]) / dt_s
    return pd.DataFrame(out)


def conform_log(df: pd.DataFrame, source: str = "<log>") -> pd.DataFrame:
    """Validate a log of any constant sample rate and bring it to 40 Hz.

    A log at another constant rate is resampled (:func:`resample_log`) with a
    :class:`ResampleWarning` that says so; a 40 Hz log is returned unchanged (schema dtypes).

    :param df: the log
    :param source: name used in errors and the warning (the file)
    :raises LogValidationError: see :func:`validate_log`
    """
    _check_columns(df, source)
    _check_values(df, source)
    _check_optional(df, source)
    dt = sample_interval_s(df, source)
    _check_implied_acceleration(df, source)
    df = _coerce(df)
    if abs(dt - DT_S) <= RATE_RTOL * DT_S:
        return df
    dropped = [c for c in df.columns if c not in COLUMN_NAMES
               and not pd.api.types.is_numeric_dtype(df[c])]
    note = f"; non-numeric extra columns dropped: {dropped}" if dropped else ""
    warnings.warn(f"{source}: sampled at {1.0 / dt:.6g} Hz (interval {dt:.6g} s); resampled to "
                  f"{SAMPLE_RATE_HZ:g} Hz (linear; ice_on held){note}", ResampleWarning,
                  stacklevel=2)
    out = _coerce(resample_log(df))
    # the 40 Hz a_mps2 is recomputed from the resampled speeds: it must be plausible too
    _check_implied_acceleration(out, source, window_s=DT_S, note=" after resampling to 40 Hz")
    return out
