"""The ray executor on a local Ray: the same results as the serial one, failures per task,
threads pinned in the workers. Skipped where Ray is not installed (``pip install -e '.[ray]'``)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pandas as pd
import pytest

ray = pytest.importorskip("ray")

from agents.common.executor import Task, run_tasks  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_under_ray_test",
                                                  ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture()
def local_ray():
    """A local Ray for a test that calls :func:`run_tasks` itself (the scripts' tests start
    and stop their own)."""
    from agents.common.executor import ray_session

    with ray_session(None, threads=1) as r:
        yield r


def test_ray_tasks_fail_by_name_and_pin_their_threads(local_ray):
    """Functions of installed modules (what a worker can import): json.loads fails on bad
    text; torch and numba report the pinned thread count inside the worker."""
    tasks = [Task("good", "json:loads", {"s": "[1, 2]"}),
             Task("bad", "json:loads", {"s": "{"}),
             Task("torch", "torch:get_num_threads"),
             Task("numba", "numba:get_num_threads")]
    res = {r.name: r for r in run_tasks(tasks, executor="ray", threads=1, progress=False)}
    assert res["good"].status == "done" and res["good"].value == [1, 2]
    assert res["bad"].status == "failed" and res["bad"].error.startswith("JSONDecodeError")
    assert res["torch"].value == 1 and res["numba"].value == 1
    assert all(r.node for r in res.values())


@pytest.mark.slow
def test_a_task_on_another_node_sends_its_outputs_back(tmp_path, monkeypatch):
    """Two Ray nodes on this machine, tasks only on the second (the head has no CPUs): their
    output folders come back through :func:`executor.unpack_folder` into the caller's."""
    from ray.cluster_utils import Cluster

    from agents.common import executor

    unpacked = []
    unpack = executor.unpack_folder
    monkeypatch.setattr(executor, "unpack_folder",
                        lambda data, folder: (unpacked.append(str(folder)),
                                              unpack(data, folder)))
    monkeypatch.chdir(tmp_path)
    Path("runs").mkdir()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    try:
        cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address)
        tasks = [Task(f"p{i}", "koopenv.atomic:write_atomic",
                      {"path": f"runs/p{i}.txt", "data": f"person {i}"}, out="runs")
                 for i in range(2)]
        res = run_tasks(tasks, executor="ray", progress=False)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert [r.status for r in res] == ["done", "done"]
    assert unpacked == ["runs", "runs"]
    assert Path("runs/p1.txt").read_text() == "person 1"


def test_evaluate_gives_the_same_tables_serial_and_on_ray(tmp_path):
    """scripts/evaluate.py on two drivers: every row of episodes.csv and results.csv equal,
    exactly, whichever executor ran the pairs."""
    script = _script("evaluate")
    args = ["--advisors", "dp,speed_limit", "--drivers", "17,18", "--episodes", "2",
            "--no-progress"]
    script.main([*args, "--out", str(tmp_path / "serial")])
    script.main([*args, "--out", str(tmp_path / "ray"), "--executor", "ray"])
    for name in ("episodes.csv", "results.csv"):
        a = pd.read_csv(tmp_path / "serial" / name)
        b = pd.read_csv(tmp_path / "ray" / name)
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert len(pd.read_csv(tmp_path / "ray" / "results.csv")) == 6  # 2 advisors + perfect, x2


def test_an_unreachable_address_stops_the_scripts_before_any_work(tmp_path):
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match=f"127.0.0.1:{port}: no Ray cluster answers"):
        _script("personalise").main(["--drivers", "1-2", "--out", str(out), "--executor",
                                     "ray", "--address", f"127.0.0.1:{port}"])
    with pytest.raises(SystemExit, match="no Ray cluster answers"):
        _script("evaluate").main(["--advisors", "dp", "--drivers", "17", "--out", str(out),
                                  "--executor", "ray", "--address", f"127.0.0.1:{port}"])
    assert not out.exists()


@pytest.mark.slow
def test_personalise_gives_the_same_people_serial_and_on_ray(tmp_path):
    """Two study people with a tiny budget: the same surrogate, selection and held-out J
    whether they ran one after the other or as two Ray tasks; a rerun skips both."""
    script = _script("personalise")
    args = ["--drivers", "3,5", "--timesteps", "2048", "--n-envs", "2", "--bc-rounds", "1",
            "--eval-episodes", "2", "--progress", "false"]
    serial = script.main([*args, "--out", str(tmp_path / "serial")])
    on_ray = script.main([*args, "--out", str(tmp_path / "ray"), "--executor", "ray"])
    assert sorted(serial) == sorted(on_ray) == ["p3", "p5"]
    for person in ("p3", "p5"):
        s, r = tmp_path / "serial" / person, tmp_path / "ray" / person
        for name in ("evaluation.csv", "fidelity.csv"):
            pd.testing.assert_frame_equal(pd.read_csv(s / name), pd.read_csv(r / name),
                                          check_exact=True)
        a, b = (json.loads((d / "advisor.json").read_text()) for d in (s, r))
        assert a["selected"] == b["selected"] and a["validation_J"] == b["validation_J"]
        assert serial[person]["fidelity"] == on_ray[person]["fidelity"]
    again = script.main([*args, "--out", str(tmp_path / "ray"), "--executor", "ray"])
    assert sorted(again) == ["p3", "p5"]
    assert "| p3 | skipped |" in (tmp_path / "ray" / "people.md").read_text()
