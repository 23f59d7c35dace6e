"""Lockstep: the three live nodes over real loopback sockets, clocked by the relay,
give ``telerecon run``'s numbers bit for bit; and a live run's one recording.

The nodes run as threads of the test's process (conftest's ``lockstep_in_threads``:
the objects the three processes build, on the same sockets and files), lockstep
waiting on no clock; one run goes through the three processes themselves
(:func:`test_a_live_run_saves_one_recording_with_both_sides`, which also checks
its numbers against ``run``)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import lockstep_in_threads, run_cli

from telerecon import rrread

pytestmark = pytest.mark.slow

TELERECON = [sys.executable, "-m", "telerecon"]

ALL = '["proposed","no_torque","hgp","cascade","twin","hold","extrapolate","extrapolate2"]'
CONSTANT = ["--set", "sim.T=2.5", "--set", "channel.delay=0.5", "--set", "sim.gravity=0",
            "--set", f"local.methods={ALL}"]
LOSSY = ["--set", "sim.T=3", "--set", "channel.delay=0.4", "--set", "channel.jitter=0.03",
         "--set", "channel.loss=0.2", "--set", "channel.loss_burst=3",
         "--set", "channel.duplicate=0.1", "--set", "channel.delay_amplitude=0.1",
         "--set", "channel.delay_frequency=1", "--set", "channel.forward.jitter=0.01",
         "--set", "channel.forward.loss=0.1", "--set", "channel.rate=500",
         "--set", 'local.methods=["proposed","hgp","twin","extrapolate2"]']
FIFO = ["--set", "sim.T=2", "--set", "channel.delay=0.3", "--set", "channel.jitter=0.05",
        "--set", "channel.reorder=false", "--set", "disturbance.amplitude=0.5",
        "--set", 'local.methods=["proposed","twin","hold"]']

#: commands late on a constant forward delay that is not a whole number of ticks: the
#: remote holds each command from its arrival, in run (LaggedReference) as live
FORWARD = ["--set", "sim.T=2", "--set", "channel.delay=0.3",
           "--set", "channel.forward.delay=0.2005", "--set", "local.cascade_input=predicted",
           "--set", 'local.methods=["proposed","twin","cascade","hold"]']

#: a 17-bit encoder, noise, and velocities through a low-pass of the angle's differences:
#: the PD law, the SMDO and the link use the measurement, live as in run
SENSOR = ["--set", "sim.T=2", "--set", "channel.delay=0.3", "--set", "sensor.resolution=4.79e-5",
          "--set", "sensor.velocity=filtered", "--set", "sensor.q_noise=1e-4",
          "--set", "sensor.qd_noise=1e-3", "--set", "channel.rate=500",
          "--set", 'local.methods=["proposed","twin","hold","extrapolate"]']


def _json(args: list[str], timeout: float = 240) -> dict:
    r = subprocess.run([*TELERECON, *args, "--json"], capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _run_json(args: list[str]) -> dict:
    """``telerecon run ARGS --json`` in this process (the live side is the processes)."""
    r = run_cli("run", *args, "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _assert_logged_params_are_the_batchs(source: str, sets: list[str], rrd) -> None:
    """The adaptive parameters a live local side logged to ``rrd`` are those of the batch
    run of ``source`` with ``sets`` (``--set k=v`` pairs), sample for sample, and the
    identification moved them."""
    import telerecon as tr
    from telerecon.local.adaptive import PARAMETER_NAMES
    from telerecon.rrlog import param_parts

    over = {a.split("=", 1)[0]: json.loads(a.split("=", 1)[1]) for a in sets[1::2]}
    res = tr.run(source, over)[0]
    p = res.local.params["adaptive"][:: res.config.log.every]
    assert np.any(p[-1] != p[0])  # it identified
    series = rrread.read_all_scalars(rrd)
    for k, part in enumerate(param_parts(PARAMETER_NAMES)):
        t, v = series[f"/params/adaptive/{part}"]
        assert len(t) == len(p)
        np.testing.assert_array_equal(v[:, 0], p[:, k])


@pytest.mark.parametrize("sets", [CONSTANT, LOSSY, FIFO, FORWARD, SENSOR],
                         ids=["constant", "lossy", "fifo", "forward", "sensor"])
def test_lockstep_equals_run_bit_for_bit(sets, tmp_path):
    live = lockstep_in_threads("ideal", sets, tmp_path)["metrics"]
    run = _run_json(["ideal", *sets, "--headless"])["metrics"]
    # every method, the SMDO and the link: the same JSON numbers, i.e. the same floats
    for key, value in run.items():
        assert live[key] == value, key
    rt = live["realtime"]
    steps = round(float(sets[1].split("=")[1]) / 0.001)
    assert rt["mode"] == "lockstep"
    assert rt["remote"]["ticks"] == rt["local"]["ticks"] == rt["aligned_ticks"] == steps
    if sets is LOSSY:  # the faults did happen, on both links
        assert run["link"]["lost"] > 0 and run["link"]["duplicated"] > 0
        assert run["link"]["sent"] == steps // 2  # channel.rate = 500 at dt = 1 ms


def _garbage(local) -> list[bytes]:
    """Datagrams for the local side before tick 0, each dropped and counted (or, a TICK of
    no step it waits for, dropped): short, a wrong magic, a state with a NaN, a TICK one
    byte long, a TICK of a step far ahead."""
    from telerecon.channel import wire

    n = local.n
    nan = wire.state(1, 5, 0.0, 0.0, 0.0, 0.0, 0, [np.nan] * n, [0.0] * n, [0.0] * n,
                     [0.0] * n)
    tick = wire.tick(1, 10**9, 0.0, 0)
    return [b"x", b"XXXX" + nan[4:], nan, tick + b"\0", tick]


#: arm7_hard's adaptive standing for the twin, on a link that loses and jitters: its own
#: compiled step in the loop (AdaptiveTwin.loop_step), new models and re-anchorings
ARM7 = ["--set", "sim.T=2", "--set", "channel.delay=0.3", "--set", "channel.jitter=0.02",
        "--set", "channel.loss=0.1", "--set", 'local.methods=["twin","adaptive"]']


@pytest.mark.parametrize("name,sets", [("ideal", LOSSY), ("ideal", SENSOR), ("arm7_hard", ARM7)],
                         ids=["lossy", "sensor", "arm7-adaptive"])
def test_the_compiled_lockstep_loop_gives_what_the_python_loop_gives(name, sets, tmp_path,
                                                                     monkeypatch):
    """The local side's lockstep in one compiled loop (local/tickloop.py
    ``Waiter.run_lockstep``) against its Python loop (``LocalNode._run_lockstep``), with
    datagrams to drop before tick 0: the same estimates file byte for byte, the same
    commands (their seq and t_send, as the remote logged them), the same states taken
    (their seq in the receive log, in order), the same statistics but CPU time, the same
    lines on the operator's console."""
    import io
    import socket

    from telerecon.console import for_local
    from telerecon.local.tickloop import Waiter

    got, printed = {}, {}
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(Waiter, "can_lockstep", property(lambda self: False))
        d = tmp_path / ("compiled" if compiled else "python")
        d.mkdir()
        nodes, text = [], io.StringIO()

        def start(remote, local, relay, nodes=nodes, text=text):
            nodes.append(local)
            local.console = for_local(local.cfg, "shared", text, lockstep=True)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for g in _garbage(local):
                    s.sendto(g, local.sock.getsockname())

        out = lockstep_in_threads(name, sets, d, on_start=start)
        local = nodes[0]
        local.console.close()
        printed[compiled] = text.getvalue().splitlines()
        assert (local._lock_waiter is not None) == compiled
        stats = local.stats()
        stats.pop("cpu_fraction", None)
        rx = np.fromfile(d / "states.f64").reshape(-1, 3)[:, 0]  # (the remote's t_send: clock)
        cmd = np.fromfile(d / "commands.f64").reshape(-1, 3)[:, :2]
        for side in ("remote", "local"):
            out["metrics"]["realtime"][side].pop("cpu_fraction")
        got[compiled] = (out, stats, (d / "estimates.f64").read_bytes(), rx, cmd,
                         (d / "truth.f64").read_bytes())
        if compiled:  # the loop stepped all but the ticks that met a datagram to drop
            steps = stats["ticks"]
            assert local._lock_waiter.fast_ticks >= steps - 2
            # (adaptive's: the rest of some ticks Python's, a new model or a re-anchoring)
            assert (local._lock_waiter.adapt_returns > 0) == (name == "arm7_hard")
    (a, sa, ea, ra, ca, ta), (b, sb, eb, rb, cb, tb) = got[True], got[False]
    assert sa == sb and sa["malformed_dropped"] == 4 and sa["commands_sent"] == sa["ticks"]
    assert sa["latency"] == sb["latency"]
    assert ea == eb and ta == tb
    np.testing.assert_array_equal(ra, rb)
    np.testing.assert_array_equal(ca, cb)
    assert np.all(ca[:, 1] == ca[:, 0] * 0.001)  # t_send is t_ref in lockstep
    assert a == b
    # the operator's console: the same lines (its status read at the same ticks)
    assert printed[True] == printed[False] and len(printed[True]) >= 3
    assert any("first sample received" in x for x in printed[True])


