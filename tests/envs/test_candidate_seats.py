"""Candidate seats (``$KOOPENV_SEATS``): a folder of models replaces the seats ``koopman:<id>``
everywhere they are seated, for the study its manifest names, and says so."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import koopenv  # noqa: F401  (registers the env)
from koopenv.envs import models
from koopenv.envs.models import SEATS_DIR_VAR, CandidateSeatsWarning


@pytest.fixture
def candidates(tmp_path, monkeypatch):
    """A folder whose ``driver18.npz`` is driver 17's seat, with its manifest; the variable set
    to it and the process's announcement forgotten."""
    folder = tmp_path / "cand"
    folder.mkdir()
    models.koopman_driver(17).save(folder / models.CANDIDATE_FILE.format(18))
    models.write_candidate_manifest(folder, route=models.resolve_route(None), seed=0,
                                    recipe="driver 17 in driver 18's seat")
    monkeypatch.setattr(models, "_ANNOUNCED", set())
    monkeypatch.setenv(SEATS_DIR_VAR, str(folder))
    return folder


def test_the_env_seats_the_candidate_and_warns_once(candidates):
    own = models._koopman_driver(18, None, 0, "")
    with pytest.warns(CandidateSeatsWarning, match="driver 17 in driver 18's seat"):
        seated = models.koopman_driver(18)
    np.testing.assert_array_equal(seated.A_, models._koopman_driver(17, None, 0, "").A_)
    assert not np.array_equal(seated.A_, own.A_)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CandidateSeatsWarning)
        models.koopman_driver(18)  # the same folder: announced once

    # the env's seat drives the candidate: its trip is driver 17's model's, not 18's own
    def trip(env):
        env.reset(seed=3)
        total = 0.0
        for _ in range(60):
            total += env.step(np.zeros(1, dtype=np.float32))[1]
        return total

    with_candidate = trip(gym.make("koopenv/SpeedAdvisory-v0", driver="koopman:18"))
    direct = trip(gym.make("koopenv/SpeedAdvisory-v0", driver=seated))
    assert with_candidate == direct


def test_unset_the_seats_are_the_environments_own(candidates, monkeypatch):
    monkeypatch.delenv(SEATS_DIR_VAR)
    assert models.candidate_seats() == ""
    np.testing.assert_array_equal(models.koopman_driver(18).A_,
                                  models._koopman_driver(18, None, 0, "").A_)


def test_a_missing_driver_is_a_clear_error(candidates):
    with pytest.raises(FileNotFoundError, match=r"KOOPENV_SEATS.*driver5\.npz"):
        models.koopman_driver(5)


def test_candidates_of_another_study_are_refused(candidates):
    with pytest.raises(ValueError, match="study_seed 0.*seated for study_seed 1"):
        models.load_candidate(candidates, 18, seed=1)
