"""The live local side's compiled wait (local/tickloop.py ``local_wait``: sleep to the tick,
read every datagram with its arrival, the tick's lateness and the ticks due, then build and
send the command) does what Ticker.wait, drain, Ticker.due and ``LocalNode._command`` do in
``Node.run``: the same command datagrams, estimates, receive log and counters, byte for
byte, and every malformed datagram counted by its reason.

A run is made deterministic by standing in for the clock (a counter: a C callback as the
loop's ``clock_gettime``, the same counter as ``realtime.clock`` for the Python loop) and
for the sleep (a C callback as ``clock_nanosleep``, ``time.sleep`` for the Python loop),
the kernel's arrival stamps off: each sleep is where a test responder, on a real socket,
answers the commands that came with state datagrams and garbage, so both loops read the
same datagrams at the same clock readings.
"""

from __future__ import annotations

import ctypes
import math
import socket
import struct
import threading
import time
from importlib.resources import files

import numpy as np
import pytest
from conftest import StandInClock

from telerecon import scenario
from telerecon.channel import realtime as rt
from telerecon.channel import wire
from telerecon.local import tickloop
from telerecon.local.fasttick import S_TWIN
from telerecon.local.node import LocalNode
from telerecon.remote.pipeline import RemotePipeline

METHODS = ["proposed", "no_torque", "hgp", "twin"]
#: a recorded reference: numpy interpolates it, so the loop's rows come from blocks
WAVE = str(files("telerecon.scenarios").joinpath("references", "wave.csv"))


_NANOSLEEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64,
                              ctypes.c_int64)


