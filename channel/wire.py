"""The wire format of the live link: what a datagram holds, and the check every one passes.

docs/PROTOCOL.md is the reference for someone writing a driver; this module
is its implementation.  Every datagram is a 28-byte header and a payload of
little-endian float64::

    offset  size  field
    0       4     magic     b"TRCN"
    4       1     version   1
    5       1     kind      1 STATE, 2 COMMAND, 3 TICK
    6       2     joints    n (uint16; 0 for TICK)
    8       4     session   uint32 the sender picks at start (a restart picks another)
    12      8     seq       uint64 the sender's tick (step) index
    20      8     t_send    float64 the sender's clock when it sent this (s)

    STATE    (remote -> local)  t_sample, echo_t1, echo_t2, cmd_seq,
                                q[n], qd[n], eta_hat[n], tau_hat[n]
    COMMAND  (local -> remote)  t_ref, q_r[n], qd_r[n]
    TICK     (lockstep only)    count

Decoding never raises on bad bytes: :func:`decode` returns a :class:`Packet`
or the reason it refused the datagram (one of :data:`REASONS`), which the
receiver counts and drops.  A NaN or infinity anywhere is refused, so no
observer ever sees one from the network.
"""

from __future__ import annotations

import functools
import math
import struct
import warnings
from dataclasses import dataclass

import numpy as np

MAGIC = b"TRCN"
VERSION = 1
STATE, COMMAND, TICK = 1, 2, 3
KINDS = {STATE: "state", COMMAND: "command", TICK: "tick"}
HEADER = struct.Struct("<4sBBHIQd")
HEADER_SIZE = HEADER.size  # 28
#: float64 fields before the per-joint arrays, and per-joint arrays, of each kind
_SCALARS = {STATE: 4, COMMAND: 1, TICK: 1}
_ARRAYS = {STATE: 4, COMMAND: 2, TICK: 0}
#: why a datagram was dropped (the keys of a receiver's ``malformed`` counts)
REASONS = ("short", "magic", "version", "kind", "joints", "length", "nonfinite", "unexpected")
#: the largest datagram a receiver reads (a 64-joint state packet is 2,108 bytes)
MAX_DATAGRAM = 65_536


def size(kind: int, n: int) -> int:
    """Length in bytes of a datagram of ``kind`` for ``n`` joints."""
    return HEADER_SIZE + 8 * (_SCALARS[kind] + _ARRAYS[kind] * n)


@dataclass(frozen=True)
class Packet:
    """One decoded datagram.  ``values`` is the float64 payload (read-only view)."""

    kind: int
    n: int
    session: int
    seq: int
    t_send: float  #: the sender's clock at sending (s)
    values: np.ndarray

    # STATE fields
    @property
    def t_sample(self) -> float:
        """STATE: when the sample was taken, sender's clock (s); COMMAND: ``t_ref``."""
        return float(self.values[0])

    @property
    def echo_t1(self) -> float:
        return float(self.values[1])

    @property
    def echo_t2(self) -> float:
        return float(self.values[2])

    @property
    def cmd_seq(self) -> int:
        """STATE: seq of the command in force when the sample was taken (-1: none yet)."""
        return int(self.values[3])

    def arrays(self) -> list[np.ndarray]:
        """The per-joint arrays, in wire order (STATE: q, qd, eta_hat, tau_hat)."""
        k0 = _SCALARS[self.kind]
        n = self.n
        return [self.values[k0 + i * n: k0 + (i + 1) * n] for i in range(_ARRAYS[self.kind])]

    @property
    def count(self) -> int:
        """TICK: how many data datagrams the sender delivered for this step."""
        return int(self.values[0])


@functools.cache
def _packer(values: int) -> struct.Struct:
    """The header and ``values`` float64, little-endian: one datagram in one ``pack``."""
    return struct.Struct(f"{HEADER.format}{values}d")


def encode(kind: int, session: int, seq: int, t_send: float, scalars, arrays=()) -> bytes:
    """A datagram: the header, then ``scalars`` and the per-joint ``arrays`` as float64.

    One ``struct`` pack of the header and the values (the bytes numpy's ``"<f8"``
    would write, without building an array per datagram: a live process sends one
    every tick).
    """
    n = len(arrays[0]) if len(arrays) else 0
    vals = [float(x) for x in np.ravel(scalars)] if not isinstance(scalars, tuple) \
        else list(scalars)
    for a in arrays:
        vals += a.tolist() if isinstance(a, np.ndarray) and a.ndim == 1 \
            else np.asarray(a, dtype=float).ravel().tolist()
    return _packer(len(vals)).pack(MAGIC, VERSION, kind, n, session & 0xFFFFFFFF, seq, t_send,
                                   *vals)


def state(session: int, seq: int, t_send: float, t_sample: float, echo_t1: float,
          echo_t2: float, cmd_seq: int, q, qd, eta_hat, tau_hat) -> bytes:
    """A STATE datagram (remote -> local)."""
    return encode(STATE, session, seq, t_send, (t_sample, echo_t1, echo_t2, cmd_seq),
                  (q, qd, eta_hat, tau_hat))


def command(session: int, seq: int, t_send: float, t_ref: float, q_r, qd_r) -> bytes:
    """A COMMAND datagram (local -> remote): the reference for time ``t_ref``."""
    return encode(COMMAND, session, seq, t_send, (t_ref,), (q_r, qd_r))


def tick(session: int, seq: int, t_send: float, count: int) -> bytes:
    """A TICK datagram (lockstep): step ``seq`` is done, ``count`` data datagrams delivered."""
    return encode(TICK, session, seq, t_send, (count,))


def decode(data: bytes, n: int, expect: tuple[int, ...]) -> Packet | str:
    """The packet in ``data``, or why it is refused (a :data:`REASONS` entry).

    ``n`` is the joint count the receiver runs with; ``expect`` the kinds it
    accepts (anything else is ``"unexpected"``).
    """
    if len(data) < HEADER_SIZE:
        return "short"
    magic, version, kind, joints, session, seq, t_send = HEADER.unpack_from(data)
    if magic != MAGIC:
        return "magic"
    if version != VERSION:
        return "version"
    if kind not in KINDS:
        return "kind"
    if kind not in expect:
        return "unexpected"
    want_n = 0 if kind == TICK else n
    if joints != want_n:
        return "joints"
    if len(data) != size(kind, joints):
        return "length"
    values = np.frombuffer(data, dtype="<f8", offset=HEADER_SIZE)
    # x * 0 is 0 for every finite x and NaN for NaN and both infinities, and a sum of
    # zeros is exact: the dot with zeros is 0 exactly when every value is finite (one
    # call where isfinite and all were two; every process decodes a datagram a tick)
    if not (math.isfinite(t_send) and values.dot(_zeros(len(values))) == 0.0):
        return "nonfinite"
    return Packet(kind, joints, session, seq, t_send, values)


# inf * 0 is NaN, as it should be, and numpy warns of it on stderr: a datagram with an
# infinity is counted "nonfinite" and dropped, which is all there is to say about it
warnings.filterwarnings("ignore", "invalid value encountered in dot", RuntimeWarning,
                        module=__name__)


@functools.cache
def _zeros(k: int) -> np.ndarray:
    z = np.zeros(k)
    z.flags.writeable = False
    return z
