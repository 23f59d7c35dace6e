"""Bad datagrams, every kind, to each receiver of the live mode: all counted per reason,
none reaching an estimate; in process.

They went to ``telerecon local``, ``remote`` and ``link`` processes before (two
live-process tests of tests/test_live.py): the counting is the nodes' own code
(``LocalNode._feed``, ``RemoteNode._take``, ``Relay._admit``), built here on real
loopback sockets, and the local side's datagrams really cross one, so every
assertion of those tests is made here without a process or the wall clock.  What
a process adds (its exit status, its printed JSON, its ticks) is tests/test_live.py's.
"""

from __future__ import annotations

import gc
import math
import socket
import struct
import time

import numpy as np
import pytest

from telerecon import scenario
from telerecon.channel import realtime as rt
from telerecon.channel import wire

HOST = "127.0.0.1"
G0 = {"sim.gravity": 0.0}


def _datagrams(rng: np.random.Generator, total: int, to: str = "local"
               ) -> tuple[list[bytes], dict, int]:
    """A shuffled mix of every kind of bad datagram and some good ones, for a receiver
    of STATE packets (``to="local"``, or the link's down socket) or of COMMANDs (``"remote"``).

    Returns (datagrams, expected malformed count per reason, good ones).  The
    reason of each is known from how it was made, not from the decoder.
    """
    n = 2
    now = time.monotonic()
    made: list[tuple[bytes, str | None]] = []

    def state(seq: int) -> bytes:
        q = rng.uniform(-0.5, 0.5, n)
        z = np.zeros(n)
        return wire.state(7, seq, time.monotonic(), time.monotonic(), 0.0, 0.0, -1, q, z, z, z)

    def command(seq: int) -> bytes:
        q = rng.uniform(-0.5, 0.5, n)
        return wire.command(9, seq, time.monotonic(), 0.0, q, np.zeros(n))

    good, other = (state, command) if to == "local" else (command, state)

    def with_header(data: bytes, **field) -> bytes:
        head = list(wire.HEADER.unpack_from(data))
        names = ("magic", "version", "kind", "joints", "session", "seq", "t_send")
        for k, v in field.items():
            head[names.index(k)] = v
        return wire.HEADER.pack(*head) + data[wire.HEADER_SIZE:]

    full = len(good(0))
    kinds = ["random", "truncated", "magic", "version", "kind", "unexpected", "joints",
             "length", "nan_payload", "inf_payload", "nan_t_send", "inf_t_send", "good"]
    seq = 0
    for i in range(total):
        what = kinds[i % len(kinds)]
        if what == "random":
            length = int(rng.integers(0, 400))
            data = rng.bytes(length)
            if length >= 4 and data[:4] == wire.MAGIC:  # pragma: no cover - 2^-32
                data = b"XXXX" + data[4:]
            made.append((data, "short" if length < wire.HEADER_SIZE else "magic"))
        elif what == "truncated":
            cut = int(rng.integers(0, full))
            made.append((good(0)[:cut], "short" if cut < wire.HEADER_SIZE else "length"))
        elif what == "magic":
            made.append((with_header(good(0), magic=rng.bytes(3) + b"\x00"), "magic"))
        elif what == "version":
            made.append((with_header(good(0), version=int(rng.integers(2, 256))), "version"))
        elif what == "kind":
            made.append((with_header(good(0), kind=int(rng.choice([0, *range(4, 256)]))),
                         "kind"))
        elif what == "unexpected":  # the other direction's kind, or a lockstep TICK
            made.append((other(i) if i % 2 else wire.tick(3, i, now, 1), "unexpected"))
        elif what == "joints":
            m = int(rng.choice([0, 1, 3, 7]))
            z = np.zeros(m)
            made.append((wire.state(7, 0, now, now, 0.0, 0.0, -1, z, z, z, z) if to == "local"
                         else wire.command(9, 0, now, 0.0, z, z), "joints"))
        elif what == "length":
            data = good(0)
            extra = int(rng.integers(1, full - wire.HEADER_SIZE))  # cut: still a header
            made.append((data + rng.bytes(extra) if i % 2 else data[:-extra], "length"))
        elif what in ("nan_payload", "inf_payload"):
            data = bytearray(good(0))
            k = int(rng.integers(0, (full - wire.HEADER_SIZE) // 8))
            bad = math.nan if what == "nan_payload" else -math.inf if i % 2 else math.inf
            struct.pack_into("<d", data, wire.HEADER_SIZE + 8 * k, bad)
            made.append((bytes(data), "nonfinite"))
        elif what in ("nan_t_send", "inf_t_send"):
            bad = math.nan if what == "nan_t_send" else math.inf
            made.append((with_header(good(0), t_send=bad), "nonfinite"))
        else:
            seq += 1
            made.append((good(seq), None))
    order = rng.permutation(len(made))
    made = [made[j] for j in order]
    expected = dict.fromkeys(wire.REASONS, 0)
    for _, why in made:
        if why is not None:
            expected[why] += 1
    return [d for d, _ in made], {k: v for k, v in expected.items() if v}, seq



@pytest.fixture
def unfrozen():
    """A node's constructor readies the process for ticks (gc.freeze); undone after."""
    yield
    gc.unfreeze()


def test_10000_random_datagrams_are_all_counted_and_none_reaches_an_estimate(unfrozen):
    from telerecon.local.node import LocalNode

    total = 10_000
    rng = np.random.default_rng(15)
    methods = ["proposed", "twin", "hold", "extrapolate"]
    cfg = scenario("ideal", {**G0, "local.methods": methods}).config
    lport, pport = rt.free_udp_ports(HOST, 2)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    node = LocalNode(cfg, (HOST, lport), (HOST, pport), epoch=rt.clock())
    chunks = []
    try:
        datagrams, expected, good = _datagrams(rng, total)
        for lo in range(0, total, 50):
            for d in datagrams[lo:lo + 50]:
                sender.sendto(d, (HOST, lport))
            got = rt.drain(node.sock)
            while len(got) < len(datagrams[lo:lo + 50]):  # loopback: at once, in order
                got += rt.drain(node.sock)
            for data, t4 in got:
                node._feed(data, t4)
            chunks.append(node.online.step(np.array([rt.clock()])))
        stats = node.stats()
    finally:
        sender.close()
        node.sock.close()
    rx = stats["receive"]
    assert rx["datagrams"] == total
    assert rx["malformed"] == expected
    assert rx["malformed_dropped"] == stats["malformed_dropped"] == total - good
    assert rx["packets"] == rx["delivered"] == good
    for m in methods:
        assert np.isfinite(np.concatenate([c.x1[m] for c in chunks])).all(), m
    assert any(c.valid.any() for c in chunks)  # the good samples were used: not vacuous


def test_bad_datagrams_to_the_remote_and_the_link_are_counted_too(unfrozen):
    from telerecon.channel.relay import Relay
    from telerecon.remote.live import RemoteNode

    rng = np.random.default_rng(16)
    cfg = scenario("ideal", G0).config
    rport, peer_port, up, down, target = rt.free_udp_ports(HOST, 5)
    remote = RemoteNode(cfg, (HOST, rport), (HOST, peer_port))
    relay = Relay(cfg, ((HOST, up), (HOST, target)), ((HOST, down), (HOST, target)))
    try:
        to_remote, want_remote, good_remote = _datagrams(rng, 2000, "remote")
        to_link, want_link, good_link = _datagrams(rng, 2000, "local")
        t = rt.clock()
        for d in to_remote:
            remote._take(d, t)
        for d in to_link:
            relay._admit(relay.down, d, t)
        rs, ls = remote.stats(), relay.stats()["down"]
    finally:
        remote.sock.close()
        relay.close()
    assert rs["malformed"] == want_remote and rs["commands_received"] == good_remote
    assert rs["malformed_dropped"] == 2000 - good_remote
    assert ls["malformed"] == want_link and ls["received"] == good_link
    assert ls["malformed_dropped"] == 2000 - good_link
