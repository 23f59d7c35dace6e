"""Live mode: ``telerecon remote``, ``local``, ``link`` as processes, and ``live`` wiring them.

``telerecon live SCENARIO`` starts the three on loopback (free ports), lets
them run ``sim.T`` seconds of wall-clock time (or, ``--lockstep``, as fast as
the relay clocks them), tears them down on exit, on error and on Ctrl-C, and
scores the run: the local side's estimates against the remote's true
trajectory, aligned on their time stamps after the run (the local process
never reads the truth), with the same :class:`~telerecon.metrics.MethodScore`
as ``telerecon run``.

Start-up handshake (``--control``, used by ``live``): a process prints
``READY`` on stdout once it is built and bound, waits for a line ``GO
<epoch>`` on stdin (the shared clock's time of tick 0) and, when it ends,
prints its statistics as one JSON line.  Without ``--control`` a process
starts at once (tick 0 = now) and prints its statistics with ``--json``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from telerecon.channel import realtime as rt
from telerecon.config import Config, ConfigError, Scenario

#: how long ``live`` waits for its three processes to be built (a cold numba cache compiles)
READY_TIMEOUT_S = 180.0
#: what ``live`` waits beyond sim.T for the remote and the local side to finish
FINISH_MARGIN_S = 30.0
#: the wall-clock time between GO and tick 0, for the GO lines to reach every process
GO_LEAD_S = 0.3
HOST = "127.0.0.1"


# ---------------------------------------------------------------------- one process


class _Stop:
    """SIGINT/SIGTERM set a flag the loops check every tick: they end cleanly."""

    def __init__(self) -> None:
        self.got: list[int] = []
        self.old = {}

    def __enter__(self) -> _Stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.old[sig] = signal.signal(sig, lambda s, f: self.got.append(s))
        return self

    def __exit__(self, *exc) -> None:
        for sig, h in self.old.items():
            signal.signal(sig, h)

    def __call__(self) -> bool:
        return bool(self.got)


def _prctl():
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        return ctypes.CDLL(None, use_errno=True).prctl  # looked up before any fork
    return None


_PRCTL = _prctl() if sys.platform.startswith("linux") else None
_PARENT = [0]


def die_with_parent() -> None:  # pragma: no cover - runs in the forked child
    """In the child before exec: SIGTERM when ``live`` dies, even by SIGKILL."""
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if os.getppid() != _PARENT[0]:  # the parent died before the line above
            os._exit(1)


def _handshake(control: bool, lockstep: bool, fd: int | None = None) -> float | None:
    """With ``--control``: say READY, wait for GO (on stdin, or on ``fd``); return the
    epoch (None: start now)."""
    if not control:
        return None
    print("READY", flush=True)
    line = (os.fdopen(fd).readline() if fd is not None else sys.stdin.readline()).split()
    if len(line) != 2 or line[0] != "GO":
        raise rt.LiveError("--control: expected 'GO <epoch>' on stdin")
    return float(line[1])


def _part_logger(cfg: Config, name: str, save: str | None, connect: str | None,
                 recording_id: str | None, blueprint_too: bool):
    """A Rerun logger of one side's data into the shared recording (or None)."""
    if not (save or connect):
        return None, None
    import rerun as rr

    from telerecon.api import LIVE_INTERVAL_S
    from telerecon.engine import Case
    from telerecon.rrlog import RerunLogger, blueprint, joint_names
    from telerecon.sinks import APP_ID

    case = Case("", {}, cfg)
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or f"{name}-{os.getpid()}")
    bp = blueprint([case], joint_names(cfg)) if blueprint_too else None
    if save:
        rec.save(save, default_blueprint=bp)
    else:
        rec.connect_grpc(connect, default_blueprint=bp)
    return RerunLogger(rec, [case], interval_s=LIVE_INTERVAL_S), rec


def _finish_logger(logger, rec) -> None:
    if logger is not None:
        logger.flush()
        with contextlib.suppress(Exception):
            rec.flush(timeout_sec=10)
        rec.disconnect()


def _steps(cfg: Config, duration: float | None) -> int:
    T = cfg.sim.T if duration is None else duration
    return max(1, round(T / cfg.sim.dt))


