"""Personalise the speed advisory for one person: logs -> surrogate -> advisor -> report.

    python scripts/personalise.py --logs trips/*.csv --out runs/person7 [--seed 0]

1. **Logs** in the documented schema (``docs/log_schema.md``): any number of trips of one
   person, DP advice and perturbed advice mixed (``docs/identification_protocol.md``). Logs
   that cannot identify how the person answers *changed* advice (one person only, at least
   20 min of data, at least two different advisories) stop here with an error saying what to
   record.
2. **Surrogate**: the person's Koopman model fitted the way the environment's seats are
   (:func:`koopenv.envs.models.fit_seated_model`: advice map, look-ahead by open-loop validation),
   then driven alone over the whole action range (the runaway check). ``OUT/model.npz``,
   with these figures in its metadata (``fidelity_``).
3. **Advisor**: PPO against the surrogate, warm-started by behaviour cloning of the MPC
   advisor that predicts with the same surrogate (``agents.training``); the better of the
   warm start and the fine-tuned PPO by J on the surrogate over validation seeds is shipped
   (:mod:`agents.selection`; ``advisor.json`` names it). ``OUT/advisor.zip``
   and ``OUT/advisor.json`` (read by ``agents.load_advisor(OUT)``), ``OUT/train/`` (logs,
   checkpoints).
4. **Report**: J of the DP advice, the MPC with the surrogate and the personalised advisor
   on the surrogate over held-out episode seeds, trip time, violations, training time, the
   fit's figures: ``OUT/report.md`` and ``OUT/evaluation.csv``. With ``--person`` (a seat
   specification of the real person where one exists: ``human:<id>``, ``module:Class`` of a
   driver object) the same advisors are tried on the person too, with the surrogate's
   closed-loop fidelity against them (``OUT/fidelity.csv``). Each seat's answer to a held
   step of the advice is in the report and ``OUT/step_response.csv``
   (:mod:`agents.common.step_response`).

The defaults take about 2-2.5 minutes on 2 cores (most of it training, with the advice held
8 s as the shipped policies are trained, ``agents/policies/README.md``; ``--warm-start
population`` starts PPO from the shipped population policy instead of the MPC clone).

Several people in one call
--------------------------
::

    python scripts/personalise.py --drivers 1-4,7 --out runs/people [--executor ray]
    python scripts/personalise.py --logs-dir logs --out runs/people [--executor ray]

``--drivers`` takes study people (ids 1..18 as ranges and lists): each person's logs are
recorded first, the way ``scripts/record_protocol.py --driver human:<id>`` records them, into
``OUT/p<id>/logs/``, and the advisors are also tried on the person (``--person human:<id>``).
``--logs-dir DIR`` takes one subfolder of ``DIR`` per person, holding that person's log files
(``*.csv``, ``*.parquet``; the layout ``record_protocol.py`` writes); the subfolder's name is
the person's. Each person is one task (:mod:`agents.common.executor`): one after the other
here (``--executor serial``), or one Ray task each (``--executor ray``, on a local Ray, or on
a running cluster given by ``--address``), each with its own threads pinned
(``--task-threads``). Every person's outputs go to ``OUT/<person>/`` exactly as a run of
that person alone writes them, with what the run printed in ``OUT/<person>/personalise.log``;
``OUT/people.md`` tables how each person went. One progress bar counts the people; a person
who fails is named with the error and the others go on (the exit status is then 1); a rerun
skips the people whose ``summary.json`` exists (``--force`` redoes them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agents.training import SHIPPED_POLICIES, TrainSettings  # noqa: E402
from koopenv.atomic import write_atomic  # noqa: E402


@dataclasses.dataclass(frozen=True)
class PersonaliseSettings:
    """What :func:`main` runs (every field is a command-line option)."""

    logs: tuple[str, ...] = ()
    """The person's log files (CSV or Parquet in the schema), one trip each."""
    out: str = ""
    """Output folder."""
    seed: int = 0
    """Seed of the training (policy initialisation, episodes)."""
    route: str = ""
    """Route JSON the logs were driven on (default: the built-in route)."""
    timesteps: int = TrainSettings.timesteps
    """PPO steps after the warm start [-] (the shipped policies' recipe)."""
    n_envs: int = TrainSettings.n_envs
    """Episodes trained together [-]."""
    bc_rounds: int = TrainSettings.bc_rounds
    """DAgger rounds of the MPC warm start [-]."""
    warm_start: str = "mpc"
    """Where PPO starts: ``"mpc"`` (behaviour cloning of the MPC advisor predicting with the
    surrogate), ``"population"`` (the shipped population policy, ``agents/policies``: how
    the shipped personalised policies are trained) or the path of a policy zip."""
    eval_episodes: int = 8
    """Held-out episodes per advisor in the report [-]."""
    eval_seed: int = 5000
    """First held-out episode seed of the report (no fit or training uses seeds from here)."""
    person: str = ""
    """Optional: the real person's seat, to try the advisors and the surrogate's fidelity on
    (``human:<id>``, or ``package.module:Class`` of a driver object built without arguments)."""
    progress: bool = True
    """Progress bars."""
    drivers: str = ""
    """Several study people instead of ``--logs`` (``1-18``, ``1-4,7``): each person's
    protocol trips are recorded into ``OUT/p<id>/logs`` and personalised into ``OUT/p<id>``."""
    logs_dir: str = ""
    """Several people instead of ``--logs``: a folder with one subfolder of log files per
    person, personalised into ``OUT/<subfolder>``."""
    executor: str = "serial"
    """How the people of ``--drivers``/``--logs-dir`` run: ``serial`` or ``ray``."""
    address: str | None = None
    """With ``--executor ray``: a running Ray cluster's address (default: a local Ray)."""
    task_threads: int = 1
    """Threads of each person's task [-]."""
    force: bool = False
    """Redo people whose outputs exist (else a rerun skips them)."""


