"""Study folders (round trip, atomic save) and real-log loading (resampling, clear errors)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from koopenv.data import (
    COLUMN_NAMES,
    DT_S,
    LogValidationError,
    ResampleWarning,
    load_logs,
    load_study,
    save_study,
    validate_log,
)
from koopenv.data import io as study_io


@pytest.fixture(scope="module")
def saved(study, tmp_path_factory):
    folder = tmp_path_factory.mktemp("saved") / "study"
    study.save(folder)
    return folder


def test_round_trip_is_identical(study, saved):
    back = load_study(saved)
    assert list(back) == list(study)
    for i in study:
        pd.testing.assert_frame_equal(back[i], study[i], check_exact=True)
        for col in COLUMN_NAMES:
            np.testing.assert_array_equal(back[i][col].to_numpy(), study[i][col].to_numpy())
    assert back.meta == study.meta
    assert back.params == study.params
    assert back.route == study.route
    assert back.equals(study)


def test_manifest_lists_files_and_versions(saved):
    doc = json.loads((saved / "manifest.json").read_text())
    assert doc["schema_version"] == 1 and doc["sample_rate_hz"] == 40.0
    assert sorted(doc["drivers"], key=int) == [str(i) for i in range(1, 19)]
    entry = doc["drivers"]["18"]
    assert (saved / entry["file"]).is_file() and len(entry["sha256"]) == 64
    assert entry["params"]["inattention_start_s"] == [515.0]


def _small(study, n=3):
    from koopenv.data import Study

    return Study({i: study[i].iloc[:400].reset_index(drop=True) for i in range(1, n + 1)},
                 study.meta, {i: study.params[i] for i in range(1, n + 1)}, study.route)


def test_interrupted_save_leaves_no_study(study, tmp_path, monkeypatch):
    target = tmp_path / "new"
    real = study_io._write_log
    calls = []

    def failing(df, path):
        calls.append(path)
        if len(calls) > 1:
            raise OSError("disk full (simulated)")
        real(df, path)

    monkeypatch.setattr(study_io, "_write_log", failing)
    with pytest.raises(OSError, match="simulated"):
        save_study(_small(study), target)
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []  # the temporary folder is gone too
    with pytest.raises(FileNotFoundError):
        load_study(target)


def test_interrupted_replace_keeps_the_old_study(study, tmp_path, monkeypatch):
    target = tmp_path / "study"
    old = _small(study, 2)
    old.save(target)
    monkeypatch.setattr(study_io, "_write_log",
                        lambda df, path: (_ for _ in ()).throw(OSError("simulated")))
    with pytest.raises(OSError):
        save_study(_small(study, 3), target)
    assert load_study(target).equals(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


def test_concurrent_savers_leave_one_whole_study_and_no_debris(study, tmp_path, concurrently):
    import functools
    import threading

    target = tmp_path / "study"
    studies = [_small(study, 2), _small(study, 3)]
    start = threading.Barrier(2)

    def save_many(s):
        start.wait(timeout=30)
        for _ in range(15):
            try:
                save_study(s, target)
            except FileExistsError as e:  # the documented loss of a race
                assert "another process" in str(e)

    concurrently([functools.partial(save_many, s) for s in studies])
    back = load_study(target)  # whole: every file's checksum matches its manifest
    assert any(back.equals(s) for s in studies)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


def test_replace_existing_study_and_refuse_foreign_folder(study, tmp_path):
    target = tmp_path / "study"
    _small(study, 2).save(target)
    _small(study, 3).save(target)
    assert len(load_study(target)) == 3
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"x")
    with pytest.raises(FileExistsError, match="not a study"):
        _small(study, 2).save(foreign)


def test_altered_file_and_version_are_refused(study, tmp_path):
    target = tmp_path / "study"
    _small(study, 2).save(target)
    log = target / "driver_02.parquet"
    log.write_bytes(log.read_bytes()[:-100])
    with pytest.raises(ValueError, match="checksum"):
        load_study(target)
    _small(study, 2).save(target)
    doc = json.loads((target / "manifest.json").read_text())
    doc["schema_version"] = 99
    (target / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="schema_version 99"):
        load_study(target)


# ------------------------------------------------------------------------------ real logs
@pytest.fixture
def log(study):
    return study[5].iloc[:2000].reset_index(drop=True)


def test_load_logs_csv_and_parquet(log, study, tmp_path):
    other = study[6].iloc[:1000].reset_index(drop=True)
    log.to_csv(tmp_path / "d5.csv", index=False)
    other.to_parquet(tmp_path / "d6.parquet", index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 40 Hz: no resampling warning
        back = load_logs([tmp_path / "d5.csv", tmp_path / "d6.parquet"])
    assert list(back) == [5, 6]
    pd.testing.assert_frame_equal(back[6], other, check_exact=True)
    pd.testing.assert_frame_equal(back[5], log, check_exact=False, rtol=1e-12, atol=1e-12)


def test_other_constant_rate_is_resampled_with_a_warning(log, tmp_path):
    slow = log.iloc[::4].reset_index(drop=True)  # 10 Hz
    slow.to_csv(tmp_path / "d5_10hz.csv", index=False)
    with pytest.warns(ResampleWarning, match=r"d5_10hz.csv.*10 Hz.*resampled to 40 Hz"):
        back = load_logs(tmp_path / "d5_10hz.csv")[5]
    np.testing.assert_allclose(np.diff(back["t_s"]), DT_S, rtol=0, atol=1e-12)
    assert back["t_s"].iloc[-1] == pytest.approx(slow["t_s"].iloc[-1])
    # linear interpolation hits the original samples exactly
    np.testing.assert_allclose(back["v_mps"].to_numpy()[::4], slow["v_mps"], atol=1e-9)
    assert back["ice_on"].dtype == bool and back["driver_id"].eq(5).all()
    validate_log(back)


def _bad(log, case):
    df = log.copy()
    if case == "nan":
        df.loc[123, "f_tr_n"] = np.nan
        return df, "f_tr_n", 123, "NaN"
    if case == "missing":
        return df.drop(columns="v_ref_mps"), "v_ref_mps", None, "missing"
    if case == "non-monotonic":
        df.loc[300, "t_s"] = df.loc[299, "t_s"]
        return df, "t_s", 300, "not strictly increasing"
    if case == "gap":
        return df.drop(index=range(500, 540)).reset_index(drop=True), "t_s", 500, "gap"
    if case == "irregular":
        df.loc[700, "t_s"] += 0.4 * DT_S
        return df, "t_s", 700, "irregular"
    if case == "negative speed":
        df.loc[50, "v_mps"] = -1.0
        return df, "v_mps", 50, r"-1 outside the plausible \[0, 70\]"
    if case == "soc percent":
        df["soc"] = df["soc"] * 100
        return df, "soc", 0, "outside"
    if case == "speed 2000 m/s":
        df.loc[60, "v_mps"] = 2000.0
        return df, "v_mps", 60, r"2000 outside the plausible \[0, 70\] \(a speed in m/s"
    if case == "advisory in km/h":
        df["v_ref_mps"] = df["v_ref_mps"] * 3.6 + 75.0
        return df, "v_ref_mps", 0, "outside the plausible"
    if case == "grade 5":
        df.loc[77, "grade"] = 5.0
        return df, "grade", 77, r"5 outside the plausible \[-0.3, 0.3\].*not percent"
    if case == "fuel decreasing":
        df.loc[900:, "fuel_g"] -= 1.0
        return df, "fuel_g", 900, "cumulative fuel decreases by 1 g from row 899 to 900"
    if case == "driver_id text":
        df["driver_id"] = "abc"
        return df, "driver_id", 0, "'abc' is not an integer >= 1"
    if case == "negative gap":
        df["lead_gap_m"] = np.nan
        df.loc[300:, "lead_gap_m"] = 25.0
        df.loc[420, "lead_gap_m"] = -3.0
        return df, "lead_gap_m", 420, "-3 m: a gap is >= 0"
    if case == "gap text":
        df["lead_gap_m"] = "near"
        return df, "lead_gap_m", 0, "not a number: 'near'"
    if case == "milliseconds":
        df["t_s"] = df["t_s"] * 1000.0
        return df, "t_s", None, (r"median sample interval 25 s .*times must be seconds.*"
                                 "milliseconds")
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["nan", "missing", "non-monotonic", "gap", "irregular",
                                  "negative speed", "soc percent", "speed 2000 m/s",
                                  "advisory in km/h", "grade 5", "fuel decreasing",
                                  "driver_id text", "milliseconds", "negative gap",
                                  "gap text"])
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_bad_logs_name_file_column_and_row(log, tmp_path, case, suffix):
    df, column, row, words = _bad(log, case)
    path = tmp_path / f"bad{suffix}"
    if suffix == ".csv":
        df.to_csv(path, index=False)
    else:
        df.to_parquet(path, index=False)
    with pytest.raises(LogValidationError, match=words) as info:
        load_logs([path])
    err = info.value
    assert isinstance(err, ValueError)
    assert str(path) in str(err) and f"'{column}'" in str(err)
    assert err.column == column and err.row == row
    if row is not None:
        assert f"row {row}" in str(err)


def test_several_trips_of_one_driver_and_unknown_type(log, tmp_path):
    log.to_csv(tmp_path / "a.csv", index=False)
    log.to_csv(tmp_path / "b.csv", index=False)
    study = load_logs([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert list(study) == [1, 2] and study.trip_keys(5) == [1, 2] and study.driver_ids == [5]
    assert list(study.trips.advisor) == ["a.csv", "b.csv"]
    assert study[2].equals(load_logs(tmp_path / "b.csv")[5])
    (tmp_path / "c.xlsx").write_bytes(b"")
    with pytest.raises(ValueError, match="unknown log file type"):
        load_logs(tmp_path / "c.xlsx")


def test_parquet_dates_are_refused_by_name(log, tmp_path):
    df = log.copy()
    df["t_s"] = pd.to_datetime(df["t_s"], unit="s")
    path = tmp_path / "dates.parquet"
    df.to_parquet(path, index=False)
    with pytest.raises(LogValidationError, match="datetime64.*seconds since the start") as info:
        load_logs(path)
    assert str(path) in str(info.value) and info.value.column == "t_s"


def test_rates_beyond_the_resampling_range_are_refused(log, tmp_path):
    path = tmp_path / "half_hz.csv"
    log.iloc[::80].to_csv(path, index=False)  # 2 s interval: 0.5 Hz
    with pytest.raises(LogValidationError, match="interval 2 s .*1 to 1600 Hz.*must be "
                       "seconds") as info:
        load_logs(path)
    assert info.value.column == "t_s"
    minutes = log.assign(t_s=log["t_s"] / 60.0)
    minutes.to_csv(path, index=False)
    with pytest.raises(LogValidationError, match="must be seconds") as info:
        load_logs(path)
    assert "milliseconds" not in str(info.value)  # dividing by 1000 would not help here
    log.iloc[::40].to_csv(path, index=False)  # 1 Hz: the slowest resampled rate
    with pytest.warns(ResampleWarning, match="resampled to 40 Hz"):
        assert len(load_logs(path)[5]) == 40 * (len(log.iloc[::40]) - 1) + 1


@pytest.mark.parametrize(("name", "content", "words"), [
    ("empty.csv", b"", "empty file"),
    ("binary.csv", b"\xff\xfe\x00\x81" * 10, "not a readable CSV"),
    ("text.parquet", b"t_s,v_mps\n0,1\n", "not a readable Parquet"),
    ("empty.parquet", b"", "not a readable Parquet"),
])
def test_empty_or_unparsable_files_name_the_file(tmp_path, name, content, words):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(LogValidationError, match=words) as info:
        load_logs(path)
    assert str(info.value).startswith(f"{path}: table: ")


def test_a_folder_caught_mid_swap_is_looked_at_again_before_it_counts_as_foreign(
        study, tmp_path, monkeypatch):
    """Another writer's swap can show the path as a folder without a manifest for an instant
    (seen in CI under load); the saver looks again instead of refusing."""
    target = tmp_path / "study"
    target.mkdir()
    (target / "driver_01.parquet").write_bytes(b"half-swapped")
    looks = []

    def the_other_writer_finishes(seconds):
        looks.append(seconds)
        (target / study_io.MANIFEST).write_text("{}")  # its whole study is in place now

    monkeypatch.setattr(study_io.time, "sleep", the_other_writer_finishes)
    save_study(_small(study, 2), target)
    assert len(looks) == 1
    assert load_study(target).equals(_small(study, 2))


def test_the_gap_to_the_vehicle_ahead_is_an_optional_column(log, tmp_path):
    df = log.copy()
    df["lead_gap_m"] = np.nan  # nobody ahead ...
    df.loc[100:400, "lead_gap_m"] = np.linspace(40.0, 8.0, 301)  # ... then a leader
    df.loc[401:450, "lead_gap_m"] = np.inf  # gone again, written as +inf
    for suffix in (".csv", ".parquet"):
        path = tmp_path / f"gap{suffix}"
        df.to_csv(path, index=False) if suffix == ".csv" else df.to_parquet(path, index=False)
        study = load_logs([path])
        got = study[int(df.driver_id.iloc[0])]
        assert got["lead_gap_m"].dtype == np.float64
        np.testing.assert_array_equal(got["lead_gap_m"].to_numpy(), df["lead_gap_m"].to_numpy())
