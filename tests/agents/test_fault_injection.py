"""Damaged files the project writes are a clear error, a miss or a fallback, never a crash of
the wrong kind or a silent wrong result. (The caches: tests/advisory/test_advisory_profile_
cache.py and tests/envs/test_model_cache.py; model files: tests/drivers/test_model_files.py;
checkpoints: tests/agents/test_resume.py.)"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from agents import load_advisor
from agents.training import SHIPPED_POLICIES
from koopenv.data import generate_study, load_logs, load_study
from koopenv.data.schema import LogValidationError


@pytest.fixture()
def advisor_dir(tmp_path):
    shutil.copyfile(SHIPPED_POLICIES["population"], tmp_path / "advisor.zip")
    (tmp_path / "advisor.json").write_text(json.dumps({"action_mode": "offset"}))
    return tmp_path


@pytest.mark.parametrize("how", ["truncated", "empty", "bit-flipped"])
def test_a_damaged_advisor_zip_is_a_value_error_naming_it(advisor_dir, damage, how):
    damage(advisor_dir / "advisor.zip", how)
    with pytest.raises(ValueError, match="advisor.zip"):
        load_advisor(advisor_dir)


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", ""], ids=["broken", "a list", "empty"])
def test_a_damaged_advisor_description_is_a_value_error_naming_it(advisor_dir, text):
    (advisor_dir / "advisor.json").write_text(text)
    with pytest.raises(ValueError, match="advisor.json"):
        load_advisor(advisor_dir)


@pytest.fixture(scope="module")
def small_study():
    return generate_study(2, seed=0)


@pytest.mark.parametrize("how", ["truncated", "empty", "bit-flipped"])
def test_a_damaged_study_log_is_caught_by_the_manifest(tmp_path, small_study, damage, how):
    folder = tmp_path / "study"
    small_study.save(folder)
    log = next(p for p in sorted(folder.iterdir()) if p.name != "manifest.json"
               and p.is_file())
    damage(log, how)
    with pytest.raises(ValueError, match=log.name):
        load_study(folder)


def test_saving_over_a_study_keeps_the_old_one_when_the_new_one_fails(tmp_path, small_study,
                                                                      monkeypatch):
    folder = tmp_path / "study"
    small_study.save(folder)
    calls = []
    real = pd.DataFrame.to_parquet

    def full_after_one(self, *args, **kwargs):  # the disk fills up after the first log
        calls.append(1)
        if len(calls) > 1:
            raise OSError("disk full")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full_after_one)
    with pytest.raises(OSError, match="disk full"):
        small_study.save(folder)
    assert load_study(folder).equals(small_study)  # nothing good lost


@pytest.mark.parametrize("keep", [0.5, 0.999])
def test_a_truncated_log_file_is_a_log_validation_error(tmp_path, small_study, keep, damage):
    path = tmp_path / "trip.csv"
    small_study[1].to_csv(path, index=False)
    damage(path, "truncated", keep=keep)
    try:
        study = load_logs([path])
    except LogValidationError as err:
        assert "trip.csv" in str(err)
    else:  # cut at a row boundary: a shorter but valid log, every value finite
        df = study[1]
        assert len(df) < len(small_study[1])
        assert np.all(np.isfinite(df.select_dtypes("number").to_numpy()))
