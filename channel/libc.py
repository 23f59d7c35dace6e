"""libc's functions called from numba: the live tick loops' clock, sleep, socket reads and sends.

The pattern of :mod:`telerecon.robot.mjc` for the C library: ``libc_address(name)`` finds a
function, and ``c32_*`` / ``c64_*`` call such an address (a run-time argument of the
compiled loop, not a ctypes global, which keeps the loop cacheable on disk) with integer
arguments.  Where a function cannot be found ``libc_address`` returns None and the live
processes keep their Python loops.
"""

from __future__ import annotations

import ctypes
import functools

from llvmlite import ir
from numba import types
from numba.extending import intrinsic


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
