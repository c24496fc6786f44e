"""What a training run logs and how it starts: trip figures in the CSV, a bar that ends at
its total, a saved policy as the warm start."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from agents.training import TrainSettings, learn_total, train
from koopenv.progress import LOG_INTERVAL_S, bar_interval_s, progress_bar

SHORT = {"max_time_s": 20.0}
"""Short episodes, so that some end inside a tiny run."""


def tiny(out: Path, **kw: object) -> TrainSettings:
    base = {"driver": "idm", "timesteps": 256, "n_envs": 4, "n_steps": 32, "batch_size": 64,
            "n_epochs": 1, "checkpoint_every": 128, "out": str(out), "progress": False,
            "warm_start": "none"}
    return TrainSettings(**{**base, **kw})


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_csv_holds_the_trip_figures_of_the_training_episodes(tmp_path):
    train(tiny(tmp_path / "run"), **SHORT)
    rows = rows_of(tmp_path / "run" / "logs" / "progress.csv")
    logged = [r for r in rows if r.get("trip/cost")]
    assert logged, "no trip figures logged"
    for key in ("trip/cost", "trip/time_s", "trip/eq_fuel_g", "trip/red_light",
                "trip/stop_sign", "trip/finished", "trip/runaway"):
        assert np.isfinite(float(logged[-1][key])), key
    assert float(logged[-1]["trip/time_s"]) == pytest.approx(20.0)  # every trip truncated
    assert float(logged[-1]["trip/finished"]) == 0.0


def test_a_saved_policy_is_a_warm_start_and_a_bad_path_an_error(tmp_path):
    first = train(tiny(tmp_path / "a"), **SHORT)
    second = tiny(tmp_path / "b", warm_start=str(first.policy_path), timesteps=128)
    train(second, **SHORT)
    from stable_baselines3 import PPO

    start = PPO.load(tmp_path / "b" / "bc_init.zip", device="cpu").policy.state_dict()
    src = PPO.load(first.policy_path, device="cpu").policy.state_dict()
    assert all(np.array_equal(start[k].numpy(), src[k].numpy()) for k in src)
    with pytest.raises(ValueError, match="readable policy zip"):
        tiny(tmp_path / "c", warm_start=str(tmp_path / "nothing.zip"))


def test_the_bar_total_is_where_sb3_stops():
    st = tiny(Path("unused"))
    assert learn_total(st, 0, 256, 4) == 256
    assert learn_total(st, 0, 200, 4) == 256  # whole rollouts of 32 x 4
    assert learn_total(st, 128, 1, 4) == 256
    assert learn_total(TrainSettings(algo="sac", warm_start="none"), 10, 5, 4) == 18


def test_bars_in_a_log_file_redraw_once_a_minute():
    assert bar_interval_s() == LOG_INTERVAL_S  # pytest captures stderr: not a terminal
    import io

    out = io.StringIO()
    bar = progress_bar(total=3, file=out)
    assert bar.mininterval == LOG_INTERVAL_S
    bar.close()


def test_a_run_logged_to_a_file_writes_a_few_bar_lines(tmp_path, capsys):
    train(tiny(tmp_path / "run", progress=True), **SHORT)
    err = capsys.readouterr().err
    redraws = err.count("\r") + err.count("\n")
    assert 0 < redraws <= 6, err[-500:]  # start, end and the rare minute mark; not per step
    assert "256/256" in err  # the bar ends at its total, not past it
