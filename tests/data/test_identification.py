"""Can a person's logs identify their answer to changed advice? (koopenv.data.identification)"""

from __future__ import annotations

import pytest

from koopenv.data import load_logs
from koopenv.data.identification import (
    MIN_ADVICE_SPREAD_MPS,
    IdentificationError,
    check_identification,
)


def _logs(study, tmp_path, shifts, driver=3):
    """Trips of one study person's DP log, the advice shifted by ``shifts`` [m/s]."""
    paths = []
    for k, shift in enumerate(shifts):
        df = study[driver].copy()
        df["v_ref_mps"] = (df["v_ref_mps"] + shift).clip(lower=0.0)
        paths.append(tmp_path / f"trip{k}.csv")
        df.to_csv(paths[-1], index=False)
    return load_logs(paths)


def test_logs_with_two_advisories_and_enough_data_pass(study, route, tmp_path):
    check = check_identification(_logs(study, tmp_path, [0.0, 0.0, 2.0]), route)
    assert check.n_trips == 3 and check.driver_id == 3
    assert check.advice_spread_mps >= MIN_ADVICE_SPREAD_MPS
    assert check.fit_minutes > 20.0


def test_one_advisory_only_is_refused_with_what_to_record(study, route, tmp_path):
    with pytest.raises(IdentificationError, match="same advice.*perturbed advice"):
        check_identification(_logs(study, tmp_path, [0.0, 0.0, 0.0]), route)


def test_too_little_data_is_refused(study, route, tmp_path):
    with pytest.raises(IdentificationError, match="needs at least 20 min"):
        check_identification(_logs(study, tmp_path, [0.0]), route)


def test_several_people_are_refused(study, route, tmp_path):
    paths = []
    for i in (1, 2):
        paths.append(tmp_path / f"p{i}.csv")
        study[i].to_csv(paths[-1], index=False)
    with pytest.raises(IdentificationError, match="2 people"):
        check_identification(load_logs(paths), route)
