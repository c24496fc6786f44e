"""The paired answer to a held step of the advice (agents.common.step_response)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from agents.common.step_response import (
    compare_step_response,
    for_table,
    step_response,
    step_summary,
)

SHORT = dict(hold=4, starts=(100,), window=8)
"""A short step where person 17 drives below their wish and the limit: faster advice is
taken there (20 s and 60 s after the start, on seeds 3 and 4, only slower advice is)."""


def test_no_step_no_answer():
    out = step_response("human:17", [3, 4], amplitude=0.0, **SHORT)
    assert len(out) == 8 * 40
    assert np.all(out.dv_mps == 0.0) and np.all(out.df_n == 0.0)
    np.testing.assert_allclose(out.t_s, 0.025 * np.arange(1, 321))


def test_faster_advice_speeds_the_person_up_and_slower_advice_slows_them_down():
    up = step_response("human:17", [3, 4], amplitude=0.4, **SHORT)
    down = step_response("human:17", [3, 4], amplitude=-0.4, **SHORT)
    held = (up.t_s > 2.0) & (up.t_s <= 4.0)
    assert up.dv_mps[held].mean() > 0.1
    assert down.dv_mps[held].mean() < -0.1
    assert up.df_n.iloc[:40].max() > 0.0  # the pedal moves within the first second


def test_the_same_seeds_give_the_same_answer():
    a = step_response("koopman:17", [5], **SHORT)
    b = step_response("koopman:17", [5], **SHORT)
    pd.testing.assert_frame_equal(a, b)


def test_a_step_after_the_trip_ended_is_refused():
    with pytest.raises(RuntimeError, match="start earlier"):
        step_response("koopman:17", [3], starts=(50,), hold=4, window=20, max_time_s=60.0)


@pytest.mark.parametrize("kwargs", [dict(amplitude=1.5), dict(hold=0), dict(hold=10, window=5),
                                    dict(starts=(-1,)), dict(starts=())])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        step_response("koopman:17", [3], **kwargs)


def test_the_summary_reads_both_seats_at_the_nearest_samples():
    table = compare_step_response([17], [3], **SHORT)
    summary = step_summary(table, read_at_s=(1.0, 3.99))
    row = summary.iloc[0]
    person = table[table.seat == "person"].set_index("t_s").dv_mps
    assert row["person_1"] == person.loc[1.0]
    assert row["person_3.99"] == person.loc[4.0]
    assert set(summary.columns) == {"driver", "person_1", "person_3.99", "surrogate_1",
                                    "surrogate_3.99"}


def test_the_written_table_keeps_every_tenth_sample_rounded():
    full = step_response("koopman:17", [5], **SHORT)
    out = for_table(full)
    assert len(out) == len(full) // 10
    np.testing.assert_allclose(out.t_s, 0.25 * np.arange(1, len(out) + 1))
    np.testing.assert_allclose(out.dv_mps, full.dv_mps.iloc[9::10].round(4))
