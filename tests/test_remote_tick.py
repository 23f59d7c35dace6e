"""The live remote's fused tick (remote/tick.py) sends, records and logs what the
stage-by-stage tick did, byte for byte, and takes and refuses exactly what wire.decode does.

The remote node is driven by hand (its ``_ticks`` with what arrived, ticks and catch-up
chunks mixed) twice on the same datagrams: once with the fused tick, once without it
(``_fused = None``: the plant's and the SMDO's own ``step_one`` and ``wire.state``).
"""

from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest
from conftest import ChunkLogger

from telerecon import scenario
from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.remote.live import RemoteNode
from telerecon.remote.pipeline import RemotePipeline, sent_reference


def _node(cfg, tmp_path, tag, monkeypatch, fused: bool, logger=None):
    monkeypatch.setattr(rt, "session_id", lambda: 0xC0FFEE)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    node = RemoteNode(cfg, ("127.0.0.1", port), peer.getsockname(),
                      truth=str(tmp_path / f"{tag}.truth"), cmd_log=str(tmp_path / f"{tag}.cmd"),
                      logger=logger)
    assert (node._fused is not None) if fused else True
    if not fused:
        node._fused = None
    clock = iter(range(10**9))
    node.now = lambda: 1000.0 + next(clock) * 1e-4  # the same stamps on both runs
    node.epoch = 5.0
    return node, peer


def _inbox(cfg, k, rng):
    """What arrives before tick k: a command most ticks (sometimes two, one stale), now
    and then a malformed datagram."""
    n = len(cfg.sim.q0)
    ref = sent_reference(cfg)
    q, qd = ref(np.array([k * cfg.sim.dt]))
    out = []
    if rng.random() < 0.8:
        out.append(wire.command(9, k, 5.0 + k * 1e-3, k * 1e-3, q[0] + 0.01, qd[0]))
    if rng.random() < 0.1:  # an older one, after it: not in force
        out.append(wire.command(9, k - 5, 5.0 + (k - 5) * 1e-3, 0.0, q[0] - 0.2, qd[0]))
    if rng.random() < 0.1:
        bad = bytearray(wire.command(9, k, 5.0 + k * 1e-3, 0.0, q[0], qd[0]))
        which = rng.integers(5)
        if which == 0:
            bad[0] ^= 1  # magic
        elif which == 1:
            bad[6] = n + 1  # joints
        elif which == 2:
            bad = bad[:-3]  # length
        elif which == 3:
            struct.pack_into("<d", bad, 28 + 8 * int(rng.integers(1 + 2 * n)), math.nan)
        else:
            bad[5] = wire.TICK  # a TICK in real time: unexpected
        out.append(bytes(bad))
    return [(d, 5.0 + k * 1e-3 + 2e-4) for d in out]


def _drive(node, peer, cfg, steps, seed):
    rng = np.random.default_rng(seed)
    sent = []
    k = 0
    while k < steps:
        m = int(rng.integers(2, 6)) if rng.random() < 0.05 else 1
        m = min(m, steps - k)
        inbox = []
        for j in range(m):
            inbox += _inbox(cfg, k + j, rng)
        node._ticks(k, m, inbox)
        k += m
        while True:
            try:
                sent.append(peer.recv(4096))
            except BlockingIOError:
                break
    return sent


@pytest.mark.parametrize("name,sets", [
    ("ideal", {}), ("hard", {}), ("arm7_hard", {}),
    ("ideal", {"disturbance.amplitude": 0.3, "channel.rate": 500}),
    # commands across a lossy forward link: the remote falls back to ref0 when they age
    ("ideal", {"channel.forward.loss": 0.2}),
])
def test_fused_tick_sends_records_and_logs_the_same_bytes(name, sets, tmp_path, monkeypatch):
    cfg = scenario(name, {"sim.T": 0.6, "channel.delay": 0.1, **sets}).config
    steps = 520  # two disturbance blocks and more
    runs = {}
    for fused in (True, False):
        tag = "fused" if fused else "stages"
        log = ChunkLogger()
        node, peer = _node(cfg, tmp_path, tag, monkeypatch, fused, logger=log)
        sent = _drive(node, peer, cfg, steps, seed=11)
        node.close()
        peer.close()
        runs[tag] = (sent, (tmp_path / f"{tag}.truth").read_bytes(),
                     (tmp_path / f"{tag}.cmd").read_bytes(), node.stats(), log.chunks)
    a, b = runs["fused"], runs["stages"]
    assert len(a[0]) == len(b[0]) > 0
    assert a[0] == b[0]  # every state datagram, byte for byte
    assert a[1] == b[1] and len(a[1]) == steps * 8 * (2 + 6 * len(cfg.sim.q0))
    assert a[2] == b[2]
    for key in ("state_packets_sent", "commands_received", "malformed_dropped", "malformed"):
        assert a[3][key] == b[3][key], key
    assert a[3]["malformed_dropped"] > 0
    cat = {}
    for tag, chunks in (("fused", a[4]), ("stages", b[4])):
        assert chunks[0][0] == 0
        cat[tag] = {f: np.concatenate([c[f] for _, c in chunks]) for f in chunks[0][1]}
    assert cat["fused"].keys() == cat["stages"].keys()
    for f, v in cat["fused"].items():
        assert len(v) == steps and np.array_equal(v, cat["stages"][f]), f
    # and each datagram is what wire.decode reads
    p = wire.decode(a[0][-1], len(cfg.sim.q0), (wire.STATE,))
    assert not isinstance(p, str) and p.session == 0xC0FFEE


