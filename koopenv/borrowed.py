"""Borrowed array views for the compiled kernels: the same memory, no reference counting.

numba counts references to every array a compiled function holds: each time an array (or a
tuple of them, such as the route's tables) is passed to a function or bound to a variable, an
atomic increment, and a decrement when it is dropped. The sample loops pass the route's tables
and the fleet's state arrays down per car and per sample, and their counts were about half of
a Koopman car's period on one thread: the same loop run as a task of numba's parallel kernel,
whose arrays carry no reference count, took 3.7 us a car against 7.0 us (1,023 cars, one
thread). Starting a parallel kernel for a small batch is no way out: with another process busy
on the second core, one task of it took a single env from 29 us to 84 us a step.

:func:`borrow_all` gives a serial kernel the arrays as the parallel kernel sees them: views
of the same data, shape and strides without an owner (numba's reference counting skips a null
owner). A borrowed view is only valid while its caller holds the
original, so a kernel borrows its own arguments on entry, uses them for the call and returns
nothing that refers to them.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

__all__ = ["borrow_all"]


def borrow_all(tup):
    """A tuple whose arrays are borrowed views (module docstring): the same data, shape and
    strides, owned by nobody; other members are kept. ``tup`` itself in plain Python
    (``NUMBA_DISABLE_JIT=1``).

    :param tup: a tuple (e.g. the route's tables)
    :return: a tuple of the same type
    """
    return tup


def _borrowed_view(context, builder, arr_type, value):
    """LLVM: a copy of the array struct ``value`` with a null owner (meminfo and parent)."""
    src = context.make_array(arr_type)(context, builder, value=value)
    dst = context.make_array(arr_type)(context, builder)
    for name in ("nitems", "itemsize", "data", "shape", "strides"):
        setattr(dst, name, getattr(src, name))
    dst.meminfo = cgutils.get_null_value(dst.meminfo.type)
    dst.parent = cgutils.get_null_value(dst.parent.type)
    return dst._getvalue()


@intrinsic
def _borrow_all(typingctx, tup):
    def codegen(context, builder, sig, args):
        out = cgutils.get_null_value(context.get_value_type(tup))
        for k, member in enumerate(tup.types):
            val = builder.extract_value(args[0], k)
            if isinstance(member, types.Array):
                val = _borrowed_view(context, builder, member, val)
            else:  # a returned value is a new reference
                context.nrt.incref(builder, member, val)
            out = builder.insert_value(out, val, k)
        return out

    return tup(tup), codegen


@overload(borrow_all)
def _borrow_all_compiled(tup):
    if isinstance(tup, types.BaseTuple):
        return lambda tup: _borrow_all(tup)
    return None