def _emit(stats: dict, args) -> None:
    if getattr(args, "control", False) or getattr(args, "json", False):
        print(json.dumps(stats), flush=True)


def _run_node(args, cfg: Config, name: str, build, data_file: str | None,
              on_close=lambda: None) -> int:
    """Build a side's node (``build(logger)``), warm it up, wait for GO, run it, and
    report: the one life of ``telerecon remote`` and ``telerecon local``."""
    logger, rec = _part_logger(cfg, name, args.save, args.connect, args.recording_id,
                               not args.control)
    node = None
    try:
        node = build(logger)
        node.warm_up()
        # before the handler: a signal while waiting for GO ends the process at once
        node.epoch = _handshake(args.control, args.lockstep, getattr(args, "control_fd", None))
        with _Stop() as stop:
            node.run(_steps(cfg, args.duration), stop)
        if data_file:
            node.write_meta(data_file + ".json")
        stats = node.stats()
    finally:
        on_close()
        if node is not None:
            node.close()
        _finish_logger(logger, rec)
    _emit(stats, args)
    return 0


def cmd_remote(args, sc: Scenario) -> int:
    from telerecon.remote.live import RemoteNode

    cfg = sc.config
    listen = rt.parse_address(args.listen, "--listen")
    peer = rt.parse_address(args.peer, "--peer")
    return _run_node(args, cfg, "remote", lambda logger: RemoteNode(
        cfg, listen, peer, lockstep=args.lockstep, truth=args.truth,
        clock_offset=args.clock_offset, logger=logger, cmd_log=args.cmd_log), args.truth)


def cmd_local(args, sc: Scenario) -> int:
    from telerecon.local.node import LocalNode

    cfg = sc.config
    listen = rt.parse_address(args.listen, "--listen")
    peer = rt.parse_address(args.peer, "--peer")
    operator = None
    if args.operator == "keyboard":
        from telerecon.local.operator import KeyboardOperator

        try:
            operator = KeyboardOperator(len(cfg.sim.q0))
        except ValueError as e:
            raise ConfigError(str(e)) from None
        print(operator.help_text(), file=sys.stderr, flush=True)
    sync = None
    if args.clock == "sync":
        from telerecon.channel.clocksync import ClockSync

        sync = ClockSync()
    return _run_node(args, cfg, "local", lambda logger: LocalNode(
        cfg, listen, peer, lockstep=args.lockstep, estimates=args.estimates, operator=operator,
        clock_sync=sync, logger=logger, rx_log=args.rx_log), args.estimates,
        on_close=operator.close if operator is not None else lambda: None)


def cmd_link(args, sc: Scenario) -> int:
    from telerecon.channel.relay import Relay

    cfg = sc.config

    def pair(text: str, flag: str):
        a, sep, b = text.partition(",") if "," in text else _split_pair(text, flag)
        return rt.parse_address(a, flag), rt.parse_address(b, flag)

    relay = Relay(cfg, pair(args.up, "--up"), pair(args.down, "--down"),
                  lockstep=args.lockstep, packet_log=args.packet_log,
                  rt_priority=args.rt_priority)
    try:
        _handshake(args.control, args.lockstep)
        with _Stop() as stop:
            relay.run(stop, _steps(cfg, args.duration) if args.lockstep or args.duration
                      else None)
        stats = relay.stats()
    finally:
        relay.close()
    if not args.control and not args.json:
        print(json.dumps(stats), file=sys.stderr)
    _emit(stats, args)
    return 0


def _split_pair(text: str, flag: str) -> tuple[str, str, str]:
    """``LISTEN:TARGET`` as host:port:host:port (the issue's spelling) or ``A,B``."""
    parts = text.split(":")
    if len(parts) != 4:
        raise rt.LiveError(f"{flag} wants LISTEN,TARGET as HOST:PORT,HOST:PORT, got {text!r}")
    return f"{parts[0]}:{parts[1]}", ":", f"{parts[2]}:{parts[3]}"


# ---------------------------------------------------------------------- live: all three


