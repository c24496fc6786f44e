"""The compiled per-row people and road sensor: compiled against interpreted, bit for bit."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from koopenv.drivers.human import NOISE_BLOCK, HumanDriver, study_population
from koopenv.drivers.person import P_PREVIEW, person_row, preview_advisory
from koopenv.drivers.road import RoadAhead, RoadSensor, sense_row
from koopenv.route import GradePoint, Route, SpeedLimit, StopSign, TrafficLight, Turn
from koopenv.vehicle import step_speed

DT = 0.025
ROUTE = Route(name="kernel test road", length_m=1500.0,
              speed_limits=(SpeedLimit(0.0, 700.0, 15.0), SpeedLimit(700.0, 1500.0, 20.0)),
              stop_signs=(StopSign(400.0),),
              traffic_lights=(TrafficLight(900.0, 30.0, 12.0, 4.0, 3.0),),
              turns=(Turn(1200.0, 7.0),),
              grade=(GradePoint(0.0, 0.0), GradePoint(600.0, 0.03), GradePoint(1100.0, -0.02)))
"""Short, with one of everything: two limits, a stop sign, a light, a turn, grades."""


class GridProfile:
    """An advisory on a distance grid, read as ``np.interp`` (as an ``EcoProfile`` is)."""

    def __init__(self) -> None:
        self.s = np.linspace(0.0, ROUTE.length_m, 301)
        self.v = 12.0 + 4.0 * np.sin(self.s / 90.0)
        self.v[(self.s > 380.0) & (self.s < 420.0)] = 0.0

    def speed_at(self, s_m):
        return np.interp(np.asarray(s_m, dtype=float), self.s, self.v)


PROFILE = GridProfile()


def _people():
    people = list(study_population(18)[12:18])
    people[0] = dataclasses.replace(people[0], inattention_start_s=(5.0, 40.0),
                                    inattention_duration_s=(10.0, 8.0))
    people[1] = dataclasses.replace(people[1], fatigue_delay_rate=0.02, rolling_stop_mps=1.2)
    return people


def _drive(driver, n_samples, *, active_of=None, before_step=None):
    """Close the loop on ROUTE; returns forces, positions, speeds, times (T, N)."""
    sensor = RoadSensor(ROUTE)
    n = driver.n
    s, v = np.zeros(n), np.zeros(n)
    out = {key: [] for key in ("f", "s", "v", "t")}
    for k in range(n_samples):
        if before_step is not None:
            before_step(k, driver)
        t = driver.time_s
        road = sensor.sense(t, s, v)
        act = None if active_of is None else active_of(k)
        f = driver.step(PROFILE.speed_at(s), road, active=act)
        for key, val in (("f", f), ("s", s), ("v", v), ("t", t)):
            out[key].append(np.array(val))
        v_new = step_speed(v, f, road.grade, DT)
        if act is not None:
            v_new = np.where(act, v_new, v)
        s, v = s + 0.5 * (v + v_new) * DT, v_new
    return {key: np.array(val) for key, val in out.items()}


def _bits(a):
    return np.ascontiguousarray(a).view(np.uint8)


def _same_bits(a, b):
    np.testing.assert_array_equal(_bits(a), _bits(b))


# ------------------------------------------------------------- compiled vs interpreted
def test_compiled_person_and_sensor_equal_their_interpreted_code():
    people = _people()
    compiled = HumanDriver(people, advisory=PROFILE)
    compiled.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(4))
    trace = _drive(compiled, 2400)
    # the same drive through person_row.py_func and sense_row.py_func, row by row
    ref = HumanDriver(people, advisory=PROFILE)
    ref.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(4))
    tables = RoadSensor(ROUTE).tables
    args = ref.kernel_args()
    params = args[0]
    forces = np.empty_like(trace["f"])
    for k in range(trace["f"].shape[0]):
        ref.prefetch_noise(np.arange(ref.n), 1)
        for i in range(ref.n):
            s, v, t = trace["s"][k, i], trace["v"][k, i], trace["t"][k, i]
            road = sense_row.py_func(tables, t, s, v)
            v_seen = preview_advisory.py_func(PROFILE.s, PROFILE.v, s, v, params[i, P_PREVIEW])
            forces[k, i] = person_row.py_func(i, v_seen, road, *args)
    _same_bits(forces, trace["f"])
    assert trace["s"][-1].min() > 420.0  # past the stop sign: stops, dwell and lights ran


_INTERPRETED = """
import sys
import numpy as np
sys.path.insert(0, {test_dir!r})
import test_person_kernel as t
from koopenv.drivers import person
assert not hasattr(person.person_row, "py_func")  # plain Python: the jit is off
d = t.HumanDriver(t._people(), advisory=t.PROFILE)
d.reset(np.zeros(d.n), np.zeros(d.n), rng=np.random.default_rng(8))
np.save({out!r}, t._drive(d, 500)["f"])
"""


def test_numba_disable_jit_runs_the_same_numbers(tmp_path):
    out = tmp_path / "f.npy"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    code = _INTERPRETED.format(test_dir=str(Path(__file__).parent), out=str(out))
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=300)
    d = HumanDriver(_people(), advisory=PROFILE)
    d.reset(np.zeros(d.n), np.zeros(d.n), rng=np.random.default_rng(8))
    _same_bits(np.load(out), _drive(d, 500)["f"])


@njit
def _period(tables, s_grid, v_grid, s, v, t, args, out):
    """A compiled decision period as an env would run it: car by car, sample by sample, on
    recorded positions, speeds and times (T, N)."""
    (params, f, buffer, noise, ring, drawn, w, cleared, dwell, light_seen, decision, k,
     ep_start, ep_end) = args  # person_row is inlined, and numba inlines no *args call
    for j in range(s.shape[0]):
        for i in range(s.shape[1]):
            road = sense_row(tables, t[j, i], s[j, i], v[j, i])
            v_seen = preview_advisory(s_grid, v_grid, s[j, i], v[j, i], params[i, P_PREVIEW])
            out[j, i] = person_row(i, v_seen, road, params, f, buffer, noise, ring, drawn, w,
                                   cleared, dwell, light_seen, decision, k, ep_start, ep_end)


def test_a_compiled_period_with_prefetched_noise_equals_step():
    people = _people()
    ref = HumanDriver(people, advisory=PROFILE)
    ref.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(2))
    trace = _drive(ref, 2 * NOISE_BLOCK + 400)  # crosses two block boundaries
    d = HumanDriver(people, advisory=PROFILE)
    d.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(2))
    tables = RoadSensor(ROUTE).tables
    out = np.empty_like(trace["f"])
    period = 40
    for j0 in range(0, out.shape[0], period):
        sl = slice(j0, j0 + period)
        d.prefetch_noise(np.arange(d.n), period)
        _period(tables, PROFILE.s, PROFILE.v, trace["s"][sl], trace["v"][sl], trace["t"][sl],
                d.kernel_args(), out[sl])
    _same_bits(out, trace["f"])


def test_prefetching_noise_ahead_changes_no_number():
    people = _people()
    plain = HumanDriver(people, advisory=PROFILE)
    plain.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(3))
    ahead = HumanDriver(people, advisory=PROFILE)
    ahead.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(3))
    jumps = np.random.default_rng(0)

    def prefetch(k, driver):
        if k % 97 == 0:  # now and then, some rows, as far ahead as allowed
            rows = np.flatnonzero(jumps.random(driver.n) < 0.5)
            driver.prefetch_noise(rows, int(jumps.integers(1, NOISE_BLOCK + 1)))

    _same_bits(_drive(ahead, 2500, before_step=prefetch)["f"], _drive(plain, 2500)["f"])


def test_reset_rows_mid_drive_equals_a_fresh_driver():
    people = _people()
    batch = HumanDriver(people, advisory=PROFILE)
    batch.reset(np.zeros(len(people)), np.zeros(len(people)), rng=np.random.default_rng(1))
    _drive(batch, 1500, active_of=lambda k: np.arange(len(people)) != 2 if k > 700 else None)
    batch.reset_rows(np.array([2, 4]), 0.0, 0.0,
                     rngs=[np.random.default_rng(11), np.random.default_rng(12)])
    assert np.all(batch.time_s[[2, 4]] == 0.0)
    active = np.isin(np.arange(len(people)), [2, 4])
    f_batch = _drive(batch, 1200, active_of=lambda k: active)["f"]
    alone = HumanDriver([people[4]], advisory=PROFILE)
    alone.reset_rows(np.array([0]), 0.0, 0.0, rngs=[np.random.default_rng(12)])
    _same_bits(f_batch[:, 4], _drive(alone, 1200)["f"][:, 0])


# ------------------------------------------------------------------------------ sensor
def test_compiled_sense_row_equals_its_interpreted_code():
    sensor = RoadSensor(ROUTE)
    rng = np.random.default_rng(5)
    edges = np.array([0.0, 400.0, 700.0, 900.0, 1190.0, 1210.0, 1500.0, 600.0, 1100.0])
    s = np.concatenate([np.linspace(-5.0, 1505.0, 3001), edges, np.nextafter(edges, -np.inf),
                        np.nextafter(edges, np.inf)])
    t = rng.uniform(-50.0, 500.0, s.size)
    t[:40] = 3.0 + 30.0 * np.arange(40) / 4.0  # on and around the light's phase changes
    v = rng.uniform(0.0, 25.0, s.size)
    road = sensor.sense(t, s, v)
    fields = [f.name for f in dataclasses.fields(RoadAhead)]
    for i in range(s.size):
        row = sense_row.py_func(sensor.tables, t[i], s[i], v[i])
        got = tuple(getattr(road, name)[i] for name in fields)
        assert _bits(np.array(row, dtype=float)).tobytes() == \
            _bits(np.array(got, dtype=float)).tobytes(), (i, row, got)


# ------------------------------------------------------------------------------ errors
def test_clear_errors():
    people = _people()[:2]
    d = HumanDriver(people)
    road = RoadSensor(ROUTE).sense(0.0, np.zeros(2), np.zeros(2))
    for call in (lambda: d.step(np.ones(2), road), d.kernel_args,
                 lambda: d.prefetch_noise([0], 1)):
        with pytest.raises(RuntimeError, match="reset"):
            call()
    d.reset(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="samples_ahead"):
        d.prefetch_noise([0, 1], NOISE_BLOCK + 1)
    with pytest.raises(ValueError, match=r"road\.t_s"):
        d.step(np.ones(2), RoadSensor(ROUTE).sense(0.0, np.zeros(3), np.zeros(3)))
    with pytest.raises(ValueError, match="active"):
        d.step(np.ones(2), road, active=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="NaN"):
        RoadSensor(ROUTE).sense(0.0, np.array([np.nan]), 0.0)
    # compiled code that skips the prefetch is told so instead of reading stale noise
    row = sense_row(RoadSensor(ROUTE).tables, 0.0, 0.0, 0.0)
    with pytest.raises(RuntimeError, match="prefetch_noise"):
        person_row(0, 10.0, row, *d.kernel_args())
