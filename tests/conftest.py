"""Fixtures shared by every test folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _own_seats(monkeypatch):
    """Every test seats the environment's own fits, whatever ``$KOOPENV_SEATS`` the shell
    has (:data:`koopenv.envs.models.SEATS_DIR_VAR`); a test sets it itself."""
    from koopenv.envs.models import SEATS_DIR_VAR

    monkeypatch.delenv(SEATS_DIR_VAR, raising=False)


DAMAGES = ("truncated", "empty", "bit-flipped", "text", ".npy")
"""The ways :func:`damage_file` damages a file."""


def damage_file(path: Path, how: str, *, keep: float = 0.5) -> None:
    """Damage ``path`` as a killed write, a full disk or a bad sector would.

    :param path: the file
    :param how: one of :data:`DAMAGES`: cut to the share ``keep``, emptied, one bit flipped
        in the middle (array data in an archive: its CRC-32 fails), replaced by text, or by
        a bare ``.npy`` array
    :param keep: share of the bytes a truncation keeps
    """
    raw = path.read_bytes()
    if how == "truncated":
        path.write_bytes(raw[: int(len(raw) * keep)])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "bit-flipped":
        flipped = bytearray(raw)
        flipped[len(raw) // 2] ^= 0x08
        path.write_bytes(bytes(flipped))
    elif how == "text":
        path.write_text("corrupt")
    elif how == ".npy":
        np.save(path.with_suffix(".tmp.npy"), np.arange(3.0))
        path.with_suffix(".tmp.npy").replace(path)
    else:
        raise AssertionError(f"unknown damage {how!r}; one of {DAMAGES}")


@pytest.fixture()
def damage():
    """:func:`damage_file`, for tests in any folder."""
    return damage_file


def run_threads(targets) -> None:
    """Run the callables at once in threads (concurrent writers); re-raise the first error
    any of them raised."""
    import threading

    errors = []

    def guarded(f):
        try:
            f()
        except BaseException as e:  # handed to the test thread below
            errors.append(e)

    threads = [threading.Thread(target=guarded, args=(f,)) for f in targets]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]


@pytest.fixture()
def concurrently():
    """:func:`run_threads`, for tests in any folder."""
    return run_threads


@pytest.fixture()
def load_script(monkeypatch):
    """``load_script(name)``: ``scripts/<name>.py`` as a module, registered in ``sys.modules``
    for the test (its dataclasses look their module up)."""
    import importlib.util
    import sys

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, name, mod)
        spec.loader.exec_module(mod)
        return mod
    return load
