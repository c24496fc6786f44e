"""The disk cache of fitted seat models: a damaged file is a warned miss, refitted and replaced.

The fit is replaced by a cheap stand-in (a tiny fixed operator), so nothing here fits the
study.
"""

from __future__ import annotations

import threading
import warnings

import numpy as np
import pytest

from koopenv import fileio
from koopenv.drivers.koopman import KoopmanDriverModel
from koopenv.envs import models
from koopenv.fileio import DamagedCacheWarning
from koopenv.route import Route

THETA = np.array([[0.95, 0.02, 0.03], [-0.01, 0.9, 0.05]])
"""Scaled operator of the stand-in fit (degree 1, stable)."""


@pytest.fixture
def fits(tmp_path, monkeypatch):
    """Cache under ``tmp_path``; the fit counts its calls and returns a tiny model."""
    monkeypatch.setenv(fileio.CACHE_ENV_VAR, str(tmp_path))
    calls = []

    def cheap_fit(study, driver_ids, *, route, personal=True):
        calls.append(tuple(driver_ids))
        return KoopmanDriverModel.from_operator(THETA, 2, degree=1)

    monkeypatch.setattr(models, "study", lambda route, seed: None)
    monkeypatch.setattr(models, "fit_seated_model", cheap_fit)
    return calls


@pytest.fixture(scope="module")
def route():
    return Route.default()


def _fit(route):
    return models._cached_fit(route, 0, "driver3", (3,))


def test_second_call_loads_the_saved_fit(fits, route):
    first = _fit(route)
    path = models._model_path(route, 0, "driver3")
    assert path.is_file() and fits == [(3,)]
    second = _fit(route)
    assert fits == [(3,)]
    np.testing.assert_array_equal(second.A_, first.A_)


@pytest.mark.parametrize("how", ["truncated", "empty", "bit-flipped"])
def test_damaged_file_is_a_warned_miss_and_replaced(fits, route, how, damage):
    _fit(route)
    path = models._model_path(route, 0, "driver3")
    damage(path, how)
    with pytest.raises(ValueError):
        KoopmanDriverModel.load(path)
    with pytest.warns(DamagedCacheWarning, match=f"{path.name}.*recomputing and replacing"):
        model = _fit(route)
    assert fits == [(3,), (3,)]
    np.testing.assert_array_equal(model.A_scaled_[:2, :2], THETA[:, :2])
    np.testing.assert_array_equal(KoopmanDriverModel.load(path).A_, model.A_)  # replaced
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _fit(route)
    assert len(fits) == 2


def test_two_fits_of_one_entry_at_once_leave_one_good_file(fits, route, monkeypatch):
    both_missed = threading.Barrier(2)
    fit = models.fit_seated_model

    def slow_fit(*args, **kwargs):
        both_missed.wait(timeout=30)  # each thread found no file and is about to write it
        return fit(*args, **kwargs)

    monkeypatch.setattr(models, "fit_seated_model", slow_fit)
    errors = []

    def run():
        try:
            _fit(route)
        except BaseException as e:  # handed to the test thread below
            errors.append(e)

    threads = [threading.Thread(target=run) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(fits) == 2
    path = models._model_path(route, 0, "driver3")
    assert KoopmanDriverModel.load(path).preview_steps_ == 2
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


def test_seat_pieces_are_the_data_the_seated_model_was_fitted_on(route):
    xs, us, caps = models.seat_pieces(models.study(route, 0), [17], route=route)
    assert [len(x) for x in xs] == [len(u) for u in us] == [len(c) for c in caps]
    # the seat's final least-squares fit saw every one-step pair of these pieces
    assert sum(len(x) - 1 for x in xs) == models.koopman_driver(17).n_samples_
