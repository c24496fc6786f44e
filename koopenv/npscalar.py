"""numpy's float64 semantics for one scalar at a time, for the compiled (numba) driver kernels.

The per-car kernels (:func:`koopenv.drivers.road.sense_row`,
:func:`koopenv.drivers.person.person_row`) must give bit for bit the numbers of the vectorised
numpy code they replace, because the study data and the paper's tables were made with it.
Plain arithmetic and ``sqrt`` are exact in IEEE 754 and agree by themselves; what does not is
listed here, each function as plain Python (numpy itself) with a compiled form for numba:

* :func:`np_minimum`, :func:`np_maximum`: a NaN wins (Python's ``min`` would drop it), and
  on a tie (``-0.0`` against ``0.0``) the second argument is returned, as numpy's loops do.
* :func:`searchsorted_left`, :func:`searchsorted_right`: ``np.searchsorted`` on a sorted
  array for a number that is not NaN.
* :func:`np_interp`: ``np.interp`` for one point (the same cases and the same slope formula).
* :func:`np_tanh`, :func:`np_exp`: numpy's own float64 loops. numpy evaluates ``tanh`` and
  ``exp`` with SIMD routines of its own (on AVX-512 or AVX2 machines); they differ from the C
  library's ``tanh`` and ``exp`` (which numba's ``math.tanh``/``math.exp`` call) in the last
  bit for about a third (tanh) and a twentieth (exp) of arguments. Compiled code therefore
  calls numpy's loop itself, found in the ufunc object (the first ``d->d`` loop of
  ``np.tanh.types``, the one numpy selects) and registered with LLVM under a fixed symbol
  name, so that numba's on-disk cache stays valid across processes (the address is resolved
  when the cached code is loaded, never stored). The loop is checked at import against the
  ufunc on arguments where the two implementations differ. One call costs ~50 ns.

With ``NUMBA_DISABLE_JIT=1`` every function here runs as the plain-Python (numpy) version.
"""

from __future__ import annotations

import ctypes
import math

import llvmlite.binding as llvm
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from koopenv.jit import INLINE


# ------------------------------------------------------------------------ min, max, search
@njit(**INLINE)
def np_minimum(a: float, b: float) -> float:
    """``np.minimum(a, b)`` for two floats: a NaN wins; on a tie ``b``.

    :param a: first value
    :param b: second value
    """
    return a if ((a < b) | (a != a)) else b


@njit(**INLINE)
def np_maximum(a: float, b: float) -> float:
    """``np.maximum(a, b)`` for two floats: a NaN wins; on a tie ``b``.

    :param a: first value
    :param b: second value
    """
    return a if ((a > b) | (a != a)) else b


@njit(**INLINE)
def np_mod(a: float, b: float) -> float:
    """``np.mod(a, b)`` (Python's ``a % b``) for two floats: C ``fmod`` moved into the
    divisor's sign, a zero carrying the divisor's sign. Written out because numba's ``%``
    also computes the quotient, a division more per call.

    :param a: dividend
    :param b: divisor
    """
    mod = np.fmod(a, b)
    if mod != 0.0:
        if (b < 0.0) != (mod < 0.0):
            mod += b
    else:
        mod = math.copysign(0.0, b)
    return mod


@njit(**INLINE)
def searchsorted_left(a: np.ndarray, x: float) -> int:
    """``np.searchsorted(a, x, side="left")``: the number of elements of ``a`` below ``x``.

    :param a: sorted 1-D array (``inf`` allowed, no NaN)
    :param x: the number looked up (not NaN: a NaN gives 0 here, ``a.size`` in numpy)
    """
    lo, hi = 0, a.size
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**INLINE)
def searchsorted_right(a: np.ndarray, x: float) -> int:
    """``np.searchsorted(a, x, side="right")``: the number of elements of ``a`` at or below
    ``x``.

    :param a: sorted 1-D array (``inf`` allowed, no NaN)
    :param x: the number looked up (not NaN)
    """
    lo, hi = 0, a.size
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(**INLINE)
def np_interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """``np.interp(x, xp, fp)`` for one point, with numpy's cases and arithmetic.

    Outside ``xp`` the end values; on a grid point (or the last one) its value exactly;
    inside, ``slope * (x - xp[j]) + fp[j]`` with ``slope = (fp[j+1] - fp[j]) / (xp[j+1] -
    xp[j])`` and numpy's retry from the right end when that is NaN.

    :param x: where to interpolate
    :param xp: increasing grid, at least one point
    :param fp: values on the grid, same size
    """
    n = xp.size
    if n == 1:
        # numpy returns fp[0] left of, right of and at the only point (NaN included)
        return fp[0]
    if x != x:
        return x
    if x < xp[0]:
        return fp[0]
    if x > xp[n - 1]:
        return fp[n - 1]
    j = searchsorted_right(xp, x) - 1  # xp[j] <= x < xp[j + 1], or j = n - 1 at the end
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    out = slope * (x - xp[j]) + fp[j]
    if out != out:
        out = slope * (x - xp[j + 1]) + fp[j + 1]
        if out != out and fp[j] == fp[j + 1]:
            out = fp[j]
    return out


# ------------------------------------------------------------- numpy's transcendental loops
class _UFuncHead(ctypes.Structure):
    """The public head of numpy's ``PyUFuncObject`` (numpy/ufuncobject.h), up to ``types``."""

    _fields_ = [("ob_refcnt", ctypes.c_ssize_t), ("ob_type", ctypes.c_void_p),
                ("nin", ctypes.c_int), ("nout", ctypes.c_int), ("nargs", ctypes.c_int),
                ("identity", ctypes.c_int), ("functions", ctypes.POINTER(ctypes.c_void_p)),
                ("data", ctypes.POINTER(ctypes.c_void_p)), ("ntypes", ctypes.c_int),
                ("reserved1", ctypes.c_int), ("name", ctypes.c_char_p),
                ("types", ctypes.POINTER(ctypes.c_char))]


