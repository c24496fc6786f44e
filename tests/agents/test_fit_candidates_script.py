"""scripts/fit_candidates.py: candidate surrogates by a variant of the seats' recipe."""

from __future__ import annotations

import numpy as np
import pytest

from koopenv.drivers.koopman import KoopmanDriverModel
from koopenv.envs import models


def test_without_a_variant_the_candidate_is_the_seat_and_the_variant_differs(tmp_path,
                                                                             load_script):
    mod = load_script("fit_candidates")
    plain = mod.main(["--drivers", "17", "--out", str(tmp_path / "plain")])
    cut = mod.main(["--drivers", "17", "--exclude-stop-signs", "--out", str(tmp_path / "cut")])
    seat = models.koopman_driver(17)
    same = KoopmanDriverModel.load(plain[17])
    np.testing.assert_array_equal(same.A_, seat.A_)
    np.testing.assert_array_equal(same.B_, seat.B_)
    assert not np.array_equal(KoopmanDriverModel.load(cut[17]).A_, seat.A_)


def test_drivers_outside_the_study_are_refused(tmp_path, load_script):
    mod = load_script("fit_candidates")
    with pytest.raises(SystemExit, match="study's drivers"):
        mod.main(["--drivers", "19", "--out", str(tmp_path)])
