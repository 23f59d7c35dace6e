"""The link's compiled real-time loop (channel/relayloop.py ``relay_loop``) relays what the
Python loop it replaces relays: every copy with the same emulated delay from the same seeded
fates, FIFO where the link is, the same counters, and every malformed datagram counted by
reason.

Both loops relay the same datagrams over real sockets; the wall clock decides only when a
copy leaves, so what is compared is each copy's fate (seq, t_send, delay), what arrives at
the targets, and the counters.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

from telerecon import scenario
from telerecon.channel import realtime as rt
from telerecon.channel import relay as rl
from telerecon.channel import wire
from telerecon.channel.relayloop import RelayLoop

H = "127.0.0.1"


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.bind((H, 0))
    s.setblocking(False)
    return s


def _traffic(n: int, count: int):
    """(direction, datagram) in sending order: commands up, states down, interleaved, one
    in 40 malformed and one in 97 with a huge finite value (taken by wire.decode)."""
    rng = np.random.default_rng(8)
    out = []
    for k in range(count):
        v = rng.standard_normal(n)
        up = wire.command(5, k, 10.0 + k * 1e-3, k * 1e-3, v, v)
        down = wire.state(6, k, 10.0 + k * 1e-3, k * 1e-3, 0.0, 0.0, k, v, v, v, v)
        for d, data in (("up", up), ("down", down)):
            b = bytearray(data)
            if k % 40 == 7:
                which = (k // 40) % 4
                if which == 0:
                    b[0] ^= 1
                elif which == 1:
                    b = b[:-2]
                elif which == 2:
                    struct.pack_into("<d", b, 28, math.nan)
                else:
                    b[5] = wire.TICK
            elif k % 97 == 3:
                struct.pack_into("<d", b, 36, 1e308)
            out.append((d, bytes(b)))
    return out


def _both(cfg, tmp_path):
    """The compiled and the Python relay at once, each on its own sockets, fed the same
    datagrams in the same order: (received at the targets, packet logs, stats, traffic)
    of each."""
    relays, ins, outs, ports = {}, {}, {}, {}
    free = rt.free_udp_ports(H, 4)
    for i, tag in enumerate(("compiled", "python")):
        ins[tag] = {"up": _sock(), "down": _sock()}
        outs[tag] = {"up": _sock(), "down": _sock()}
        ports[tag] = {"up": free[2 * i], "down": free[2 * i + 1]}
        relays[tag] = rl.Relay(cfg, ((H, ports[tag]["up"]), outs[tag]["up"].getsockname()),
                               ((H, ports[tag]["down"]), outs[tag]["down"].getsockname()),
                               packet_log=str(tmp_path / tag))
    python = relays["python"]
    real_make, real_run = RelayLoop.make.__func__, RelayLoop.run
    used = []

    def make(cls, relay, *a):  # the Python relay gets no compiled loop
        return None if relay is python else real_make(cls, relay, *a)

    def spy(self, st):
        used.append(self.dirs[0])
        real_run(self, st)

    RelayLoop.make, RelayLoop.run = classmethod(make), spy
    stop = threading.Event()
    threads = [threading.Thread(target=r.run, args=(stop.is_set,)) for r in relays.values()]
    try:
        for th in threads:
            th.start()
        # both in their loops before the first datagram (its code was loaded by Relay())
        while not (used and python.cpu is not None):
            time.sleep(0.005)
        n = len(cfg.sim.q0)
        traffic = _traffic(n, 2500)
        for i, (d, data) in enumerate(traffic):
            for tag in relays:
                ins[tag][d].sendto(data, (H, ports[tag][d]))
            if i % 8 == 7:
                time.sleep(0.0005)
        # until every datagram sent is counted and nothing is in flight (delays 0.3 s +
        # jitter), twice in a row; the stats below check in_flight == 0 again after the stop
        per_dir = len(traffic) // 2
        settled = 0
        deadline = time.monotonic() + 10
        while settled < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
            done = all(d.received + sum(d.malformed.values()) == per_dir and d.in_flight() == 0
                       for r in relays.values() for d in (r.up, r.down))
            settled = settled + 1 if done else 0
        stop.set()
        for th in threads:
            th.join(10)
        assert not any(th.is_alive() for th in threads)
    finally:
        RelayLoop.make, RelayLoop.run = classmethod(real_make), real_run
    # the compiled loop ran, for that relay only
    assert len(used) == 1 and used[0] is relays["compiled"].up
    out = {}
    for tag, relay in relays.items():
        got = {}
        for d, s in outs[tag].items():
            got[d] = []
            while True:
                try:
                    got[d].append(s.recv(4096))
                except BlockingIOError:
                    break
        stats = relay.stats()
        relay.close()
        for s in (*ins[tag].values(), *outs[tag].values()):
            s.close()
        logs = {d: rt.read_rows(str(tmp_path / f"{tag}.{d}"), 4).copy() for d in ("up", "down")}
        out[tag] = (got, logs, stats, traffic)
    return out["compiled"], out["python"]


@pytest.mark.realtime
@pytest.mark.parametrize("sets", [
    # up: waited on (no delay), lossy, duplicating; down: polled, jittered, reordering
    {"channel.forward.loss": 0.1, "channel.forward.duplicate": 0.1,
     "channel.forward.jitter": 0.0005, "channel.delay": 0.3, "channel.jitter": 0.02,
     "channel.loss": 0.05, "channel.duplicate": 0.05},
    # FIFO both ways, a packet rate down
    {"channel.forward.delay": 0.01, "channel.forward.jitter": 0.005,
     "channel.forward.reorder": False, "channel.delay": 0.3, "channel.jitter": 0.02,
     "channel.reorder": False, "channel.rate": 500, "channel.duplicate": 0.05},
])
def test_compiled_relay_relays_what_the_python_relay_does(sets, tmp_path):
    cfg = scenario("ideal", {"sim.T": 5.0, **sets}).config
    a, b = _both(cfg, tmp_path)
    for d in ("up", "down"):
        sa, sb = a[2][d], b[2][d]
        for key in ("received", "sent", "lost", "duplicated", "forwarded", "in_flight",
                    "rate_dropped", "malformed_dropped", "malformed"):
            assert sa[key] == sb[key], (d, key)
        assert sa["in_flight"] == 0 and sa["malformed_dropped"] > 20
        assert sa["forwarded"] > 1000 and sa["release_late_p99_ms"] is not None
        # each copy's fate, the same: (seq, t_send, delay)
        fa = sorted(map(tuple, a[1][d][:, :3].tolist()))
        fb = sorted(map(tuple, b[1][d][:, :3].tolist()))
        assert fa == fb and len(fa) == sa["forwarded"]
        assert sorted(a[0][d]) == sorted(b[0][d]) and len(a[0][d]) == sa["forwarded"]
        log = a[1][d]
        # none left before its delay had passed since it was sent
        assert np.all(log[:, 3] >= log[:, 1] + log[:, 2] - 1e-9)
    m = cfg.channel.forward.link_model(cfg.sim.dt)
    if not m.reorder:  # FIFO: copies leave in the order they came in
        log = a[1]["up"]
        assert np.all(np.diff(log[:, 3]) >= 0)
        first = log[:, 0]
        assert np.all(np.diff(first) >= 0)  # the sender's order (duplicates next to theirs)
    huge = sum(1 for d, data in a[3] if d == "down" and len(data) == 124
               and struct.unpack_from("<d", data, 36)[0] == 1e308)
    assert huge > 10
    assert sum(1 for p in a[0]["down"] if struct.unpack_from("<d", p, 36)[0] == 1e308) > 0


@pytest.mark.parametrize("sets", [
    {"channel.loss": 0.2, "channel.loss_burst": 3, "channel.duplicate": 0.2,
     "channel.jitter": 0.03, "channel.delay": 0.2},
    {"channel.loss": 0.1, "channel.duplicate": 0.2, "channel.jitter": 0.05,
     "channel.reorder": False, "channel.delay": 0.1, "channel.rate": 500},
])
def test_lockstep_fates_one_packet_at_a_time_are_the_batch_ones(sets):
    """Lockstep takes a link whose delay does not vary in time one packet at a time
    (LinkFates.delays_one); the batch path (LinkFates.arrivals, reads of any size) queues
    the same copies with the same arrival steps in the same order, and counts the same."""
    cfg = scenario("ideal", {"sim.T": 5.0, **sets}).config
    n = len(cfg.sim.q0)
    sizes = np.random.default_rng(4).integers(1, 9, 400).tolist()  # packets a read
    out = {}
    for one in (True, False):
        relay = rl.Relay(cfg, ((H, 0), (H, 9)), ((H, 0), (H, 9)), lockstep=True)
        d = relay.down
        d.fates._varies = not one  # (the batch path otherwise runs only where it varies)
        k = 0
        for size in sizes:
            relay._lockstep_many(d, [(q, wire.state(1, q, 0.0, 0.0, 0.0, 0.0, 0,
                                                    *[np.full(n, float(q))] * 4))
                                     for q in range(k, k + size)])
            k += size
        out[one] = (sorted(d.pending), d.fates.stats, d.received, d.rate_dropped)
        relay.close()
    a, b = out[True], out[False]
    assert len(a[0]) > 500 and a[0] == b[0]
    assert a[1] == b[1] and a[1].lost > 100 and a[1].duplicated > 100
    assert a[2:] == b[2:]
