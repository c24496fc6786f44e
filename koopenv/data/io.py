"""Reading and writing studies and driving logs.

**Study folder** (:func:`save_study` / :func:`load_study`)::

    <dir>/manifest.json          format, schema version, metadata, per-driver entries, route
    <dir>/driver_01.parquet      one log per driver, in the schema of koopenv.data.schema
    ...

Each manifest entry names its file, row count and SHA-256, and for synthetic studies the
driver's :class:`~koopenv.drivers.human.HumanParams`. Saving is atomic: everything is written
into a fresh temporary folder next to the target and only then renamed into place (an existing
study there is first renamed aside and removed after the swap), so an interrupted save never
leaves a half-written study under the target's name, and a manifest is only ever next to
complete files. Loading checks the format, the schema version, every file's row count and
checksum, and validates every log.

**Real logs** (:func:`load_logs`): CSV or Parquet files in the log schema, one driver per file.
A log at another constant sample rate (1 Hz to 1.6 kHz) is resampled to 40 Hz with a warning;
an empty or unparsable file, NaN, dates instead of numbers, missing columns, non-monotonic
time, gaps, irregular sampling, times not in seconds and implausible values (the bounds of
:mod:`koopenv.data.schema`) raise :class:`~koopenv.data.schema.LogValidationError` (a
``ValueError``) naming the file, the column and the (0-based data) row.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from koopenv.data.schema import (
    COLUMN_NAMES,
    SAMPLE_RATE_HZ,
    SCHEMA_VERSION,
    LogValidationError,
    conform_log,
    validate_log,
)
from koopenv.data.study import Study
from koopenv.drivers.human import HumanParams
from koopenv.route import Route

MANIFEST = "manifest.json"
"""Name of the manifest file inside a study folder."""

STUDY_FORMAT = "koopenv-study"
"""Value of the manifest's ``format`` field."""

PathLike = str | os.PathLike[str]


def _log_file_name(driver_id: int) -> str:
    return f"driver_{driver_id:02d}.parquet"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_log(df: pd.DataFrame, path: Path) -> None:
    """Write one log as Parquet (pyarrow, no index)."""
    df.to_parquet(path, engine="pyarrow", index=False)


def _write_json(doc: Any, path: Path) -> None:
    with path.open("w", encoding="utf-8") as f:
        json.dump(doc, f, indent=2, allow_nan=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())


def _manifest(study: Study, files: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {
        "format": STUDY_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "sample_rate_hz": SAMPLE_RATE_HZ,
        "columns": list(COLUMN_NAMES),
        "meta": study.meta,
        "drivers": files,
        "route": study.route.to_dict() if study.route is not None else None,
    }


def save_study(study: Study, directory: PathLike) -> Path:
    """Write a study folder atomically (see the module docstring).

    :param study: the study
    :param directory: the folder to create, or to replace if it holds a study (or is empty)
    :return: the folder written
    :raises FileExistsError: if ``directory`` exists and is neither empty nor a study
    """
    target = Path(directory)
    if not _replaceable(target):
        raise FileExistsError(f"{target}: exists and is not a study folder (no {MANIFEST}); "
                              "refusing to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        files: dict[str, dict[str, Any]] = {}
        for driver_id, df in study.items():
            name = _log_file_name(driver_id)
            _write_log(df, tmp / name)
            entry: dict[str, Any] = {"file": name, "rows": len(df),
                                     "sha256": _sha256(tmp / name)}
            if driver_id in study.params:
                entry["params"] = study.params[driver_id].to_dict()
            files[str(driver_id)] = entry
        _write_json(_manifest(study, files), tmp / MANIFEST)  # last: marks the folder complete
        _swap_into_place(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


FOREIGN_LOOKS = 3
"""Looks, 1 ms apart, before a folder without a manifest counts as someone else's [-]."""


def _replaceable(target: Path) -> bool:
    """Whether ``target`` may be replaced: absent, empty, or a study.

    Another writer swapping its study in moves the old folder aside and renames its own in,
    so for an instant the path is absent or changes between two looks (a check saw no
    manifest, the next a full folder): a folder that looks foreign is looked at again before
    it counts as foreign. A foreign folder looks the same every time.
    """
    for _ in range(FOREIGN_LOOKS):
        try:
            if not target.exists() or (target / MANIFEST).is_file():
                return True
            if target.is_dir() and not any(target.iterdir()):
                return True
        except FileNotFoundError:  # moved aside between two looks
            return True
        time.sleep(0.001)
    return False


def _swap_into_place(tmp: Path, target: Path) -> None:
    """Rename the finished folder to ``target``; an old study there is moved aside first.

    :raises FileExistsError: another writer put its finished study at ``target`` between
        the two renames; that study stands, this one is not written
    """
    aside = None
    if target.exists():
        aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                      dir=target.parent))
        aside.rmdir()  # only the unique name is wanted; rename needs it not to exist
        try:
            os.rename(target, aside)
        except FileNotFoundError:  # another writer moved it aside first
            aside = None
    try:
        os.rename(tmp, target)
    except OSError as e:
        if not (target / MANIFEST).is_file():  # nobody else finished: put the old one back
            if aside is not None:
                os.rename(aside, target)
            raise
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)  # replaced by the other writer's
        raise FileExistsError(f"{target}: another process saved a study there at the same "
                              "moment; its copy stands and this one was not written") from e
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)


