"""MuJoCo's C functions called from numba, for loops that would otherwise step through Python.

``address(name)`` finds a function of the C library the Python bindings
loaded; ``call2`` / ``call3`` call such an address with pointer arguments.
Addresses are run-time arguments of the compiled loops (not ctypes globals),
which keeps those loops cacheable on disk.  Where the library cannot be found
``address`` returns None and callers fall back to the bindings, with identical
results.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import mujoco
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@functools.cache
def _library() -> ctypes.CDLL | None:
    folder = Path(mujoco.__file__).parent
    for lib in sorted(folder.glob("*mujoco*.so*")) + sorted(folder.glob("*mujoco*.dylib")):
        try:
            return ctypes.CDLL(str(lib))
        except OSError:
            continue
    return None


@functools.cache
def address(name: str) -> int | None:
    """Address of MuJoCo's C function ``name`` (e.g. ``"mj_step"``), or None."""
    lib = _library()
    try:
        return None if lib is None else ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
    except AttributeError:
        return None


def _ptr_call(builder, fn, ptrs):
    ptr = ir.IntType(8).as_pointer()
    fnty = ir.FunctionType(ir.VoidType(), [ptr] * len(ptrs))
    f = builder.inttoptr(fn, fnty.as_pointer())
    builder.call(f, [builder.inttoptr(p, ptr) for p in ptrs])


@intrinsic
def f64_pointer(typingctx, addr):  # pragma: no cover - compiled
    """An address as a ``double*``, for ``numba.carray`` over MuJoCo's own buffers."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], ir.DoubleType().as_pointer())

    return types.CPointer(types.float64)(types.intp), codegen


@intrinsic
def call2(typingctx, fn, a, b):  # pragma: no cover - compiled
    """``void fn(void* a, void* b)`` from addresses, e.g. mj_step(m, d)."""

    def codegen(context, builder, signature, args):
        _ptr_call(builder, args[0], args[1:])
        return context.get_dummy_value()

    return types.void(types.intp, types.intp, types.intp), codegen


@intrinsic
def call3(typingctx, fn, a, b, c):  # pragma: no cover - compiled
    """``void fn(void* a, void* b, void* c)`` from addresses, e.g. mj_fullM(m, d, dst)."""

    def codegen(context, builder, signature, args):
        _ptr_call(builder, args[0], args[1:])
        return context.get_dummy_value()

    return types.void(types.intp, types.intp, types.intp, types.intp), codegen
