"""koopenv.jit's compile options: the kernels' contract (no allocation, the caller's arrays)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from koopenv.jit import JIT, KERNEL


@njit(**dict(KERNEL, cache=False))
def _scale_rows(tables, a, factor) -> float:
    first, grid = tables
    for k in range(a.shape[0]):
        a[k] *= factor
    row = grid[1]  # a view, read in the caller's memory
    for k in range(first.shape[0]):
        first[k] += row[k]
    return a[1:].sum()


def test_a_kernel_reads_and_writes_its_callers_arrays():
    a = np.arange(5.0)
    first = np.zeros(3)
    grid = np.arange(6.0).reshape(2, 3)
    total = _scale_rows((first, grid), a, 2.0)
    np.testing.assert_array_equal(a, 2.0 * np.arange(5.0))
    np.testing.assert_array_equal(first, grid[1])
    assert total == 2.0 * 10.0


def test_a_kernel_that_allocates_is_refused():
    @njit(**dict(KERNEL, cache=False))
    def allocates(n):
        return np.zeros(n).sum()

    with pytest.raises(TypingError):
        allocates(3)


def test_kernels_differ_from_jit_only_in_reference_counting():
    assert {k: v for k, v in KERNEL.items() if k != "_nrt"} == JIT
    assert KERNEL["_nrt"] is False