class _Child:
    """One of the three processes.  ``terminal``: it keeps this terminal as its stdin
    and stderr (the keyboard operator), and takes GO on a pipe of its own instead."""

    def __init__(self, name: str, argv: list[str], terminal: bool = False) -> None:
        self.name = name
        _PARENT[0] = os.getpid()
        self.ctl = None
        if terminal:
            r, w = os.pipe()
            try:
                self.proc = subprocess.Popen(
                    [*argv, "--control-fd", str(r)], stdin=None, stdout=subprocess.PIPE,
                    stderr=None, text=True, preexec_fn=die_with_parent,
                    start_new_session=True, pass_fds=(r,))
            finally:
                os.close(r)
            self.ctl = os.fdopen(w, "w")
        else:
            self.proc = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, preexec_fn=die_with_parent, start_new_session=True)
        self.stats: dict | None = None

    def ready(self, deadline: float) -> None:
        line = _readline(self.proc, deadline)
        if line.strip() != "READY":
            raise rt.LiveError(f"the {self.name} process did not start: {self.error(line)}")

    def go(self, epoch: float) -> None:
        f = self.ctl or self.proc.stdin
        f.write(f"GO {epoch!r}\n")
        f.flush()

    def error(self, line: str = "") -> str:
        with contextlib.suppress(Exception):
            self.proc.wait(2)
        err = (self.proc.stderr.read() if self.proc.stderr is not None
               and self.proc.poll() is not None else "") or line
        lines = [x for x in err.strip().splitlines() if x.strip()]
        return lines[-1][-300:] if lines else f"exit status {self.proc.poll()}"

    def finish(self, timeout: float) -> dict:
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise rt.LiveError(f"the {self.name} process did not finish in time") from None
        if self.proc.returncode != 0:
            lines = [x for x in (err or "").strip().splitlines() if x.strip()]
            raise rt.LiveError(f"the {self.name} process failed: "
                               f"{lines[-1][-300:] if lines else self.proc.returncode}")
        lines = [x for x in out.strip().splitlines() if x.startswith("{")]
        if not lines:
            raise rt.LiveError(f"the {self.name} process printed no statistics")
        self.stats = json.loads(lines[-1])
        return self.stats

    def terminate(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


def _readline(proc: subprocess.Popen, deadline: float) -> str:
    import select

    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return proc.stdout.readline()
        r, _, _ = select.select([proc.stdout], [], [], 0.1)
        if r:
            return proc.stdout.readline()
    raise rt.LiveError("a live process did not get ready in time")


def go_lead(cfg: Config, clock: str) -> float:
    """The wall-clock time from GO to tick 0 (s).

    With ``--clock sync`` the local side's first command (sent at GO) has to
    reach the remote before tick 0, so that the first state packets carry its
    echo and the first samples can be aged (the forward link's largest delay
    plus a margin).
    """
    if clock != "sync":
        return GO_LEAD_S
    f = cfg.channel.forward
    return GO_LEAD_S + f.delay + abs(f.delay_amplitude) + 5 * f.jitter + 0.2


def _sets(overrides: list[str]) -> list[str]:
    out = []
    for s in overrides:
        out += ["--set", s]
    return out


def run_live(sc_source: str, overrides: list[str], sc: Scenario, *, lockstep: bool = False,
             save: str | None = None, connect: str | None = None, recording_id: str | None =
             None, clock_offset: float = 0.0, clock: str = "shared",
             keep_dir: str | None = None, stop=lambda: False,
             operator: str | None = None, rt_priority: int | None = None) -> dict[str, Any]:
    """Run the three processes, score the run; return the ``--json`` object."""
    cfg = sc.config
    base = [sys.executable, "-m", "telerecon"]
    tmp = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix="telerecon-live-"))
    tmp.mkdir(parents=True, exist_ok=True)
    up_l, down_l, remote_l, local_l = rt.free_udp_ports(HOST, 4)
    addr = f"{HOST}:{{}}".format
    rid = recording_id
    children: list[_Child] = []
    t_start = time.perf_counter()
    done = False
    try:
        def viewer(name):
            if save:
                return ["--save", str(tmp / f"{name}.rrd"), "--recording-id", rid]
            if connect:
                return ["--connect", connect, "--recording-id", rid]
            return []

        sets = _sets(overrides)
        lk = ["--lockstep"] if lockstep else []
        link = _Child("link", [*base, "link", sc_source, *sets, "--up",
                               f"{addr(up_l)},{addr(remote_l)}", "--down",
                               f"{addr(down_l)},{addr(local_l)}", "--control", *lk,
                               "--packet-log", str(tmp / "relay"),
                               *([] if rt_priority is None else ["--rt-priority",
                                                                 str(rt_priority)])])
        children.append(link)
        remote = _Child("remote", [*base, "remote", sc_source, *sets, "--listen",
                                   addr(remote_l), "--peer", addr(down_l), "--control", *lk,
                                   "--truth", str(tmp / "truth.f64"), "--cmd-log",
                                   str(tmp / "commands.f64"), "--clock-offset",
                                   repr(clock_offset), *viewer("remote")])
        children.append(remote)
        local = _Child("local", [*base, "local", sc_source, *sets, "--listen", addr(local_l),
                                 "--peer", addr(up_l), "--control", *lk, "--estimates",
                                 str(tmp / "estimates.f64"), "--rx-log",
                                 str(tmp / "states.f64"), "--clock", clock, *viewer("local"),
                                 *(["--operator", operator] if operator else [])],
                       terminal=operator is not None)
        children.append(local)
        deadline = time.monotonic() + READY_TIMEOUT_S
        for c in children:
            c.ready(deadline)
            if stop():
                raise KeyboardInterrupt
        epoch = rt.clock() + go_lead(cfg, clock)
        for c in children:
            c.go(epoch)
        wall = 0.0 if lockstep else cfg.sim.T
        remote_stats = remote.finish(wall + FINISH_MARGIN_S + (600 if lockstep else 0))
        local_stats = local.finish(FINISH_MARGIN_S)
        if not lockstep:
            time.sleep(0.05)
            link.terminate()
        link_stats = link.finish(FINISH_MARGIN_S)
        elapsed = time.perf_counter() - t_start
        out = score_live(cfg, tmp, remote_stats, local_stats, link_stats, lockstep)
        out["elapsed_s"] = round(elapsed, 3)
        if save:
            out["_parts"] = [str(tmp / "remote.rrd"), str(tmp / "local.rrd")]
        out["_dir"] = str(tmp)
        done = True
        return out
    finally:
        for c in children:
            c.terminate()
        for c in children:
            try:
                c.proc.wait(5)
            except subprocess.TimeoutExpired:
                c.kill()
            for f in (c.proc.stdin, c.proc.stdout, c.proc.stderr, c.ctl):
                with contextlib.suppress(Exception):
                    f.close()
        if not done and not keep_dir:  # Ctrl-C or an error: no trajectories left in /tmp
            shutil.rmtree(tmp, ignore_errors=True)