class _Responder:
    """The remote stood in for: each command that came is answered (on a real socket) by
    the state of the sample 3 ticks before it (sometimes none, twice, or an old one), now
    and then a malformed datagram, and once a burst of 150 (more than a block holds).
    With ``flood``, 600 old samples of another session, 50 a command from tick 100 (the
    duplicate record outgrows its bound, 2 max_age + 1024, and is pruned), and 100 of them
    again from tick 585, once pruned: delivered again; and no states for 25 ticks from
    tick 540 (the link goes down)."""

    def __init__(self, cfg, epoch: float, node_addr, flood: bool = False) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = node_addr
        self.n = len(cfg.sim.q0)
        self.dt = cfg.sim.dt
        self.epoch = epoch
        self.chunk = RemotePipeline(cfg).step(cfg.steps)
        self.rng = np.random.default_rng(23)
        self.commands: list[bytes] = []
        self.flood = flood
        self.keys: set = set()  # the well-formed states' (session, seq) sent
        self.flooded = 0
        self.again = 0  # of them sent again after the record was pruned

    def state(self, k: int, session: int = 0xABCD, seq: int | None = None) -> bytes:
        c, t = self.chunk, self.epoch + k * self.dt
        return wire.state(session, k if seq is None else seq, t + 1e-4, t, 0.0, 0.0, -1,
                          c.q_m[k], c.qd_m[k], c.eta_hat[k], c.tau_hat[k])

    def bad(self, k: int) -> bytes:
        rng, n = self.rng, self.n
        b = bytearray(self.state(max(k, 0)))
        which = int(rng.integers(7))
        if which == 0:
            b[0] ^= 1  # magic
        elif which == 1:
            b[6] = n + 1  # joints
        elif which == 2:
            b = b[:-3]  # length
        elif which == 3:
            struct.pack_into("<d", b, 28 + 8 * int(rng.integers(4 + 4 * n)), math.nan)
        elif which == 4:
            struct.pack_into("<d", b, 20, math.inf)  # t_send
        elif which == 5:
            b = bytearray(wire.command(9, k, 1.0, 0.0, np.zeros(n), np.zeros(n)))  # a kind
        else:
            b = bytearray(rng.integers(0, 256, int(rng.integers(0, 90)), dtype=np.uint8))
        return bytes(b)

    def __call__(self, *_args) -> int:
        while True:
            try:
                d = self.sock.recv(4096)
            except BlockingIOError:
                return 0
            self.commands.append(d)
            k = wire.decode(d, self.n, (wire.COMMAND,)).seq - 3
            rng = self.rng
            out = []
            if self.flood and 540 <= k < 565:  # an outage (max_age is 20 ticks): link down
                pass
            elif k >= 0 and rng.random() > 0.1:
                out += [self.state(k)] * (2 if rng.random() < 0.05 else 1)
            if k >= 20 and rng.random() < 0.05:
                out.append(self.state(k - 15))
            if rng.random() < 0.1:
                out.append(self.bad(k))
            if k == 200:
                out += [self.bad(k) if j % 3 else self.state(k - j // 3) for j in range(150)]
            if self.flood and k >= 100 and self.flooded < 600:
                seqs = range(self.flooded, self.flooded + 50)
                out += [self.state(s % 50, 0x5EED, s) for s in seqs]
                self.flooded += 50
            if self.flood and k >= 585 and not self.again:
                out += [self.state(s % 50, 0x5EED, s) for s in range(100)]
                self.again = 100
            for x in out:
                self.sock.sendto(x, self.addr)
                p = wire.decode(x, self.n, (wire.STATE,))
                if not isinstance(p, str):
                    self.keys.add((p.session, p.seq))


def _logger(cfg, path):
    """The live local's Rerun logger (telerecon/live.py's, without its thread: every row
    logged), saving to ``path``; and its recording."""
    import rerun as rr

    from telerecon.api import LIVE_INTERVAL_S
    from telerecon.engine import Case
    from telerecon.rrlog import RerunLogger
    from telerecon.sinks import APP_ID

    rec = rr.RecordingStream(APP_ID, recording_id=path.stem)
    rec.save(str(path))
    return RerunLogger(rec, [Case("", {}, cfg)], interval_s=LIVE_INTERVAL_S), rec


def _run(cfg, tmp_path, tag, monkeypatch, compiled: bool, steps: int, flood: bool,
         log: bool = False):
    """A LocalNode's real-time run against the responder; what it sent, wrote and counted
    (and with ``log`` what it logged, in tmp_path/<tag>.rrd)."""
    monkeypatch.setattr(rt, "session_id", lambda: 0xC0FFEE)
    clock = StandInClock(90_000)
    monkeypatch.setattr(rt, "clock", clock.seconds)
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    epoch = 1000.0 + 0.0005
    resp = _Responder(cfg, epoch, ("127.0.0.1", port), flood)
    logger, rec = _logger(cfg, tmp_path / f"{tag}.rrd") if log else (None, None)
    node = LocalNode(cfg, ("127.0.0.1", port), resp.sock.getsockname(), epoch=epoch,
                     estimates=str(tmp_path / f"{tag}.est"), rx_log=str(tmp_path / f"{tag}.rx"),
                     logger=logger)
    node.sock.setsockopt(socket.SOL_SOCKET, rt._SO_TIMESTAMPNS, 0)  # arrival: the clock
    assert node._waiter is not None
    keep = []
    if compiled:
        assert node._waiter.I[tickloop.I_CMD] == 1  # the commands sent by the loop too
        # their reference evaluated in the loop, or (a recorded one) from blocks
        blocks = cfg.reference.kind == "file"
        assert (len(node._waiter.cprog) == 0) == blocks
        if node.online._S[S_TWIN] >= 0:  # a twin in a compiled group (the two-link arm's)
            assert (len(node.online._tprog) == 0) == blocks
        fn = node._waiter.fn
        keep = [_NANOSLEEP(resp)]
        fn[tickloop.FN_CLOCK] = clock.address()
        fn[tickloop.FN_SLEEP] = ctypes.cast(keep[0], ctypes.c_void_p).value
    else:
        node._waiter = None  # Node.run's Python loop
        monkeypatch.setattr(time, "sleep", resp)
    node.run(steps)
    if compiled:  # the states were fed by the loop: the duplicate record is its table
        assert node._waiter.I[tickloop.I_FEED] == 1 and not node.online._seen
        # ideal's observers are one compiled group (its baselines stepped with it), arm7's
        # adaptive (standing for the twin) its own step: most ticks stepped in the loop
        # (the others: a datagram Python decodes, a catch-up); adaptive's with the rest of
        # some left to Python (a new model, a re-anchoring: AdaptiveTwin.loop_finish)
        fast = node._waiter.fast_ticks
        assert fast > 0.5 * steps
        assert (node._waiter.adapt_returns > 0) == ("adaptive" in cfg.local.methods)
    sent = len(resp.keys)  # the samples the node had a tick to read
    resp()  # the last ticks' commands
    monkeypatch.undo()
    node.close()
    resp.sock.close()
    if logger is not None:
        logger.flush()
        rec.flush(timeout_sec=10)
        rec.disconnect()
    st = node.stats()
    st.pop("cpu_fraction")
    st["ticks_estimated"] = node.online.tick
    fast = node._waiter.fast_ticks if compiled else 0
    return (resp.commands, (tmp_path / f"{tag}.est").read_bytes(),
            (tmp_path / f"{tag}.rx").read_bytes(), st, clock.i, keep, (sent, resp.again), fast)


@pytest.mark.parametrize("name,sets", [("ideal", {}), ("arm7_hard", {}),
                                       ("ideal", {"reference.kind": "file",
                                                  "reference.file": WAVE})])
def test_compiled_wait_gives_what_the_python_loop_gives(name, sets, tmp_path, monkeypatch):
    methods = METHODS if name == "ideal" else ["twin", "adaptive"]
    flood = name == "ideal"  # with a bound of 1,064 samples on the duplicate record
    cfg = scenario(name, {"sim.T": 1.0, "channel.delay": 0.003, "local.methods": methods,
                          **({"local.max_age": 0.02} if flood else {}), **sets}).config
    steps = 600
    a = _run(cfg, tmp_path, "loop", monkeypatch, True, steps, flood)
    b = _run(cfg, tmp_path, "python", monkeypatch, False, steps, flood)
    # every command datagram, byte for byte (a catch-up of m ticks sends one; the flood's
    # 600 datagrams read the stand-in clock 600 times: 54 ms, ~55 ticks caught up)
    assert len(a[0]) == a[3]["commands_sent"] > steps * (0.8 if flood else 0.9)
    assert a[0] == b[0]
    width = 4 + len(cfg.sim.q0) * (1 + 2 * len(methods))
    assert len(a[1]) == steps * 8 * width and a[1] == b[1]  # the estimates
    assert a[2] == b[2] and len(a[2]) > steps * 24 * 0.8  # the receive log
    assert a[3] == b[3]  # ticks, misses, lateness, packets, malformed by reason, latency
    assert a[3]["ticks"] == a[3]["ticks_estimated"] == steps and a[3]["malformed_dropped"] > 90
    assert not flood or a[3]["receive"]["link_downs"] >= 1  # (the outage)
    got = {k for k, v in a[3]["receive"]["malformed"].items() if v}
    assert got >= {"magic", "joints", "length", "nonfinite", "unexpected"}
    assert a[4] == b[4]  # the clock read as often
    rows = np.frombuffer(a[1], "<f8").reshape(steps, width)
    assert rows[:, 2].mean() > 0.8  # a sample in use most ticks: the states were taken
    # every distinct sample delivered once, and (flood) some of those sent again once more:
    # the ones the duplicate record had let go
    sent, again = a[6]
    got = a[3]["receive"]["delivered"]
    assert (sent < got < sent + again) if flood else got == sent
    assert not flood or a[3]["receive"]["reordered"] > 700


def test_compiled_wait_logs_what_the_python_loop_logs(tmp_path, monkeypatch):
    """With a logger (``--save``) and the baselines, the ticks the compiled wait steps
    itself hand the logger the rows the Python loop's _log_one writes: every logged series
    (estimates, received samples, reference, the link's state) the same, sample for sample,
    through the link's outage too; and what goes to the files as without a logger."""
    from telerecon import rrread

    # ideal's own methods: the observers' group and the baselines, stepped in one call
    cfg = scenario("ideal", {"sim.T": 1.0, "channel.delay": 0.003, "local.max_age": 0.02,
                             "log.every": 1}).config  # every tick logged
    assert {"hold", "extrapolate", "extrapolate2"} <= set(cfg.local.methods)
    a = _run(cfg, tmp_path, "loop", monkeypatch, True, 600, True, log=True)
    b = _run(cfg, tmp_path, "python", monkeypatch, False, 600, True, log=True)
    assert a[7] > 0.5 * 600  # stepped in the loop
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]
    sa = rrread.read_all_scalars(tmp_path / "loop.rrd")
    sb = rrread.read_all_scalars(tmp_path / "python.rrd")
    assert sa.keys() == sb.keys() and len(sa) > 10
    for e in sa:
        assert np.array_equal(sa[e][0], sb[e][0]) and np.array_equal(sa[e][1], sb[e][1]), e
    t, v = sa[next(e for e in sa if "x1" in e or "/q/" in e)]
    assert len(t) == 600  # every tick logged


@pytest.mark.realtime
def test_compiled_wait_on_the_wall_clock(tmp_path):
    """In real time (kernel stamps on, the shift read as it falls due): every tick run, the
    states taken with their stamps, the malformed ones counted, nothing late by much."""
    cfg = scenario("ideal", {"sim.T": 1.0, "channel.delay": 0.003}).config
    port = rt.free_udp_ports("127.0.0.1", 1)[0]
    epoch = rt.clock() + 0.2
    resp = _Responder(cfg, epoch, ("127.0.0.1", port))
    node = LocalNode(cfg, ("127.0.0.1", port), resp.sock.getsockname(), epoch=epoch,
                     rx_log=str(tmp_path / "rx"))
    assert node._waiter is not None
    node.warm_up()
    done = threading.Event()

    def answer():
        while not done.is_set():
            resp()
            time.sleep(2e-4)

    th = threading.Thread(target=answer)
    th.start()
    try:
        node.run(800)
    finally:
        done.set()
        th.join(5)
    resp()  # the last command
    node.close()
    resp.sock.close()
    st = node.stats()
    # (a late tick's catch-up sends one command for its ticks: on two loaded cores, many)
    assert st["ticks"] == 800 and st["commands_sent"] == len(resp.commands) >= 100
    assert st["packets_received"] >= 0.8 * st["commands_sent"] - 3
    assert st["malformed_dropped"] > 0
    rx = np.fromfile(tmp_path / "rx", "<f8").reshape(-1, 3)
    # each state's arrival (kernel stamp, shifted to this clock) after it was sent, and soon
    assert np.all(rx[:, 2] >= rx[:, 1] - 1e-4) and np.median(rx[:, 2] - rx[:, 1]) < 0.01
