"""Fit candidate surrogates of the study people with a variant of the seats' recipe.

The environment's seats ``koopman:<id>`` are fitted by
:func:`koopenv.envs.models.fit_seated_model`. A change to that recipe is held against the
people before it becomes the seats': this script fits every study driver with the variant
and writes ``OUT/driver<id>.npz``, which ``scripts/closed_loop_fidelity.py --models OUT``
puts through the fidelity acceptance, the runaway check, fast advice and the step response::

    python scripts/fit_candidates.py --exclude-stop-signs --out runs/candidates/stop_signs
    python scripts/closed_loop_fidelity.py --models runs/candidates/stop_signs \\
        --seeds 2100,2101,2102,2103 --out runs/candidates/stop_signs/fidelity

Choose on seeds of your own (above: 2100-2103) and keep the acceptance's seeds (2000-2003)
for the last word. Variant available: ``--exclude-stop-signs``, the approaches to stop signs
cut out of the fit's data as the red-light stops already are
(:func:`koopenv.data.stop_sign_mask`).

The folder also gets ``seats.json`` (:data:`koopenv.envs.models.CANDIDATE_MANIFEST`: the
study and the recipe), so that ``KOOPENV_SEATS=OUT`` can seat the candidates in every env of
a process, and the advisors trained on them can be tried on the people
(``docs/identification_protocol.md``, *Judging a candidate by its advisors*).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop_fidelity import parse_ids  # noqa: E402


@dataclasses.dataclass(frozen=True)
class CandidateSettings:
    """What :func:`main` fits."""

    drivers: str = "1-18"
    """Study drivers: a range ``a-b`` or a comma list."""
    exclude_stop_signs: bool = False
    """Cut the approaches to stop signs out of the fit's data."""
    study_seed: int = 0
    """Seed of the synthetic study whose people are fitted (the seats' is 0)."""
    out: str = "runs/candidates"
    """Output folder of the ``driver<id>.npz`` files."""


def parse_args(argv=None) -> CandidateSettings:
    from agents.common import parse_settings

    return parse_settings(CandidateSettings, argv, __doc__.splitlines()[0])


def main(argv=None) -> dict[int, Path]:
    """Fit and save every driver's candidate; returns ``{driver: file}``."""
    from koopenv.envs import models
    from koopenv.progress import progress_bar

    st = parse_args(argv)
    ids = parse_ids(st.drivers)
    known = set(models.study_driver_ids(st.study_seed))
    if not ids or not set(ids) <= known:
        raise SystemExit(f"--drivers {st.drivers!r}: the study's drivers are "
                         f"{min(known)}-{max(known)}")
    route = models.resolve_route(None)
    study = models.study(route, st.study_seed)
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    t0 = time.perf_counter()
    for i in progress_bar(ids, desc="candidate fits", unit="driver"):
        model = models.fit_seated_model(study, [i], route=route,
                                        exclude_stop_signs=st.exclude_stop_signs)
        files[i] = out / models.CANDIDATE_FILE.format(i)
        model.save(files[i])
    recipe = ("the seats' recipe with the stop-sign approaches cut" if st.exclude_stop_signs
              else "the seats' recipe")
    models.write_candidate_manifest(out, route=route, seed=st.study_seed, recipe=recipe)
    print(f"{len(ids)} candidates in {out} ({time.perf_counter() - t0:.0f} s); measure them "
          f"with: python scripts/closed_loop_fidelity.py --models {out}")
    return files


if __name__ == "__main__":
    main()
