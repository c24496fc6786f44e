"""The personalisation workflow: load_advisor, the MPC with a person's model, and
scripts/personalise.py's checks and outputs."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from agents import load_advisor
from agents.common import make_env
from agents.mpc import MPCAdvisor
from agents.training import SHIPPED_POLICIES
from koopenv.envs import models

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str):
    """A script of ``scripts/`` as a module (dataclasses need it in ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _script():
    return _load("personalise")


def test_load_advisor_reads_the_folder_and_its_action_mode(tmp_path):
    from agents.training import write_shield_margin

    shutil.copyfile(SHIPPED_POLICIES["population"], tmp_path / "advisor.zip")
    (tmp_path / "advisor.json").write_text(json.dumps({"action_mode": "absolute",
                                                       "name": "alice"}))
    with pytest.raises(ValueError, match="carries a signal shield"):
        load_advisor(tmp_path)  # the population zip's shield reads offsets
    write_shield_margin(tmp_path / "advisor.zip", 0.0)
    adv = load_advisor(tmp_path)
    assert adv.action_mode == "absolute" and adv.name == "alice"
    obs = np.full(20, 0.5, dtype=np.float32)
    action, _ = adv.predict(obs)
    assert action.shape == (1,) and -1.0 <= float(action[0]) <= 1.0
    plain = load_advisor(SHIPPED_POLICIES["population"])  # a bare zip: offset mode
    assert plain.action_mode == "offset"
    with pytest.raises(FileNotFoundError, match="advisor.zip"):
        load_advisor(tmp_path / "nothing")


def test_mpc_with_the_persons_model_predicts_with_it(tmp_path):
    model = models.koopman_driver(17)
    path = model.save(tmp_path / "p17.npz")
    own = MPCAdvisor(model=path)
    pop = MPCAdvisor()
    pop.online_model = False
    env = make_env(own, "koopman:17", max_time_s=30.0)
    make_env(pop, "koopman:17", max_time_s=30.0)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(own.predict(obs)[0])
    assert not own.online_model
    assert not np.allclose(own.plan_costs(obs), pop.plan_costs(obs))
    with pytest.raises(ValueError, match="not fitted"):
        from koopenv.drivers.koopman import KoopmanDriverModel

        MPCAdvisor(model=KoopmanDriverModel())


def test_personalise_refuses_logs_of_one_advisory(tmp_path):
    from koopenv.data import generate_study

    study = generate_study(1, seed=0)
    files = []
    for k in range(3):
        files.append(str(tmp_path / f"t{k}.csv"))
        study[1].to_csv(files[-1], index=False)
    with pytest.raises(SystemExit, match="same advice"):
        _script().main(["--logs", *files, "--out", str(tmp_path / "out")])
    with pytest.raises(SystemExit, match="no such file"):
        _script().main(["--logs", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o")])


@pytest.mark.slow
@pytest.mark.parametrize("warm_start,named", [("mpc", "an MPC warm start"),
                                              ("population", "the population policy")])
def test_personalise_end_to_end_on_a_recorded_person(tmp_path, warm_start, named):
    """Record the protocol for human:5, personalise with a tiny budget, load the advisor."""
    logs = _load("record_protocol").main(["--driver", "human:5", "--out", str(tmp_path / "logs")])
    files = sorted(str(p) for p in logs.glob("trip*.csv"))
    out = tmp_path / "p5"
    summary = _script().main(["--logs", *files, "--out", str(out), "--timesteps", "2048",
                              "--n-envs", "2", "--bc-rounds", "1", "--eval-episodes", "2",
                              "--warm-start", warm_start, "--progress", "false"])
    assert named in (out / "report.md").read_text()
    assert load_advisor(out).hold_periods == 8  # trained held, loaded held
    meta = json.loads((out / "advisor.json").read_text())
    assert meta["hold_periods"] == 8 and meta["warm_start"] == warm_start
    for name in ("model.npz", "advisor.zip", "advisor.json", "report.md", "evaluation.csv"):
        assert (out / name).is_file(), name
    assert summary["driver_id"] == 5 and summary["fidelity"]["runaway_ok"]
    steps = summary["fidelity"]["step_response_mps"]["surrogate"]
    assert steps["8 s"] < 0.0  # slower advice held: the surrogate has slowed down
    assert "## Answer to a held step of the advice" in (out / "report.md").read_text()
    assert (out / "step_response.csv").is_file()
    adv = load_advisor(out)
    assert adv.action_mode == "offset"
    env = make_env(adv, str(out / "model.npz"), max_time_s=20.0)
    obs, _ = env.reset(seed=1)
    env.step(adv.predict(obs)[0])


GLANCE = ROOT.parent / "shared" / "people" / "glance_person.py"


@pytest.mark.skipif(not GLANCE.is_file(), reason="the outside person (../shared/people) is absent")
def test_a_person_built_outside_the_project_records_and_fits(tmp_path, monkeypatch):
    """The workflow's first two steps on somebody the project did not design."""
    from koopenv.data.identification import check_identification
    from koopenv.envs.seat_specs import parse_seat

    monkeypatch.syspath_prepend(str(GLANCE.parent))
    person = parse_seat("glance_person:GlancePerson").env_value
    logs = _load("record_protocol").main(["--driver", "glance_person:GlancePerson",
                                          "--out", str(tmp_path / "logs")])
    from koopenv.data import load_logs

    study = load_logs(sorted(logs.glob("trip*.csv")), route=models.resolve_route(None))
    check = check_identification(study, models.resolve_route(None))
    model = models.fit_seated_model(study, [check.driver_id], route=models.resolve_route(None))
    assert model.advice_map_ is not None
    assert model.advice_map_rmse_ <= model.advice_map_rmse_start_
    assert type(person).__name__ == "GlancePerson"


def test_the_report_says_raises_when_the_advisor_raises_j():
    mod = _script()
    assert mod.gain_line("person", 637.5, 632.3) == (
        "On the person: the personalised advisor lowers J by 5.2 (0.8 %) against the DP advice.")
    assert mod.gain_line("surrogate", 609.9, 618.8) == (
        "On the surrogate: the personalised advisor raises J by 8.9 (1.5 %) against the DP "
        "advice.")
