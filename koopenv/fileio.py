"""Reading the project's ``.npz`` files safely, and the cache policy for a damaged one.

:func:`read_npz` is the one reader of ``.npz`` files (DP profiles, fitted driver models): it
never unpickles and turns every way a damaged archive fails into a ``ValueError`` naming the
file. :func:`load_or_miss` is the disk caches' policy for a file that cannot be read: a warned
miss (:class:`DamagedCacheWarning`), recomputed and replaced by the caller's atomic save
(:func:`koopenv.atomic.write_atomic`).
"""

from __future__ import annotations

import os
import warnings
import zipfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

NPZ_READ_ERRORS: tuple[type[BaseException], ...] = (
    zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, RuntimeError)
"""What reading a damaged ``.npz`` raises, found by truncating and bit-flipping saved files:
``BadZipFile`` (no central directory, bad CRC-32), ``EOFError`` (truncated member),
``ValueError`` (a flipped ``.npy`` header), ``RuntimeError`` and its subclass
``NotImplementedError`` (a flipped encryption flag or compression method), ``zlib.error``
(a flipped compressed member), ``KeyError`` (inconsistent member names), ``OSError`` (the file
system). Never ``pickle`` errors: nothing is loaded with ``allow_pickle``."""

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
"""First bytes of a zip archive (a member, or the end record of an empty archive)."""
_NPY_MAGIC = b"\x93NUMPY"
"""First bytes of a single ``.npy`` array."""

T = TypeVar("T")


CACHE_ENV_VAR = "KOOPENV_CACHE_DIR"
"""Environment variable naming koopenv's cache folder (DP profiles, fitted models, compiled
code)."""


def cache_root() -> Path:
    """``$KOOPENV_CACHE_DIR`` or ``~/.cache/koopenv``."""
    env = os.environ.get(CACHE_ENV_VAR)
    return Path(env) if env else Path.home() / ".cache" / "koopenv"


class DamagedCacheWarning(UserWarning):
    """A cache file could not be read; it is recomputed and replaced."""


def read_npz(path: str | os.PathLike[str], what: str,
             required: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` archive, read without pickle; any damage as a ``ValueError``.

    The file's first bytes are checked first, so an ``.npy`` array, a text file or an empty
    file is named as such instead of numpy's "pickled data" or ``EOFError``.

    :param path: the file
    :param what: what the file should hold, for the messages (e.g. ``"EcoProfile"``)
    :param required: names of arrays that must be in it (all missing ones are named)
    :return: name -> array, all read into memory (the archive is closed)
    :raises FileNotFoundError: no such file
    :raises ValueError: naming the file: empty, not an ``.npz`` archive, truncated or damaged
        (:data:`NPZ_READ_ERRORS`), or missing required arrays
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(len(_NPY_MAGIC))
    except FileNotFoundError:
        raise
    except OSError as e:
        raise ValueError(f"{path}: not a readable .npz file for {what} "
                         f"({type(e).__name__}: {e})") from e
    if not head:
        raise ValueError(f"{path}: not a readable .npz file for {what} (empty, 0 bytes)")
    if head.startswith(_NPY_MAGIC):
        raise ValueError(f"{path}: not a readable .npz file for {what} (a single .npy "
                         "array, not an .npz archive)")
    if not head.startswith(_ZIP_MAGIC):
        raise ValueError(f"{path}: not a readable .npz file for {what} (not a zip archive; "
                         f"starts with {head!r})")
    try:
        # our own handle: numpy leaves the file it opened unclosed when the zip is damaged
        with path.open("rb") as f, np.load(f, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise  # removed between the two opens: still just absent
    except NPZ_READ_ERRORS as e:
        raise ValueError(f"{path}: not a readable .npz file for {what}, truncated or damaged "
                         f"({type(e).__name__}: {e})") from e
    foreign = sorted(k for k, v in data.items() if not isinstance(v, np.ndarray))
    if foreign:  # numpy hands back the raw bytes of a zip member that is not an .npy array
        raise ValueError(f"{path}: not an .npz file for {what} (members {foreign} are not "
                         ".npy arrays)")
    missing = [k for k in required if k not in data]
    if missing:
        article = "an" if what[:1].lower() in "aeiou" else "a"
        raise ValueError(f"{path}: not {article} {what} file: arrays missing: {missing} (it "
                         f"has {sorted(data)})")
    return data


def read_model_npz(path: str | os.PathLike[str], format_name: str, format_version: int,
                   required: Sequence[str] = ()) -> tuple[dict[str, np.ndarray], dict]:
    """A model file: :func:`read_npz` plus its ``metadata_json`` checked for the format's name
    and version (the layout of every fitted driver model koopenv writes).

    :param path: the file
    :param format_name: the ``format`` its metadata must name
    :param format_version: the ``format_version`` this koopenv reads
    :param required: arrays that must be in it besides ``metadata_json``
    :return: the arrays and the metadata dict
    :raises FileNotFoundError: no such file
    :raises ValueError: naming the file: any :func:`read_npz` problem, metadata that is not
        JSON, another format or format version
    """
    import json

    data = read_npz(path, format_name, required=("metadata_json", *required))
    try:
        meta = json.loads(str(data["metadata_json"]))
    except ValueError as e:
        raise ValueError(f"{path}: {format_name} metadata_json is not valid JSON "
                         f"({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != format_name:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{path}: format {found!r} is not {format_name!r}")
    if meta.get("format_version") != format_version:
        raise ValueError(f"{path}: {format_name} format version "
                         f"{meta.get('format_version')!r} is not supported "
                         f"(this koopenv reads version {format_version})")
    return data, meta


def load_or_miss(path: str | os.PathLike[str], load: Callable[[Path], T]) -> T | None:
    """``load(path)`` for a disk cache, or None for a miss: no file, or a damaged one.

    A file ``load`` refuses (its contract: ``ValueError`` for a file that is not what it should
    be, :func:`read_npz`; ``OSError`` from the file system) is warned about with a
    :class:`DamagedCacheWarning` naming the file and the error, and left for the caller to
    replace with its atomic save: a damaged entry costs one recomputation, not every later run.

    :param path: the cache file
    :param load: reads the file (e.g. :meth:`EcoProfile.load`)
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        return load(path)
    except (ValueError, OSError) as err:
        problem = str(err) if str(path) in str(err) else f"{path}: {err}"
        warnings.warn(f"{problem} -- a damaged cache entry: recomputing and replacing it",
                      DamagedCacheWarning, stacklevel=3)
        return None
