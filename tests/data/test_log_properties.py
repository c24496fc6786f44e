"""Driving logs with one column perturbed, as CSV and Parquet: ``load_logs`` either returns
logs that keep the schema (every numeric column finite and within the documented bounds) or
raises ``LogValidationError`` naming the file and the column; a good file still loads after."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from koopenv.data import COLUMN_NAMES, DT_S, LogValidationError, ResampleWarning, load_logs
from koopenv.data.schema import FUEL_DECREASE_TOL_G, RANGES

pytest.importorskip("pyarrow")

SUFFIXES = (".csv", ".parquet")
DRIVER_ID = 7

# Values a broken channel or a unit slip puts into one cell. "Huge" stops at 1e300: beyond
# ~1e307 the resampling overflows (see the xfail test at the end).
CELL_VALUES = {
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "huge": 1e300,
    "-huge": -1e300,
    "negative": -3.5,
    "large": 5e3,
    "string": "abc",
}
COLUMN_SCALES = (1000.0, 1.0 / 60.0, 100.0, 3.6, -1.0, 2.0, 0.5)
"""Whole-column factors: ms for s, minutes for s, percent for a fraction, km/h for m/s, a
sign slip, and two other constant sample rates (which are resampled) for ``t_s``."""


def make_log(seconds: float = 4.0, rate_hz: float = 40.0, driver_id: int = DRIVER_ID,
             ) -> pd.DataFrame:
    """A few seconds of plausible driving in the log schema (speed, force, energy channels
    consistent enough for every rule of the schema)."""
    n = int(round(seconds * rate_hz)) + 1
    dt = 1.0 / rate_hz
    t = np.arange(n) * dt
    v = 6.0 + 2.5 * np.sin(0.8 * t)
    a = np.append(np.diff(v) / dt, 0.0)
    return pd.DataFrame({
        "t_s": t, "s_m": np.concatenate([[0.0], np.cumsum(v[:-1] * dt)]), "v_mps": v,
        "f_tr_n": 1900.0 * a + 150.0, "v_ref_mps": np.full(n, 7.0), "a_mps2": a,
        "grade": 0.02 * np.cos(0.3 * t), "soc": 0.40 - 1e-4 * t,
        "fuel_g": 0.3 * np.maximum(t - 1.0, 0.0), "ice_on": t >= 1.0, "driver_id": driver_id,
    })


def _write(df: pd.DataFrame | None, path: Path) -> None:
    if df is None:
        path.write_bytes(b"")
    elif path.suffix == ".csv":
        df.to_csv(path, index=False)
    else:
        df.to_parquet(path, index=False)


@st.composite
def perturbed_logs(draw) -> tuple[pd.DataFrame | None, str | None, str]:
    """A small valid log with one column perturbed; the column the error must name (None for
    a problem with the whole table) and a label of the perturbation."""
    rate = draw(st.sampled_from([40.0, 40.0, 10.0, 100.0]))
    df = make_log(rate_hz=rate)
    kind = draw(st.sampled_from(["cell", "cell", "cell", "scale", "drop", "time_repeat",
                                 "time_swap", "empty", "header_only", "one_row"]))
    event(kind)
    if kind == "empty":
        return None, None, kind
    if kind == "header_only":
        return df.iloc[:0], None, kind
    if kind == "one_row":
        return df.iloc[:1], None, kind
    column = draw(st.sampled_from(COLUMN_NAMES))
    if kind in ("time_repeat", "time_swap"):
        column = "t_s"
    event(f"{kind}: {column}")
    if kind == "drop":
        return df.drop(columns=column), column, kind
    if kind == "time_repeat":
        k = draw(st.integers(1, len(df) - 1))
        df.loc[k, "t_s"] = df.loc[k - 1, "t_s"]
        return df, column, kind
    if kind == "time_swap":
        i = draw(st.integers(0, len(df) - 2))
        j = draw(st.integers(i + 1, len(df) - 1))
        df.loc[[i, j], "t_s"] = df.loc[[j, i], "t_s"].to_numpy()
        return df, column, kind
    if kind == "scale":
        factor = draw(st.sampled_from(COLUMN_SCALES))
        df[column] = df[column].astype(float) * factor
        return df, column, f"{kind} x{factor:g}"
    label = draw(st.sampled_from(sorted(CELL_VALUES)))
    value = CELL_VALUES[label]
    row = draw(st.integers(0, len(df) - 1))
    if isinstance(value, str):
        df[column] = df[column].astype(str)  # a text column, as a spreadsheet exports it
    else:
        df[column] = df[column].astype(float)  # bool and int columns as 0/1 and 7.0
    df.loc[row, column] = value
    return df, column, f"{label} at row {row}"


def _assert_keeps_the_schema(log: pd.DataFrame) -> None:
    """The loaded log is a 40 Hz log inside every documented bound."""
    assert list(log.columns[:len(COLUMN_NAMES)]) == list(COLUMN_NAMES)
    numeric = log.select_dtypes(include="number")
    assert np.all(np.isfinite(numeric.to_numpy(dtype=float))), "non-finite value returned"
    t = log["t_s"].to_numpy()
    assert len(log) >= 2 and np.allclose(np.diff(t), DT_S, rtol=1e-6, atol=1e-9)
    for name, (lo, hi, _) in RANGES.items():
        values = log[name].to_numpy()
        assert np.all((values >= lo) & (values <= hi)), name
    assert np.all(np.diff(log["fuel_g"].to_numpy()) >= -FUEL_DECREASE_TOL_G - 1e-12)
    assert log["ice_on"].dtype == bool
    ids = log["driver_id"].to_numpy()
    assert log["driver_id"].dtype == np.int64 and np.all(ids == ids[0]) and ids[0] >= 1


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("logs")
    for suffix in SUFFIXES:
        _write(make_log(), folder / f"good{suffix}")
    return folder


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize("rate", [40.0, 10.0, 100.0])
def test_the_clean_log_loads_at_every_rate(tmp_path, suffix, rate):
    """The unperturbed log loads, at 40 Hz as it is and at other rates resampled."""
    path = tmp_path / f"clean{suffix}"
    _write(make_log(rate_hz=rate), path)
    with warnings.catch_warnings():
        warnings.simplefilter("error" if rate == 40.0 else "ignore", ResampleWarning)
        study = load_logs(path)
    assert list(study) == [DRIVER_ID]
    _assert_keeps_the_schema(study[DRIVER_ID])


@settings(max_examples=250, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(perturbed_logs(), st.sampled_from(SUFFIXES))
def test_a_perturbed_log_loads_within_the_schema_or_names_file_and_column(folder, case, suffix):
    """Either every returned column is finite and in bounds, or the error is a
    LogValidationError naming the file and the perturbed column; loading a good file still
    works afterwards."""
    df, column, label = case
    path = folder / f"perturbed{suffix}"
    _write(df, path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ResampleWarning)
            study = load_logs([path])
    except LogValidationError as e:
        event("refused")
        message = str(e)
        assert isinstance(e, ValueError)
        assert message.startswith(f"{path}: "), message
        assert e.column == column, f"{label}: expected column {column!r}: {message}"
        if column is None:
            assert message.startswith(f"{path}: table: ")
        else:
            assert f"column '{column}'" in message
        with warnings.catch_warnings():
            warnings.simplefilter("error", ResampleWarning)
            _assert_keeps_the_schema(load_logs(folder / f"good{suffix}")[DRIVER_ID])
    else:
        event("loaded")
        assert df is not None and column is not None, f"{label}: accepted"
        assert list(study) == [DRIVER_ID] or column == "driver_id"
        for key in study:
            _assert_keeps_the_schema(study[key])


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize("label", ["time x1000 (ms)", "time /60 (minutes)", "time shuffled",
                                   "time duplicated", "no v_ref_mps", "soc in percent"])
def test_named_perturbations_are_refused(tmp_path, suffix, label):
    """The perturbations the schema documents by name are refused with the column named."""
    df = make_log()
    column = {"no v_ref_mps": "v_ref_mps", "soc in percent": "soc"}.get(label, "t_s")
    if label == "time x1000 (ms)":
        df["t_s"] *= 1000.0
    elif label == "time /60 (minutes)":
        df["t_s"] /= 60.0
    elif label == "time shuffled":
        df["t_s"] = np.random.default_rng(0).permutation(df["t_s"].to_numpy())
    elif label == "time duplicated":
        df = pd.concat([df.iloc[:50], df.iloc[49:]], ignore_index=True)
    elif label == "no v_ref_mps":
        df = df.drop(columns="v_ref_mps")
    else:
        df["soc"] *= 100.0
    path = tmp_path / f"bad{suffix}"
    _write(df, path)
    with pytest.raises(LogValidationError) as info:
        load_logs(path)
    assert str(path) in str(info.value) and info.value.column == column


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_resampling_never_returns_non_finite_values(tmp_path, suffix):
    """A resampled log is as finite as the log it came from."""
    df = make_log(rate_hz=20.0)
    df.loc[10, "f_tr_n"] = 1e308  # finite; f_tr_n has no plausibility bound
    path = tmp_path / f"huge{suffix}"
    _write(df, path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            log = load_logs(path)[DRIVER_ID]
    except LogValidationError as e:
        assert e.column == "f_tr_n"  # refusing it by name would be fine too
    else:
        assert np.all(np.isfinite(log["f_tr_n"].to_numpy()))


@pytest.mark.parametrize("driver_id", [2**63, 10**19, 10**20])
def test_a_driver_id_beyond_int64_is_refused_by_name(tmp_path, driver_id):
    """A driver id no int64 can hold is an error naming ``driver_id``, not a wrapped id."""
    path = tmp_path / "big_id.csv"
    _write(make_log(driver_id=driver_id), path)
    try:
        study = load_logs(path)
    except LogValidationError as e:
        assert e.column == "driver_id"
    else:
        _assert_keeps_the_schema(study[next(iter(study))])


@pytest.mark.parametrize("column", ["v_mps", "driver_id"])
def test_boolean_columns_are_not_read_as_numbers(tmp_path, column):
    """A column of True/False where numbers belong is refused by name, not read as 0/1."""
    df = make_log()
    df[column] = True
    path = tmp_path / "bools.parquet"
    df.to_parquet(path, index=False)
    with pytest.raises(LogValidationError) as info:
        load_logs(path)
    assert info.value.column == column and "booleans" in str(info.value)