BATCH_FIELDS = ("drivers", "logs_dir", "executor", "address", "task_threads", "force")
"""Settings of a run of several people, not of any one person's run."""

PERSON_LOG = "personalise.log"
"""What a person's task printed, in ``OUT/<person>/`` (runs of several people)."""

DONE_FILE = "summary.json"
"""The file a person's run writes last: where it exists, a rerun skips the person."""

LOG_SUFFIXES = (".csv", ".parquet")
"""Log files a ``--logs-dir`` subfolder may hold."""


def parse_args(argv=None) -> PersonaliseSettings:
    from agents.common import add_settings_arguments
    from agents.common.executor import add_executor_arguments

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--logs", nargs="+", help="the person's log files")
    who.add_argument("--drivers", help="several study people instead: ids 1..18 as ranges "
                                       "and lists (1-18, 1-4,7), logs recorded for each")
    who.add_argument("--logs-dir", help="several people instead: a folder with one subfolder "
                                        "of log files per person")
    p.add_argument("--out", required=True,
                   help="output folder (of several people: OUT/<person> each)")
    add_executor_arguments(p, what="person")
    add_settings_arguments(p, PersonaliseSettings,
                           skip=("logs", "out", "drivers", "logs_dir", "executor", "address",
                                 "task_threads"),
                           types={"progress": _bool})
    ns = vars(p.parse_args(argv))
    ns["logs"] = tuple(ns["logs"] or ())
    ns["drivers"] = ns["drivers"] or ""
    ns["logs_dir"] = ns["logs_dir"] or ""
    return PersonaliseSettings(**ns)


