"""Seat specifications: the one parser of what ``driver=`` and the scripts' ``--driver`` name.

===============================  ===========================================================
specification                    who sits in the seat
===============================  ===========================================================
``"koopman:<id>"``               the seated Koopman model of study driver ``<id>`` (1..18)
``"<id>"`` (scripts only)        the same (``allow_bare_id=True``)
``"koopman:population"``         a study driver's model, drawn at every reset
``"human:<id>"``                 the synthetic person ``<id>`` of the study
``"idm"``                        the Intelligent Driver Model
``"path/to/model.npz"``          a fitted model file (``KoopmanDriverModel.save``), named
                                 ``koopman:<file stem>``
``"package.module:Class"``       imported and built without arguments: a driver object
a ``KoopmanDriverModel``         a fitted model object, named ``koopman:<model.name>`` if it
                                 has a ``name``, else ``koopman:custom``
a ``HumanDriver``                synthetic people of one's own (``human:custom``)
any object with reset()/step()   a driver of one's own (``docs/driver_interface.md``), named
                                 after its ``name`` attribute or its class
===============================  ===========================================================

:func:`parse_seat` turns any of them into a :class:`SeatSpec` (kind, name, study id, path,
object) or raises a ``ValueError`` that lists the accepted kinds (:data:`SEAT_KINDS`). The env
(:func:`koopenv.envs.seats.make_seat`), the training and evaluation scripts and
:func:`koopenv.data.record_trips` all go through it, so a specification that works in one
works in all.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SEAT_KINDS = ("'koopman:<id>'", "'koopman:population'", "'human:<id>'", "'idm'",
              "the path of a fitted model ('.npz')", "'package.module:Class' (a driver class)",
              "a KoopmanDriverModel", "an object with reset()/step() "
              "(docs/driver_interface.md)")
"""What a seat specification may be, for error messages."""


@dataclass(frozen=True)
class SeatSpec:
    """A parsed seat specification."""

    kind: str
    """``"koopman"``, ``"population"``, ``"human"``, ``"idm"``, ``"model_file"``, ``"model"``
    (a fitted model object), ``"people"`` (a ``HumanDriver``) or ``"object"``."""
    name: str
    """What ``info["driver"]`` reports for this seat."""
    driver_id: int | None = None
    """Study driver id (``koopman:<id>``, ``human:<id>``), else None."""
    path: Path | None = None
    """The model file (``model_file``), else None."""
    obj: Any = None
    """The driver or model object (``model``, ``people``, ``object``), else None."""

    @property
    def env_value(self) -> Any:
        """What to pass as ``driver=`` of the env."""
        if self.obj is not None:
            return self.obj
        if self.path is not None:
            return str(self.path)
        return self.name


def parse_seat(spec: Any, *, allow_bare_id: bool = False) -> SeatSpec:
    """Parse a seat specification (module docstring).

    :param spec: a string, path, fitted model or driver object
    :param allow_bare_id: take ``"18"`` for ``"koopman:18"`` (the scripts' shorthand)
    :raises ValueError: on anything else, listing :data:`SEAT_KINDS`
    """
    from koopenv.drivers.human import HumanDriver
    from koopenv.drivers.koopman import KoopmanDriverModel

    if isinstance(spec, KoopmanDriverModel):
        return SeatSpec("model", f"koopman:{getattr(spec, 'name', None) or 'custom'}", obj=spec)
    if isinstance(spec, HumanDriver):
        return SeatSpec("people", "human:custom", obj=spec)
    if isinstance(spec, os.PathLike):
        return _model_file(Path(spec))
    if not isinstance(spec, str):
        if is_driver_object(spec):
            return SeatSpec("object", str(getattr(spec, "name", None) or type(spec).__name__),
                            obj=spec)
        raise _unknown(spec)
    text = spec.strip()
    if allow_bare_id and text.isdigit():
        text = f"koopman:{text}"
    if text.endswith(".npz"):
        return _model_file(Path(text))
    kind, sep, arg = text.partition(":")
    if text == "idm":
        return SeatSpec("idm", "idm")
    if text == "koopman:population":
        return SeatSpec("population", text)
    if kind in ("koopman", "human") and sep:
        return SeatSpec(kind, f"{kind}:{_study_id(text, arg)}", driver_id=_study_id(text, arg))
    if sep and kind and arg.isidentifier():
        return _imported(text, kind, arg)
    raise _unknown(spec)


def is_driver_object(obj: Any) -> bool:
    """Whether ``obj`` has the batched driver interface's ``reset`` and ``step``."""
    return callable(getattr(obj, "reset", None)) and callable(getattr(obj, "step", None))


def _model_file(path: Path) -> SeatSpec:
    if not path.is_file():
        raise ValueError(f"driver: model file {str(path)!r} does not exist")
    return SeatSpec("model_file", f"koopman:{path.stem}", path=path)


def _study_id(text: str, arg: str) -> int:
    from koopenv.envs.models import N_STUDY_DRIVERS

    if not arg.isdigit() or not 1 <= int(arg) <= N_STUDY_DRIVERS:
        raise ValueError(f"driver {text!r}: expected a study driver id after ':' (valid ids: "
                         f"1..{N_STUDY_DRIVERS}), e.g. 'koopman:17'")
    return int(arg)


def _imported(text: str, module: str, name: str) -> SeatSpec:
    try:
        obj = getattr(importlib.import_module(module), name)()
    except (ImportError, AttributeError, TypeError, ValueError) as err:
        raise ValueError(f"driver {text!r}: not a seat specification and cannot be imported "
                         f"and built as package.module:Class ({type(err).__name__}: {err}); "
                         f"valid: {', '.join(SEAT_KINDS)}") from None
    return parse_seat(obj)


def _unknown(spec: Any) -> ValueError:
    return ValueError(f"unknown driver {spec!r}; valid: {', '.join(SEAT_KINDS)}")