def cleanup(out: dict) -> None:
    d = out.get("_dir")
    if d:
        shutil.rmtree(d, ignore_errors=True)


# ---------------------------------------------------------------------- scoring


def _meta(path: Path) -> dict:
    with open(str(path) + ".json") as f:
        return json.load(f)


def aligned(cfg: Config, tmp: Path, chunk: int | None = None):
    """(truth rows, estimate rows) on common ticks, matched by time stamp, a chunk of
    estimates at a time (memory bounded by ``chunk``, whatever the run's length).

    Yields (truth, estimates) pairs; the files are memory-mapped.
    """
    from telerecon.engine import STREAM_CHUNK
    from telerecon.local.node import estimate_width
    from telerecon.remote.live import truth_width

    chunk = chunk or STREAM_CHUNK
    n = len(cfg.sim.q0)
    mt, me = _meta(tmp / "truth.f64"), _meta(tmp / "estimates.f64")
    truth = rt.read_rows(str(tmp / "truth.f64"), truth_width(n))
    est = rt.read_rows(str(tmp / "estimates.f64"), estimate_width(n, me["methods"]))
    if not len(truth):
        return
    dt = cfg.sim.dt
    # the truth's tick for each estimate: the same instant on the shared clock (the
    # remote's stamps are on its clock: its offset, known here, takes them back)
    k0, k1 = int(truth[0, 0]), int(truth[-1, 0])
    t_true0 = truth[0, 1] - mt.get("offset", 0.0)
    for lo in range(0, len(est), chunk):
        e = np.asarray(est[lo:lo + chunk])
        k = np.rint((e[:, 1] - t_true0) / dt).astype(np.int64) + k0
        ok = (k >= k0) & (k <= k1)
        if ok.any():
            yield np.asarray(truth[k[ok] - k0]), e[ok]


