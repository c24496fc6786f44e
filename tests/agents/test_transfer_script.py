"""scripts/transfer.py's split of the population policy's change into time and fuel."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest


def _table() -> pd.DataFrame:
    rows = []
    for driver, (d_time_p, d_time_s, d_fuel_p, d_fuel_s) in {1: (40, 40, -2.0, -6.0),
                                                             2: (-5, -4, 1.0, 1.0)}.items():
        for seat, d_time, d_fuel in (("person", d_time_p, d_fuel_p),
                                     ("surrogate", d_time_s, d_fuel_s)):
            for seed in (0, 1):
                base = {"driver": driver, "seat": seat, "seed": seed, "study": "population",
                        "red_light": 0.0, "stop_sign": 0.0}
                t0, f0 = 600.0 + seed, 100.0 + seed
                rows.append({**base, "advisor": "dp", "trip_time_s": t0, "eq_fuel_g": f0,
                             "J": 0.5 * t0 + f0})
                rows.append({**base, "advisor": "population", "trip_time_s": t0 + d_time,
                             "eq_fuel_g": f0 + d_fuel, "J": 0.5 * (t0 + d_time) + f0 + d_fuel})
    return pd.DataFrame(rows)


def test_population_changes_split_j_into_time_and_fuel_per_seat(load_script):
    mod = load_script("transfer")
    ch = mod.population_changes(_table())
    assert ch.loc[1, ("trip_time_s", "person")] == 40 == ch.loc[1, ("trip_time_s", "surrogate")]
    assert ch.loc[1, ("eq_fuel_g", "surrogate")] == pytest.approx(-6.0)
    assert ch.loc[1, ("J", "person")] == pytest.approx(18.0)
    assert ch.loc[2, ("J", "surrogate")] == pytest.approx(-1.0)


def test_the_split_names_the_people_raised_clearly(load_script):
    mod = load_script("transfer")
    lines = mod._population_split(_table(), pd.Series({1: True, 2: False}))
    text = "\n".join(lines)
    assert "| 1 | +18.0 | +14.0 | +40 | +40 | -2.0 | -6.0 |" in text
    assert "(drivers 1)" in text and "fuel -2.0 g against -6.0 g" in text
    assert np.isfinite(mod.population_changes(_table()).to_numpy()).all()


def test_a_policy_folder_without_the_policies_is_a_clear_exit(tmp_path, load_script):
    mod = load_script("transfer")
    with pytest.raises(SystemExit, match=r"--policy-dir .*ppo_population\.zip"):
        mod.main(["--policy-dir", str(tmp_path), "--out", str(tmp_path / "out")])


def test_the_report_names_candidate_seats(monkeypatch, load_script):
    from koopenv.envs.models import SEATS_DIR_VAR

    mod = load_script("transfer")
    monkeypatch.delenv(SEATS_DIR_VAR, raising=False)
    assert mod._seats_line() == []
    monkeypatch.setenv(SEATS_DIR_VAR, "runs/cand")
    assert "candidate seats of `runs/cand`" in mod._seats_line()[0]
