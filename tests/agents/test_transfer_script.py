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


def test_person_changes_pair_the_seeds_and_the_summary_counts_the_raised(load_script):
    mod = load_script("transfer")
    crowd = _table()
    crowd = crowd[crowd.seat == "person"]
    change, se = mod.person_changes(crowd)
    # driver 1: +20 s and -2 g on both seeds (J = 0.5 t + f), driver 2: -2.5 s and +1 g
    assert change[1] == pytest.approx(18.0) and change[2] == pytest.approx(-1.5)
    assert se[1] == pytest.approx(0.0) and se[2] == pytest.approx(0.0)
    text = mod.change_summary(change, pd.Series({1: 1.0, 2: 1.0}))
    assert text.startswith("mean +8.2, raised for 1 of 2 people (largest +18.0, driver 1)")
    assert text.endswith("above zero for 1")


def test_new_people_are_reported_per_cohort(load_script):
    mod = load_script("transfer")
    person = _table()
    person = person[person.seat == "person"]
    table = pd.concat([person.assign(study=mod.NEW_PEOPLE.format(c)) for c in (3, 5)])
    st = mod.TransferSettings(new_people="3,5")
    text = "\n".join(mod._new_people_lines(table, st))
    assert "Fresh cohorts of 2 people" in text
    assert "| 3 | mean +8.2, raised for 1 of 2 people" in text and "| 5 | mean +8.2" in text
    assert mod._new_people_lines(table, mod.TransferSettings(new_people="")) == []


@pytest.mark.parametrize("text,message", [("1,x", "comma-separated integer seeds"),
                                          ("0,1", "seed 0 draws the study's own people")])
def test_bad_new_people_seeds_are_a_clear_exit(text, message, load_script):
    mod = load_script("transfer")
    with pytest.raises(SystemExit, match=message):
        mod.parse_cohorts(text)
