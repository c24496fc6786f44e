"""Borrowed array views (koopenv.borrowed): the same memory, in compiled code and in Python."""

from __future__ import annotations

import numpy as np
from numba import njit

from koopenv.borrowed import borrow_all


@njit
def _scale_through_views(a, tables, factor):
    (a,) = borrow_all((a,))
    tables = borrow_all(tables)
    for k in range(a.shape[0]):
        a[k] *= factor
    tables[0][:] += tables[2]
    return a.sum() + tables[1][0, 1]


def test_compiled_views_read_and_write_the_callers_arrays():
    a = np.arange(5.0)
    first = np.zeros(3)
    grid = np.arange(6.0).reshape(2, 3)
    total = _scale_through_views(a, (first, grid, 2.5), 2.0)
    np.testing.assert_array_equal(a, 2.0 * np.arange(5.0))
    np.testing.assert_array_equal(first, np.full(3, 2.5))  # a scalar member is kept as it is
    assert total == 2.0 * 10.0 + 1.0


def test_plain_python_returns_the_arguments_themselves():
    a = np.ones(3)
    tup = (a, 1.0)
    assert borrow_all(tup) is tup


def test_views_keep_shape_and_strides():
    @njit
    def column_sum(m):
        (m,) = borrow_all((m,))
        return m[:, 1].sum(), m.shape[0], m.shape[1]

    m = np.arange(12.0).reshape(4, 3)[::2]  # not contiguous
    assert column_sum(m) == (m[:, 1].sum(), 2, 3)
