"""Loading and caching of what the environment needs: route, DP profile, driver models.

Everything here is computed at most once per process (``functools.lru_cache``) and, where it
takes seconds, once per machine (on disk), never per episode:

* the eco-driving DP profile: :func:`koopenv.advisory.solve_eco_driving`'s own memory and disk
  cache (``$KOOPENV_CACHE_DIR/dp``, by default ``~/.cache/koopenv/dp``);
* the Koopman models of the study drivers and of the population: fitted once on the
  synthetic study (:func:`koopenv.data.generate_study`: the DP trip and the identification
  protocol's trips) by :func:`koopenv.data.fitting.fit_study_model` (signal stops cut out;
  the per-driver models with their advice maps, :data:`ADVICE_MAP`) and stored as ``.npz`` + JSON
  metadata (:meth:`KoopmanDriverModel.save`) under :func:`cache_root` ``/envs``, keyed by the
  route's fingerprint, the study seed, the fit's hyper-parameters and the source of the
  modules behind the study and the fit (:data:`FIT_MODULES`). A file that does not read
  (damaged, or another format version) is refitted with a warning and replaced.

``KOOPENV_CACHE_DIR`` moves the whole cache (tests and ``SubprocVecEnv`` workers share it).
``KOOPENV_SEATS`` (:data:`SEATS_DIR_VAR`) replaces the study drivers' seats with candidate
models from a folder (``scripts/fit_candidates.py`` writes one), so that a new fit can be
carried through training, selection and transfer before it becomes the seats'.
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from pathlib import Path
from typing import Any

from koopenv.fileio import cache_root
from koopenv.route import Route

N_STUDY_DRIVERS = 18
"""Number of people in the study the seats come from (the paper's 18)."""

KOOPMAN_DEGREE = 3
"""Degree of the population model's polynomial observables (the paper's; the base of the
online RLS model)."""

SEAT_DEGREE = 2
"""Degree of the per-driver seated models' observables [-]: chosen by closed-loop
counterfactual fidelity (:func:`koopenv.data.fitting.fit_advice_map` tables the candidates:
degree 2 agreed with the people's effect of changed advice at correlation 0.86 against 0.77
for the paper's degree 3 and -0.02 for a linear model, on held-out episode seeds; 0.87 with
the perceived cap under a braking envelope)."""

KOOPMAN_PREVIEW = "auto"
"""Input look-ahead of the seated models: chosen by validation error (DESIGN.md: people
anticipate; the current advisory as input gave an unstable operator)."""

ADVICE_MAP = True
"""Fit the seated per-driver models for closed-loop use: with the advice their person takes
(:mod:`koopenv.drivers.advice_map`) and on data that keeps the pull-away from red lights
(``keep_departures``: a seated model must launch after every red it meets). The population
model (the base of the online RLS model) stays the paper's: one map for 18 people of different
wishes would be nobody's."""

_FIT_TAG = f"d{KOOPMAN_DEGREE}s{SEAT_DEGREE}-p{KOOPMAN_PREVIEW}-v5"


def resolve_route(route: Any) -> Route:
    """A :class:`Route` from None (default), a Route, or a JSON path."""
    if route is None:
        return Route.default()
    if isinstance(route, Route):
        return route
    return _route_from_file(str(route))


@functools.lru_cache(maxsize=8)
def _route_from_file(path: str) -> Route:
    return Route.from_json(path)


@functools.lru_cache(maxsize=8)
def dp_profile(route: Route, soc0: float = 0.40, gamma: float = 0.5) -> Any:
    """The eco-driving DP profile of ``route`` (memory + disk cache of koopenv.advisory)."""
    from koopenv.advisory import solve_eco_driving

    return solve_eco_driving(route, soc0=soc0, gamma=gamma)


@functools.lru_cache(maxsize=8)
def mdot_norm(soc0: float = 0.40) -> float:
    """The DP's default normalising fuel rate [g/s]."""
    from koopenv.advisory import reference_mdot_norm

    return reference_mdot_norm(soc=soc0)


@functools.lru_cache(maxsize=4)
def study(route: Route, seed: int = 0) -> Any:
    """The synthetic study on ``route`` (computed only when a model is not on disk)."""
    from koopenv.data.protocol import IdentificationProtocol
    from koopenv.data.study import generate_study

    return generate_study(N_STUDY_DRIVERS, seed=seed, route=route,
                          protocol=IdentificationProtocol(seed=seed))


def study_driver_ids(seed: int = 0) -> list[int]:
    """Ids of the study's drivers (1..18)."""
    return list(range(1, N_STUDY_DRIVERS + 1))


def human_params(driver_id: int, seed: int = 0) -> Any:
    """The :class:`HumanParams` of study driver ``driver_id``.

    :raises ValueError: for an id outside the study
    """
    from koopenv.drivers.human import study_population

    _check_id(driver_id)
    return study_population(N_STUDY_DRIVERS, seed)[driver_id - 1]


def _check_id(driver_id: int) -> None:
    if not 1 <= driver_id <= N_STUDY_DRIVERS:
        raise ValueError(f"study driver id {driver_id} does not exist; valid ids: "
                         f"1..{N_STUDY_DRIVERS}")


FIT_MODULES = ("koopenv.data.fitting", "koopenv.data.study", "koopenv.data.protocol",
               "koopenv.data.recording", "koopenv.envs.fleet", "koopenv.envs.seats",
               "koopenv.envs.physics", "koopenv.envs.sample", "koopenv.envs.closed_form",
               "koopenv.envs.bookkeeping", "koopenv.envs.traffic", "koopenv.drivers.idm",
               "koopenv.drivers.human",
               "koopenv.drivers.person", "koopenv.npscalar", "koopenv.route.signals",
               "koopenv.drivers.road", "koopenv.drivers.koopman", "koopenv.drivers.lifting",
               "koopenv.drivers.advice_map",
               "koopenv.vehicle.longitudinal", "koopenv.vehicle.params", "koopenv.advisory.dp",
               "koopenv.advisory.cost")
"""Modules whose source enters the key of a cached fit (the study and the fit behind it)."""


def _model_path(route: Route, seed: int, key: str) -> Path:
    from koopenv.advisory.cache import code_digest

    code = code_digest(FIT_MODULES)[:12]
    name = f"koopman-{route.fingerprint()[:16]}-s{seed}-{_FIT_TAG}-{code}-{key}.npz"
    return cache_root() / "envs" / name


SEATS_DIR_VAR = "KOOPENV_SEATS"
"""Environment variable: a folder of candidate seats. Where it is set, :func:`koopman_driver`
(every ``koopman:<id>`` seat, the population's training seats, the fidelity tool's and
the transfer's surrogates) loads ``<folder>/driver<id>.npz`` (:data:`CANDIDATE_FILE`) instead
of the cached fit, for the study and route the folder's :data:`CANDIDATE_MANIFEST` names.
Subprocesses inherit it, so ``SubprocVecEnv`` workers seat the same models."""

CANDIDATE_FILE = "driver{}.npz"
"""Name of driver ``<id>``'s model in a folder of candidate seats."""

CANDIDATE_MANIFEST = "seats.json"
"""The file of a candidate folder that names the study (route fingerprint, study seed) and the
recipe its models were fitted by (``scripts/fit_candidates.py`` writes it)."""


class CandidateSeatsWarning(UserWarning):
    """The seats of this process are candidate models (:data:`SEATS_DIR_VAR`), not the fits
    of the environment's own recipe."""


_ANNOUNCED: set[str] = set()
"""Candidate folders this process has warned about (once each)."""


def candidate_seats() -> str:
    """The folder of ``$KOOPENV_SEATS`` (:data:`SEATS_DIR_VAR`); ``""`` where the seats are
    the environment's own fits."""
    return os.environ.get(SEATS_DIR_VAR, "")


def candidate_seats_note() -> str:
    """The words a report says its surrogates with: ``""`` for the environment's own fits, else
    which candidate folder seated them (one wording for every script)."""
    folder = candidate_seats()
    return (f"the candidate seats of `{folder}` (`{SEATS_DIR_VAR}`), not the environment's own "
            "fits" if folder else "")


def koopman_driver(driver_id: int, route: Route | None = None, seed: int = 0) -> Any:
    """The Koopman model of study driver ``driver_id``: the disk-cached fit, or with
    ``$KOOPENV_SEATS`` set the candidate in that folder (:data:`SEATS_DIR_VAR`).

    :param driver_id: 1..18
    :param route: the study's route (default route if None)
    :param seed: study seed
    """
    return _koopman_driver(driver_id, route, seed, candidate_seats())


@functools.lru_cache(maxsize=64)
def _koopman_driver(driver_id: int, route: Route | None, seed: int, folder: str) -> Any:
    _check_id(driver_id)
    route = resolve_route(route)
    if not folder:
        return _cached_fit(route, seed, f"driver{driver_id}", (driver_id,))
    model = load_candidate(folder, driver_id, route=route, seed=seed)
    if folder not in _ANNOUNCED:
        _ANNOUNCED.add(folder)
        warnings.warn(f"the seats koopman:<id> are the candidates of {folder!r} "
                      f"({model.candidate_recipe_}), not the environment's own fits "
                      f"({SEATS_DIR_VAR})", CandidateSeatsWarning, stacklevel=3)
    return model


def write_candidate_manifest(folder: str | os.PathLike, *, route: Route, seed: int,
                             recipe: str) -> Path:
    """Name the study and the recipe of a folder of candidate seats
    (:data:`CANDIDATE_MANIFEST`).

    :param folder: the folder of ``driver<id>.npz`` files
    :param route: the route the study was driven on
    :param seed: the study seed
    :param recipe: how the models were fitted, in words (shown wherever they are seated)
    """
    path = Path(folder) / CANDIDATE_MANIFEST
    path.write_text(json.dumps({"route": route.fingerprint(), "study_seed": int(seed),
                                "recipe": recipe}, indent=1) + "\n")
    return path


def load_candidate(folder: str | os.PathLike, driver_id: int, *, route: Route | None = None,
                   seed: int = 0) -> Any:
    """Driver ``driver_id``'s candidate model from ``folder`` (:data:`CANDIDATE_FILE`).

    :param folder: a folder of candidate seats
    :param driver_id: the study driver
    :param route: the route it is seated on (default route if None): must be the manifest's
    :param seed: the study seed it stands for: must be the manifest's
    :raises FileNotFoundError: the folder lacks the driver's file
    :raises ValueError: the folder's manifest names another study or route
    :return: the model, its manifest's recipe in ``candidate_recipe_``
    """
    from koopenv.drivers.koopman import KoopmanDriverModel

    folder = Path(folder)
    path = folder / CANDIDATE_FILE.format(driver_id)
    if not path.is_file():
        raise FileNotFoundError(f"candidate seats {str(folder)!r} ({SEATS_DIR_VAR}): no "
                                f"{path.name}; expected driver<id>.npz for every seated driver "
                                "(scripts/fit_candidates.py writes them)")
    manifest = folder / CANDIDATE_MANIFEST
    recipe = "no manifest"
    if manifest.is_file():
        meta = json.loads(manifest.read_text())
        recipe = meta.get("recipe", "")
        want = {"route": resolve_route(route).fingerprint(), "study_seed": int(seed)}
        wrong = [k for k, v in want.items() if meta.get(k) != v]
        if wrong:
            fitted = ", ".join(f"{k} {meta.get(k)!r}" for k in wrong)
            seated = ", ".join(f"{k} {want[k]!r}" for k in wrong)
            raise ValueError(f"candidate seats {str(folder)!r}: fitted for {fitted}, seated "
                             f"for {seated}")
    model = KoopmanDriverModel.load(path)
    model.candidate_recipe_ = recipe
    return model


@functools.lru_cache(maxsize=8)
def koopman_population(route: Route | None = None, seed: int = 0) -> Any:
    """The population Koopman model, fitted on all study drivers (disk-cached)."""
    route = resolve_route(route)
    return _cached_fit(route, seed, "population", tuple(study_driver_ids(seed)))


def fit_seated_model(study: Any, driver_ids: Any, *, route: Route, personal: bool = True,
                     exclude_stop_signs: bool = False) -> Any:
    """Fit a model the way the environment's seats are fitted (one owner of the recipe).

    :param study: a :class:`koopenv.data.Study` (the synthetic study, or a person's logs from
        :func:`koopenv.data.load_logs`)
    :param driver_ids: whose trips to fit
    :param route: the route the trips were driven on
    :param personal: a person's model for the seat (:data:`ADVICE_MAP`: advice map and
        pull-aways kept); False: the population's, the paper's fit
    :param exclude_stop_signs: also cut the approaches to stop signs out of the fit's data
        (:func:`koopenv.data.stop_sign_mask`): a candidate recipe, not the seats' (measure it
        with ``scripts/fit_candidates.py`` and ``scripts/closed_loop_fidelity.py --models``)
    """
    from koopenv.data.fitting import fit_study_model

    seat = personal and ADVICE_MAP
    return fit_study_model(study, driver_ids, degree=SEAT_DEGREE if seat else KOOPMAN_DEGREE,
                           preview_s=KOOPMAN_PREVIEW, route=route, advice_map=seat,
                           keep_departures=seat, exclude_stop_signs=exclude_stop_signs)


def seat_pieces(study: Any, driver_ids: Any, *, route: Route) -> tuple[list, list, list]:
    """The data a person's seated model is fitted on (:func:`fit_seated_model`'s cut): the
    advisory-response pieces of their DP and protocol trips with the pull-aways kept.

    :param study: a :class:`koopenv.data.Study`
    :param driver_ids: whose trips to take
    :param route: the route they were driven on
    :return: ``(xs, us, caps)``: states ``(T_i, 2)`` [v m/s, F N], displayed advice [m/s] and
        perceived caps [m/s] of every piece (:func:`koopenv.data.fitting.study_trajectories`,
        :func:`~koopenv.data.fitting.study_caps`)
    """
    from koopenv.data.fitting import study_caps, study_trajectories

    cut = {"route": route, "keep_departures": ADVICE_MAP}
    xs, us = study_trajectories(study, driver_ids, **cut)
    return xs, us, study_caps(study, driver_ids, **cut)


def _cached_fit(route: Route, seed: int, key: str, ids: tuple[int, ...]) -> Any:
    """The disk-cached fit of ``ids``: loaded if its file reads, else fitted and saved.

    A file that does not read (truncated, emptied, bit-flipped, another format version) is a
    miss (:func:`koopenv.fileio.load_or_miss`: a ``DamagedCacheWarning`` names it and
    the error) and is replaced by the new fit.

    :param route: the study's route
    :param seed: study seed
    :param key: the entry's name in the file name (``driver<i>`` or ``population``)
    :param ids: the study drivers whose trips are fitted
    """
    from koopenv.drivers.koopman import KoopmanDriverModel
    from koopenv.fileio import load_or_miss

    path = _model_path(route, seed, key)
    model = load_or_miss(path, KoopmanDriverModel.load)
    if model is not None:
        return model
    model = fit_seated_model(study(route, seed), ids, route=route, personal=len(ids) == 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    # save is atomic (koopenv.atomic.write_atomic): it replaces a damaged file whole, and two
    # processes fitting the same entry at once leave one complete file
    model.save(path)
    return model
