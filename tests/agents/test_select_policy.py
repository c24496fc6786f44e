"""Choosing the shipped advisor of a training run (agents.selection, scripts/select_policy.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "select_policy.py"


@pytest.fixture(scope="module")
def select():
    spec = importlib.util.spec_from_file_location("select_policy_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def shield_calls(monkeypatch):
    """The shield margins scored and saved, recorded instead of run (the candidates here are
    not zips): each candidate scores as its validation_j, with a 3 s margin."""
    import agents.training
    from agents import selection

    calls = []

    def scores(path, seats, dp, **k):
        calls.append((Path(path).name, k))
        j = selection.validation_j(Path(path), seats, k["episodes"])
        return {"per_seat_J": [list(j)], "best": 0, "chosen_s": 3.0, "criterion": "worst",
                "margins_s": [3.0], "worst_change_J": [float(np.max(j - dp))],
                "mean_J": [float(np.mean(j))]}

    monkeypatch.setattr(selection, "shield_margin_scores", scores)
    monkeypatch.setattr(agents.training, "write_shield_margin",
                        lambda path, m: calls.append((Path(path).name, m)))
    return calls


def test_the_lower_validation_j_is_chosen_and_ties_keep_the_warm_start():
    from agents.selection import choose

    assert choose({"bc_init": 629.0, "ppo_final": 660.0}) == "bc_init"
    assert choose({"bc_init": 617.5, "ppo_final": 601.6}) == "ppo_final"
    assert choose({"bc_init": 610.0, "ppo_final": 610.0}) == "bc_init"
    assert choose({"bc_init": float("nan"), "ppo_final": 640.0}) == "ppo_final"
    with pytest.raises(ValueError, match="no candidate"):
        choose({"bc_init": float("inf"), "ppo_final": float("nan")})


def test_the_population_is_validated_on_its_training_drivers_only(select):
    from agents.training import HELD_OUT_DRIVERS

    seats = select.seats("population")
    assert len(seats) == 18 - len(HELD_OUT_DRIVERS)
    assert not {f"koopman:{i}" for i in HELD_OUT_DRIVERS} & set(seats)
    assert select.seats("18") == ["koopman:18"]


def test_a_run_without_both_policies_is_a_clear_error(select, tmp_path):
    (tmp_path / "bc_init.zip").write_bytes(b"")
    with pytest.raises(SystemExit, match="ppo_final.zip"):
        select.main(["--run", str(tmp_path), "--driver", "18"])


def test_an_incumbent_that_is_not_there_is_a_clear_error(select, tmp_path):
    for name in ("bc_init.zip", "ppo_final.zip"):
        (tmp_path / name).write_bytes(b"")
    with pytest.raises(SystemExit, match="incumbent .*no such file"):
        select.main(["--run", str(tmp_path), "--driver", "18",
                     "--incumbent", str(tmp_path / "shipped.zip")])


def test_the_incumbent_is_kept_unless_a_new_candidate_beats_it(tmp_path, monkeypatch, shield_calls):
    from agents import selection

    for name in ("bc_init.zip", "ppo_final.zip", "shipped.zip"):
        (tmp_path / name).write_bytes(name.encode())
    scores = {None: 640.0, "bc_init.zip": 620.0, "ppo_final.zip": 610.0, "shipped.zip": 610.0}
    monkeypatch.setattr(selection, "validation_j", lambda path, *a, **k: np.array(
        [scores[None if path is None else path.name]]))
    monkeypatch.setattr(selection, "hold_of", lambda path: 8)
    out = selection.select_run_policy(tmp_path, ["koopman:18"],
                                      incumbent=tmp_path / "shipped.zip")
    assert out["chosen"] == "incumbent"  # a tie keeps what is shipped
    assert (tmp_path / "selected.zip").read_bytes() == b"shipped.zip"
    scores["ppo_final.zip"] = 600.0
    out = selection.select_run_policy(tmp_path, ["koopman:18"],
                                      incumbent=tmp_path / "shipped.zip")
    assert out["chosen"] == "ppo_final"
    assert (tmp_path / "selected.zip").read_bytes() == b"ppo_final.zip"
    assert shield_calls == []  # one seat: the shield only when asked for
    selection.select_run_policy(tmp_path, ["koopman:18"], shield_margins=[0.0, 6.0])
    asked = {"margins": [0.0, 6.0], "episodes": 10}
    assert shield_calls == [("bc_init.zip", asked), ("ppo_final.zip", asked),
                            ("selected.zip", 3.0)]


def test_a_candidate_held_less_than_the_protocol_is_not_chosen(tmp_path, monkeypatch, shield_calls):
    from agents import selection

    for name in ("bc_init.zip", "ppo_final.zip", "shipped.zip"):
        (tmp_path / name).write_bytes(name.encode())
    scores = {None: 640.0, "bc_init.zip": 630.0, "ppo_final.zip": 625.0, "shipped.zip": 600.0}
    holds = {"bc_init.zip": 8, "ppo_final.zip": 8, "shipped.zip": 1}
    monkeypatch.setattr(selection, "validation_j", lambda path, *a, **k: np.array(
        [scores[None if path is None else path.name]]))
    monkeypatch.setattr(selection, "hold_of", lambda path: holds[path.name])
    out = selection.select_run_policy(tmp_path, ["koopman:18"],
                                      incumbent=tmp_path / "shipped.zip")
    assert out["chosen"] == "ppo_final"  # the unheld incumbent's lower J does not count
    assert out["eligible"] == ["bc_init", "ppo_final"]
    assert out["hold_periods"]["incumbent"] == 1
    holds.update({"bc_init.zip": 1, "ppo_final.zip": 1})
    with pytest.warns(selection.SelectionWarning, match="no candidate is held 8"):
        out = selection.select_run_policy(tmp_path, ["koopman:18"],
                                          incumbent=tmp_path / "shipped.zip")
    assert out["chosen"] == "incumbent"


def test_the_protocol_hold_in_decision_periods():
    from agents.common.hold import PROTOCOL_HOLD_PERIODS, protocol_hold_periods

    assert PROTOCOL_HOLD_PERIODS == 8
    assert protocol_hold_periods(2.0) == 4
    assert protocol_hold_periods(3.0) == 3  # 8 s needs three 3-s periods
    assert protocol_hold_periods(10.0) == 1


def test_several_seats_choose_by_the_worst_seat(tmp_path, monkeypatch, shield_calls):
    from agents import selection

    for name in ("bc_init.zip", "ppo_final.zip"):
        (tmp_path / name).write_bytes(name.encode())
    # ppo_final has the lower mean J but raises the second seat's J against the DP advice
    per_seat = {None: [640.0, 600.0], "bc_init.zip": [630.0, 598.0],
                "ppo_final.zip": [600.0, 610.0]}
    monkeypatch.setattr(selection, "validation_j", lambda path, *a, **k: np.array(
        per_seat[None if path is None else path.name]))
    monkeypatch.setattr(selection, "hold_of", lambda path: 8)
    out = selection.select_run_policy(tmp_path, ["koopman:1", "koopman:2"])
    assert out["criterion"] == "worst"
    assert out["worst_change_J"] == {"bc_init": -2.0, "ppo_final": 10.0}
    assert out["mean_J"]["ppo_final"] < out["mean_J"]["bc_init"]
    assert out["chosen"] == "bc_init"
    # a population's candidates are each scored with their best margin (default margins),
    # and the chosen one's is saved in the copy that ships
    asked = {"margins": selection.SHIELD_MARGINS_S, "episodes": 10}
    assert shield_calls == [("bc_init.zip", asked), ("ppo_final.zip", asked),
                            ("selected.zip", 3.0)]
    assert out["shield"]["chosen_s"] == 3.0 and set(out["shields"]) == {"bc_init", "ppo_final"}
    selection.select_run_policy(tmp_path, ["koopman:1", "koopman:2"], shield_margins=())
    assert len(shield_calls) == 3  # an empty list: unshielded
    one = selection.select_run_policy(tmp_path, ["koopman:1"])
    assert one["criterion"] == "mean"


def test_the_shield_margin_is_chosen_on_the_training_seats_and_saved(tmp_path):
    from agents.common.shield import SHIELD_ATTR
    from agents.selection import choose_shield_margin
    from agents.training import PolicyAdvisor, TrainSettings, train

    st = TrainSettings(driver="18", timesteps=64, n_envs=2, n_steps=32, batch_size=64,
                       n_epochs=1, out=str(tmp_path), progress=False, warm_start="none")
    path = train(st, max_time_s=60.0).policy_path
    out = choose_shield_margin(path, ["koopman:17", "koopman:18"], margins=[0.0, 6.0],
                               episodes=1, max_time_s=60.0)
    assert out["criterion"] == "worst" and out["chosen_s"] in (0.0, 6.0)
    best = int(np.argmin(out["worst_change_J"]))
    assert out["chosen_s"] == [0.0, 6.0][best]
    assert PolicyAdvisor(path).shield_margin_s == out["chosen_s"]
    from stable_baselines3 import PPO

    assert getattr(PPO.load(path, device="cpu"), SHIELD_ATTR) == out["chosen_s"]
    with pytest.raises(ValueError, match="margins must be"):
        choose_shield_margin(path, ["koopman:18"], margins=[-1.0])
