"""From study logs to Koopman models: the advisory-response pieces, the paper's split, the fit."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.data import signal_stop_mask, stop_sign_mask
from koopenv.data.fitting import (
    advisory_segments,
    cascade_split,
    fit_study_model,
    log_arrays,
    study_trajectories,
)


def test_segments_leave_out_exactly_the_signal_stops(study, route):
    df = study[17]
    mask = signal_stop_mask(df, route)
    assert mask.any(), "driver 17 waits at some red light in the default study"
    xs, us = advisory_segments(df, route, min_segment_s=0.05)
    x, _ = log_arrays(df)
    kept = np.concatenate(xs)
    assert len(kept) == np.count_nonzero(~mask)
    np.testing.assert_array_equal(kept, x[~mask])
    assert all(len(xi) == len(ui) for xi, ui in zip(xs, us, strict=True))


def test_without_exclusion_the_log_is_one_trajectory(study):
    xs, us = advisory_segments(study[3], None, exclude_signal_stops=False)
    assert len(xs) == 1 and len(xs[0]) == len(study[3])


def test_cascade_split_is_80_10_10_in_order(study, route):
    ids = range(1, 17)
    split = cascade_split(study, ids, route=route)
    n = [split.n_samples(p) for p in (split.train, split.validation, split.test)]
    total = split.n_samples(study_trajectories(study, ids, route=route))
    # each cut loses at most one sample per piece boundary it creates
    assert abs(sum(n) - total) <= 4
    np.testing.assert_allclose(np.array(n) / total, [0.8, 0.1, 0.1], atol=2e-3)
    # training is the beginning of the cascade: driver 1's first piece opens it
    first, _ = advisory_segments(study[1], route)
    np.testing.assert_array_equal(split.train[0][0], first[0])
    last, _ = advisory_segments(study[16], route)
    np.testing.assert_array_equal(split.test[0][-1], last[-1])


def test_excluding_signal_stops_gives_a_better_driver_model(study, route):
    """The claim of koopenv.data.fitting's docstring, on the default study."""
    ids = range(1, 17)
    cut = fit_study_model(study, ids, preview_s=1.0, route=route)
    raw = fit_study_model(study, ids, preview_s=1.0, route=route, exclude_signal_stops=False)
    errors = []
    for model in (cut, raw):
        err = 0.0
        for d in (17, 18):
            x, u = log_arrays(study[d])
            keep = ~signal_stop_mask(study[d], route)
            pred = model.simulate(x[0], u)[:-1]
            err += float(np.sqrt(np.mean((pred[keep, 0] - x[keep, 0]) ** 2)))
        errors.append(err)
    assert errors[0] < 0.8 * errors[1], errors


def test_bad_inputs_are_errors(study, route):
    with pytest.raises(ValueError, match="fractions"):
        cascade_split(study, [1, 2], (0.8, 0.3, 0.1), route=route)
    with pytest.raises(ValueError, match="driver 99"):
        study_trajectories(study, [1, 99], route=route)
    with pytest.raises(ValueError, match="route"):
        advisory_segments(study[1], None)


def test_study_models_are_stabilised(study, route):
    """Driver 12's own data fit a mode just outside the unit circle; the seated model not."""
    from koopenv.data.fitting import STABLE_RADIUS

    raw = fit_study_model(study, [12], preview_s=1.5, route=route, stabilize=False)
    assert raw.spectral_radius_ > 1.0
    seated = fit_study_model(study, [12], preview_s=1.5, route=route)
    assert seated.spectral_radius_ <= STABLE_RADIUS + 1e-12
    assert seated.stabilized_from_ == pytest.approx(raw.spectral_radius_)


def test_stop_sign_approaches_are_marked_up_to_the_line_and_can_be_cut(study, route):
    df = study[17]
    s = df["s_m"].to_numpy()
    mask = stop_sign_mask(df, route, approach_m=80.0)
    stops = np.asarray(route.stop_positions_m)
    assert stops.size and mask.any()
    inside = np.zeros(len(s), dtype=bool)
    for pos in stops:
        inside |= (s >= pos - 80.0) & (s <= pos)
    np.testing.assert_array_equal(mask, inside)
    xs, _ = advisory_segments(df, route, exclude_stop_signs=True, min_segment_s=0.05)
    x, _ = log_arrays(df)
    keep = ~signal_stop_mask(df, route) & ~mask
    np.testing.assert_array_equal(np.concatenate(xs), x[keep])
    with pytest.raises(ValueError, match="route"):
        advisory_segments(df, None, exclude_signal_stops=False, exclude_stop_signs=True)
