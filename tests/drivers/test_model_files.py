"""Saved Koopman model files: a round trip, and every bad file a ValueError naming it."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from koopenv.drivers.advice_map import AdviceMap
from koopenv.drivers.koopman import KoopmanDriverModel

THETA = np.array([[0.95, 0.02, 0.03], [-0.01, 0.9, 0.05]])
"""A tiny stable scaled operator ``[A_s B_s]`` of degree 1 (observables ``v``, ``F``)."""


@pytest.fixture
def model():
    m = KoopmanDriverModel.from_operator(THETA, 4, degree=1)
    m.advice_map_ = AdviceMap(wish_ratio=1.1, full_cut_mps=2.0, far_share=0.3, above_share=0.8)
    m.fidelity_ = {"runaway_ok": True}
    return m


@pytest.fixture
def saved(model, tmp_path):
    return model.save(tmp_path / "model.npz")


def _arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _write(path, **arrays):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())
    return path


def _with_meta(saved, tmp_path, change):
    arrays = _arrays(saved)
    meta = json.loads(str(arrays["metadata_json"]))
    change(meta)
    arrays["metadata_json"] = np.array(json.dumps(meta))
    return _write(tmp_path / "edited.npz", **arrays)


def _refused(path, words):
    with pytest.raises(ValueError, match=words) as info:
        KoopmanDriverModel.load(path)
    assert str(path) in str(info.value)
    return info.value


def test_round_trip(model, saved):
    back = KoopmanDriverModel.load(saved)
    np.testing.assert_array_equal(back.A_, model.A_)
    np.testing.assert_array_equal(back.B_, model.B_)
    assert back.preview_steps_ == 4 and back.get_params() == model.get_params()
    assert back.advice_map_ == model.advice_map_ and back.fidelity_ == model.fidelity_
    u = np.linspace(0.0, 15.0, 200)
    np.testing.assert_array_equal(back.simulate([5.0, 300.0], u), model.simulate([5.0, 300.0], u))


def test_npy_text_and_empty_files(tmp_path):
    np.save(tmp_path / "operator.npy", THETA)
    _refused(tmp_path / "operator.npy", "a single .npy array, not an .npz archive")
    (tmp_path / "notes.npz").write_text("degree: 3\n")
    _refused(tmp_path / "notes.npz", "not a zip archive")
    (tmp_path / "empty.npz").write_bytes(b"")
    _refused(tmp_path / "empty.npz", "empty, 0 bytes")
    with pytest.raises(FileNotFoundError):
        KoopmanDriverModel.load(tmp_path / "absent.npz")


@pytest.mark.parametrize("key", ["theta_scaled", "metadata_json"])
def test_missing_arrays_are_named(saved, tmp_path, key):
    arrays = {k: v for k, v in _arrays(saved).items() if k != key}
    _refused(_write(tmp_path / "partial.npz", **arrays), rf"arrays missing: \['{key}'\]")


def test_missing_metadata_keys_are_named(saved, tmp_path):
    def drop(meta):
        del meta["preview_steps"]
        del meta["params"]["degree"]

    _refused(_with_meta(saved, tmp_path, drop),
             r"metadata keys missing: \['preview_steps'\]; params missing: \['degree'\]")


@pytest.mark.parametrize("key", ["theta_scaled", "A"])
def test_nan_arrays_are_refused(saved, tmp_path, key):
    arrays = _arrays(saved)
    arrays[key] = np.full_like(arrays[key], np.nan)
    _refused(_write(tmp_path / "nan.npz", **arrays), rf"non-finite values .* in \['{key}'\]")


def test_nan_parameters_are_refused(saved, tmp_path):
    path = _with_meta(saved, tmp_path,
                      lambda meta: meta["params"].update(speed_scale=float("nan")))
    _refused(path, r"non-finite values .*params.speed_scale")


def test_metadata_that_make_no_model(saved, tmp_path):
    _refused(_with_meta(saved, tmp_path, lambda meta: meta["params"].update(degree=3)),
             "do not make a model.*operator must have shape")
    arrays = _arrays(saved)
    arrays["metadata_json"] = np.array("{not json")
    _refused(_write(tmp_path / "json.npz", **arrays), "metadata_json is not valid JSON")


def test_pickled_members_are_never_loaded(saved, tmp_path):
    arrays = _arrays(saved)
    arrays["theta_scaled"] = np.array([{"evil": 1}], dtype=object)
    _refused(_write(tmp_path / "pickled.npz", **arrays), "not a readable .npz file")


@pytest.mark.parametrize("how", ["truncated", "bit-flipped"])
def test_damaged_files(saved, how):
    raw = saved.read_bytes()
    if how == "truncated":
        saved.write_bytes(raw[: len(raw) - 40])
    else:
        flipped = bytearray(raw)
        flipped[len(raw) // 2] ^= 0x01
        saved.write_bytes(bytes(flipped))
    _refused(saved, "truncated or damaged")


def test_concurrent_saves_leave_one_whole_model_and_no_temporary_files(model, tmp_path,
                                                                       concurrently):
    import functools
    import threading

    other = KoopmanDriverModel.from_operator(THETA * 0.5, 2, degree=1)
    path = tmp_path / "model.npz"
    start = threading.Barrier(2)

    def save_many(m):
        start.wait(timeout=30)
        for _ in range(50):
            m.save(path)

    concurrently([functools.partial(save_many, m) for m in (model, other)])
    back = KoopmanDriverModel.load(path)
    assert any(np.array_equal(back.A_scaled_, m.A_scaled_) for m in (model, other))
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]


def test_a_damaged_file_is_refused_without_leaving_it_open(saved, damage):
    import gc
    import warnings

    damage(saved, "truncated")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        with pytest.raises(ValueError, match="truncated or damaged"):
            KoopmanDriverModel.load(saved)
        gc.collect()  # an unclosed file warns when it is collected
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)]
