"""Where numba keeps koopenv's compiled functions.

The env's sample rules (:mod:`koopenv.envs.sample`), the synthetic people
(:mod:`koopenv.drivers.person`) and the road sensor (:mod:`koopenv.drivers.road`) are compiled
with numba on first use and cached on disk, so later processes load machine code instead of
compiling again (see the README for the cost). numba checks a cached function against its
own source file only; a function that calls one in another file (the env's period calls a
person's sample) could load stale machine code after that other file changed. koopenv
therefore caches under a folder named after a digest of all its compiled modules,
``$KOOPENV_CACHE_DIR/numba/<digest>`` (by default ``~/.cache/koopenv/numba/<digest>``): any
change to any of them starts a fresh cache. ``NUMBA_CACHE_DIR``, when set, is used as it is.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

JIT = {"cache": True, "error_model": "numpy"}
"""How koopenv's functions are compiled (``@njit(**JIT)``): cached on disk (see above), and
division by zero giving inf or NaN as in numpy instead of raising, which also spares a branch
per division. No fast-math: nothing is reassociated or fused, so results are numpy's."""

INLINE = dict(JIT, inline="always")
""":data:`JIT` for the small functions called per sample from other compiled code: inlined
into their callers (numba's IR inlining), which halved the cost of a car's sample (no call,
no reference counting of the tables passed along as arguments)."""

KERNEL = dict(JIT, _nrt=False)
""":data:`JIT` for the loops over cars and samples, which allocate nothing (their scratch
is passed in): compiled without numba's reference counting (its ``_nrt`` option, the
nopython mode numba had before it counted references), together with everything they call
and inline.

numba counts references to every array (or tuple of arrays, such as the route's tables) a
compiled function binds or passes on: a call to an increment on binding and to a decrement
on dropping. Inlined rules bind their arguments anew, so a sample of a car made dozens of
such calls. Even on arrays whose owner is null (each call then only tests the pointer) they
were opaque calls in the innermost loops: the compiler kept nothing in registers across
them. Measured on the project's 2-core machine, one machine state (``scripts/bench_env.py``'s
Koopman period, 1,024 cars, one thread, same numbers to the bit): 4.7-4.9 us a car's period
with the arrays borrowed without an owner (the mechanism before this one), 2.6-2.8 us
without the counting. A kernel compiled so may not allocate (numba refuses to compile it)
and must return no array; the arrays it is given live in its caller."""

JIT_SOURCES = ("npscalar.py", "route/signals.py", "drivers/road.py",
               "drivers/person.py", "drivers/human.py", "drivers/advice_map.py", "drivers/idm.py",
               "envs/traffic.py", "envs/sample.py",
               "envs/bookkeeping.py", "envs/closed_form.py")
"""koopenv's modules with compiled functions (and the constants they read), relative to the
package."""


def source_digest() -> str:
    """SHA-256 of the sources in :data:`JIT_SOURCES`."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for rel in JIT_SOURCES:
        h.update(rel.encode())
        h.update((root / rel).read_bytes())
    return h.hexdigest()


def configure_cache() -> Path | None:
    """Point numba's cache at koopenv's digest folder (before any compiled function is
    defined); returns it, or None where ``NUMBA_CACHE_DIR`` is set."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    from numba.core import config

    from koopenv.fileio import cache_root

    folder = cache_root() / "numba" / source_digest()[:16]
    config.CACHE_DIR = str(folder)
    return folder
