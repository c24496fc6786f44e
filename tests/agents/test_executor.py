"""agents.common.executor without Ray: the serial executor's failures, skips, thread pinning
and outputs sent back; the scripts' checks of --drivers, --logs-dir and the executor options."""

from __future__ import annotations

import importlib.util
import json
import socket
import sys
from pathlib import Path

import pytest

from agents.common import executor
from agents.common.executor import Task, TaskResult, run_tasks

ROOT = Path(__file__).resolve().parents[2]
HERE = __name__
"""This module's import name: the tasks below name their functions by it."""


def square(x: int) -> int:
    """A task that works."""
    return x * x


def fail_if_negative(x: int) -> int:
    """A task that raises for a negative ``x``, after printing something."""
    print(f"working on {x}")
    if x < 0:
        raise ValueError(f"negative input {x}")
    return x


def write_outputs(out: str, text: str) -> str:
    """A task that writes a file in its output folder, relative to its working directory."""
    Path(out, "sub").mkdir(parents=True, exist_ok=True)
    Path(out, "sub", "result.txt").write_text(text)
    Path(out, "summary.json").write_text(json.dumps({"text": text}))
    return text


def thread_counts() -> tuple[int, int]:
    """torch's and numba's thread counts inside the task."""
    import numba
    import torch

    return torch.get_num_threads(), numba.get_num_threads()


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_under_test",
                                                  ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_a_failed_task_is_named_and_the_others_keep_their_results():
    tasks = [Task(f"t{x}", f"{HERE}:fail_if_negative", {"x": x}) for x in (1, -2, 3)]
    seen = []
    results = run_tasks(tasks, progress=False, on_result=seen.append)
    assert [r.name for r in results] == ["t1", "t-2", "t3"]
    assert [r.status for r in results] == ["done", "failed", "done"]
    assert [r.value for r in results] == [1, None, 3]
    bad = results[1]
    assert not bad.ok and bad.error == "ValueError: negative input -2"
    assert "fail_if_negative" in bad.traceback
    assert len(seen) == 3
    summary = executor.failure_summary(results)
    assert summary.startswith("1 of 3 task(s) failed") and "t-2: ValueError" in summary
    assert executor.failure_summary(results[:1]) is None
    table = executor.results_table(results)
    assert "| t-2 | failed |" in table and "| t1 | done |" in table


def test_a_task_s_output_goes_to_its_log_and_the_error_with_it(tmp_path):
    task = Task("p", f"{HERE}:fail_if_negative", {"x": -1}, out=str(tmp_path / "p"),
                log="run.log")
    (res,) = run_tasks([task], progress=False)
    log = (tmp_path / "p" / "run.log").read_text()
    assert res.status == "failed"
    assert "working on -1" in log and "ValueError: negative input -1" in log


def test_a_rerun_skips_tasks_whose_done_file_exists_unless_forced(tmp_path):
    tasks = [Task(name, f"{HERE}:write_outputs", {"out": str(tmp_path / name), "text": name},
                  out=str(tmp_path / name), done="summary.json") for name in ("a", "b")]
    first = run_tasks(tasks, progress=False)
    assert [r.status for r in first] == ["done", "done"]
    (tmp_path / "b" / "summary.json").unlink()  # b did not finish last time
    again = run_tasks(tasks, progress=False)
    assert [r.status for r in again] == ["skipped", "done"]
    assert again[0].ok and again[0].value is None
    forced = run_tasks(tasks, progress=False, force=True)
    assert [r.status for r in forced] == ["done", "done"]


def test_tasks_run_with_their_threads_pinned_and_the_process_s_come_back():
    import numba
    import torch

    before = (torch.get_num_threads(), numba.get_num_threads())
    (res,) = run_tasks([Task("t", f"{HERE}:thread_counts")], threads=1, progress=False)
    assert res.value == (1, 1)
    assert (torch.get_num_threads(), numba.get_num_threads()) == before


def test_outputs_of_a_task_elsewhere_come_back_into_the_same_folder(tmp_path, monkeypatch):
    """A task on another node runs in a scratch folder and sends its outputs back
    (:func:`executor.execute` with ``send_back``), unpacked where a serial run writes them."""
    monkeypatch.chdir(tmp_path)
    task = Task("p1", f"{HERE}:write_outputs", {"out": "runs/p1", "text": "hello"},
                out="runs/p1")
    res = executor.execute(task, cwd=None, send_back=True)
    assert res.ok and res.files is not None
    assert not (tmp_path / "runs").exists()  # it ran elsewhere
    executor.unpack_folder(res.files, Path(task.out))
    assert (tmp_path / "runs/p1/sub/result.txt").read_text() == "hello"
    assert json.loads((tmp_path / "runs/p1/summary.json").read_text()) == {"text": "hello"}