def parse_driver_ranges(text: str) -> list[int]:
    """Study driver ids from ``"1-18"``, ``"1-4,7,9-10"`` (sorted, each once).

    :raises SystemExit: on a malformed entry or an id outside the study
    """
    from koopenv.envs.models import N_STUDY_DRIVERS

    ids: set[int] = set()
    for part in (x.strip() for x in text.split(",")):
        lo, sep, hi = part.partition("-")
        if not (lo.strip().isdigit() and (not sep or hi.strip().isdigit())):
            raise SystemExit(f"--drivers {text!r}: {part!r} is not an id or a range a-b "
                             f"(study ids 1..{N_STUDY_DRIVERS}, e.g. 1-18 or 1-4,7)")
        a, b = int(lo), int(hi) if sep else int(lo)
        if a > b:
            raise SystemExit(f"--drivers {text!r}: the range {part!r} runs backwards")
        bad = [i for i in (a, b) if not 1 <= i <= N_STUDY_DRIVERS]
        if bad:
            raise SystemExit(f"--drivers {text!r}: no study person {bad[0]}; the study's ids "
                             f"are 1..{N_STUDY_DRIVERS}")
        ids.update(range(a, b + 1))
    return sorted(ids)


def person_logs(folder: Path) -> list[str]:
    """The log files of one person's folder (:data:`LOG_SUFFIXES`), sorted by name."""
    return sorted(str(p) for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in LOG_SUFFIXES)


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def stage(text: str) -> None:
    print(f"\n== {text}", flush=True)


def main(argv=None) -> dict:
    """Personalise one person (``--logs``: returns the summary) or several (``--drivers``,
    ``--logs-dir``: returns ``{person: summary}`` of those done now or before).

    :raises SystemExit: bad input; with several people, when any of them failed (after the
        others ran; their names and errors in the message and ``OUT/people.md``)
    """
    st = parse_args(argv)
    if st.drivers or st.logs_dir:
        return run_people(st)
    if st.executor != "serial" or st.address or st.force:
        raise SystemExit("--executor, --address and --force are for several people "
                         "(--drivers or --logs-dir); --logs personalises one person here")
    return personalise(dataclasses.asdict(st))


def people_tasks(st: PersonaliseSettings) -> list:
    """One :class:`agents.common.executor.Task` per person of ``--drivers``/``--logs-dir``.

    :raises SystemExit: on a bad ``--drivers`` or ``--logs-dir``, or ``--person`` with several
        people
    """
    from agents.common.executor import Task

    if st.person:
        raise SystemExit("--person names one person's seat; with --drivers each person is "
                         "tried on their own seat (human:<id>), with --logs-dir on none")
    base = {k: v for k, v in dataclasses.asdict(st).items() if k not in BATCH_FIELDS}
    base["progress"] = False
    out = Path(st.out)
    people: list[tuple[str, dict, str | None]] = []
    if st.drivers:
        for i in parse_driver_ranges(st.drivers):
            folder = out / f"p{i}"
            people.append((f"p{i}", {**base, "out": str(folder), "person": f"human:{i}"},
                           f"human:{i}"))
    else:
        root = Path(st.logs_dir)
        if not root.is_dir():
            raise SystemExit(f"--logs-dir {root}: no such folder")
        for sub in sorted(p for p in root.iterdir() if p.is_dir()):
            files = person_logs(sub)
            if files:
                people.append((sub.name, {**base, "out": str(out / sub.name),
                                          "logs": files}, None))
        if not people:
            raise SystemExit(f"--logs-dir {root}: no subfolder holds log files "
                             f"({', '.join(LOG_SUFFIXES)}); expected one subfolder per person")
    return [Task(name, "scripts.personalise:personalise",
                 {"settings": settings, "record": record},
                 out=settings["out"], done=DONE_FILE, log=PERSON_LOG)
            for name, settings, record in people]


