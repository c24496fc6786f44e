"""scripts/output_error_fidelity.py end to end on one driver, one seed, one offset."""

from __future__ import annotations

import pandas as pd


def test_the_script_compares_both_operator_fits_and_writes_its_tables(tmp_path, load_script):
    mod = load_script("output_error_fidelity")
    drivers = mod.main(["--drivers", "17", "--offsets", "0.6", "--seeds", "2000",
                        "--horizon-s", "2", "--out", str(tmp_path)])
    assert list(drivers.driver) == [17]
    row = drivers.iloc[0]
    assert row.loss_output_error <= row.loss_least_squares
    assert row.preview_s_output_error == 0.0
    assert row.force_step_person_n > row.force_step_seat_n > 0
    fid = pd.read_csv(tmp_path / "output_error_fidelity.csv")
    assert set(fid.fit) == {"least squares (shipped seats)", "output error"}
    assert len(fid) == 2 * 2  # offsets 0 and 0.6, one seed, two fits
    fast = pd.read_csv(tmp_path / "output_error_fast.csv")
    assert len(fast) == 2 * 2  # two alternating schedules, two fits
    report = (tmp_path / "output_error.md").read_text()
    assert "## Constant offsets" in report and "| 17 |" in report
    assert (tmp_path / "output_error.png").stat().st_size > 0
