"""Cache of solved advisory profiles: in memory and on disk.

Key: SHA-256 of the canonical JSON of ``(route.fingerprint(), vehicle.to_dict(),
config.to_dict(), FORMAT_VERSION, SOLVER_VERSION, code digest)``, where the code digest hashes
the source of the modules the answer depends on (the vehicle's longitudinal and powertrain
models, this package's cost and solver). Any change to the route, the vehicle, the
programme's parameters, the file layout or the model code gives a new key, so a disk entry
is never stale.

* In memory: a small LRU of :class:`EcoProfile` objects (their arrays are read-only, so
  sharing them is safe). A hit returns the very same object.
* On disk: ``<cache dir>/<key>.npz`` written by :meth:`EcoProfile.save` (atomic). The folder is
  ``$KOOPENV_CACHE_DIR/dp`` if the variable is set, else ``~/.cache/koopenv/dp``. A file that
  cannot be read (truncated, emptied, bit-flipped, another format version) is a miss: a
  :class:`DamagedCacheWarning` names it and the error, the profile is solved again and the
  file replaced. Saves are atomic (temporary file, then ``os.replace``), so two processes
  writing the same entry at once leave one complete file, never a mix.

:func:`cache_info` counts memory hits, disk hits and misses (solves) for this process.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from koopenv.advisory.profile import FORMAT_VERSION, EcoProfile
from koopenv.fileio import cache_root, load_or_miss

SOLVER_VERSION = 1
"""Bumped whenever the solver's numerics change, so stale disk entries are not reused."""
MEMORY_ENTRIES = 16
"""Profiles kept in memory (a default-route profile is ~0.5 MB)."""

CODE_MODULES = ("koopenv.vehicle.longitudinal", "koopenv.vehicle.powertrain",
                "koopenv.advisory.cost", "koopenv.advisory.dp")
"""Modules whose source enters the cache key."""

_memory: OrderedDict[str, EcoProfile] = OrderedDict()
_stats = {"memory_hits": 0, "disk_hits": 0, "misses": 0}


def default_cache_dir() -> Path:
    """The on-disk cache folder: ``$KOOPENV_CACHE_DIR/dp``, by default ``~/.cache/koopenv/dp``."""
    return cache_root() / "dp"


@functools.lru_cache(maxsize=8)
def code_digest(modules: tuple[str, ...] = CODE_MODULES) -> str:
    """SHA-256 of the source files of ``modules`` (default ``CODE_MODULES``): a cached result
    computed by other code is not served.

    :param modules: dotted module names
    """
    h = hashlib.sha256()
    for name in modules:
        path = getattr(importlib.import_module(name), "__file__", None)
        try:
            h.update(Path(path).read_bytes() if path else name.encode())
        except OSError:
            h.update(name.encode())
    return h.hexdigest()


def cache_key(route, vehicle, config) -> str:
    """Hex key of a (route, vehicle, programme parameters) problem.

    :param route: a :class:`koopenv.route.Route`
    :param vehicle: a :class:`koopenv.vehicle.PHEVParams`
    :param config: a :class:`koopenv.advisory.DPConfig`
    """
    doc = {"route": route.fingerprint(), "vehicle": vehicle.to_dict(),
           "config": config.to_dict(), "format": FORMAT_VERSION, "solver": SOLVER_VERSION,
           "code": code_digest()}
    canon = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode("utf-8")).hexdigest()


def cached_solve(key: str, solve: Callable[[], EcoProfile], *, use_disk: bool = True,
                 cache_dir: str | os.PathLike[str] | None = None) -> EcoProfile:
    """Return the profile for ``key`` from memory, then disk, else ``solve()`` and store it.

    A disk file that cannot be read is a miss (:func:`load_or_miss`: warned, solved again and
    replaced).

    :param key: from :func:`cache_key`
    :param solve: computes the profile on a miss
    :param use_disk: read and write the on-disk cache
    :param cache_dir: folder of the disk cache (default :func:`default_cache_dir`)
    """
    if key in _memory:
        _memory.move_to_end(key)
        _stats["memory_hits"] += 1
        return _memory[key]
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / f"{key}.npz"
    profile = load_or_miss(path, EcoProfile.load) if use_disk else None
    if profile is not None:
        _stats["disk_hits"] += 1
    else:
        _stats["misses"] += 1
        profile = solve()
        if use_disk:
            try:
                # atomic: replaces a damaged file, and a concurrent writer of the same key
                # leaves one complete file
                profile.save(path)
            except OSError:
                pass  # a read-only home must not stop the solve; the memory cache still works
    _memory[key] = profile
    while len(_memory) > MEMORY_ENTRIES:
        _memory.popitem(last=False)
    return profile


def cache_info() -> dict[str, int]:
    """Counts since start (or :func:`clear_memory_cache`): memory_hits, disk_hits, misses,
    and the number of profiles held in memory (``size``)."""
    return {**_stats, "size": len(_memory)}


def clear_memory_cache() -> None:
    """Forget the in-memory profiles and reset the counters (the disk cache stays)."""
    _memory.clear()
    for k in _stats:
        _stats[k] = 0
