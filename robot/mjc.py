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


# ---------------------------------------------------------------- any C function

def _int_call(builder, fn, args, ret_bits):
    """``fn(args...)`` with every argument passed as a 64-bit integer (an address, a file
    descriptor, a length: how the C ABIs here pass each in a register), its integer result
    of ``ret_bits`` sign-extended to 64 bits (an ``int`` is 32 bits: the rest of the
    register is not defined)."""
    i64 = ir.IntType(64)
    fnty = ir.FunctionType(ir.IntType(ret_bits), [i64] * len(args))
    r = builder.call(builder.inttoptr(fn, fnty.as_pointer()), list(args))
    return builder.sext(r, i64) if ret_bits < 64 else r


def _int_intrinsic(arity: int, ret_bits: int):
    def typer(typingctx, fn, *args):
        def codegen(context, builder, signature, llargs):
            return _int_call(builder, llargs[0], llargs[1:], ret_bits)

        return types.int64(types.intp, *([types.int64] * arity)), codegen

    # numba's intrinsic reads the arity off the signature: one per count of arguments
    names = "".join(f", a{i}" for i in range(arity))
    ns: dict = {"typer": typer}
    exec(f"def f(typingctx, fn{names}):\n    return typer(typingctx, fn{names})", ns)
    ns["f"].__name__ = f"c{ret_bits}_{arity}"
    return intrinsic(ns["f"])


#: ``int fn(a, ...)`` (libc's clock_gettime, clock_nanosleep, poll) from an address
c32_2, c32_3, c32_4 = (_int_intrinsic(a, 32) for a in (2, 3, 4))
#: ``ssize_t fn(a, ...)`` (recvmsg, sendto) or a pointer (``__errno_location()``) from an address
c64_0, c64_3, c64_6 = (_int_intrinsic(a, 64) for a in (0, 3, 6))


@intrinsic
def i32_at(typingctx, addr):  # pragma: no cover - compiled
    """The ``int`` at an address (errno, where ``__errno_location`` says it is)."""

    def codegen(context, builder, signature, args):
        p = builder.inttoptr(args[0], ir.IntType(32).as_pointer())
        return builder.sext(builder.load(p), ir.IntType(64))

    return types.int64(types.intp), codegen


@functools.cache
def libc_address(name: str) -> int | None:
    """Address of the C library's function ``name`` (``recvmsg``, ``sendto``...), or None."""
    try:
        return ctypes.cast(getattr(ctypes.CDLL(None), name), ctypes.c_void_p).value
    except (AttributeError, OSError):
        return None
