"""The live remote's compiled tick loop (remote/tick.py ``remote_loop``) does what the Python
loop it replaces does: the same datagrams, truth file, command log and counters, byte for
byte, and it counts and drops every malformed datagram as ``wire.decode`` would.

Lockstep makes a run deterministic once the clock is: the node's CLOCK_MONOTONIC is stood
in for by a counter (a C callback as the loop's ``clock_gettime``, the same counter as
``realtime.clock`` for the Python loop) and its socket's kernel arrival stamps are off, so
both loops read the same times in the same order.  A test relay drives the node step by
step over real sockets.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading

import numpy as np
import pytest
from conftest import ChunkLogger, StandInClock

from telerecon import scenario
from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.remote import tick
from telerecon.remote.live import RemoteNode
from telerecon.remote.pipeline import RemotePipeline, sent_reference


def _inputs(cfg, k, rng, session, ref):
    """What the test relay hands the node at step k: a command most steps (now and then a
    stale one after it), now and then a malformed datagram, then TICK k (sometimes a
    broken or a wrong TICK before it).  ``ref``: the reference at every step, (q, qd)."""
    n = len(cfg.sim.q0)
    q, qd = ref[0][k:k + 1], ref[1][k:k + 1]
    out = []
    if rng.random() < 0.8:
        out.append(wire.command(9, k, 5.0 + k * 1e-3, k * 1e-3, q[0] + 0.01, qd[0]))
    if rng.random() < 0.1:
        out.append(wire.command(9, k - 5, 5.0 + (k - 5) * 1e-3, 0.0, q[0] - 0.2, qd[0]))
    if rng.random() < 0.15:
        bad = bytearray(wire.command(9, k, 5.0 + k * 1e-3, 0.0, q[0], qd[0]))
        which = int(rng.integers(7))
        if which == 0:
            bad[0] ^= 1  # magic
        elif which == 1:
            bad[6] = n + 1  # joints
        elif which == 2:
            bad = bad[:-3]  # length
        elif which == 3:
            struct.pack_into("<d", bad, 28 + 8 * int(rng.integers(1 + 2 * n)), math.nan)
        elif which == 4:
            bad = bytearray(wire.tick(session, k + 3, 0.0, 0))  # a TICK for another step
        elif which == 5:
            bad = bytearray(wire.tick(session, k, math.inf, 0))  # a TICK that is not finite
        else:
            bad = bytearray(rng.integers(0, 256, int(rng.integers(0, 90)), dtype=np.uint8))
        out.append(bytes(bad))
    return [*out, wire.tick(session, k, k * cfg.sim.dt, len(out))]


def _lockstep_run(cfg, tmp_path, tag, monkeypatch, compiled: bool, steps: int):
    """Run a lockstep RemoteNode against a test relay; what it sent, wrote and counted."""
    monkeypatch.setattr(rt, "session_id", lambda: 0xC0FFEE)
    clock = StandInClock(37_000)
    monkeypatch.setattr(rt, "clock", clock.seconds)
    relay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    relay.bind(("127.0.0.1", 0))
    relay.settimeout(10.0)
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    log = ChunkLogger()
    node = RemoteNode(cfg, ("127.0.0.1", port), relay.getsockname(), lockstep=True,
                      truth=str(tmp_path / f"{tag}.truth"), cmd_log=str(tmp_path / f"{tag}.cmd"),
                      clock_offset=0.25, logger=log)
    node.sock.setsockopt(socket.SOL_SOCKET, rt._SO_TIMESTAMPNS, 0)  # arrival: the clock
    assert node._loop is not None
    if compiled:
        node._loop.args[0][tick.FN_CLOCK] = clock.address()
    else:
        node._loop = None  # Node.run's Python loop
    if compiled:
        node._loop.warm()  # (warm_up's logger part needs a RerunLogger)
    failed = []

    def run():
        try:
            node.run(steps)
        except Exception as e:  # noqa: BLE001 - reported below
            failed.append(e)

    th = threading.Thread(target=run)
    th.start()
    rng = np.random.default_rng(17)
    ref = sent_reference(cfg)(np.arange(steps) * cfg.sim.dt)  # once, not per step
    got = []
    for k in range(steps):
        for d in _inputs(cfg, k, rng, 0xABCD, ref):
            relay.sendto(d, ("127.0.0.1", port))
        while True:  # the step's state datagram, then its TICK
            d = relay.recv(4096)
            got.append(d)
            p = wire.decode(d, node.n, (wire.STATE, wire.TICK))
            if p.kind == wire.TICK and p.seq == k:
                break
    th.join(10)
    assert not th.is_alive() and not failed, failed
    node.close()
    relay.close()
    return (got, (tmp_path / f"{tag}.truth").read_bytes(), (tmp_path / f"{tag}.cmd").read_bytes(),
            node.stats(), clock.i, log.chunks)


@pytest.mark.parametrize("name,sets", [
    ("ideal", {}),
    ("arm7_hard", {}),  # the MuJoCo-model kernel
    ("ideal", {"disturbance.amplitude": 0.3, "channel.rate": 500}),
    # commands across a lossy forward link: the remote falls back to ref0 when they age
    ("ideal", {"channel.forward.loss": 0.2}),
])
def test_compiled_loop_sends_records_and_counts_what_the_python_loop_does(
        name, sets, tmp_path, monkeypatch):
    cfg = scenario(name, {"sim.T": 2.0, "channel.delay": 0.1, **sets}).config
    steps = 1300  # past a truth block and a command log block (1024), five disturbance blocks
    a = _lockstep_run(cfg, tmp_path, "loop", monkeypatch, True, steps)
    b = _lockstep_run(cfg, tmp_path, "python", monkeypatch, False, steps)
    assert len(a[0]) == len(b[0]) >= steps
    assert a[0] == b[0]  # every state datagram and TICK, byte for byte (stamps included)
    assert a[1] == b[1] and len(a[1]) == steps * 8 * (2 + 6 * len(cfg.sim.q0))
    assert a[2] == b[2] and len(a[2]) > 1024 * 24
    for key in ("ticks", "state_packets_sent", "commands_received", "malformed_dropped",
                "malformed"):
        assert a[3][key] == b[3][key], key
    assert a[3]["ticks"] == steps and a[3]["malformed_dropped"] > 50
    assert set(a[3]["malformed"]) >= {"magic", "joints", "length", "nonfinite"}
    assert a[4] == b[4]  # the clock read as often
    # the logger got the same rows in the same chunks
    assert [k for k, _ in a[5]] == [k for k, _ in b[5]] and len(a[5]) >= steps // 50
    for (_, ca), (_, cb) in zip(a[5], b[5], strict=True):
        assert ca.keys() == cb.keys()
        assert all(np.array_equal(ca[f], cb[f]) for f in ca)
    assert sum(len(c["t"]) for _, c in a[5]) == steps


def test_loop_is_used_where_it_can_be(tmp_path):
    for name in ("ideal", "arm7_hard"):
        cfg = scenario(name, {"sim.T": 5.0}).config
        port = rt.free_udp_ports("127.0.0.1", 1)[0]
        node = RemoteNode(cfg, ("127.0.0.1", port), ("127.0.0.1", 9))
        assert node._loop is not None, name
        node.close()
    # the logger's rows too
    node = RemoteNode(cfg, ("127.0.0.1", port), ("127.0.0.1", 9), logger=ChunkLogger())
    assert node._loop is not None
    node.close()
    assert RemotePipeline(scenario("hard_real", {"sim.T": 5.0}).config).fused_tick() is None


@pytest.mark.realtime
def test_compiled_loop_on_the_wall_clock(tmp_path):
    """In real time: every tick run and sent, each command taken with the kernel's arrival
    stamp and logged, each malformed datagram counted by its reason, and every truth row
    what the pipeline gives tick by tick under the reference that row says was in force."""
    cfg = scenario("ideal", {"sim.T": 2.0, "channel.delay": 0.1}).config
    n, dt, steps = len(cfg.sim.q0), cfg.sim.dt, 700
    me = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    me.bind(("127.0.0.1", 0))
    me.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    node = RemoteNode(cfg, ("127.0.0.1", port), me.getsockname(),
                      truth=str(tmp_path / "t.truth"), cmd_log=str(tmp_path / "t.cmd"))
    assert node._loop is not None
    node.warm_up()
    node.epoch = rt.clock() + 0.2
    th = threading.Thread(target=node.run, args=(steps,))
    th.start()
    ref = sent_reference(cfg)
    rng = np.random.default_rng(3)
    good, bad, qd_of = [], dict.fromkeys(wire.REASONS, 0), {}
    i = 0
    rt.precise_timers()
    threading.Event().wait(max(0.0, node.epoch - rt.clock()))  # (before: clock probes)
    while rt.clock() < node.epoch + (steps - 60) * dt:
        q, qd = ref(np.array([i * dt]))
        q_r, qd_r = q[0] + 1e-4 * i, qd[0] + 1e-4 * i  # a reference of its own each
        d = wire.command(7, i, rt.clock(), i * dt, q_r, qd_r)
        if i % 9 == 4:  # a malformed one instead
            d = bytearray(d)
            spot = (i // 9) % 4
            if spot == 0:
                d[0] ^= 1
            elif spot == 1:
                d = d[:-1]
            elif spot == 2:
                struct.pack_into("<d", d, 36, math.inf)
            else:
                d = bytes(rng.integers(0, 256, 50, dtype=np.uint8))
            reason = wire.decode(bytes(d), n, (wire.COMMAND,))
            assert isinstance(reason, str)
            bad[reason] += 1
        else:
            good.append((i, struct.unpack_from("<d", d, 20)[0]))
            qd_of[q_r.tobytes()] = qd_r
        me.sendto(bytes(d), ("127.0.0.1", port))
        i += 1
        threading.Event().wait(0.0013 if i % 2 else 0.0007)
    th.join(10)
    assert not th.is_alive()
    node.close()
    s = node.stats()
    assert s["ticks"] == steps and s["state_packets_sent"] == steps
    assert s["commands_received"] == len(good) > 200
    assert s["malformed"] == {k: v for k, v in bad.items() if v} and s["malformed_dropped"] > 20
    assert node.ticks.lateness.count >= 1
    log = rt.read_rows(str(tmp_path / "t.cmd"), 3)
    assert [(int(a), b) for a, b in log[:, :2].tolist()] == good
    lag = log[:, 2] - log[:, 1]  # the kernel's arrival stamp, on the monotonic clock
    assert np.all(lag > -1e-4) and np.all(lag < 0.05), (lag.min(), lag.max())
    # the truth, replayed: each row the pipeline's step under the reference in force
    truth = rt.read_rows(str(tmp_path / "t.truth"), 2 + 6 * n)
    assert len(truth) == steps and np.array_equal(truth[:, 0], np.arange(steps))
    pipe = RemotePipeline(cfg)
    q0, qd0 = ref(np.zeros(1))
    commanded = 0
    for row in truth:
        q_r = row[2 + 4 * n:2 + 5 * n]
        qd_r = qd_of.get(q_r.tobytes())
        if qd_r is None:
            assert np.array_equal(q_r, q0[0])
            qd_r = qd0[0]
        else:
            commanded += 1
        c = pipe.step_one(q_r.copy(), qd_r.copy())
        want = np.concatenate([c.q[0], c.qd[0], c.tau[0], c.tau_hat[0], c.q_ref[0],
                               c.eta_hat[0]])
        assert np.array_equal(row[2:], want)
    assert commanded > steps / 2
    # every state datagram sent, in order, carrying the truth's sample
    me.setblocking(False)
    got = []
    with contextlib.suppress(BlockingIOError):
        while True:
            got.append(wire.decode(me.recv(4096), n, (wire.STATE,)))
    me.close()
    assert [p.seq for p in got] == list(range(steps))
    for p, row in zip(got, truth, strict=True):
        assert p.t_sample == node.epoch + p.seq * dt
        assert np.array_equal(p.values[4:4 + 2 * n], row[2:2 + 2 * n])
