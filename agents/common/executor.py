"""Independent tasks -- one per person, or per driver and advisor -- run serially or on Ray.

Personalisation and evaluation are embarrassingly parallel: one surrogate, one advisor, one
report per person; one set of rollouts per driver and advisor. This module is the one place
that runs such tasks, for ``scripts/personalise.py`` and ``scripts/evaluate.py``:

* a :class:`Task` is plain data: a name (the person, ``OUT/<name>``), the function to run by
  its import name (:func:`resolve`), its keyword arguments (small, picklable), and optionally
  its output folder, the file whose presence there marks it done, and a log file that takes
  its printed output;
* :func:`run_tasks` runs them with the ``serial`` executor (one after the other, in this
  process) or the ``ray`` executor (one Ray task each, on a local Ray started and stopped
  here, or on a running cluster given by its address); both call :func:`execute` on every
  task, so a task computes the same thing either way;
* every task pins its own threads (:func:`pinned_threads`: torch, numba, the BLAS and
  OpenMP pools) to ``threads`` -- two tasks on one node do not fight over its cores, and a
  serial run uses the same thread counts as a parallel one;
* one progress bar over the tasks; a task that raises is a failed :class:`TaskResult` with
  its error and traceback, and the others go on; a task whose ``done`` file exists is skipped
  unless ``force``;
* a task that ran on another node than the caller's sends its output folder back as a zip
  (:func:`pack_folder`), unpacked into the same place here: the outputs end up where a
  serial run writes them, with or without a shared file system.

Ray is an optional extra (``pip install -e '.[ray]'``); only the ``ray`` executor imports it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.util
import io
import os
import socket
import sys
import tempfile
import time
import traceback
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

EXECUTORS = ("serial", "ray")
"""The executors :func:`run_tasks` knows."""

POOL_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
"""Environment variables that size the OpenMP, MKL and OpenBLAS thread pools; set around each
task for the processes it starts (``SubprocVecEnv`` workers)."""

THREAD_ENV_VARS = (*POOL_ENV_VARS, "NUMBA_NUM_THREADS")
""":data:`POOL_ENV_VARS` and numba's: set for every Ray worker when it starts, before those
libraries read them. (Not changed within a process: numba refuses a new
``NUMBA_NUM_THREADS`` once its threads run; :func:`numba.set_num_threads` pins it there.)"""

RAY_INSTALL_HINT = ("the ray executor needs Ray, an optional extra of koopenv: "
                    "pip install -e '.[ray]' (from the checkout)")
"""What a ``ray`` run without Ray installed says."""

RAY_NICENESS = {"RAY_worker_niceness": "0"}
"""Niceness of the workers of a Ray started here: 0, that of a serial run (Ray's default, 15,
lets every other process on the machine go first; on a node of its own that makes no
difference, on a shared one it starves the tasks)."""

ADDRESS_TIMEOUT_S = 5.0
"""How long :func:`check_address` waits for a cluster's port to answer [s]."""

RAY_CLIENT_PORT = 10001
"""Port of a ``ray://host`` address without one (Ray client's default) [-]."""

SCRIPT_PREFIX = "scripts."
"""A :attr:`Task.func` module starting with this names a file of the checkout's ``scripts/``
folder (``scripts.personalise`` -> ``scripts/personalise.py``), not an installed module."""


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of independent work."""

    name: str
    """Who or what the task is for (a person: also its folder ``OUT/<name>``)."""
    func: str
    """The function, ``"module:function"`` (:func:`resolve`)."""
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Its keyword arguments: plain, picklable and small (they travel to the worker)."""
    out: str | None = None
    """Its output folder, relative to the caller's working directory or absolute (sent back
    when the task ran on another node)."""
    done: str | None = None
    """File in ``out`` whose presence means the task is done (a rerun skips it)."""
    log: str | None = None
    """File in ``out`` that takes what the task prints (standard output and error)."""


@dataclasses.dataclass
class TaskResult:
    """What became of one task."""

    name: str
    """The task's name."""
    status: str
    """``"done"``, ``"failed"`` or ``"skipped"`` (its ``done`` file existed)."""
    value: Any = None
    """What the function returned (None unless done)."""
    error: str = ""
    """``Type: message`` of what it raised (failed tasks)."""
    traceback: str = ""
    """The traceback of that error."""
    wall_s: float = 0.0
    """Wall time of the task on its worker [s]."""
    cpu_s: float = 0.0
    """CPU time of the worker's process during the task [s] (all its threads; what the task
    costs, whatever else shared the cores)."""
    node: str = ""
    """Host name of the machine that ran it."""
    files: bytes | None = dataclasses.field(default=None, repr=False)
    """The output folder as a zip, when the task ran on another node (unpacked by
    :func:`run_tasks`, then dropped)."""

    @property
    def ok(self) -> bool:
        """True unless the task failed."""
        return self.status != "failed"


