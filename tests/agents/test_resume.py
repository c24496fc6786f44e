"""Resuming a training run: damaged checkpoints are skipped, the CSV history continues."""

from __future__ import annotations

import csv
import dataclasses
import warnings
from pathlib import Path

import pytest

from agents.training import (
    ContinuedCSVOutputFormat,
    ResumeWarning,
    TrainSettings,
    checkpoint_problem,
    checkpoints,
    continue_progress_csv,
    latest_checkpoint,
    replay_buffer_path,
    train,
)

SHORT = {"max_time_s": 40.0}
"""Short episodes: the tests check bookkeeping, not learning."""
DRIVER = "idm"
"""A seat with no fitted model behind it: a Koopman seat's fit is cached on disk under a digest
of the source, and a cold cache would cost about a minute per driver."""


def tiny(out: Path, **kw: object) -> TrainSettings:
    """PPO settings of a run of a few seconds: 128 timesteps per rollout and per checkpoint."""
    base = {"driver": DRIVER, "timesteps": 256, "n_envs": 4, "n_steps": 32, "batch_size": 64,
            "n_epochs": 1, "checkpoint_every": 128, "out": str(out), "progress": False,
            "warm_start": "none"}
    return TrainSettings(**{**base, **kw})


def resumed(st: TrainSettings, **kw: object) -> TrainSettings:
    """``st`` with ``resume=True`` and the changes ``kw``."""
    return TrainSettings(**{**dataclasses.asdict(st), "resume": True, **kw})