def _classify(node, datagrams):
    """What the node takes of each datagram against what wire.decode says of it."""
    n = node.n
    kinds = (wire.COMMAND, wire.TICK) if node.lockstep else (wire.COMMAND,)
    want = dict.fromkeys(wire.REASONS, 0)
    newest = None
    for d in datagrams:
        p = wire.decode(d, n, kinds)
        got = node._take(d, 1.0)
        if isinstance(p, str):
            want[p] += 1
            assert got is None, p
        else:
            assert got == (p.kind, p.seq)
            if p.kind == wire.COMMAND and (newest is None or p.t_send > newest.t_send):
                newest = p
    assert node.malformed == want
    if newest is not None:
        assert np.array_equal(np.concatenate(node.cmd), newest.values[1:])
        assert node.cmd_t1 == newest.t_send and node.cmd_seq == newest.seq
        assert node._cmd_seq_f == float(newest.seq)
    return want


@pytest.mark.parametrize("lockstep", [False, True])
def test_take_takes_and_refuses_what_decode_does(lockstep, tmp_path):
    cfg = scenario("arm7_hard", {"sim.T": 0.6, "channel.delay": 0.1}).config
    n = len(cfg.sim.q0)
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    node = RemoteNode(cfg, ("127.0.0.1", port), ("127.0.0.1", 9), lockstep=lockstep)
    rng = np.random.default_rng(5)
    good = [wire.command(3, k, 1.0 + k, 0.5, rng.standard_normal(n), rng.standard_normal(n))
            for k in range(20)]
    out = list(good)
    # finite values whose sum overflows: valid, taken (the sum check falls back to decode)
    out.append(wire.command(3, 99, 50.0, 1e308, np.full(n, 1e308), np.full(n, 1e308)))
    out.append(wire.command(3, 2**64 - 1, 60.0, 0.0, np.zeros(n), np.zeros(n)))  # max seq
    for k, d in enumerate(good[:10]):
        b = bytearray(d)
        for spot in range(28, len(b), 8):  # a NaN or an infinity in every place
            c = bytearray(b)
            struct.pack_into("<d", c, spot, (math.nan, math.inf, -math.inf)[k % 3])
            out.append(bytes(c))
        c = bytearray(b)
        struct.pack_into("<d", c, 20, math.inf)  # t_send
        out.append(bytes(c))
        out += [b"", b"TRCN", bytes(b[:-1]), bytes(b) + b"\0", bytes(b[:27])]
        for off, val in ((0, 0x55), (4, 2), (5, 7), (5, wire.STATE), (6, n - 1), (7, 1)):
            c = bytearray(b)
            c[off] = val
            out.append(bytes(c))
    ticks = [wire.tick(3, k, k * 1e-3, 0) for k in range(5)]
    bad_tick = bytearray(ticks[0])
    struct.pack_into("<d", bad_tick, 28, math.nan)
    bad_joints = bytearray(ticks[1])
    bad_joints[6] = 1
    out += ticks + [bytes(bad_tick), bytes(bad_joints), wire.tick(3, 7, math.inf, 0)]
    out += [bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8))
            for _ in range(300)]
    order = rng.permutation(len(out))
    want = _classify(node, [out[i] for i in order])
    assert want["nonfinite"] >= 40 and want["joints"] >= 10
    # a STATE is unexpected either way, a TICK in real time only
    assert want["unexpected"] >= (10 if lockstep else 18)
    node.close()


def test_fused_tick_is_used_where_it_can_be():
    for name in ("ideal", "hard", "arm7_hard", "arm3_ideal"):
        cfg = scenario(name, {"sim.T": 5.0}).config
        assert RemotePipeline(cfg).fused_tick() is not None, name
    # imperfect sensors: the chunked path (no one-tick path at all)
    cfg = scenario("hard_real", {"sim.T": 5.0}).config
    assert RemotePipeline(cfg).fused_tick() is None
