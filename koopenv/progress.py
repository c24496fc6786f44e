"""Progress bars that suit where they are shown.

On a terminal a tqdm bar redraws ten times a second; in a log file (a batch job, CI, a
``nohup`` run) each redraw is a line of its own, and a long run wrote thousands of them.
:func:`progress_bar` is tqdm with its redraw interval chosen by whether standard error is a
terminal (:func:`bar_interval_s`); every bar of the project goes through it.
"""

from __future__ import annotations

import sys
from typing import Any

LOG_INTERVAL_S = 60.0
"""Seconds between two lines of a progress bar written to a file, not a terminal [s]."""


def bar_interval_s() -> float:
    """tqdm's ``mininterval``: its default (0.1 s) on a terminal, :data:`LOG_INTERVAL_S`
    otherwise."""
    return 0.1 if sys.stderr.isatty() else LOG_INTERVAL_S


def progress_bar(*args: Any, **kwargs: Any) -> Any:
    """``tqdm.auto.tqdm(*args, **kwargs)`` with ``mininterval`` from :func:`bar_interval_s`
    unless given."""
    from tqdm.auto import tqdm

    kwargs.setdefault("mininterval", bar_interval_s())
    return tqdm(*args, **kwargs)
