"""The operator's console (telerecon/console.py), in process: its state machine on an
injected clock, its formatting, a terminal against a plain stream, --quiet, and a real
LocalNode feeding it (a bound socket, no traffic, no process)."""

import argparse
import io
import threading
import time

import numpy as np
import pytest

from telerecon.channel import wire
from telerecon.config import load_scenario
from telerecon.console import (
    PLAIN_EVERY_S,
    Console,
    Line,
    Printer,
    Status,
    for_local,
)

S1, S2 = 0x1234ABCD, 0x0BADF00D


def up(t, **kw):
    """The status of a healthy 1 kHz link at t (s): a sample a tick, 1 s old."""
    k = round(t * 1000)
    base = dict(t=t, ticks=k, packets=k, delivered=k, age_s=1.0, session=S1, seq=k,
                newest_age_s=1.0, offset=0.0)
    return Status(**{**base, **kw})


def events(lines):
    return [ln.text for ln in lines if ln.kind == "event"]


def test_a_healthy_link_reads_up_with_its_rates_offset_and_misses():
    c = Console(dt=1e-3, max_age_s=2.2)
    c.feed(0.0, up(0.0, delivered=0, packets=0, age_s=None))
    for k in range(1, 12):  # the first sample's event at 0.1 s brings a status line
        lines = c.feed(k * 0.1, up(k * 0.1, misses=3))
    text = c.status_text(c.last)
    assert text == ("local t=1.1s  link up, age 1000 ms  1000 pkt/s  loss 0.0%  "
                    "offset 0 (shared clock)  misses 3 (0.27%)")
    assert lines == [Line("status", text)]  # a plain line a second


def test_loss_is_the_share_of_sequence_numbers_that_never_came():
    c = Console(dt=1e-3, period=2)  # channel.rate: a sample every other tick
    c.feed(0.0, up(0.0, seq=0, delivered=0, packets=0))
    c.feed(1.0, up(1.0, seq=1000, delivered=400, packets=400))  # 500 sent, 400 came
    pps, loss = c.rates()
    assert pps == pytest.approx(400) and loss == pytest.approx(0.2)
    assert "400 pkt/s  loss 20.0%" in c.status_text(c.last)


def test_link_down_and_back_are_announced_once_each_with_how_long():
    c = Console(dt=1e-3, max_age_s=2.2)
    c.feed(0.0, up(0.0))
    c.feed(0.1, up(0.1))
    down = c.feed(0.2, up(0.2, down=True, link_downs=1, age_s=None, newest_age_s=2.25))
    assert events(down) == ["local t=0.2s  LINK DOWN: the newest sample is 2.25 s old "
                            "(local.max_age 2.2 s); the observers run on their models"]
    assert down[-1].kind == "status" and "LINK DOWN, newest 2.25 s old" in down[-1].text
    assert events(c.feed(0.3, up(0.3, down=True, link_downs=1, age_s=None))) == []
    back = c.feed(1.7, up(1.7, link_downs=1))
    assert events(back) == ["local t=1.7s  link up again after 1.50 s"]
    # down and up again between two reads: the counter says so
    assert events(c.feed(1.8, up(1.8, link_downs=3))) == [
        "local t=1.8s  link went down and came back 2 times since t=1.7s"]


def test_a_restarted_remote_is_announced_by_its_session_or_its_sequence():
    c = Console(dt=1e-3)
    c.feed(0.0, up(5.0, seq=5000))
    assert events(c.feed(0.1, up(5.1, session=S2, seq=3))) == [
        "local t=5.1s  remote restarted: session 1234abcd -> 0badf00d, sequence from 3"]
    assert events(c.feed(0.2, up(5.2, session=S2, seq=100))) == []
    assert events(c.feed(0.3, up(5.3, session=S2, seq=2))) == [
        "local t=5.3s  remote restarted: its sequence went back from 100 to 2"]


def test_samples_from_the_future_and_offset_jumps_are_announced():
    c = Console(dt=1e-3)
    c.feed(0.0, up(0.05))
    fut = c.feed(0.1, up(0.1, future=100, newest_age_s=-5.0, age_s=0.0))
    assert events(fut) == ["local t=0.1s  CLOCK LOOKS WRONG: samples stamped 5.000 s in the "
                           "future (100 ticks so far); on two hosts use --clock sync"]
    assert events(c.feed(0.2, up(0.2, future=200, newest_age_s=-5.0))) == []  # once
    assert "link up, age 1000 ms (stamped 5.000 s ahead)" in c.status_text(c.last)
    late = Console(dt=1e-3)  # a late tick caught up on a 0-delay link: a tick "ahead"
    late.feed(0.0, up(0.05))
    assert events(late.feed(0.1, up(0.1, future=3, newest_age_s=-0.002))) == []
    assert events(c.feed(0.3, up(0.3, future=200))) == [
        "local t=0.3s  clock: no sample from the future since the last report"]
    s = Console(dt=1e-3, clock="sync")
    s.feed(0.0, up(0.0, offset=None, delivered=0))
    assert "offset not known yet" in s.status_text(s.last)
    assert events(s.feed(0.1, up(0.1, offset=5.000012))) == [
        "local t=0.1s  first sample received, 1000 ms old",
        "local t=0.1s  clock offset found: +5.000012 s"]
    assert events(s.feed(0.2, up(0.2, offset=5.0005))) == []  # a refinement, not a jump
    assert events(s.feed(0.3, up(0.3, offset=5.0205))) == [
        "local t=0.3s  CLOCK OFFSET JUMPED by +20.0 ms to +5.020500 s"]
    assert "offset +5.020500 s" in s.status_text(s.last)


