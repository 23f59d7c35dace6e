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

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from telerecon.jit import njit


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


#: the clock ids, flags and errno values the loops use (Linux)
MONOTONIC, ABSTIME, DONTWAIT, EINTR, ECONNREFUSED = 1, 1, 0x40, 4, 111
SOL_SOCKET, SO_TIMESTAMPNS, POLLIN = 1, 35, 1


@njit(cache=True, inline="always")
def monotonic(clock_gettime, ts):  # pragma: no cover - compiled
    """``time.monotonic()``: CLOCK_MONOTONIC in ns as a float divided by 1e9, as CPython
    divides it (``clock_gettime`` may be a stand-in with its signature)."""
    c32_2(clock_gettime, MONOTONIC, ts.ctypes.data)
    return float(ts[0] * 1_000_000_000 + ts[1]) / 1e9


@njit(cache=True, inline="always")
def sleep_until(clock_nanosleep, due, ts):  # pragma: no cover - compiled
    """Sleep to the monotonic time ``due`` (s; 1 ns past it, as ``Ticker.wait`` aims):
    True when a signal cut the sleep short (its handler is Python's to run)."""
    target = np.int64(due * 1e9) + 1
    ts[0] = target // 1_000_000_000
    ts[1] = target % 1_000_000_000
    return c32_4(clock_nanosleep, MONOTONIC, ABSTIME, ts.ctypes.data, 0) == EINTR


@njit(cache=True, inline="always")
def recv_one(recvmsg, errno_at, fd, msg, ctrl_words):  # pragma: no cover - compiled
    """One datagram (recvmsg with MSG_DONTWAIT into the msghdr ``msg``, an int64[7] whose
    control buffer is ``ctrl_words`` long): its length, or -1 when none waits (an ICMP
    error from an earlier send is skipped, as ``realtime.drain`` skips it)."""
    while True:
        msg[0] = 0
        msg[1] = 0
        msg[5] = 8 * ctrl_words
        msg[6] = 0
        r = c64_3(recvmsg, fd, msg.ctypes.data, DONTWAIT)
        if r >= 0:
            return r
        if i32_at(c64_0(errno_at)) != ECONNREFUSED:
            return -1  # nothing (EAGAIN), a signal, or an error drain's recvmsg raises


@njit(cache=True, inline="always")
def kernel_stamp(msg, ctrl):  # pragma: no cover - compiled
    """The SO_TIMESTAMPNS stamp (CLOCK_REALTIME ns) in what recvmsg put into ``ctrl``, or
    -1 where there is none (``realtime.arrival``'s search of the ancillary data)."""
    clen = msg[5]
    at = 0
    while at + 32 <= clen:
        cl = ctrl[at // 8]
        w = ctrl[at // 8 + 1]
        if cl < 16:
            break
        if (w & 0xFFFFFFFF) == SOL_SOCKET and (w >> 32) == SO_TIMESTAMPNS and cl >= 32:
            return ctrl[at // 8 + 2] * 1_000_000_000 + ctrl[at // 8 + 3]
        at += (cl + 7) // 8 * 8
    return -1


def sockaddr(host: str, port: int) -> np.ndarray | None:
    """``struct sockaddr_in`` (16 bytes) or ``sockaddr_in6`` (28) of (host, port), as libc's
    sendto takes it (Linux's layout; its length is the address length), or None where the
    host is no numeric address."""
    import socket
    import struct

    for family, size in ((socket.AF_INET, 16), (socket.AF_INET6, 28)):
        try:
            a = socket.inet_pton(family, host)
        except OSError:
            continue
        head = struct.pack("=H", family) + struct.pack(">H", port)
        raw = head + (a + bytes(8) if family == socket.AF_INET else bytes(4) + a + bytes(4))
        assert len(raw) == size
        return np.frombuffer(raw, np.uint8).copy()
    return None


def aligned(size: int, at: int) -> np.ndarray:
    """``size`` zero bytes whose byte ``at`` lies on an 8-byte boundary (float64 views)."""
    raw = np.zeros(size + 8, np.uint8)
    off = (-(raw.ctypes.data + at)) % 8
    return raw[off:off + size]