def run_people(st: PersonaliseSettings) -> dict:
    """Personalise every person of ``--drivers``/``--logs-dir`` with the chosen executor."""
    from agents.common.executor import (
        check_executor_arguments,
        failure_summary,
        results_table,
        run_tasks,
    )

    check_executor_arguments(st.executor, st.address, st.task_threads)
    tasks = people_tasks(st)
    skipped = [t.name for t in tasks
               if not st.force and (Path(t.out) / DONE_FILE).is_file()]
    if skipped:
        print(f"skipping {', '.join(skipped)}: {DONE_FILE} exists (--force to redo)",
              flush=True)
    print(f"personalising {len(tasks) - len(skipped)} of {len(tasks)} people with the "
          f"{st.executor} executor" + (f" at {st.address}" if st.address else "")
          + f"; each person's output in {st.out}/<person>/{PERSON_LOG}", flush=True)
    t0 = time.perf_counter()
    results = run_tasks(tasks, executor=st.executor, address=st.address,
                        threads=st.task_threads, force=st.force, progress=st.progress,
                        desc="people")
    wall = time.perf_counter() - t0
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    table = results_table(results)
    write_atomic(out / "people.md", "# People personalised\n\n" + table + "\n\n"
                 + f"{st.executor} executor, {wall:.0f} s wall time in all.\n")
    print(table, f"\n{wall:.0f} s wall time ({st.executor})", flush=True)
    done = {}
    for t, r in zip(tasks, results, strict=True):
        summary = Path(t.out) / DONE_FILE
        if r.ok and summary.is_file():
            done[t.name] = json.loads(summary.read_text())
    failed = failure_summary(results)
    if failed:
        logs = ", ".join(f"{t.out}/{PERSON_LOG}" for t, r in zip(tasks, results, strict=True)
                         if not r.ok)
        raise SystemExit(f"{failed} (logs: {logs}); the others' results are in {st.out}")
    return done


def record_person(person: str, folder: Path) -> list[str]:
    """A study person's protocol trips, recorded the way ``scripts/record_protocol.py``
    does, into ``folder`` (kept where its ``trips.json`` exists); the log files."""
    from agents.common.executor import resolve

    if not (folder / "trips.json").is_file():
        resolve("scripts.record_protocol:main")(["--driver", person, "--out", str(folder)])
    return sorted(str(p) for p in folder.glob("trip*.csv"))


def personalise(settings: dict, record: str | None = None) -> dict:
    """One person's run, from its settings (the fields of :class:`PersonaliseSettings`): the
    function every person's task runs, with either executor.

    :param settings: the settings, as a dict (plain data: it travels to Ray workers)
    :param record: a study person (``human:<id>``) whose logs are recorded first, into
        ``OUT/logs``, and used instead of ``settings["logs"]``
    :return: the summary (also ``OUT/summary.json``)
    """
    st = PersonaliseSettings(**{**settings, "logs": tuple(settings.get("logs", ()))})
    if record:
        st = dataclasses.replace(st, logs=tuple(record_person(record, Path(st.out) / "logs")))
    return personalise_settings(st)