def estimate_methods(tmp: Path) -> list[str]:
    return _meta(tmp / "estimates.f64")["methods"]


def score_live(cfg: Config, tmp: Path, remote_stats: dict, local_stats: dict,
               link_stats: dict, lockstep: bool) -> dict[str, Any]:
    from telerecon.metrics import MethodScore, SMDOScore

    n = len(cfg.sim.q0)
    methods = estimate_methods(tmp)
    dt, d = cfg.sim.dt, cfg.channel.delay
    scores = {m: MethodScore(dt, d, cfg.metrics.diverge_threshold) for m in methods}
    smdo = SMDOScore(n, dt, d)
    cols = _truth_cols(n)
    ticks = 0
    for tr, est in aligned(cfg, tmp):
        t = tr[:, 0] * dt  # the sim time of each tick, as run's t = i dt
        q, qd = np.ascontiguousarray(tr[:, cols["q"]]), np.ascontiguousarray(tr[:, cols["qd"]])
        for j, m in enumerate(methods):
            b = 4 + n + 2 * n * j
            scores[m].add(t, q, qd, np.ascontiguousarray(est[:, b:b + n]),
                          np.ascontiguousarray(est[:, b + n:b + 2 * n]))
        smdo.add(t, np.ascontiguousarray(tr[:, cols["tau"]]),
                 np.ascontiguousarray(tr[:, cols["tau_hat"]]))
        ticks += len(tr)
    metrics: dict[str, Any] = {m: s.result() for m, s in scores.items()}
    metrics["smdo"] = smdo.result()
    down = link_stats["down"]
    rx = local_stats["receive"]
    metrics["link"] = {"sent": down["sent"], "delivered": rx["delivered"], "lost": down["lost"],
                       "in_flight": down["sent"] - rx["delivered"] - down["lost"],
                       "duplicated": down["duplicated"], "reordered": rx["reordered"],
                       "max_age_s": rx["max_age_s"]}
    metrics["realtime"] = realtime_metrics(tmp, remote_stats, local_stats, link_stats,
                                           lockstep)
    metrics["realtime"]["aligned_ticks"] = ticks
    return {"scenario": None, "metrics": metrics}


def _truth_cols(n: int) -> dict[str, slice]:
    return {"q": slice(2, 2 + n), "qd": slice(2 + n, 2 + 2 * n),
            "tau": slice(2 + 2 * n, 2 + 3 * n), "tau_hat": slice(2 + 3 * n, 2 + 4 * n)}


#: the transport join looks at no more packets than this
EXCESS_SAMPLE = 1_000_000


