"""EcoProfile storage and queries, and the solution cache."""

from __future__ import annotations

import io
import json
import threading
import warnings

import numpy as np
import pytest
from advisory_helpers import make_route

from koopenv.advisory import (
    EcoProfile,
    cache_info,
    clear_memory_cache,
    default_cache_dir,
    solve_eco_driving,
)
from koopenv.advisory.cache import cached_solve
from koopenv.advisory.profile import POINT_FIELDS, STEP_FIELDS
from koopenv.fileio import DamagedCacheWarning

FAST = {"dv2_m2ps2": 2.0}


@pytest.fixture(scope="module")
def small_route():
    return make_route(400.0, [(0, 400, 25)], stops=[200.0])


@pytest.fixture(scope="module")
def small_profile(small_route):
    return solve_eco_driving(small_route, cache=False, **FAST)


def _assert_same(a, b):
    for name in POINT_FIELDS + STEP_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.J == b.J and a.meta == b.meta


def test_speed_at_interpolates_and_is_vectorised(small_profile):
    p = small_profile
    np.testing.assert_array_equal(p.speed_at(p.s), p.v)
    mid = 0.5 * (p.s[:-1] + p.s[1:])
    np.testing.assert_allclose(p.speed_at(mid), 0.5 * (p.v[:-1] + p.v[1:]))
    assert np.ndim(p.speed_at(3.0)) == 0
    assert p.speed_at(-5.0) == p.v[0] and p.speed_at(1e6) == p.v[-1]
    assert p.speed_at(np.zeros((2, 3))).shape == (2, 3)


def test_arrays_are_read_only(small_profile):
    with pytest.raises(ValueError):
        small_profile.v[3] = 1.0


def test_save_load_round_trip(small_profile, tmp_path):
    path = small_profile.save(tmp_path / "sub" / "prof.npz")
    assert path.is_file() and not list(path.parent.glob("*.tmp"))
    _assert_same(EcoProfile.load(path), small_profile)


def test_wrong_version_and_foreign_files_are_refused(small_profile, tmp_path):
    path = small_profile.save(tmp_path / "prof.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta_json"]))
    meta["format_version"] = 99
    data["meta_json"] = np.array(json.dumps(meta))
    buf = io.BytesIO()
    np.savez(buf, **data)
    path.write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="format_version 99"):
        EcoProfile.load(path)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(ValueError, match="meta_json"):
        EcoProfile.load(other)
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    with pytest.raises(ValueError, match="readable"):
        EcoProfile.load(junk)


def test_shape_mismatch_is_rejected(small_profile):
    fields = {n: getattr(small_profile, n) for n in POINT_FIELDS + STEP_FIELDS}
    fields["a"] = fields["a"][:-1]
    with pytest.raises(ValueError, match="EcoProfile.a"):
        EcoProfile(J=1.0, **fields)


def test_cache_dir_follows_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("KOOPENV_CACHE_DIR", str(tmp_path / "x"))
    assert default_cache_dir() == tmp_path / "x" / "dp"
    monkeypatch.delenv("KOOPENV_CACHE_DIR")
    assert default_cache_dir().parts[-3:] == (".cache", "koopenv", "dp")


def test_second_call_is_served_from_memory_then_disk(small_route, small_profile):
    first = solve_eco_driving(small_route, **FAST)
    assert cache_info()["misses"] == 1 and cache_info()["memory_hits"] == 0
    second = solve_eco_driving(small_route, **FAST)
    assert cache_info()["memory_hits"] == 1 and cache_info()["misses"] == 1
    assert second is first
    clear_memory_cache()
    third = solve_eco_driving(small_route, **FAST)
    assert cache_info() == {"memory_hits": 0, "disk_hits": 1, "misses": 0, "size": 1}
    _assert_same(third, first)
    # the cached solve is the uncached one (same arrays; only the timing in meta differs)
    for name in POINT_FIELDS + STEP_FIELDS:
        np.testing.assert_array_equal(getattr(first, name), getattr(small_profile, name))
    assert first.J == small_profile.J


def test_any_parameter_change_is_a_new_entry(small_route):
    solve_eco_driving(small_route, **FAST)
    solve_eco_driving(small_route, gamma=0.4, **FAST)
    solve_eco_driving(small_route, soc0=0.35, **FAST)
    assert cache_info()["misses"] == 3 and cache_info()["memory_hits"] == 0


@pytest.mark.parametrize("how", ["truncated", "empty", "bit-flipped", "text", ".npy"])
def test_damaged_file_is_refused_naming_it(small_profile, tmp_path, how, damage):
    path = small_profile.save(tmp_path / "prof.npz")
    damage(path, how)
    with pytest.raises(ValueError, match="not a readable .npz file for EcoProfile") as info:
        EcoProfile.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("how", ["truncated", "empty", "bit-flipped", "text"])
def test_damaged_disk_entry_is_a_warned_miss_and_replaced(small_route, how, damage):
    first = solve_eco_driving(small_route, **FAST)
    clear_memory_cache()
    (path,) = default_cache_dir().glob("*.npz")
    damage(path, how)
    with pytest.warns(DamagedCacheWarning, match=f"{path.name}.*recomputing and replacing"):
        again = solve_eco_driving(small_route, **FAST)
    assert cache_info()["misses"] == 1 and cache_info()["disk_hits"] == 0
    for name in POINT_FIELDS + STEP_FIELDS:
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temporary left
    _assert_same(EcoProfile.load(path), again)  # the damaged file was replaced
    clear_memory_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solve_eco_driving(small_route, **FAST)
    assert cache_info()["disk_hits"] == 1 and cache_info()["misses"] == 0


def test_two_writers_of_one_entry_leave_one_good_file(small_profile, concurrently):
    both_missed = threading.Barrier(2)

    def solve():
        both_missed.wait(timeout=30)  # each thread found no file and is about to write it
        return small_profile

    key = "0" * 64
    concurrently([lambda: cached_solve(key, solve)] * 2)
    assert cache_info()["misses"] == 2
    path = default_cache_dir() / f"{key}.npz"
    _assert_same(EcoProfile.load(path), small_profile)
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


def test_readers_never_see_a_half_written_entry(small_profile, tmp_path, concurrently):
    path = small_profile.save(tmp_path / "entry.npz")
    start = threading.Barrier(3)

    def write():
        start.wait(timeout=30)
        for _ in range(15):
            small_profile.save(path)

    def read():
        start.wait(timeout=30)
        for _ in range(30):
            _assert_same(EcoProfile.load(path), small_profile)

    concurrently([write, write, read])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry.npz"]
