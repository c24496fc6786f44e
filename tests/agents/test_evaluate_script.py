"""``scripts/evaluate.py``: policies of one's own as labelled rows, the spread of the means,
the command line and version in ``results.md``, ``--help`` with defaults."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import math
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from agents.common import standard_error, summarise

ROOT = Path(__file__).resolve().parents[2]
SHIPPED_17 = ROOT / "agents" / "policies" / "ppo_driver17.zip"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("evaluate_script",
                                                  ROOT / "scripts" / "evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_standard_error_of_known_numbers():
    # std(ddof=1) of 1..4 is sqrt(5/3); over sqrt(4)
    assert standard_error([1.0, 2.0, 3.0, 4.0]) == pytest.approx(math.sqrt(5 / 3) / 2)
    assert standard_error([600.0, 610.0]) == pytest.approx(5.0)
    assert standard_error([7.0, 7.0, 7.0]) == 0.0
    assert math.isnan(standard_error([5.0]))
    assert math.isnan(standard_error([]))


def test_summarise_gives_se_and_seed_count():
    per_ep = pd.DataFrame({"advisor": ["a", "a", "a", "b"], "driver": ["d"] * 4,
                           "seed": [1, 2, 3, 1], "J": [1.0, 2.0, 3.0, 9.0],
                           "trip_time_s": [10.0, 10.0, 13.0, 5.0],
                           "eq_fuel_g": [1.0, 1.0, 1.0, 2.0]})
    table = summarise(per_ep).set_index("advisor")
    assert table.loc["a", "n_seeds"] == 3 and table.loc["b", "n_seeds"] == 1
    assert table.loc["a", "J"] == pytest.approx(2.0)
    assert table.loc["a", "J_se"] == pytest.approx(1 / math.sqrt(3))
    assert table.loc["a", "trip_time_s_se"] == pytest.approx(1.0)
    assert table.loc["a", "eq_fuel_g_se"] == 0.0
    assert math.isnan(table.loc["b", "J_se"])


def test_gap_closed_jackknife_and_no_gap(script):
    per_ep = pd.DataFrame({"advisor": ["dp", "dp", "perfect", "perfect", "x", "x"],
                           "driver": ["d"] * 6, "seed": [1, 2] * 3,
                           "J": [10.0, 12.0, 8.0, 8.0, 9.0, 9.0]})
    table = script.add_gap_closed(summarise(per_ep), per_ep).set_index("advisor")
    # means: dp 11, perfect 8, x 9 -> (11 - 9) / (11 - 8)
    assert table.loc["x", "gap_closed"] == pytest.approx(2 / 3)
    # leave-one-out values 0.75 and 0.5: se = sqrt(1/2 * 2 * 0.125^2)
    assert table.loc["x", "gap_closed_se"] == pytest.approx(0.125)
    assert table.loc["dp", "gap_closed"] == 0 and table.loc["perfect", "gap_closed"] == 1
    # the DP-advised driver already as good as the perfect follower: no gap, NaN
    worse = per_ep.assign(J=per_ep.J.where(per_ep.advisor != "perfect", 13.0))
    table = script.add_gap_closed(summarise(worse), worse)
    assert table.gap_closed.isna().all() and table.gap_closed_se.isna().all()


def test_policy_entries(script, tmp_path, monkeypatch):
    zip_a = tmp_path / "ppo_final.zip"
    zip_a.write_bytes(b"")
    odd = tmp_path / "lr=3e-4"
    odd.mkdir()
    zip_b = odd / "sac_final.zip"
    zip_b.write_bytes(b"")
    got = script.parse_policies([str(zip_a), f"mine={zip_a}", str(zip_b)], ["dp"])
    assert got == {"ppo_final": zip_a, "mine": zip_a, "sac_final": zip_b}
    monkeypatch.chdir(tmp_path)  # a relative path with '=' in it is a path, not NAME=PATH
    assert script.parse_policies(["lr=3e-4/sac_final.zip"], []) == {
        "sac_final": Path("lr=3e-4/sac_final.zip")}
    for bad in ([f"ppo={zip_a}"], [f"perfect={zip_a}"], [str(zip_a), str(zip_a)],
                [f"dp_x={tmp_path / 'missing.zip'}"]):
        with pytest.raises(SystemExit):
            script.parse_policies(bad, ["dp"])
    with pytest.raises(SystemExit):
        script.parse_policies([f"dp={zip_a}"], [])


def test_help_shows_defaults(script, capsys):
    with pytest.raises(SystemExit):
        script.parse_args(["--help"])
    text = capsys.readouterr().out
    assert "(default: 3)" in text and "(default: 1000)" in text
    assert "--policy [NAME=]PATH" in text and "mine=runs/x/ppo_final.zip" in text


def test_two_named_policies_with_spread(script, tmp_path):
    argv = ["--advisors", "dp,speed_limit", "--drivers", "17", "--episodes", "2",
            "--policy", str(SHIPPED_17), "--policy", f"mine={SHIPPED_17}",
            "--out", str(tmp_path)]
    table = script.main(argv)
    assert list(table.advisor) == ["dp", "speed_limit", "ppo_driver17", "mine", "perfect"]
    csv = pd.read_csv(tmp_path / "results.csv").set_index("advisor")
    for col in ("J", "J_se", "trip_time_s_se", "eq_fuel_g_se", "n_seeds", "gap_closed",
                "gap_closed_se", "algo", "policy"):
        assert col in csv
    assert (csv.n_seeds == 2).all()
    assert np.isfinite(csv.J_se).all() and (csv.J_se >= 0).all()
    for label in ("ppo_driver17", "mine"):
        assert csv.loc[label, "algo"] == "PPO"
        assert csv.loc[label, "policy"] == "agents/policies/ppo_driver17.zip"
    # the same zip under two names: the same trips
    assert csv.loc["mine", "J"] == pytest.approx(csv.loc["ppo_driver17", "J"])
    assert pd.isna(csv.loc["dp", "algo"])
    md = (tmp_path / "results.md").read_text()
    assert shlex.join(argv) in md and "--policy" in md
    assert f"koopenv {importlib.metadata.version('koopenv')}" in md
    assert "| ppo_driver17 | koopman:17 | PPO | 2 |" in md
    assert "| mine | koopman:17 | PPO | 2 |" in md
    assert " ± " in md and "Above 1" in md and "standard error" in md


def test_one_seed_sac_policy_without_perfect(script, tmp_path, monkeypatch):
    import gymnasium as gym
    from stable_baselines3 import SAC

    import agents.common as common

    env = gym.make(common.ENV_ID, driver="koopman:17")
    zip_path = tmp_path / "offpolicy_try.zip"
    SAC("MlpPolicy", env, buffer_size=100, learning_starts=0, device="cpu").save(zip_path)
    env.close()
    orig = common.evaluate
    monkeypatch.setattr(script, "evaluate",
                        lambda *a, **k: orig(*a, progress=False, max_time_s=20.0, **k))
    out = tmp_path / "out"
    script.main(["--advisors", "dp", "--drivers", "17", "--episodes", "1", "--no-perfect",
                 "--policy", str(zip_path), "--out", str(out)])
    csv = pd.read_csv(out / "results.csv").set_index("advisor")
    assert list(csv.index) == ["dp", "offpolicy_try"]
    assert csv.loc["offpolicy_try", "algo"] == "SAC"
    assert (csv.n_seeds == 1).all()
    assert csv.J_se.isna().all() and csv.gap_closed.isna().all()
    md = (out / "results.md").read_text()
    assert "With one seed there is no spread" in md
    assert "`--no-perfect`: `gap_closed` is n/a throughout" in md
    assert "| offpolicy_try | koopman:17 | SAC | 1 |" in md