def _excess(relay_log: Path, rx_log: Path) -> dict[str, float | None]:
    """What the sockets and the relay added beyond the emulated delay (ms), per packet.

    The relay logs (seq, t_send, emulated delay, t_out) of each copy it
    forwards; the receiver (seq, t_send, t_rx), t_rx the kernel's arrival
    stamp.  A packet's send time is its own (the sender's clock read as it
    sent), so it is the key: excess = t_rx - t_send - delay.  Packets the
    relay forwarded twice (duplicates) are left out: which copy came is not known.
    """
    none = {"p50_ms": None, "p99_ms": None}
    if not (relay_log.exists() and rx_log.exists()):
        return none
    r = rt.read_rows(str(relay_log), 4)
    x = rt.read_rows(str(rx_log), 3)
    if not len(r) or not len(x):
        return none
    # a long run is judged on every k-th sequence number (at most ~1e6 packets): memory
    # stays bounded, and the quantiles of a million packets are the run's to 0.1 %
    stride = -(-len(x) // EXCESS_SAMPLE)
    if stride > 1:
        def every(a):
            return np.concatenate([c[c[:, 0] % stride == 0]
                                   for c in (np.asarray(a[i:i + EXCESS_SAMPLE])
                                             for i in range(0, len(a), EXCESS_SAMPLE))])
        r, x = every(r), every(x)
    keys, counts = np.unique(r[:, 1], return_counts=True)
    once = r[np.isin(r[:, 1], keys[counts == 1])]
    once = once[np.argsort(once[:, 1])]
    pos = np.clip(np.searchsorted(once[:, 1], x[:, 1]), 0, len(once) - 1)
    hit = once[pos, 1] == x[:, 1]
    ex = x[hit, 2] - x[hit, 1] - once[pos[hit], 2]
    if not len(ex):
        return none
    return {"p50_ms": round(float(np.quantile(ex, 0.5)) * 1e3, 3),
            "p99_ms": round(float(np.quantile(ex, 0.99)) * 1e3, 3),
            "max_ms": round(float(ex.max()) * 1e3, 3), "packets": int(len(ex))}


def realtime_metrics(tmp: Path, remote: dict, local: dict, link: dict, lockstep: bool) -> dict:
    def proc(s: dict) -> dict:
        return {k: s.get(k) for k in ("ticks", "deadline_misses", "lateness_p50_ms",
                                      "lateness_p99_ms", "lateness_max_ms", "cpu_fraction",
                                      "malformed_dropped")}

    out = {"mode": "lockstep" if lockstep else "realtime", "remote": proc(remote),
           "local": {**proc(local), **{k: local[k] for k in ("clock", "operator")
                                        if k in local}},
           "link": {"rt_priority": link.get("rt_priority"),
                    "cpu_fraction": link.get("cpu_fraction"),
                    "malformed_dropped": link["up"]["malformed_dropped"]
                    + link["down"]["malformed_dropped"],
                    "release_late_p50_ms": link["down"]["release_late_p50_ms"],
                    "release_late_p99_ms": link["down"]["release_late_p99_ms"]}}
    if local.get("clock") is not None:  # --clock sync: the offset the local side estimated
        out["local"]["clock"] = local["clock"]
    if not lockstep:
        out["transport_added_down"] = _excess(tmp / "relay.down", tmp / "states.f64")
        out["transport_added_up"] = _excess(tmp / "relay.up", tmp / "commands.f64")
    for side in ("remote", "local"):
        s = out[side]
        s["deadline_miss_fraction"] = (round(s["deadline_misses"] / s["ticks"], 6)
                                       if s.get("ticks") else None)
    return out



# ---------------------------------------------------------------------- the recording


def log_errors(out: dict, sc: Scenario, *, save: str | None, sink, recording_id: str) -> None:
    """Add eps1, eps2 (aligned after the run) to the shared recording; with ``save``,
    merge the three parts into one ``.rrd``."""
    import rerun as rr

    from telerecon.engine import Case
    from telerecon.files import AtomicFile
    from telerecon.rrlog import RerunLogger, blueprint, joint_names
    from telerecon.sinks import APP_ID, _make_parents, _remove_dirs, rerun_binary

    cfg = sc.config
    tmp = Path(out["_dir"])
    n = len(cfg.sim.q0)
    methods = estimate_methods(tmp)
    case = Case("", {}, cfg)
    if save:
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        rec.save(str(tmp / "errors.rrd"),
                 default_blueprint=blueprint([case], joint_names(cfg)))
    else:
        rec = sink.rec
    logger = RerunLogger(rec, [case])
    cols = _truth_cols(n)
    for truth, est in aligned(cfg, tmp):
        t = truth[:, 0] * cfg.sim.dt
        x1 = {m: est[:, 4 + n + 2 * n * j: 4 + 2 * n + 2 * n * j] for j, m in enumerate(methods)}
        x2 = {m: est[:, 4 + 2 * n + 2 * n * j: 4 + 3 * n + 2 * n * j]
              for j, m in enumerate(methods)}
        logger.on_errors(int(truth[0, 0]), t, truth[:, cols["q"]], truth[:, cols["qd"]], x1, x2)
    if not save:
        return
    rec.disconnect()
    target = AtomicFile(Path(save))
    # as `run --save` does: missing folders are made (recordings/ too), and removed again
    # if the merge fails
    made = _make_parents(target.path, save)
    parts = [str(tmp / "errors.rrd"), *out["_parts"]]
    r = subprocess.run([rerun_binary(), "rrd", "merge", *parts, "-o", str(target.tmp)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        target.abort()
        _remove_dirs(made)
        lines = (r.stderr or r.stdout).strip().splitlines()
        raise ConfigError(f"--save: merging the recording failed ({lines[-1] if lines else ''})")
    target.commit()