def load_study(directory: PathLike) -> Study:
    """Read a study folder written by :func:`save_study`.

    :param directory: the study folder
    :raises FileNotFoundError: no such folder or no manifest in it
    :raises ValueError: another format or schema version, a missing, truncated or altered log
        file, or a log that fails validation
    """
    folder = Path(directory)
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{folder}: not a study folder (no {MANIFEST})")
    try:
        doc = json.loads(manifest_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{manifest_path}: not valid JSON ({e})") from e
    if doc.get("format") != STUDY_FORMAT:
        raise ValueError(f"{manifest_path}: format {doc.get('format')!r} is not "
                         f"{STUDY_FORMAT!r}")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{manifest_path}: schema_version {doc.get('schema_version')!r} is not "
                         f"supported (this koopenv reads version {SCHEMA_VERSION})")
    logs: dict[int, pd.DataFrame] = {}
    params: dict[int, HumanParams] = {}
    for key, entry in doc["drivers"].items():
        driver_id = int(key)
        logs[driver_id] = _read_study_log(folder, driver_id, entry)
        if "params" in entry:
            params[driver_id] = HumanParams.from_dict(entry["params"])
    route = Route.from_dict(doc["route"]) if doc.get("route") else None
    return Study(logs, doc.get("meta", {}), params, route=route)


def _read_study_log(folder: Path, driver_id: int, entry: dict[str, Any]) -> pd.DataFrame:
    path = folder / entry["file"]
    if not path.is_file():
        raise ValueError(f"{path}: log of driver {driver_id} listed in {MANIFEST} is missing")
    if _sha256(path) != entry["sha256"]:
        raise ValueError(f"{path}: checksum differs from {MANIFEST} (file altered or "
                         "truncated)")
    df = validate_log(pd.read_parquet(path, engine="pyarrow"), source=str(path))
    if len(df) != entry["rows"]:
        raise ValueError(f"{path}: {len(df)} rows, {MANIFEST} says {entry['rows']}")
    if int(df["driver_id"].iloc[0]) != driver_id:
        raise ValueError(f"{path}: column 'driver_id', row 0: {df['driver_id'].iloc[0]} but "
                         f"{MANIFEST} lists it as driver {driver_id}")
    return df


def read_log(path: PathLike) -> pd.DataFrame:
    """Read one log file (``.csv`` or ``.parquet``/``.pq``) as it is, without validation.

    :param path: the file
    :raises ValueError: unknown file type
    :raises FileNotFoundError: no such file
    :raises LogValidationError: the file is empty or cannot be parsed as its type
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such log file")
    if suffix not in (".csv", ".parquet", ".pq"):
        raise ValueError(f"{path}: unknown log file type {suffix!r} (use .csv or .parquet)")
    try:
        if suffix == ".csv":
            return pd.read_csv(path)
        return pd.read_parquet(path, engine="pyarrow")
    except pd.errors.EmptyDataError as e:
        raise LogValidationError(str(path), None, None, "empty file: no header and no rows "
                                 f"(required columns: {', '.join(COLUMN_NAMES)})") from e
    except (ValueError, OSError) as e:
        # pandas' parser errors and pyarrow's ArrowInvalid are ValueErrors, its I/O errors
        # OSErrors: a damaged or mislabelled file, reported like any other bad log
        kind = "CSV" if suffix == ".csv" else "Parquet"
        raise LogValidationError(str(path), None, None, f"not a readable {kind} file "
                                 f"({type(e).__name__}: {e})") from e


def load_logs(paths: PathLike | Iterable[PathLike], *, route: Route | None = None) -> Study:
    """Read real (or exported) logs in the schema into a :class:`Study`.

    Each file holds one trip of one driver (its ``driver_id`` column). With one file per
    driver the study's keys are the driver ids; when a driver has several files (trips under
    different advice), the keys number the files 1..F in the order given and the study's
    ``trips`` table says whose each is (``advisor`` is the file name). Logs at another constant
    sample rate are resampled to 40 Hz with a :class:`~koopenv.data.schema.ResampleWarning`.

    :param paths: one file or several (CSV or Parquet)
    :param route: the route they were driven on, if known (signal-aware summaries need it)
    :raises LogValidationError: (a ``ValueError``) naming the file, the column and the row:
        an empty or unparsable file, or a log that breaks a rule of
        :mod:`koopenv.data.schema` (including its plausibility bounds)
    :raises ValueError: unknown file type, or no files
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    frames: list[tuple[int, pd.DataFrame, str]] = []
    for p in paths:
        source = str(p)
        df = conform_log(read_log(p), source=source)
        frames.append((int(df["driver_id"].iloc[0]), df, source))
    if not frames:
        raise ValueError("load_logs: no files given")
    meta = {"schema_version": SCHEMA_VERSION, "sample_rate_hz": SAMPLE_RATE_HZ,
            "source": "logs", "route_name": route.name if route is not None else None,
            "seed": None}
    ids = [i for i, _, _ in frames]
    if len(set(ids)) == len(ids):
        meta["files"] = {str(i): src for i, _, src in frames}
        return Study({i: df for i, df, _ in frames}, meta, route=route)
    meta["files"] = {str(k + 1): src for k, (_, _, src) in enumerate(frames)}
    trips = pd.DataFrame({"key": np.arange(1, len(frames) + 1), "driver_id": ids,
                          "advisor": [Path(src).name for _, _, src in frames],
                          "seed": -1})
    return Study({k + 1: df for k, (_, df, _) in enumerate(frames)}, meta, route=route,
                 trips=trips)