def test_status_lines_come_five_a_second_on_a_terminal_one_a_second_otherwise():
    counts = {}
    for tty in (True, False):
        c = Console(dt=1e-3, tty=tty)
        counts[tty] = sum(ln.kind == "status" for k in range(31)
                          for ln in c.feed(k * 0.1, up(k * 0.1)))
    assert 15 <= counts[True] <= 16 and counts[False] == 4  # 3 s: 0, 1, 2, 3
    assert PLAIN_EVERY_S == 1.0


def test_poll_reads_the_status_only_every_tenth_of_a_second_of_its_clock():
    now, made, out = [0.0], [], []
    c = Console(dt=1e-3, now=lambda: now[0], emit=out.extend)
    for k in range(1000):  # 1 s of 1 kHz ticks
        now[0] = k * 1e-3
        c.poll(lambda: made.append(1) or up(now[0] + 1.0))
    assert len(made) == 10
    assert [ln.kind for ln in out] == ["event", "status"]  # the first sample, a status


def test_a_terminal_gets_the_line_in_place_a_pipe_plain_lines():
    tty, plain = io.StringIO(), io.StringIO()
    for stream, is_tty in ((tty, True), (plain, False)):
        p = Printer(stream, tty=is_tty, background=False)
        p([Line("status", "s1")])
        p([Line("status", "s2")])
        p([Line("event", "link down"), Line("status", "s3")])
        p([Line("event", "link up")])  # alone: the status line is drawn again below it
        p.close()
    assert tty.getvalue() == ("\rs1\x1b[K\rs2\x1b[K\rlink down\x1b[K\r\n\rs3\x1b[K"
                              "\rlink up\x1b[K\r\ns3\r\n")
    assert plain.getvalue() == "s1\ns2\nlink down\ns3\nlink up\n"
    assert Printer(io.StringIO(), background=False).tty is False  # StringIO is no terminal


def test_a_blocked_stream_never_blocks_the_node():
    class Stuck(io.StringIO):
        gate = threading.Event()

        def write(self, s):
            self.gate.wait(30)
            return super().write(s)

    s = Stuck()
    p = Printer(s, tty=False)
    t0 = time.perf_counter()
    for k in range(500):
        p([Line("status", f"s{k}")])
    assert time.perf_counter() - t0 < 2.0
    assert p.dropped > 400
    Stuck.gate.set()
    p.close()
    assert s.getvalue().startswith("s0\ns1\n")


def _args(**kw):
    base = dict(quiet=False, console_fd=None, control=False, clock="shared", lockstep=False)
    return argparse.Namespace(**{**base, **kw})


def test_quiet_means_no_console_and_control_without_a_fd_too():
    from telerecon.cli import _parser
    from telerecon.live import _console

    cfg = load_scenario("ideal", {}).config
    assert _console(_args(quiet=True), cfg) is None
    assert _console(_args(control=True), cfg) is None  # live --quiet: no fd handed over
    c = _console(_args(), cfg)  # telerecon local: stderr (here pytest's capture)
    assert c is not None and c.max_age_s > cfg.channel.delay and c.clock == "shared"
    c.emit.close()
    for cmd in (["local", "ideal", "--listen", "127.0.0.1:1", "--peer", "127.0.0.1:2"],
                ["live", "ideal"]):
        assert _parser().parse_args([*cmd, "--quiet"]).quiet
        assert not _parser().parse_args(cmd).quiet
    lock = for_local(cfg, "shared", io.StringIO(), lockstep=True)
    assert lock.clock == "lockstep" and lock.max_age_s >= cfg.channel.delay
    lock.emit.close()


def test_a_local_node_feeds_its_console_what_arrives():
    """A real LocalNode on a bound socket: datagrams fed by hand, ticks by hand, the
    console's clock by hand: first sample, a restart, samples from the future."""
    from telerecon.local.node import LocalNode

    cfg = load_scenario("ideal", {"channel.delay": 0.1, "local.methods": ["hold"]}).config
    now, out = [0.0], []
    console = Console(cfg.sim.dt, max_age_s=0.2, now=lambda: now[0], emit=out.extend)
    node = LocalNode(cfg, ("127.0.0.1", 0), ("127.0.0.1", 9), console=console)
    node.epoch = node.online.epoch = 0.0
    dt, z, q0 = cfg.sim.dt, np.zeros(2), np.asarray(cfg.sim.q0, float)
    try:
        for i in range(600):
            now[0] = i * 0.01  # the console's clock: 10 ms a tick, a read every 10 ticks
            session, k = (S1, i - 100) if i < 300 else (S2, i - 300)
            ahead = 5.0 if i >= 450 else 0.0  # a remote clock 5 s ahead, unsynchronised
            if k >= 0:
                node._feed(wire.state(session, k, 0.0, (i - 100) * dt + ahead, 0.0, 0.0, -1,
                                      q0, z, z, z), i * dt)
            node._estimate(i, np.array([i * dt]))
    finally:
        node.sock.close()
    ev = [ln.text for ln in out if ln.kind == "event"]
    assert ev[0].startswith("local t=0.1s  first sample received, 100 ms old"), ev
    assert any("remote restarted: session 1234abcd -> 0badf00d" in e for e in ev), ev
    assert any("CLOCK LOOKS WRONG: samples stamped" in e and "in the future" in e
               for e in ev), ev
    last = console.last
    assert last.session == S2 and last.future > 0 and last.ticks == node.ticks.ticks