@pytest.mark.process
def test_a_live_run_saves_one_recording_with_both_sides(tmp_path):
    """The three processes themselves, in lockstep: ``run``'s numbers bit for bit (as
    :func:`test_lockstep_equals_run_bit_for_bit` checks on the nodes in threads), and
    one recording of both sides; in it, the parameters adaptive identified on the live
    local node (its chunks, concatenated for the logger) are the batch's, bit for bit."""

    out = tmp_path / "live.rrd"
    # (a nominal model 20 % light: adaptive has parameters to identify)
    sets = ["--set", "sim.T=2", "--set", "channel.delay=0.5", "--set", "nominal.mass_scale=0.8",
            "--set", 'local.methods=["proposed","twin","adaptive"]']
    live = _json(["live", "ideal", *sets, "--lockstep", "--save", str(out)])
    run = _run_json(["ideal", *sets, "--headless"])["metrics"]
    for key, value in run.items():
        if key == "adaptive":  # the live run scores no parameters: they are compared below
            value = {k: v for k, v in value.items() if k != "params"}
        assert live["metrics"][key] == value, key
    rt = live["metrics"]["realtime"]
    assert rt["mode"] == "lockstep"
    assert rt["remote"]["ticks"] == rt["local"]["ticks"] == rt["aligned_ticks"] == 2000
    code, line = rrread.verify(out)
    assert code == 0, line
    assert rrread.has_blueprint(out)
    ents = set(rrread.entity_paths(out))
    # the remote's truth, the local's reconstructions, and the errors aligned after the run
    for e in ("remote/q/a", "smdo/tau_hat/a", "channel/q_d/a", "local/proposed/x1/a",
              "local/twin/x2/b", "local/proposed/eps1/a", "world/true", "world/twin"):
        assert "/" + e in ents, e
    # one recording: every part shares its id
    from rerun.chunk import RrdReader

    recs = RrdReader(str(out)).recordings()
    assert len(recs) == 1 and recs[0].recording_id.startswith("ideal-live-"), recs
    # the errors are truth - estimate on the same ticks: at t = 0 both start at q0
    t, e = rrread.read_scalars(out, "local/twin/eps1/a")
    assert len(t) > 100 and np.all(np.isfinite(e))
    assert not list(tmp_path.glob(".*partial*"))
    _assert_logged_params_are_the_batchs("ideal", sets, out)