def resolve(func: str) -> Callable[..., Any]:
    """The function a :attr:`Task.func` names: ``"package.module:function"`` of an installed
    module, or ``"scripts.<name>:function"`` of ``scripts/<name>.py`` in the checkout the
    project is installed from (loaded once per process).

    :raises ValueError: on a name without ``:``
    :raises ImportError, AttributeError: where the module or function is not there
    """
    module, sep, attr = func.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"task function {func!r}: expected 'module:function'")
    if module.startswith(SCRIPT_PREFIX):
        mod = _load_script(module[len(SCRIPT_PREFIX):])
    else:
        mod = importlib.import_module(module)
    return getattr(mod, attr)


def _load_script(name: str) -> Any:
    from agents.cli import SCRIPTS_DIR

    key = f"koopenv_scripts.{name}"
    if key in sys.modules:
        return sys.modules[key]
    path = SCRIPTS_DIR / f"{name}.py"
    if not path.is_file():
        raise ImportError(f"script {path} not found (tasks of scripts/ need the source "
                          "checkout, installed with pip install -e .)")
    spec = importlib.util.spec_from_file_location(key, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[key] = mod  # dataclasses of the script look their module up
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[key]
        raise
    return mod


@contextlib.contextmanager
def pinned_threads(threads: int) -> Iterator[None]:
    """Within the block: torch and numba use ``threads`` threads, and so do the OpenMP/BLAS
    pools already loaded (threadpoolctl: numpy's OpenBLAS sizes its pool at import, and a
    reduction over another number of threads adds in another order) and the processes started
    meanwhile
    (:data:`POOL_ENV_VARS`); the previous settings come back after.

    :param threads: threads of the task (>= 1)
    """
    import numba
    import torch

    threads = max(int(threads), 1)
    saved_env = {k: os.environ.get(k) for k in POOL_ENV_VARS}
    saved = (torch.get_num_threads(), numba.get_num_threads())
    for k in POOL_ENV_VARS:
        os.environ[k] = str(threads)
    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    from threadpoolctl import threadpool_limits

    try:
        with threadpool_limits(limits=threads):
            yield
    finally:
        torch.set_num_threads(saved[0])
        numba.set_num_threads(saved[1])
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def _captured(path: Path | None) -> Iterator[None]:
    """Standard output and error of the block into ``path`` (appended), if given."""
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f, contextlib.redirect_stdout(f), \
            contextlib.redirect_stderr(f):
        yield


@contextlib.contextmanager
def _working_dir(path: str | None) -> Iterator[str | None]:
    """Within the block the working directory is ``path``; where it is None, a fresh
    temporary folder (removed after). Yields the folder."""
    import shutil

    before = os.getcwd()
    scratch = None
    if path is None:
        scratch = tempfile.mkdtemp(prefix="koopenv-task-")
        path = scratch
    os.chdir(path)
    try:
        yield path
    finally:
        os.chdir(before)
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def execute(task: Task, threads: int = 1, *, cwd: str | None = None,
            send_back: bool = False) -> TaskResult:
    """Run one task here, with its threads pinned and its output captured; never raises for
    the task's own errors (they become a failed result).

    Both executors call this for every task (the ``ray`` one inside a Ray worker), so a task
    runs the same code either way.

    :param task: the task
    :param threads: threads it may use (:func:`pinned_threads`)
    :param cwd: working directory of the task (the caller's, where it exists on this node);
        None: a fresh temporary folder, removed after
    :param send_back: pack the task's output folder into the result (:func:`pack_folder`),
        for a caller on another node
    :return: its result
    """
    t0, c0 = time.perf_counter(), time.process_time()
    status, value, error, tb, files = "done", None, "", "", None
    with _working_dir(cwd):
        log = Path(task.out) / task.log if task.out and task.log else None
        try:
            with pinned_threads(threads), _captured(log):
                value = resolve(task.func)(**task.kwargs)
        except (Exception, SystemExit) as err:  # a task's SystemExit is its error message
            status, error, tb = "failed", f"{type(err).__name__}: {err}", traceback.format_exc()
            if log is not None:
                with contextlib.suppress(OSError), open(log, "a", encoding="utf-8") as f:
                    f.write(tb)
        if send_back and task.out and Path(task.out).is_dir():
            files = pack_folder(Path(task.out))
    return TaskResult(task.name, status, value, error, tb, time.perf_counter() - t0,
                      time.process_time() - c0, socket.gethostname(), files)


def pack_folder(folder: Path) -> bytes:
    """Every file under ``folder`` as a zip (paths relative to it)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(folder).as_posix())
    return buf.getvalue()


def unpack_folder(data: bytes, folder: Path) -> None:
    """The files of a :func:`pack_folder` zip into ``folder`` (replacing files of the same
    name).

    :raises ValueError: on a member that would land outside ``folder``
    """
    folder.mkdir(parents=True, exist_ok=True)
    root = folder.resolve()
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        for name in z.namelist():
            target = (folder / name).resolve()
            if root != target and root not in target.parents:
                raise ValueError(f"unpack_folder: {name!r} lies outside {folder}")
        z.extractall(folder)


def require_ray() -> Any:
    """The ``ray`` module.

    :raises SystemExit: where Ray is not installed, saying how to install it
    """
    try:
        import ray
    except ImportError:
        raise SystemExit(RAY_INSTALL_HINT) from None
    return ray


def check_address(address: str, timeout_s: float = ADDRESS_TIMEOUT_S) -> None:
    """Fail fast where a cluster address (``host:port`` or ``ray://host[:port]``) does not
    answer; ``auto`` and other forms are left to Ray.

    :raises SystemExit: naming the address, when nothing listens there
    """
    text = address.strip()
    client = text.startswith("ray://")
    hostport = text[len("ray://"):] if client else text
    host, sep, port = hostport.rpartition(":")
    if not sep:
        if not client:
            return
        host, port = hostport, str(RAY_CLIENT_PORT)
    if not host or not port.isdigit():
        raise SystemExit(f"--address {address!r}: expected host:port, ray://host:port or auto")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as err:
        raise SystemExit(f"--address {address}: no Ray cluster answers there ({err}); start "
                         "one with 'ray start --head' on the head node, or leave --address "
                         "out for a local Ray") from None


@contextlib.contextmanager
def ray_session(address: str | None = None, *, threads: int = 1) -> Iterator[Any]:
    """Ray for the block: joined at ``address`` (a running cluster; left running after), or
    started here on this machine and stopped after (``address`` None: always a Ray of its
    own, never a cluster already running here). Already initialised
    in this process: used as it is. Workers start with :data:`THREAD_ENV_VARS` set to
    ``threads`` and, for a local Ray, this process's ``KOOPENV_CACHE_DIR`` and
    :data:`RAY_NICENESS`.

    :raises SystemExit: Ray not installed, or the address unreachable
    """
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    env = {k: str(max(int(threads), 1)) for k in THREAD_ENV_VARS}
    if address is None:
        from koopenv.fileio import CACHE_ENV_VAR

        if os.environ.get(CACHE_ENV_VAR):
            env[CACHE_ENV_VAR] = os.environ[CACHE_ENV_VAR]
    else:
        check_address(address)
    saved = {k: os.environ.get(k) for k in RAY_NICENESS}
    if address is None:
        os.environ.update({k: v for k, v in RAY_NICENESS.items() if saved[k] is None})
    try:
        # "local": a Ray of its own, even where RAY_ADDRESS is set or a cluster started by
        # `ray start` runs on this machine (which ray.init() without an address would join)
        ray.init(address=address or "local", runtime_env={"env_vars": env},
                 include_dashboard=False,
                 logging_level="ERROR", log_to_driver=True)
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = f"--address {address}" if address else "a local Ray"
        raise SystemExit(f"{where}: Ray did not start ({type(err).__name__}: {err})") from None
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
    try:
        yield ray
    finally:
        ray.shutdown()


def run_tasks(tasks: Sequence[Task], *, executor: str = "serial", address: str | None = None,
              threads: int = 1, force: bool = False, progress: bool = True,
              desc: str = "tasks",
              on_result: Callable[[TaskResult], None] | None = None) -> list[TaskResult]:
    """Run ``tasks``; one result per task, in the order given.

    :param tasks: the tasks (distinct names)
    :param executor: ``"serial"`` (in this process, one after the other) or ``"ray"`` (one
        Ray task each, :func:`ray_session`)
    :param address: with ``ray``: a running cluster's address; None: a local Ray
    :param threads: threads per task (:func:`pinned_threads`; a Ray task reserves as many
        CPUs)
    :param force: run tasks whose ``done`` file exists too (else they are skipped)
    :param progress: one progress bar over the tasks
    :param desc: the bar's label
    :param on_result: called with each result as it comes (in the order they finish)
    :raises ValueError: an unknown executor, an address without Ray, repeated names
    :raises SystemExit: Ray missing or unreachable (``ray`` only)
    """
    from koopenv.progress import progress_bar

    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; one of {', '.join(EXECUTORS)}")
    if address and executor != "ray":
        raise ValueError("an address joins a Ray cluster: it needs the ray executor")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise ValueError(f"run_tasks: task names repeat: {names}")
    results: dict[str, TaskResult] = {}
    todo = []
    for t in tasks:
        if not force and t.out and t.done and (Path(t.out) / t.done).is_file():
            results[t.name] = TaskResult(t.name, "skipped")
        else:
            todo.append(t)
    bar = progress_bar(total=len(tasks), desc=desc, unit="task", disable=not progress)
    bar.update(len(tasks) - len(todo))
    failed = 0

    def finish(res: TaskResult) -> None:
        nonlocal failed
        results[res.name] = res
        failed += not res.ok
        bar.set_postfix_str(f"{res.name} {res.status}" + (f", {failed} failed" if failed
                                                           else ""), refresh=False)
        bar.update(1)
        if on_result is not None:
            on_result(res)

    try:
        if todo and executor == "serial":
            cwd = os.getcwd()
            for t in todo:
                finish(execute(t, threads, cwd=cwd))
        elif todo:
            with ray_session(address, threads=threads) as ray:
                for res in _ray_results(ray, todo, threads):
                    finish(res)
    finally:
        bar.close()
    return [results[n] for n in names]


def _ray_results(ray: Any, tasks: Sequence[Task], threads: int) -> Iterator[TaskResult]:
    """Submit every task, yield their results as they finish; outputs of tasks that ran on
    another node are unpacked here."""
    here = ray.get_runtime_context().get_node_id()
    cwd = os.getcwd()
    remote = ray.remote(num_cpus=max(int(threads), 1), max_retries=0)(_ray_execute)
    pending = {remote.remote(t, threads, cwd, here): t for t in tasks}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        ref = ready[0]
        task = pending.pop(ref)
        try:
            res = ray.get(ref)
        except Exception as err:  # the worker died (killed, out of memory), not the task
            res = TaskResult(task.name, "failed", error=f"{type(err).__name__}: {err}",
                             traceback=str(err))
        if res.files is not None and task.out:
            unpack_folder(res.files, Path(task.out))
            res.files = None
        yield res


def _ray_execute(task: Task, threads: int, cwd: str, caller_node: str) -> TaskResult:
    """:func:`execute` inside a Ray worker, in the caller's working directory where this node
    has it (the caller's node, or a shared file system), else in a temporary folder; on
    another node than the caller's, the outputs are sent back."""
    import ray

    same = ray.get_runtime_context().get_node_id() == caller_node
    return execute(task, threads, cwd=cwd if same or os.path.isdir(cwd) else None,
                   send_back=not same)


def add_executor_arguments(parser: Any, *, what: str = "task") -> Any:
    """``--executor``, ``--address`` and ``--task-threads`` on an argparse parser.

    :param parser: an :class:`argparse.ArgumentParser`
    :param what: what one task is, for the help (``"person"``)
    :return: the parser
    """
    parser.add_argument("--executor", choices=EXECUTORS, default="serial",
                        help=f"run one {what} after the other here, or one Ray task per "
                             f"{what} (needs pip install -e '.[ray]')")
    parser.add_argument("--address", default=None,
                        help="with --executor ray: address of a running Ray cluster to join "
                             "(host:port, ray://host:port or auto); default: a local Ray "
                             "started and stopped by this run")
    parser.add_argument("--task-threads", type=int, default=1,
                        help=f"threads per {what} (torch, numba, BLAS); a Ray task reserves "
                             "as many CPUs")
    return parser


def check_executor_arguments(executor: str, address: str | None, threads: int) -> None:
    """Refuse inconsistent executor options (before any work).

    :raises SystemExit: an address without ``--executor ray``, fewer than 1 thread,
        ``ray`` without Ray installed, or an address where nothing answers
        (:func:`check_address`)
    """
    if threads < 1:
        raise SystemExit("--task-threads must be at least 1")
    if address and executor != "ray":
        raise SystemExit("--address joins a Ray cluster: give --executor ray too")
    if executor == "ray":
        require_ray()
        if address:
            check_address(address)


def results_table(results: Sequence[TaskResult]) -> str:
    """A Markdown table of the results: name, status, wall and CPU time, node, error."""
    lines = ["| task | status | wall time [s] | CPU time [s] | node | error |",
             "|---|---|---|---|---|---|"]
    for r in results:
        wall, cpu = ((f"{r.wall_s:.0f}", f"{r.cpu_s:.0f}") if r.status != "skipped"
                     else ("–", "–"))
        err = r.error.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {r.name} | {r.status} | {wall} | {cpu} | {r.node or '–'} | "
                     f"{err or '–'} |")
    return "\n".join(lines)


def failure_summary(results: Sequence[TaskResult]) -> str | None:
    """One line naming every failed task and its error; None where none failed."""
    bad = [r for r in results if not r.ok]
    if not bad:
        return None
    return (f"{len(bad)} of {len(results)} task(s) failed: "
            + "; ".join(f"{r.name}: {r.error}" for r in bad))