def test_unpack_refuses_members_outside_the_folder(tmp_path):
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("../escape.txt", "x")
    with pytest.raises(ValueError, match="outside"):
        executor.unpack_folder(buf.getvalue(), tmp_path / "out")
    assert not (tmp_path / "escape.txt").exists()


def test_bad_task_specifications_and_executor_options_are_refused():
    with pytest.raises(ValueError, match="module:function"):
        executor.resolve("no_colon")
    with pytest.raises(ValueError, match="unknown executor"):
        run_tasks([], executor="dask")
    with pytest.raises(ValueError, match="repeat"):
        run_tasks([Task("a", f"{HERE}:square", {"x": 1})] * 2, progress=False)
    with pytest.raises(SystemExit, match="--executor ray too"):
        executor.check_executor_arguments("serial", "localhost:6379", 1)
    with pytest.raises(SystemExit, match="at least 1"):
        executor.check_executor_arguments("serial", None, 0)


def test_ray_missing_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(SystemExit, match=r"pip install -e '\.\[ray\]'"):
        executor.check_executor_arguments("ray", None, 1)
    with pytest.raises(SystemExit, match="needs Ray"):
        run_tasks([Task("a", f"{HERE}:square", {"x": 2})], executor="ray", progress=False)


def test_an_unreachable_address_is_named():
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SystemExit, match=f"127.0.0.1:{port}: no Ray cluster answers"):
        executor.check_address(f"127.0.0.1:{port}", timeout_s=1.0)
    with pytest.raises(SystemExit, match="expected host:port"):
        executor.check_address("ray://host:port")
    executor.check_address("auto")  # left to Ray


def test_driver_ranges_parse_and_bad_ones_are_refused():
    parse = _script("personalise").parse_driver_ranges
    assert parse("1-4,7") == [1, 2, 3, 4, 7]
    assert parse(" 3 , 1-2,2 ") == [1, 2, 3]
    assert parse("1-18") == list(range(1, 19))
    for bad, msg in (("0-3", "no study person 0"), ("17-19", "no study person 19"),
                     ("4-2", "backwards"), ("a", "not an id"), ("1,,2", "not an id"),
                     ("1-", "not an id")):
        with pytest.raises(SystemExit, match=msg):
            parse(bad)


def test_several_people_fail_by_name_skip_the_done_and_keep_going(tmp_path):
    """--logs-dir with one person whose logs cannot identify them and one already done: the
    first is named in the exit message and in people.md, the second skipped."""
    logs = tmp_path / "logs"
    (logs / "alice").mkdir(parents=True)
    (logs / "alice" / "trip01.csv").write_text("not,a,log\n1,2,3\n")
    (logs / "bob").mkdir()
    (logs / "bob" / "trip01.csv").write_text("not,a,log\n")
    (logs / "empty").mkdir()  # no log files: not a person
    out = tmp_path / "out"
    (out / "bob").mkdir(parents=True)
    (out / "bob" / "summary.json").write_text(json.dumps({"driver_id": 2}))
    script = _script("personalise")
    with pytest.raises(SystemExit, match=r"1 of 2 task\(s\) failed: alice: SystemExit: "
                                         "cannot personalise from these logs"):
        script.main(["--logs-dir", str(logs), "--out", str(out), "--progress", "false"])
    people = (out / "people.md").read_text()
    assert "| alice | failed |" in people and "| bob | skipped |" in people
    assert "cannot personalise" in (out / "alice" / "personalise.log").read_text()
    assert not (out / "empty").exists()


def test_several_people_options_are_checked_before_any_work(tmp_path):
    script = _script("personalise")
    out = str(tmp_path / "out")
    with pytest.raises(SystemExit, match="no such folder"):
        script.main(["--logs-dir", str(tmp_path / "none"), "--out", out])
    (tmp_path / "empty" / "x").mkdir(parents=True)
    with pytest.raises(SystemExit, match="no subfolder holds log files"):
        script.main(["--logs-dir", str(tmp_path / "empty"), "--out", out])
    with pytest.raises(SystemExit, match="own seat"):
        script.main(["--drivers", "1-2", "--person", "human:1", "--out", out])
    with pytest.raises(SystemExit, match="for several people"):
        script.main(["--logs", "a.csv", "--out", out, "--executor", "ray"])
    with pytest.raises(SystemExit, match="--executor ray too"):
        script.main(["--drivers", "1", "--out", out, "--address", "localhost:1"])
    with pytest.raises(SystemExit):  # argparse: --logs and --drivers exclude each other
        script.main(["--logs", "a.csv", "--drivers", "1", "--out", out])
    assert not Path(out).exists()


def test_task_results_report_ok_for_skipped_and_done():
    assert TaskResult("a", "skipped").ok and TaskResult("a", "done").ok
    assert not TaskResult("a", "failed").ok