#: adaptive (and the twin beside it) on a 100 Hz link that reorders, loses and duplicates
ADAPTIVE = ["--set", "sim.T=3", "--set", "channel.delay=0.5", "--set", "channel.rate=100",
            "--set", "channel.jitter=0.05", "--set", "channel.loss=0.1",
            "--set", "channel.duplicate=0.1", "--set", 'local.methods=["adaptive","twin"]']


def test_adaptive_over_a_packet_link_lockstep_equals_run_bit_for_bit(tmp_path):
    """The live local steps its observers a tick at a time: adaptive's regression and its
    re-anchoring give the batch's numbers, and the parameters it logs are the batch's."""

    path = tmp_path / "local.rrd"  # the local node's part of the recording: its params
    live = lockstep_in_threads("hard", ADAPTIVE, tmp_path, save_local=path)["metrics"]
    run = _run_json(["hard", *ADAPTIVE, "--headless"])["metrics"]
    for key, value in run.items():
        if key == "adaptive":  # the live run scores no parameters: they are compared below
            value = {k: v for k, v in value.items() if k != "params"}
        assert live[key] == value, key
    assert run["link"]["reordered"] > 0 and run["link"]["duplicated"] > 0
    assert run["adaptive"]["ise_q"] < run["twin"]["ise_q"]
    _assert_logged_params_are_the_batchs("hard", ADAPTIVE, path)


def test_lockstep_arm7_real_equals_run_bit_for_bit(tmp_path):
    """The real 7-DOF arm beside the vendor's model: 17-bit encoders with filtered
    difference velocities, a 100 Hz lossy reordering link, the adaptive twin."""
    sets = ["--set", "sim.T=2.5", "--set", 'local.methods=["twin","adaptive","hold"]']
    live = lockstep_in_threads("arm7_real", sets, tmp_path)["metrics"]
    run = _run_json(["arm7_real", *sets, "--headless"])["metrics"]
    for key, value in run.items():
        if isinstance(value, dict):  # a live run does not score identified parameters
            value = {k: v for k, v in value.items() if k != "params"}
        assert live[key] == value, key
    assert run["link"]["reordered"] > 0 and run["link"]["lost"] > 0
