r"""Polynomial observables (the lifting) of the Koopman driver model.

The paper (Ozkan et al., eq. "lifting") lifts the state :math:`x = [v, F_{tr}]` into the
polynomial observables up to third order, written

.. math::

    \psi(x) = [v, F, vF, v^2, F^2, \dots, v^3, F^3].

**Ordering for a general degree d** (defined here, the paper only shows d = 3): the
observables are grouped by total degree n = 1, 2, ..., d. Degree 1 is ``[v, F]``. For every
n >= 2 the *mixed* monomials come first, by decreasing power of v
(``v^(n-1) F, v^(n-2) F^2, ..., v F^(n-1)``), then the two *pure* powers ``v^n, F^n``.
For d = 3 this is exactly the paper's list with its "..." filled in::

    [v, F, vF, v^2, F^2, v^2 F, v F^2, v^3, F^3]          (9 observables)

so the first two observables are the state and ``C = [I_2 0]`` projects back. The number of
observables is ``d (d + 3) / 2`` (all monomials of total degree 1..d in two variables). An
optional constant observable ``1`` is appended *last*, so ``C`` keeps its form.

**Scaling.** In raw SI units the lifted data spans many decades (``F^3`` ~ 1e12 N^3 next to
``v`` ~ 10 m/s) and the least-squares data matrix has a condition number near 1e11. Dividing
each variable by a typical magnitude, ``v_s = v / s_v`` and ``F_s = F / s_F``, is an exact
change of basis of the lifted space: with exponents ``(a_i, b_i)`` of observable ``i``,

.. math::

    \psi_i(x) = s_v^{a_i} s_F^{b_i} \, \psi_i(x_s) \quad\Longleftrightarrow\quad
    \psi_{SI} = D \, \psi_s, \qquad D = \mathrm{diag}(s_v^{a_i} s_F^{b_i}),

and the constant observable has scale 1. :func:`lifted_scale` returns the diagonal of ``D``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = [
    "DEFAULT_SPEED_SCALE_MPS",
    "DEFAULT_FORCE_SCALE_N",
    "PolynomialLifting",
    "monomial_exponents",
    "observable_names",
    "lifted_scale",
]

DEFAULT_SPEED_SCALE_MPS = 35.0
"""Speed scale [m/s]: about the top speed on an urban route (35 m/s = 78 mph). Design choice."""

DEFAULT_FORCE_SCALE_N = 10_000.0
"""Tractive-force scale [N]: about the peak tractive force of a minivan (10 kN). Design choice."""


def monomial_exponents(degree: int) -> np.ndarray:
    """Exponents ``(a, b)`` of the monomials ``v^a F^b`` in the documented order.

    :param degree: highest total degree d >= 1.
    :return: integer array of shape ``(d (d + 3) / 2, 2)``.
    """
    if not isinstance(degree, int | np.integer) or degree < 1:
        raise ValueError(f"degree must be an integer >= 1, got {degree!r}")
    rows = [(1, 0), (0, 1)]
    for n in range(2, int(degree) + 1):
        rows += [(n - j, j) for j in range(1, n)]  # mixed, decreasing power of v
        rows += [(n, 0), (0, n)]  # pure powers
    return np.asarray(rows, dtype=np.int64)


def observable_names(degree: int, include_constant: bool = False) -> list[str]:
    """Human-readable names of the observables, e.g. ``['v', 'F', 'v*F', 'v^2', ...]``.

    :param degree: highest total degree.
    :param include_constant: append the constant observable ``'1'``.
    """

    def power(sym: str, k: int) -> str:
        return "" if k == 0 else (sym if k == 1 else f"{sym}^{k}")

    names = ["*".join(p for p in (power("v", a), power("F", b)) if p)
             for a, b in monomial_exponents(degree)]
    return names + (["1"] if include_constant else [])


def lifted_scale(degree: int, speed_scale: float, force_scale: float,
                 include_constant: bool = False) -> np.ndarray:
    """Diagonal of ``D`` with ``psi_SI = D psi_scaled`` (see the module docstring).

    :param degree: highest total degree.
    :param speed_scale: ``s_v`` [m/s].
    :param force_scale: ``s_F`` [N].
    :param include_constant: whether the constant observable (scale 1) is appended.
    """
    e = monomial_exponents(degree)
    d = float(speed_scale) ** e[:, 0] * float(force_scale) ** e[:, 1]
    return np.concatenate([d, [1.0]]) if include_constant else d


@dataclass(frozen=True)
class PolynomialLifting:
    """The lifting ``psi`` with its scaling, vectorised over any leading batch shape."""

    degree: int = 3
    """Highest total degree d of the polynomial observables [-]. The paper uses 3."""
    include_constant: bool = False
    """Append the constant observable 1 (last). The paper has none."""
    speed_scale: float = DEFAULT_SPEED_SCALE_MPS
    """Speed scale s_v [m/s] of the scaled coordinates."""
    force_scale: float = DEFAULT_FORCE_SCALE_N
    """Tractive-force scale s_F [N] of the scaled coordinates."""

    def __post_init__(self) -> None:
        monomial_exponents(self.degree)  # validates degree
        for name in ("speed_scale", "force_scale"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {val!r}")

    @cached_property
    def exponents(self) -> np.ndarray:
        """``(n_poly, 2)`` exponents ``(a, b)`` of ``v^a F^b`` (constant not included)."""
        return monomial_exponents(self.degree)

    @property
    def n_poly(self) -> int:
        """Number of polynomial (non-constant) observables."""
        return len(self.exponents)

    @property
    def n_obs(self) -> int:
        """Number of observables N, the constant included."""
        return self.n_poly + int(self.include_constant)

    @property
    def names(self) -> list[str]:
        """Observable names in order."""
        return observable_names(self.degree, self.include_constant)

    @cached_property
    def scale(self) -> np.ndarray:
        """Diagonal of ``D`` (``psi_SI = D psi_scaled``), shape ``(n_obs,)``."""
        return lifted_scale(self.degree, self.speed_scale, self.force_scale,
                            self.include_constant)

    @property
    def state_scale(self) -> np.ndarray:
        """``[s_v, s_F]``: divide a state by it to get scaled units."""
        return np.array([self.speed_scale, self.force_scale])

    def lift_scaled(self, xs: np.ndarray) -> np.ndarray:
        """Observables of an already *scaled* state.

        :param xs: ``(..., 2)`` scaled states ``[v / s_v, F / s_F]``.
        :return: ``(..., n_obs)`` scaled observables.
        """
        xs = np.asarray(xs, dtype=float)
        v, f = xs[..., 0], xs[..., 1]
        # powers up to the degree once, then products: cheaper than ** per monomial
        vp = [np.ones_like(v), v]
        fp = [np.ones_like(f), f]
        for _ in range(2, self.degree + 1):
            vp.append(vp[-1] * v)
            fp.append(fp[-1] * f)
        out = np.empty((*v.shape, self.n_obs))
        for i, (a, b) in enumerate(self.exponents):
            np.multiply(vp[a], fp[b], out=out[..., i])
        if self.include_constant:
            out[..., -1] = 1.0
        return out

    def lift(self, x: np.ndarray, *, scaled: bool = False) -> np.ndarray:
        """Observables of SI states.

        :param x: ``(..., 2)`` states ``[v m/s, F_tr N]``.
        :param scaled: return scaled observables ``psi_s(x / s)`` instead of ``psi(x)`` in SI.
        :return: ``(..., n_obs)``.
        """
        psi_s = self.lift_scaled(np.asarray(x, dtype=float) / self.state_scale)
        return psi_s if scaled else psi_s * self.scale

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"degree": int(self.degree), "include_constant": bool(self.include_constant),
                "speed_scale": float(self.speed_scale), "force_scale": float(self.force_scale)}