def personalise_settings(st: PersonaliseSettings) -> dict:
    """One person's run: logs -> surrogate -> advisor -> report (the module docstring)."""
    from agents.baselines import DPAdvisor
    from agents.common.advisors import ADVISOR_META, load_advisor
    from agents.common.fidelity import acceptance, compare_seats, rollout_rows, runaway_check
    from agents.common.step_response import for_table
    from agents.mpc import MPCAdvisor
    from agents.selection import select_run_policy
    from agents.training import train
    from koopenv.data import LogValidationError, load_logs
    from koopenv.data.identification import IdentificationError, check_identification
    from koopenv.envs import models
    from koopenv.envs.seat_specs import parse_seat

    t_start = time.perf_counter()
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    route = models.resolve_route(st.route or None)
    config = {"route": st.route} if st.route else {}

    stage(f"1/4 logs: {len(st.logs)} file(s)")
    missing = [p for p in st.logs if not Path(p).is_file()]
    if missing:
        raise SystemExit(f"--logs: no such file(s): {', '.join(missing)}")
    try:
        logs = load_logs(list(st.logs), route=route)
        check = check_identification(logs, route)
    except (LogValidationError, IdentificationError) as err:
        raise SystemExit(f"cannot personalise from these logs: {err}") from None
    print(f"driver {check.driver_id}: {check.n_trips} trips, {check.fit_minutes:.0f} min of "
          f"advisory-response data, advice differs by up to {check.advice_spread_mps:.1f} m/s")

    stage("2/4 surrogate: fit and runaway check")
    t0 = time.perf_counter()
    model = models.fit_seated_model(logs, [check.driver_id], route=route)
    fit_s = time.perf_counter() - t0
    model_path = out / "model.npz"
    runaway = runaway_check([check.driver_id], [-1.0, -0.5, 0.0, 0.5, 1.0], [st.eval_seed],
                            surrogate=lambda i: model, **config)
    model.fidelity_ = {
        "open_loop_rmse_mps": model.advice_map_rmse_,
        "open_loop_rmse_without_map_mps": model.advice_map_rmse_start_,
        "runaway_max_over_limit_mps": float(runaway.max_over_limit_mps.iloc[0]),
        "runaway_max_over_cap_mps": float(runaway.max_over_cap_mps.iloc[0]),
        "runaway_ok": bool(runaway.ok.iloc[0]),
        "fit_minutes": check.fit_minutes, "n_trips": check.n_trips,
    }
    model.save(model_path)
    print(f"fitted in {fit_s:.0f} s: look-ahead {model.preview_s_:g} s, {model.advice_map_}; "
          f"speed RMSE of re-lifted 30 s runs {model.advice_map_rmse_:.2f} m/s "
          f"({model.advice_map_rmse_start_:.2f} without the advice map); runaway check "
          f"{'passed' if runaway.ok.iloc[0] else 'FAILED'}")

    stage(f"3/4 advisor: {warm_start_label(st.warm_start)} and PPO against the surrogate")
    t0 = time.perf_counter()
    warm = (str(SHIPPED_POLICIES["population"]) if st.warm_start == "population"
            else st.warm_start)
    res = train(TrainSettings(driver=str(model_path), timesteps=st.timesteps, seed=st.seed,
                              n_envs=st.n_envs, bc_rounds=st.bc_rounds, warm_start=warm,
                              checkpoint_every=max(st.timesteps // 4, 1),
                              out=str(out / "train"), progress=st.progress), **config)
    train_s = time.perf_counter() - t0
    # ship the better of warm start and PPO by J on the surrogate (validation seeds)
    selection = select_run_policy(out / "train", [str(model_path)], **config)
    write_atomic(out / "advisor.zip", Path(selection["path"]).read_bytes())
    write_atomic(out / ADVISOR_META, json.dumps({
        "format_version": 1, "name": f"ppo_{Path(st.out).name}", "action_mode": "offset",
        "algo": "ppo", "driver_model": "model.npz", "driver_id": check.driver_id,
        "logs": list(st.logs), "timesteps": res.timesteps, "seed": st.seed,
        "train_wall_s": train_s, "selected": selection["chosen"],
        "validation_J": selection["mean_J"], "warm_start": st.warm_start,
        "hold_periods": selection["hold_periods"][selection["chosen"]]}, indent=2) + "\n")

    stage("4/4 report: held-out episodes")
    seeds = list(range(st.eval_seed, st.eval_seed + st.eval_episodes))
    advisors = {"dp": DPAdvisor, "mpc_surrogate": lambda: MPCAdvisor(model=model),
                "personalised": lambda: load_advisor(out)}
    seats = {"surrogate": str(model_path)}
    if st.person:
        try:
            seats["person"] = parse_seat(st.person).env_value
        except ValueError as err:
            raise SystemExit(f"--person: {err}") from None
    rows = []
    for seat, drv in seats.items():
        for name, make in advisors.items():
            tab, _ = rollout_rows(drv, None, seeds, advisor=make(), **config)
            rows.append(tab.assign(advisor=name, seat=seat))
    ev = pd.concat(rows, ignore_index=True)
    write_atomic(out / "evaluation.csv", ev.to_csv(index=False))
    fid = None
    if st.person:
        table, _ = compare_seats([check.driver_id], [-0.6, -0.3, 0.3, 0.6], seeds[:4],
                                 surrogate=lambda i: str(model_path),
                                 person=lambda ids: seats["person"], **config)
        write_atomic(out / "fidelity.csv", table.to_csv(index=False))
        fid = acceptance(table)
        model.fidelity_["against_person"] = {k: v for k, v in fid.items() if k != "per_driver"}
    steps = seat_steps(seats, seeds[:4], config)
    if steps is not None:
        write_atomic(out / "step_response.csv", for_table(steps).to_csv(index=False))
        model.fidelity_["step_response_mps"] = step_figures(steps)
    model.save(model_path)
    summary = {"driver_id": check.driver_id, "fit_s": fit_s, "train_s": train_s,
               "total_s": time.perf_counter() - t_start, "fidelity": model.fidelity_,
               "seeds": seeds}
    write_report(out, st, check, model, ev, fid, summary, res)
    print((out / "report.md").read_text())
    return summary


def seat_steps(seats: dict, seeds: list[int], config: dict) -> pd.DataFrame | None:
    """Each seat's answer to a held step of the advice (:mod:`agents.common.step_response`),
    stacked with a ``seat`` column; None where the route is too short for the steps."""
    from agents.common.step_response import TripEndedError, step_response

    try:
        return pd.concat([step_response(drv, seeds, **config).assign(seat=seat)
                          for seat, drv in seats.items()], ignore_index=True)
    except TripEndedError as err:
        print(f"step response skipped: {err}")
        return None


def step_figures(steps: pd.DataFrame) -> dict[str, dict[str, float]]:
    """``{seat: {instant: speed change [m/s]}}`` read by
    :func:`agents.common.step_response.step_summary` (at its ``READ_AT_S``, named by
    ``READ_AT_NAMES``)."""
    from agents.common.step_response import READ_AT_NAMES, READ_AT_S, step_summary

    row = step_summary(steps.assign(driver=0)).iloc[0]
    return {str(seat): {name: float(row[f"{seat}_{at:g}"])
                        for name, at in zip(READ_AT_NAMES, READ_AT_S, strict=True)}
            for seat in steps.seat.unique()}


def step_lines(figures: dict[str, dict[str, float]]) -> list[str]:
    """The report's section on the answer to a held step of the advice."""
    from agents.common.step_response import STEP_AMPLITUDE, STEP_HOLD

    instants = list(next(iter(figures.values())))
    lines = ["", "## Answer to a held step of the advice", "",
             f"Offset {STEP_AMPLITUDE:+g} (x `offset_range_mps`) shown for {STEP_HOLD} "
             "decision periods, "
             "each seed driven with and without it: the change of speed [m/s] after the step "
             "(`step_response.csv`). An advisor learns from the surrogate how much speed, and "
             "so time and fuel, a few seconds of other advice buy.", "",
             "| seat | " + " | ".join(instants) + " |", "|---|" + "---|" * len(instants)]
    for seat, row in figures.items():
        lines.append(f"| {seat} | " + " | ".join(f"{row[k]:+.2f}" for k in instants) + " |")
    return lines


def _means(ev: pd.DataFrame) -> pd.DataFrame:
    cols = ["J", "trip_time_s", "eq_fuel_g", "red_light", "stop_sign", "finished"]
    return ev.groupby(["seat", "advisor"], sort=False)[cols].mean().reset_index()


def gain_line(seat: str, j_dp: float, j_personalised: float) -> str:
    """The report's sentence on what the personalised advisor did to ``seat``'s J."""
    change = j_personalised - j_dp
    verb = "raises" if change > 0 else "lowers"
    return (f"On the {seat}: the personalised advisor {verb} J by {abs(change):.1f} "
            f"({100 * abs(change) / j_dp:.1f} %) against the DP advice.")


def write_report(out: Path, st: PersonaliseSettings, check, model, ev: pd.DataFrame,
                 fid: dict | None, summary: dict, res) -> None:
    means = _means(ev)
    lines = [f"# Personalised advisor for driver {check.driver_id}", "",
             "`python scripts/personalise.py --logs " + " ".join(st.logs)
             + f" --out {st.out} --seed {st.seed}`", "",
             "## Surrogate (`model.npz`)", "",
             f"* data: {check.n_trips} trips, {check.fit_minutes:.0f} min of advisory response; "
             f"advice differs by up to {check.advice_spread_mps:.1f} m/s between trips",
             f"* look-ahead {model.preview_s_:g} s; advice map {model.advice_map_}",
             f"* speed RMSE of 30 s runs (re-lifted) {model.advice_map_rmse_:.2f} m/s "
             f"({model.advice_map_rmse_start_:.2f} m/s with the advice as shown)",
             f"* runaway check (constant offsets -1..+1): largest speed above the limit "
             f"{model.fidelity_['runaway_max_over_limit_mps']:.1f} m/s "
             f"({'passed' if model.fidelity_['runaway_ok'] else '**failed**'}); above the "
             f"cap (lower at turns) {model.fidelity_['runaway_max_over_cap_mps']:.1f} m/s",
             f"* fit time {summary['fit_s']:.0f} s", "",
             "## Advisors on held-out episodes", "",
             f"Seeds {summary['seeds'][0]}-{summary['seeds'][-1]}; J in the env's cost units "
             "(lower is better).", "",
             "| seat | advisor | J | trip time [s] | eq. fuel [g] | red lights | stop signs "
             "| finished |", "|---|---|---|---|---|---|---|---|"]
    for _, r in means.iterrows():
        lines.append(f"| {r.seat} | {r.advisor} | {r.J:.1f} | {r.trip_time_s:.0f} | "
                     f"{r.eq_fuel_g:.1f} | {r.red_light:.2f} | {r.stop_sign:.2f} | "
                     f"{r.finished:.0%} |")
    for seat in means.seat.unique():
        m = means[means.seat == seat].set_index("advisor")
        lines += ["", gain_line(seat, m.J.loc["dp"], m.J.loc["personalised"])]
    if fid is not None:
        lines += ["", "## Surrogate against the person (closed loop)", "",
                  f"Same sign of J(a) - J(0): {100 * fid['same_sign']:.0f} % of "
                  f"{fid['n_cases']} cases; correlation {fid['correlation']:.2f}; DP-advice "
                  f"cost ratio {100 * fid['dp_ratio_median']:+.1f} %."]
    if "step_response_mps" in model.fidelity_:
        lines += step_lines(model.fidelity_["step_response_mps"])
    lines += ["", "## Training", "",
              f"* {res.timesteps} PPO steps after {warm_start_label(st.warm_start)}"
              + (f" ({res.warm_start.samples} cloned samples)" if res.warm_start else "")
              + f"; {summary['train_s']:.0f} s",
              f"* total wall time {summary['total_s']:.0f} s", "",
              "Load the advisor with `agents.load_advisor(\"" + str(out) + "\")`."]
    write_atomic(out / "report.md", "\n".join(lines) + "\n")
    write_atomic(out / "summary.json", json.dumps(summary, indent=2, default=_jsonable) + "\n")


def warm_start_label(warm_start: str) -> str:
    """How the report names a warm start."""
    return {"mpc": "an MPC warm start", "population": "the population policy as warm start",
            "none": "a random start"}.get(warm_start, f"warm start {warm_start}")


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


if __name__ == "__main__":
    main()
