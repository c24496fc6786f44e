"""Polynomial observables: order, count, scaling as an exact change of basis."""

import numpy as np
import pytest

from koopenv.drivers.lifting import (
    PolynomialLifting,
    lifted_scale,
    monomial_exponents,
    observable_names,
)


def test_degree_three_is_the_papers_order():
    assert observable_names(3) == ["v", "F", "v*F", "v^2", "F^2", "v^2*F", "v*F^2", "v^3", "F^3"]


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5])
def test_all_monomials_once_grouped_by_degree(degree):
    e = monomial_exponents(degree)
    assert len(e) == degree * (degree + 3) // 2
    assert len({tuple(r) for r in e}) == len(e)
    total = e.sum(axis=1)
    assert np.all(np.diff(total) >= 0) and total.min() == 1 and total.max() == degree
    assert e[0].tolist() == [1, 0] and e[1].tolist() == [0, 1]  # C = [I 0]
    for n in range(2, degree + 1):  # mixed by decreasing power of v, then v^n, F^n
        block = e[total == n].tolist()
        assert block == [[n - j, j] for j in range(1, n)] + [[n, 0], [0, n]]


def test_lift_values_and_constant_last():
    lift = PolynomialLifting(degree=3, include_constant=True)
    v, f = 12.0, -800.0
    want = [v, f, v * f, v**2, f**2, v**2 * f, v * f**2, v**3, f**3, 1.0]
    np.testing.assert_allclose(lift.lift(np.array([v, f])), want, rtol=1e-14)
    assert lift.names[-1] == "1" and lift.n_obs == 10 and lift.n_poly == 9


def test_scaling_is_exact_change_of_basis():
    lift = PolynomialLifting(degree=4, include_constant=True, speed_scale=35.0,
                             force_scale=1e4)
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0, 30, 50), rng.uniform(-8e3, 8e3, 50)])
    np.testing.assert_allclose(lift.lift(x), lift.scale * lift.lift(x, scaled=True), rtol=1e-13)
    np.testing.assert_allclose(lift.lift(x, scaled=True), lift.lift_scaled(x / [35.0, 1e4]))
    d = lifted_scale(2, 2.0, 3.0)
    np.testing.assert_array_equal(d, [2.0, 3.0, 6.0, 4.0, 9.0])


def test_batched_shapes():
    lift = PolynomialLifting(degree=2)
    assert lift.lift(np.zeros((4, 7, 2))).shape == (4, 7, 5)


@pytest.mark.parametrize("bad", [0, -1, 2.5])
def test_bad_degree(bad):
    with pytest.raises(ValueError, match="degree"):
        PolynomialLifting(degree=bad)


def test_bad_scale():
    with pytest.raises(ValueError, match="force_scale"):
        PolynomialLifting(force_scale=0.0)
