"""One parser of seat specifications for the env, the scripts and record_trips."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from koopenv.drivers.human import HumanDriver
from koopenv.envs import models
from koopenv.envs.seat_specs import SEAT_KINDS, parse_seat
from koopenv.envs.speed_advisory import SpeedAdvisoryEnv


class OwnDriver:
    name = "alice"

    def reset(self, v0_mps, f0_n, *, rng=None):
        pass

    def step(self, v_adv_mps, road):
        return np.zeros(np.shape(road.v_mps))


@pytest.fixture()
def own_module(monkeypatch):
    mod = types.ModuleType("own_drivers_for_test")
    mod.OwnDriver = OwnDriver
    monkeypatch.setitem(sys.modules, "own_drivers_for_test", mod)
    return mod


@pytest.mark.parametrize(("spec", "kind", "name", "driver_id"), [
    ("koopman:7", "koopman", "koopman:7", 7), (" human:18 ", "human", "human:18", 18),
    ("idm", "idm", "idm", None), ("koopman:population", "population", "koopman:population",
                                  None)])
def test_study_specifications(spec, kind, name, driver_id):
    seat = parse_seat(spec)
    assert (seat.kind, seat.name, seat.driver_id) == (kind, name, driver_id)
    assert seat.env_value == name


def test_a_bare_id_is_a_koopman_seat_only_where_allowed():
    assert parse_seat("18", allow_bare_id=True).name == "koopman:18"
    with pytest.raises(ValueError, match="unknown driver"):
        parse_seat("18")


def test_model_files_and_objects_are_named(tmp_path):
    model = models.koopman_driver(17)
    path = model.save(tmp_path / "alice.npz")
    assert parse_seat(str(path)).name == "koopman:alice"
    assert parse_seat(path).kind == "model_file"
    assert parse_seat(model).name == "koopman:custom"
    people = HumanDriver([models.human_params(3)])
    assert parse_seat(people).name == "human:custom"
    assert parse_seat(OwnDriver()).name == "alice"


def test_an_importable_class_is_built(own_module):
    seat = parse_seat("own_drivers_for_test:OwnDriver")
    assert seat.kind == "object" and isinstance(seat.obj, OwnDriver) and seat.name == "alice"


@pytest.mark.parametrize("spec", ["koopman:0", "koopman:19", "human:x", "nobody",
                                  "no_such_module_xyz:Driver", 3.5, "missing.npz"])
def test_bad_specifications_say_what_is_accepted(spec):
    with pytest.raises(ValueError) as err:
        parse_seat(spec)
    msg = str(err.value)
    assert ("valid ids: 1..18" in msg or "does not exist" in msg
            or all(kind in msg for kind in SEAT_KINDS))


def test_the_env_names_its_seat_after_the_file_and_accepts_paths(tmp_path):
    path = models.koopman_driver(18).save(tmp_path / "bob.npz")
    env = SpeedAdvisoryEnv(driver=path, max_time_s=5.0)
    _, info = env.reset(seed=0)
    assert info["driver"] == "koopman:bob"
    env = SpeedAdvisoryEnv(driver=OwnDriver(), max_time_s=5.0)
    assert env.reset(seed=0)[1]["driver"] == "alice"
