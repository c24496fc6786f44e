"""numpy's semantics for one scalar at a time (koopenv.npscalar), compiled and not."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from koopenv.npscalar import (
    np_exp,
    np_interp,
    np_maximum,
    np_minimum,
    np_tanh,
    searchsorted_left,
    searchsorted_right,
)
from koopenv.route.signals import fixed_time_phase, signal_phase_row

RNG = np.random.default_rng(0)


def _bits(a):
    return np.ascontiguousarray(np.asarray(a, dtype=float)).view(np.int64)


@njit
def _unary(x, which):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = np_tanh(x[i]) if which == 0 else np_exp(x[i])
    return out


@pytest.mark.parametrize("which, ufunc", [(0, np.tanh), (1, np.exp)])
def test_tanh_and_exp_are_numpys_to_the_last_bit(which, ufunc):
    x = np.concatenate([RNG.normal(0.0, 3.0, 20000), -0.025 / RNG.uniform(0.05, 3.0, 5000),
                        [0.0, -0.0, np.inf, -np.inf, np.nan, 1e-310, 30.0, -30.0]])
    with np.errstate(over="ignore"):
        want = ufunc(x)
    np.testing.assert_array_equal(_bits(_unary(x, which)), _bits(want))
    plain = np.array([np_tanh(v) if which == 0 else np_exp(v) for v in x[:500]])
    np.testing.assert_array_equal(_bits(plain), _bits(want[:500]))


@njit
def _min_max(a, b):
    return np_minimum(a, b), np_maximum(a, b)


def test_min_and_max_keep_numpys_nan_and_signed_zero_rules():
    a = np.array([-0.0, 0.0, np.nan, 1.0, 2.0, -np.inf])
    b = np.array([0.0, -0.0, 1.0, np.nan, 1.0, 3.0])
    for i in range(a.size):
        got = _min_max(a[i], b[i])
        np.testing.assert_array_equal(_bits(got[0]), _bits(np.minimum(a[i:i + 1], b[i:i + 1])))
        np.testing.assert_array_equal(_bits(got[1]), _bits(np.maximum(a[i:i + 1], b[i:i + 1])))


@njit
def _interp_all(x, xp, fp):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = np_interp(x[i], xp, fp)
    return out


@pytest.mark.parametrize("xp, fp", [
    (np.array([0.0, 1.0, 1.0, 3.0, 7.5]), np.array([2.0, -1.0, 4.0, 0.5, 0.5])),  # a repeat
    (np.array([5.0]), np.array([3.0])),
    (np.sort(RNG.uniform(-100.0, 100.0, 200)), RNG.normal(0.0, 5.0, 200)),
    (np.array([0.0, 1.0]), np.array([np.inf, 1.0])),
])
def test_interp_is_np_interp(xp, fp):
    x = np.concatenate([RNG.uniform(xp[0] - 10.0, xp[-1] + 10.0, 3000), xp,
                        np.nextafter(xp, np.inf), np.nextafter(xp, -np.inf), [np.nan]])
    np.testing.assert_array_equal(_bits(_interp_all(x, xp, fp)), _bits(np.interp(x, xp, fp)))


@njit
def _search_all(a, x):
    out = np.empty((2, x.size), dtype=np.int64)
    for i in range(x.size):
        out[0, i], out[1, i] = searchsorted_left(a, x[i]), searchsorted_right(a, x[i])
    return out


def test_searchsorted():
    a = np.array([-3.0, 0.0, 0.0, 2.5, 9.0, np.inf])
    x = np.concatenate([a, RNG.uniform(-5.0, 12.0, 500), [-np.inf]])
    got = _search_all(a, x)
    np.testing.assert_array_equal(got[0], np.searchsorted(a, x, side="left"))
    np.testing.assert_array_equal(got[1], np.searchsorted(a, x, side="right"))


@njit
def _phases(t, cycle, green, yellow, offset):
    phase = np.empty(t.size, dtype=np.int64)
    ttc = np.empty(t.size)
    for i in range(t.size):
        phase[i], ttc[i] = signal_phase_row(t[i], cycle, green, yellow, offset)
    return phase, ttc


@pytest.mark.parametrize("cycle, green, yellow, offset", [(60.0, 25.0, 4.0, 7.5),
                                                         (45.3, 20.1, 3.7, -12.9),
                                                         (30.0, 26.0, 4.0, 0.0)])
def test_signal_phase_row_is_fixed_time_phase(cycle, green, yellow, offset):
    changes = offset + np.arange(-3, 4)[:, None] * cycle + np.array([0.0, green, green + yellow])
    changes = changes.ravel()
    t = np.concatenate([RNG.uniform(-500.0, 5000.0, 5000), changes,
                        np.nextafter(changes, np.inf), np.nextafter(changes, -np.inf),
                        [offset - 1e-17, 0.0, -0.0]])
    phase, ttc = _phases(t, cycle, green, yellow, offset)
    want_phase, want_ttc = fixed_time_phase(t, cycle, green, yellow, offset)
    np.testing.assert_array_equal(phase, want_phase)
    np.testing.assert_array_equal(_bits(ttc), _bits(want_ttc))
    plain = [signal_phase_row.py_func(x, cycle, green, yellow, offset) for x in t[:300]]
    np.testing.assert_array_equal(_bits([p[1] for p in plain]), _bits(want_ttc[:300]))