def truncate(path: Path) -> None:
    """Keep the first half of ``path``: what a kill during an in-place write leaves."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def read_progress(path: Path) -> tuple[list[str], list[dict[str, str]], str]:
    """``(header, rows, text)`` of a progress CSV."""
    text = path.read_text()
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    return header, [dict(zip(header, r, strict=False)) for r in body], text


def steps_of(rows: list[dict[str, str]]) -> list[int]:
    """The ``time/total_timesteps`` column."""
    return [int(float(r["time/total_timesteps"])) for r in rows]


def test_resume_skips_a_truncated_newest_checkpoint(tmp_path):
    st = tiny(tmp_path)
    train(st, **SHORT)
    names = [p.name for p in checkpoints(tmp_path, "ppo")]
    assert names == ["ppo_256_steps.zip", "ppo_128_steps.zip"]
    newest = tmp_path / "checkpoints" / "ppo_256_steps.zip"
    truncate(newest)
    assert checkpoint_problem(newest) is not None
    with pytest.warns(ResumeWarning) as caught:
        again = train(resumed(st, timesteps=384), **SHORT)
    messages = [str(w.message) for w in caught]
    assert any("skipping checkpoint" in m and "ppo_256_steps.zip" in m for m in messages)
    assert any("dropped 1 row" in m for m in messages)
    assert again.resumed_from == tmp_path / "checkpoints" / "ppo_128_steps.zip"
    assert again.timesteps == 384
    assert [p.name for p, _ in again.skipped_checkpoints] == ["ppo_256_steps.zip"]
    # The resumed run wrote that checkpoint again, whole this time.
    assert checkpoint_problem(newest) is None
    assert latest_checkpoint(tmp_path, "ppo").name == "ppo_384_steps.zip"
    # The interrupted run's row at 256 came after the checkpoint used: replaced, not doubled.
    _, rows, _ = read_progress(tmp_path / "logs" / "progress.csv")
    assert steps_of(rows) == [128, 256, 384]


def test_resume_with_every_checkpoint_damaged_starts_fresh(tmp_path):
    st = tiny(tmp_path, timesteps=128)
    train(st, **SHORT)
    for path in checkpoints(tmp_path, "ppo"):
        truncate(path)
    (tmp_path / "checkpoints" / "ppo_64_steps.zip").write_bytes(b"not a zip")
    with pytest.warns(ResumeWarning) as caught:
        again = train(resumed(st), **SHORT)
    messages = [str(w.message) for w in caught]
    assert any("ppo_128_steps.zip" in m for m in messages)
    assert any("ppo_64_steps.zip" in m for m in messages)
    assert any("no readable checkpoint" in m and "fresh" in m for m in messages)
    assert again.resumed_from is None and again.timesteps == 128
    assert len(again.skipped_checkpoints) == 2
    # The damaged run's history is kept beside the new one, not overwritten.
    old = tmp_path / "logs" / "progress.old-1.csv"
    assert steps_of(read_progress(old)[1]) == [128]
    assert steps_of(read_progress(tmp_path / "logs" / "progress.csv")[1]) == [128]


def test_resume_without_checkpoints_says_it_starts_fresh(tmp_path):
    with pytest.warns(ResumeWarning, match="no readable checkpoint"):
        res = train(tiny(tmp_path, timesteps=128, resume=True), **SHORT)
    assert res.resumed_from is None and res.skipped_checkpoints == ()


def test_progress_csv_holds_both_runs_after_a_resume(tmp_path):
    st = tiny(tmp_path)
    train(st, **SHORT)
    log = tmp_path / "logs" / "progress.csv"
    header, rows, _ = read_progress(log)
    assert "time/total_timesteps" in header and steps_of(rows) == [128, 256]
    assert not (tmp_path / "tb" / "progress.csv").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResumeWarning)  # nothing to skip, nothing to drop
        again = train(resumed(st, timesteps=384), **SHORT)
    assert again.resumed_from.name == "ppo_256_steps.zip"
    header2, rows2, text = read_progress(log)
    assert text.count("time/total_timesteps") == 1  # one header
    assert header2[: len(header)] == header
    assert steps_of(rows2) == [128, 256, 384]
    assert rows2[:2] == [dict(r, **{k: "" for k in header2[len(header):]}) for r in rows]


def test_continue_progress_csv_drops_rows_after_the_checkpoint(tmp_path):
    log = tmp_path / "progress.csv"
    log.write_text("a,time/total_timesteps\n1,100\n2,200\n3,300\n")
    assert continue_progress_csv(log, upto=200) == (1, 0)
    assert log.read_text() == "a,time/total_timesteps\n1,100\n2,200\n"
    # A CSV still in the old place (tb/) seeds an empty one.
    legacy = tmp_path / "legacy.csv"
    legacy.write_text("time/total_timesteps\n50\n")
    log.write_text("")
    assert continue_progress_csv(log, upto=200, legacy=legacy) == (0, 0)
    assert log.read_text() == "time/total_timesteps\n50\n"


@pytest.mark.parametrize("body, damaged", [
    ("1,100\n2,200\n3,3", 1),               # the last write cut off mid-row
    ("1,100\n2,200\n3\n", 1),               # a row with too few fields
    ("1,100\n\x00\x13,zz\n2,200\n", 1),     # bytes that are not a logged row
    ("1,100\n2,200\n2,2\n", 1),             # a step that does not go on
    ("1,100\n2,200\n3,inf\n", 1),
])
def test_continue_progress_csv_drops_damaged_rows_and_keeps_the_good_ones(tmp_path, body,
                                                                          damaged):
    log = tmp_path / "progress.csv"
    log.write_text("a,time/total_timesteps\n" + body)
    assert continue_progress_csv(log, upto=1000) == (0, damaged)
    assert log.read_text() == "a,time/total_timesteps\n1,100\n2,200\n"


@pytest.mark.parametrize("how", ["empty", "bit-flipped", "truncated"])
def test_every_kind_of_damaged_checkpoint_is_named_and_skipped(tmp_path, how, damage):
    st = tiny(tmp_path)
    train(st, **SHORT)
    newest = tmp_path / "checkpoints" / "ppo_256_steps.zip"
    damage(newest, how)
    assert checkpoint_problem(newest) is not None
    with pytest.warns(ResumeWarning, match="ppo_256_steps.zip"):
        assert latest_checkpoint(tmp_path, "ppo").name == "ppo_128_steps.zip"


def test_a_resume_after_a_cut_off_csv_write_keeps_the_history(tmp_path):
    st = tiny(tmp_path)
    train(st, **SHORT)
    log = tmp_path / "logs" / "progress.csv"
    log.write_text(log.read_text() + "0.5,1")  # a kill in the middle of the next row
    with pytest.warns(ResumeWarning, match="damaged row"):
        train(resumed(st, timesteps=384), **SHORT)
    assert steps_of(read_progress(log)[1]) == [128, 256, 384]


def test_continued_csv_keeps_the_header_and_widens_it(tmp_path):
    log = tmp_path / "progress.csv"
    log.write_text("a,time/total_timesteps\n1,100\n")
    fmt = ContinuedCSVOutputFormat(log, append=True)
    fmt.write({"a": 2, "time/total_timesteps": 200}, {}, 200)
    fmt.write({"a": 3, "time/total_timesteps": 300, "b": 9}, {}, 300)
    fmt.close()
    assert log.read_text() == "a,time/total_timesteps,b\n1,100,\n2,200,\n3,300,9\n"
    fresh = ContinuedCSVOutputFormat(log)  # without append: SB3's behaviour, a new file
    fresh.close()
    assert log.read_text() == ""


def test_sac_resume_skips_a_checkpoint_with_a_truncated_replay_buffer(tmp_path):
    st = TrainSettings(driver=DRIVER, algo="sac", timesteps=64, n_envs=2, batch_size=32,
                       checkpoint_every=32, out=str(tmp_path), progress=False,
                       warm_start="none")
    train(st, **SHORT)
    newest, older = checkpoints(tmp_path, "sac")
    assert replay_buffer_path(newest, "sac").name == "sac_replay_buffer_64_steps.pkl"
    truncate(replay_buffer_path(newest, "sac"))
    with pytest.warns(ResumeWarning, match="sac_replay_buffer_64_steps.pkl"):
        again = train(resumed(st, timesteps=96), **SHORT)
    assert again.resumed_from == older and again.timesteps == 96