_LOOP = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                         ctypes.c_void_p)
"""numpy's inner-loop signature: ``(char **args, npy_intp *dims, npy_intp *steps, void *)``."""


def _call_loop(address: int, x: np.ndarray) -> np.ndarray:
    """Run a ``d->d`` inner loop at ``address`` on each element of ``x`` alone (n = 1)."""
    loop = _LOOP(address)
    src, dst = np.empty(1), np.empty(1)
    argv = (ctypes.c_void_p * 2)(src.ctypes.data, dst.ctypes.data)
    dims = (ctypes.c_ssize_t * 1)(1)
    steps = (ctypes.c_ssize_t * 2)(8, 8)
    out = np.empty_like(x)
    for i, value in enumerate(x):
        src[0] = value
        loop(argv, dims, steps, None)
        out[i] = dst[0]
    return out


def _float64_loop(ufunc: np.ufunc, probe: np.ndarray) -> int:
    """Address of the ``d->d`` inner loop numpy runs for ``ufunc``, checked on ``probe``.

    numpy takes the first loop of ``ufunc.types`` that matches; the check makes sure that
    the loop found gives numpy's own numbers (bit for bit, NaN for NaN).

    :raises ImportError: if the ufunc's layout is not the expected one or no loop agrees
    """
    head = _UFuncHead.from_address(id(ufunc))
    if head.name != ufunc.__name__.encode() or head.ntypes != ufunc.ntypes or head.nargs != 2:
        raise ImportError(f"koopenv.npscalar: numpy {np.__version__}'s ufunc layout "
                          f"is not the expected one (np.{ufunc.__name__})")
    code = chr(np.dtype(np.float64).num)
    want = ufunc(probe)
    for j in range(head.ntypes):
        if head.types[2 * j] != code.encode() or head.types[2 * j + 1] != code.encode():
            continue
        if head.data[j] is not None:  # a generic loop wrapping a C function: not numpy's own
            continue
        got = _call_loop(head.functions[j], probe)
        if np.array_equal(got.view(np.int64), want.view(np.int64)):
            return int(head.functions[j])
    raise ImportError(f"koopenv.npscalar: no float64 loop of np.{ufunc.__name__} "
                      "gives numpy's numbers")


_PROBE = np.concatenate([np.random.default_rng(0).normal(0.0, 3.0, 4000),
                         -0.025 / np.linspace(0.05, 3.0, 1000),
                         [0.0, -0.0, np.inf, -np.inf, 700.0, -740.0, 25.0, -25.0]])
"""Arguments the float64 loops are checked on (tanh and exp of numpy and of the C library
disagree on hundreds of them; the overflow of exp is expected)."""

_TANH_SYMBOL = "koopenv_numpy_tanh_float64_loop"
_EXP_SYMBOL = "koopenv_numpy_exp_float64_loop"
with np.errstate(over="ignore"):
    llvm.add_symbol(_TANH_SYMBOL, _float64_loop(np.tanh, _PROBE))
    llvm.add_symbol(_EXP_SYMBOL, _float64_loop(np.exp, _PROBE))


def _unary_loop_call(symbol: str):
    """An intrinsic calling numpy's ``d->d`` inner loop ``symbol`` on one float64 (n = 1)."""

    @intrinsic
    def call(typingctx, x):
        if not isinstance(x, types.Float):
            return None

        def codegen(context, builder, sig, args):
            dbl = ir.DoubleType()
            i8p = ir.IntType(8).as_pointer()
            intp = context.get_value_type(types.intp)
            fnty = ir.FunctionType(ir.VoidType(),
                                   [i8p.as_pointer(), intp.as_pointer(), intp.as_pointer(), i8p])
            loop = cgutils.get_or_insert_function(builder.module, fnty, symbol)
            src = cgutils.alloca_once(builder, dbl)
            builder.store(context.cast(builder, args[0], sig.args[0], types.float64), src)
            dst = cgutils.alloca_once(builder, dbl)
            argv = cgutils.alloca_once(builder, i8p, size=2)
            builder.store(builder.bitcast(src, i8p), builder.gep(argv, [ir.Constant(intp, 0)]))
            builder.store(builder.bitcast(dst, i8p), builder.gep(argv, [ir.Constant(intp, 1)]))
            dims = cgutils.alloca_once_value(builder, ir.Constant(intp, 1))
            steps = cgutils.alloca_once(builder, intp, size=2)
            for k in range(2):  # both operands are one contiguous float64
                builder.store(ir.Constant(intp, 8), builder.gep(steps, [ir.Constant(intp, k)]))
            builder.call(loop, [argv, dims, steps, ir.Constant(i8p, None)])
            return builder.load(dst)

        return types.float64(x), codegen

    return call


_tanh_loop = _unary_loop_call(_TANH_SYMBOL)
_exp_loop = _unary_loop_call(_EXP_SYMBOL)


def np_tanh(x: float) -> float:
    """``np.tanh(x)`` bit for bit, also in compiled code (numpy's own loop).

    :param x: argument
    """
    return float(np.tanh(x))


def np_exp(x: float) -> float:
    """``np.exp(x)`` bit for bit, also in compiled code (numpy's own loop).

    :param x: argument
    """
    return float(np.exp(x))


@overload(np_tanh, jit_options={"cache": True})
def _np_tanh_compiled(x):
    return lambda x: _tanh_loop(x)


@overload(np_exp, jit_options={"cache": True})
def _np_exp_compiled(x):
    return lambda x: _exp_loop(x)
