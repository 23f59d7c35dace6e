"""The live mode's goals (issue 15), measured, against what this machine allows at all.

    python benchmarks/live.py [--quick] [--out FILE.json]

L1  ``telerecon live ideal`` at 1 kHz with proposed, no_torque, hgp and twin,
    T = 60 s: per process, deadline misses as a fraction of ticks (goal
    <= 0.1 %) and tick lateness p99 (goal <= 1 ms); the transport the
    sockets and the relay add on loopback beyond the emulated delay, p99,
    each way (goal <= 0.5 ms).
L2  the same for ``arm7_hard`` (its methods cut to those four, T = 60 s).
L1f, L2f  the same with ``--rt-priority 10``: the link relays under SCHED_FIFO
    (where this machine permits it).
B2  the transport baseline: a bare sender loop, a bare Python relay and a bare
    receiver loop (kernel arrival stamps), concurrently: what loopback and a
    Python relay add here with nothing emulated; B2f the same with the bare
    relay under SCHED_FIFO; B2h the same with the relay holding each datagram
    0.1 s and releasing it on a timer, as the link releases the delayed states
    (the baseline of the transport down).  Their two loops' deadline misses are
    printed too: what a relay's wake-ups alone cost two tick loops here.
B   the baseline: three bare Python 1 kHz tick loops
    (``telerecon.channel.realtime.Ticker`` with no work, the loop the nodes
    run), concurrently, for the same T. That is what the scheduler of this
    machine allows three processes at all. Ratios are ours / the baseline's.
L3  the ISE of a live run against ``telerecon run`` (g = 0, d = 1 s,
    T = 30 s), per method (goal within 5 %); and ``--lockstep`` against
    ``run``: identical, bit for bit.
L4  issue 28's goals: deadline misses at 1 kHz on ``ideal`` with the four
    methods, headless (L1) and with ``--save`` (what README's live command
    does), <= 1.5 x the bare loops' (B), and headless against three bare loops
    on the short scheduler slice the nodes' tick threads ask for (like for
    like); each process's share of a core there (goal <= 0.10 remote and
    local, <= 0.08 link; from L1); the worst method's live ISE against ``run``
    (L3, goal within 1 %); ``arm7_hard`` at 1 kHz with ``twin`` and
    ``adaptive`` (goal <= 0.2 per process); ``ideal`` at 2 kHz
    (``sim.dt = 0.0005``) against three bare 2 kHz loops (goal: misses <= 2 x
    the bare loops'); ``--lockstep`` on ``ideal`` (its own methods), T = 20 s:
    wall time of the whole command, the median of three runs (goal <= 4 s; all
    three printed, with ``run``'s wall time in the same minute), and each equal
    to ``run`` bit for bit.  Each run a misses goal is judged on is bracketed by
    its bare loops: T / 2 of them just before it and T / 2 just after, their
    ticks pooled loop by loop (this machine's speed moves within a minute,
    either way: the two halves of one run's bare loops differed by 3 to 13 x
    on 21 December).  Both halves are printed.

``--quick`` runs everything with T = 10 s. This is a measurement: it prints
the table and exits 0 whether the goals are met or not. The figures depend
on what else runs on the machine (say so when you quote them). Each progress
line says how much of the CPUs' time the hypervisor took while that stage ran
(steal, from /proc/stat): on a virtual machine the host's load moves the bare
loops' misses and ours from one minute to the next.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

FOUR = 'local.methods=["proposed","no_torque","hgp","twin"]'
METHODS = ("proposed", "no_torque", "hgp", "twin")
GOAL_MISS = 0.001  # fraction of ticks
GOAL_LATE_MS = 1.0
GOAL_TRANSPORT_MS = 0.5
GOAL_ISE = 0.05  # relative
#: how long the held transport baseline's relay keeps each datagram (s): any hold is a
#: timer's wake-up; a short one keeps nearly every datagram inside the run
HOLD_S = 0.1
#: runs of the lockstep command, its goal judged on their median
LOCKSTEP_REPEAT = 3

#: the nodes' tick loop (remote/live.py, local/node.py) with the work taken out; with
#: ports, loop 0 sends a stamped datagram a tick through loop 2 (a bare relay: receive,
#: send on at once) to loop 1, which takes the kernel's arrival stamps as the nodes do:
#: the transport on loopback through a Python relay, with nothing emulated; with a hold
#: (argv[8], s), the relay keeps each datagram that long after its send stamp and releases
#: it on a timer, as the link releases a delayed direction, and the receiver takes the
#: hold off: what loopback and a timer's wake-up add
BARE_LOOP = r"""
import collections, json, select, socket, struct, sys
from telerecon.channel import realtime as rt
dt, T, epoch = float(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
role, ports = (sys.argv[4], [int(x) for x in sys.argv[5:8]]) if len(sys.argv) > 4 else (None, [])
hold = float(sys.argv[8]) if len(sys.argv) > 8 else 0.0
H = "127.0.0.1"
rt.precise_timers()
rt.quiet_gc()
if role == "short":  # a bare loop on the nodes' short scheduler slice
    rt.short_slice()
    role = None
if role == "relay-fifo":
    rt.realtime_priority(10)
    role = "relay"
if role == "relay":
    s = rt.udp_socket(H, ports[2], "relay")
    end = epoch + T + 0.5
    held = collections.deque()  # (due, datagram): one hold for all keeps them in order
    while rt.clock() < end:
        wait = 0.05 if not held else min(0.05, max(0.0, held[0][0] - rt.clock()))
        r, _, _ = select.select([s], [], [], wait)
        for data, _ in rt.drain(s):
            if hold:
                held.append((struct.unpack_from("<d", data)[0] + hold, data))
            else:
                rt.send(s, data, (H, ports[1]))
        now = rt.clock()
        while held and held[0][0] <= now:
            rt.send(s, held.popleft()[1], (H, ports[1]))
    print(json.dumps({"relay": True}))
    sys.exit(0)
sock = rt.udp_socket(H, ports[0] if role == "send" else ports[1], role) if role else None
lat = rt.Histogram()
ticker = rt.Ticker(dt, epoch)
steps, k, inbox = round(T / dt), 0, []
while k < steps:
    late = ticker.wait(k, sock=sock if role == "recv" else None, inbox=inbox)
    if role == "send":
        rt.send(sock, struct.pack("<d", rt.clock()) + bytes(92), (H, ports[2]))
    for data, t_rx in inbox:
        lat.add(t_rx - struct.unpack_from("<d", data)[0] - hold)
    inbox.clear()
    m = min(max(ticker.due() - k + 1, 1), steps - k)
    ticker.record(k, late, m)
    k += m
out = ticker.stats.to_dict()
if role == "recv":
    out["transport"] = lat.summary_ms()
print(json.dumps(out))
"""


def telerecon(*args: str, timeout: float) -> dict:
    """``python -m telerecon ARGS --json``: its JSON object, or {"error": ...}."""
    cmd = [sys.executable, "-m", "telerecon", *args, "--json"]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    if r.returncode != 0:
        lines = r.stderr.strip().splitlines()
        return {"error": lines[-1] if lines else f"exit status {r.returncode}"}
    return json.loads(r.stdout)


def baseline(T: float, procs: int = 3, transport: bool = False,
             fifo: bool = False, dt: float = 0.001, short: bool = False,
             hold: float = 0.0) -> list[dict]:
    """``procs`` bare tick loops at 1 kHz, concurrently, from one shared epoch (``short``:
    each on the short scheduler slice the nodes' tick threads ask for).

    With ``transport``: a sender loop, a receiver loop and a bare relay (see
    BARE_LOOP), the relay under SCHED_FIFO with ``fifo``, holding each datagram ``hold``
    seconds (released on a timer) if not 0.
    """
    from telerecon.channel.realtime import free_udp_ports

    epoch = time.monotonic() + 1.0  # past every interpreter's start-up
    roles = [["short"] if short else []] * procs
    if transport:
        ports = [str(p) for p in free_udp_ports("127.0.0.1", 3)]
        roles = [["send", *ports, repr(hold)], ["recv", *ports, repr(hold)],
                 ["relay-fifo" if fifo else "relay", *ports, repr(hold)]]
    ps = [subprocess.Popen([sys.executable, "-c", BARE_LOOP, repr(dt), repr(T), repr(epoch),
                            *role], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
          for role in roles]
    out = []
    for p in ps:
        o, e = p.communicate(timeout=T + 60)
        out.append(json.loads(o) if p.returncode == 0 else {"error": e.strip()[-200:]})
    out = [s for s in out if "relay" not in s]
    for s in out:
        if "ticks" in s:
            s["deadline_miss_fraction"] = s["deadline_misses"] / s["ticks"]
    return out


def fifo_permitted() -> bool:
    r = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                        "os.SCHED_FIFO, os.sched_param(10))"], capture_output=True)
    return r.returncode == 0


def live_timing(scenario: str, T: float, extra: list[str], sink: tuple = ("--headless",)) -> dict:
    sets = ["--set", FOUR, "--set", f"sim.T={T:g}", *extra]
    return telerecon("live", scenario, *sets, *sink, timeout=T + 400)


def lockstep_wall(T: float = 20.0, repeat: int = LOCKSTEP_REPEAT) -> dict:
    """``live ideal --lockstep`` (its own methods) for T simulated seconds, ``repeat``
    times: the whole command's wall time of each and their median, and whether every
    metric of each equals ``run``'s; ``run``'s own wall time, in the same minute, beside
    them (how fast the machine is then: one run of the same lockstep command took 2.7 to
    4.2 s within ten minutes here)."""
    sets = ["--set", f"sim.T={T:g}", "--headless"]
    walls, locks = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        locks.append(telerecon("live", "ideal", *sets, "--lockstep", timeout=30 * T + 600))
        walls.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    run = telerecon("run", "ideal", *sets, timeout=600)
    run_wall = time.perf_counter() - t0
    bad = [r for r in (*locks, run) if "error" in r]
    if bad:
        return {"error": bad[0]["error"], "walls_s": walls}
    same = all(lock["metrics"][k] == v for lock in locks for k, v in run["metrics"].items())
    return {"wall_s": statistics.median(walls), "walls_s": walls, "run_wall_s": run_wall,
            "T": T, "identical": same}


def ise_check(T: float) -> dict:
    sets = ["--set", "sim.gravity=0", "--set", "channel.delay=1", "--set", f"sim.T={T:g}",
            "--set", FOUR, "--headless"]
    return {"run": telerecon("run", "ideal", *sets, timeout=600),
            "live": telerecon("live", "ideal", *sets, timeout=T + 400),
            "lockstep": telerecon("live", "ideal", *sets, "--lockstep", timeout=30 * T + 600)}


# ---------------------------------------------------------------------- the table


def pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.3f} %"


def share(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f} ms"


def ratio(a: float | None, b: float | None) -> str:
    if a is None or b is None:
        return "-"
    if b == 0:
        return "inf" if a > 0 else "1.00"
    return f"{a / b:.2f}"


def met(x: float | None, goal: float) -> str:
    return "-" if x is None else ("yes" if x <= goal else "NO")


def timing_rows(name: str, out: dict, base: dict) -> list[list[str]]:
    if "error" in out:
        return [[name, "failed", out["error"], "", "", "", ""]]
    rt = out["metrics"]["realtime"]
    rows = []
    for side in ("remote", "local"):
        s = rt[side]
        rows.append([name, f"{side} deadline misses", f"<= {pct(GOAL_MISS)}",
                     pct(s["deadline_miss_fraction"]), pct(base["miss"]),
                     ratio(s["deadline_miss_fraction"], base["miss"]),
                     met(s["deadline_miss_fraction"], GOAL_MISS)])
        rows.append([name, f"{side} tick lateness p99", f"<= {ms(GOAL_LATE_MS)}",
                     ms(s["lateness_p99_ms"]), ms(base["p99"]),
                     ratio(s["lateness_p99_ms"], base["p99"]),
                     met(s["lateness_p99_ms"], GOAL_LATE_MS)])
        rows.append([name, f"{side} CPU, share of one core", "-", share(s["cpu_fraction"]),
                     share(base["cpu"]), ratio(s["cpu_fraction"], base["cpu"]), "-"])
    rows.append([name, "link CPU, share of one core", "-", share(rt["link"]["cpu_fraction"]),
                 "-", "-", "-"])
    rows.append([name, "link release lateness p99", "-",
                 ms(rt["link"]["release_late_p99_ms"]), ms(base["p99"]),
                 ratio(rt["link"]["release_late_p99_ms"], base["p99"]), "-"])
    for way in ("down", "up"):
        x = rt[f"transport_added_{way}"]["p99_ms"]
        # the states are held for the delay and released on a timer: like for like, the
        # bare relay that holds them (the commands, with no delay, the one that does not)
        tb = base.get("transport_p99_fifo" if rt["link"].get("rt_priority") else
                      "transport_p99_hold" if way == "down" else "transport_p99")
        rows.append([name, f"transport added {way} p99", f"<= {ms(GOAL_TRANSPORT_MS)}", ms(x),
                     ms(tb), ratio(x, tb), met(x, GOAL_TRANSPORT_MS)])
    return rows


def _ise_rel(res: dict, m: str) -> float:
    a, b = res["run"]["metrics"][m]["ise_q"], res["live"]["metrics"][m]["ise_q"]
    return abs(b - a) / a


def ise_rows(res: dict) -> list[list[str]]:
    run, live, lock = res["run"], res["live"], res["lockstep"]
    rows = []
    for name, r in (("run", run), ("live", live), ("lockstep", lock)):
        if "error" in r:
            rows.append(["ISE", f"{name} failed", "", r["error"], "", "", ""])
    if "error" in run:
        return rows
    for m in METHODS:
        a = run["metrics"][m]["ise_q"]
        if "error" not in live:
            b = live["metrics"][m]["ise_q"]
            rel = _ise_rel(res, m)
            rows.append(["ISE", f"{m}: live vs run", f"<= {pct(GOAL_ISE)}",
                         f"{pct(rel)} ({b:.6g} vs {a:.6g})", "-", "-", met(rel, GOAL_ISE)])
    if "error" not in lock:
        keys = (*METHODS, "smdo")
        same = all(lock["metrics"][k] == run["metrics"][k] for k in keys)
        diff = [k for k in keys if lock["metrics"][k] != run["metrics"][k]]
        rows.append(["ISE", "lockstep vs run, every metric", "identical",
                     "identical" if same else f"differs: {', '.join(diff)}", "-", "-",
                     "yes" if same else "NO"])
    return rows


def _per_bare(x: float | None, bare: float | None) -> float | None:
    """x / bare, for a goal stated as a multiple of the bare loops' misses."""
    if x is None or bare is None:
        return None
    return x / bare if bare else (0.0 if x == 0 else float("inf"))


def goal_rows(runs: dict, b: dict, b_save: dict, b2k: dict, lock: dict, ise: dict,
              b_short: dict) -> list[list[str]]:
    """L4: issue 28's goals, each against its baseline of the same invocation, the misses
    against the bare loops around them (and, like for like, against bare loops on the
    nodes' short slice, around the headless run)."""
    rows = []
    for name, bare, vs in (("ideal", b, "bare"), ("ideal --save", b_save, "bare"),
                           ("ideal", b_short, "bare, short slice")):
        r = runs.get(name, {})
        if "error" in r:
            rows.append([name + " 1 kHz", "failed", "", r["error"], "", "", ""])
            continue
        for side in ("remote", "local"):
            x = r["metrics"]["realtime"][side]["deadline_miss_fraction"]
            rows.append([name + " 1 kHz", f"{side} deadline misses", f"<= 1.5 x {vs}",
                         pct(x), pct(bare["miss"]), ratio(x, bare["miss"]),
                         met(_per_bare(x, bare["miss"]), 1.5)])
    GOALS = {"remote": 0.10, "local": 0.10, "link": 0.08}
    ideal = runs.get("ideal", {})
    if "error" not in ideal:
        rt = ideal["metrics"]["realtime"]
        for side, g in GOALS.items():
            x = rt[side]["cpu_fraction"]
            rows.append(["ideal 1 kHz", f"{side} CPU, share of one core", f"<= {g:.2f}",
                         share(x), "-", "-", met(x, g)])
    a7 = runs.get("arm7_hard twin+adaptive", {})
    if "error" in a7:
        rows.append(["arm7_hard twin+adaptive", "failed", "", a7["error"], "", "", ""])
    elif a7:
        rt = a7["metrics"]["realtime"]
        for side in ("remote", "local", "link"):
            x = rt[side]["cpu_fraction"]
            rows.append(["arm7_hard twin+adaptive", f"{side} CPU, share of one core",
                         "<= 0.20", share(x), "-", "-", met(x, 0.2)])
        for side in ("remote", "local"):
            x = rt[side]["deadline_miss_fraction"]
            rows.append(["arm7_hard twin+adaptive", f"{side} deadline misses", "-", pct(x),
                         "-", "-", "-"])
    k2 = runs.get("ideal 2 kHz", {})
    if "error" in k2:
        rows.append(["ideal 2 kHz", "failed", "", k2["error"], "", "", ""])
    elif k2:
        rt = k2["metrics"]["realtime"]
        for side in ("remote", "local"):
            x = rt[side]["deadline_miss_fraction"]
            rows.append(["ideal 2 kHz", f"{side} deadline misses", "<= 2 x bare", pct(x),
                         pct(b2k["miss"]), ratio(x, b2k["miss"]),
                         met(_per_bare(x, b2k["miss"]), 2.0)])
            rows.append(["ideal 2 kHz", f"{side} CPU, share of one core", "-",
                         share(rt[side]["cpu_fraction"]), share(b2k["cpu"]),
                         ratio(rt[side]["cpu_fraction"], b2k["cpu"]), "-"])
        rows.append(["ideal 2 kHz", "link CPU, share of one core", "-",
                     share(rt["link"]["cpu_fraction"]), "-", "-", "-"])
    if "error" not in ise["run"] and "error" not in ise["live"]:
        worst = max(METHODS, key=lambda m: _ise_rel(ise, m))
        x = _ise_rel(ise, worst)
        rows.append(["ISE", f"live vs run, worst method ({worst})", "<= 1 %", pct(x), "-", "-",
                     met(x, 0.01)])
    if "error" in lock:
        rows.append(["lockstep", "failed", "", lock["error"], "", "", ""])
    else:
        each = " / ".join(f"{w:.2f}" for w in lock["walls_s"])
        rows.append(["lockstep", f"ideal T = {lock['T']:g} s, wall time, median of "
                     f"{len(lock['walls_s'])}", "<= 4 s", f"{lock['wall_s']:.2f} s ({each})",
                     f"run {lock['run_wall_s']:.2f} s", "-", met(lock["wall_s"], 4.0)])
        rows.append(["lockstep", "equal to run, every metric", "identical",
                     "identical" if lock["identical"] else "DIFFERS", "-", "-",
                     "yes" if lock["identical"] else "NO"])
    return rows


def summarize_baseline(b: list[dict]) -> dict:
    """The worst loop's misses (each of our processes is judged alone), with a bracket's
    two halves (``half`` "before" and "after") pooled loop by loop: the misses of loop i
    before and after over its ticks before and after; p99 and CPU the worse half's."""
    ok = [s for s in b if "ticks" in s]
    if not ok:
        return {"miss": None, "p99": None, "cpu": None}
    loops: dict[int, list[int]] = {}
    for s in ok:
        t = loops.setdefault(s.get("loop", 0), [0, 0])
        t[0] += s["deadline_misses"]
        t[1] += s["ticks"]
    return {"miss": max(m / n for m, n in loops.values()),
            "p99": max(s["lateness_p99_ms"] for s in ok),
            "cpu": max(s["cpu_fraction"] for s in ok)}


def bracketed(T: float, run, **kw) -> tuple[list[dict], dict]:
    """``run()`` between two halves of bare loops (``baseline(T / 2, **kw)`` before and
    after it): the loops, each marked with its half and its loop, and what ``run`` gave."""
    before = baseline(T / 2, **kw)
    out = run()
    after = baseline(T / 2, **kw)
    for half, loops in (("before", before), ("after", after)):
        for i, s in enumerate(loops):
            s["half"], s["loop"] = half, i
    return before + after, out


def halves(b: list[dict]) -> str:
    """Each half's misses, loop by loop, for the report."""
    return "; ".join(f"{h} " + ", ".join(pct(s.get("deadline_miss_fraction"))
                                         for s in b if s.get("half") == h)
                     for h in ("before", "after"))


def host_steal() -> tuple[int, int] | None:
    """(steal, total) clock ticks of all CPUs so far (/proc/stat; None where there is none):
    steal is the time the hypervisor gave this machine's CPUs to someone else while they
    had work.  A stage's share of it says how noisy the host was while the stage ran."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return (v[7] if len(v) == 8 else 0), sum(v)


class Progress:
    """The benchmark's progress lines, each with the host's steal since the last one."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.last = host_steal()
        self.steal: dict[str, float | None] = {}

    def done(self, what: str) -> None:
        now = host_steal()
        frac = None
        if now is not None and self.last is not None and now[1] > self.last[1]:
            frac = (now[0] - self.last[0]) / (now[1] - self.last[1])
        self.last = now
        self.steal[what] = frac
        took = "" if frac is None else f"; the host took {frac:.1%} of the CPUs' time"
        print(f"  {what} done ({time.perf_counter() - self.t0:.0f} s{took})", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="T = 10 s everywhere (to try it)")
    ap.add_argument("--out", metavar="FILE.json", help="also write every figure here")
    args = ap.parse_args()
    T_rt, T_ise = (10.0, 10.0) if args.quick else (60.0, 30.0)
    print(f"live benchmark: T = {T_rt:g} s at 1 kHz (ISE: T = {T_ise:g} s), "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start", flush=True)
    pr = Progress()
    # bare loops, bare loops on the short slice, ideal, the short slice's, the bare
    base, (base_short, ideal) = bracketed(
        T_rt, lambda: bracketed(T_rt, lambda: live_timing("ideal", T_rt, []), short=True))
    runs = {"ideal": ideal}
    pr.done("ideal between bare loops (and bare loops on the short slice)")
    tbase = baseline(T_rt, transport=True)
    pr.done("transport baseline")
    tbase_h = baseline(T_rt, transport=True, hold=HOLD_S)
    pr.done(f"transport baseline, each datagram held {HOLD_S:g} s")
    fifo = fifo_permitted()
    no_fifo = {"error": "SCHED_FIFO is not permitted here"}
    tbase_f = baseline(T_rt, transport=True, fifo=True) if fifo else []
    for sc in ("ideal", "arm7_hard"):
        if sc not in runs:
            runs[sc] = live_timing(sc, T_rt, [])
            pr.done(sc)
        runs[sc + " fifo"] = live_timing(sc, T_rt, ["--rt-priority", "10"]) if fifo else no_fifo
        pr.done(f"{sc} with the link under SCHED_FIFO")
    with tempfile.TemporaryDirectory() as tmp:  # what README's live command does
        base_save, runs["ideal --save"] = bracketed(
            T_rt, lambda: live_timing("ideal", T_rt, [], ("--save", f"{tmp}/live.rrd")))
    pr.done("ideal with --save between bare loops")
    runs["arm7_hard twin+adaptive"] = telerecon(
        "live", "arm7_hard", "--set", 'local.methods=["twin","adaptive"]',
        "--set", f"sim.T={T_rt:g}", "--headless", timeout=T_rt + 400)
    pr.done("arm7_hard twin+adaptive")
    base2k, runs["ideal 2 kHz"] = bracketed(
        T_rt, lambda: live_timing("ideal", T_rt, ["--set", "sim.dt=0.0005"]), dt=0.0005)
    pr.done("ideal at 2 kHz between bare 2 kHz loops")
    lock = lockstep_wall(20.0)
    pr.done("lockstep T = 20 s")
    ise = ise_check(T_ise)
    pr.done("ISE runs")
    print(f"  load average {os.getloadavg()[0]:.2f} at the end", flush=True)

    b = summarize_baseline(base)
    print("\nbaseline: three bare 1 kHz Ticker loops, concurrently, "
          f"T = {T_rt / 2:g} s just before ideal and {T_rt / 2:g} s just after (ratios below "
          "are against the worst of the three, its two halves pooled)")
    for s in base:
        if "ticks" in s:
            print(f"  loop {s['loop']} {s['half']}: {s['ticks']} ticks, misses "
                  f"{pct(s['deadline_miss_fraction'])}, "
                  f"lateness p50 {ms(s['lateness_p50_ms'])}, p99 {ms(s['lateness_p99_ms'])}, "
                  f"max {ms(s['lateness_max_ms'])}")
        else:
            print(f"  loop {s['loop']} {s['half']}: failed: {s['error']}")
    for key, tbs, how in (("transport_p99", tbase, "bare Python relay"),
                          ("transport_p99_hold", tbase_h,
                           f"bare Python relay holding each datagram {HOLD_S:g} s"),
                          ("transport_p99_fifo", tbase_f, "bare Python relay under SCHED_FIFO")):
        tb = next((x["transport"] for x in tbs if "transport" in x), None)
        b[key] = tb["p99_ms"] if tb else None
        if tb:
            miss = ", ".join(pct(x.get("deadline_miss_fraction")) for x in tbs)
            print(f"transport baseline: a stamped datagram a tick, sender loop -> {how} "
                  f"-> receiver loop, concurrently: p50 {ms(tb['p50_ms'])}, "
                  f"p99 {ms(tb['p99_ms'])}, max {ms(tb['max_ms'])}; the two loops' "
                  f"deadline misses {miss}")
    b_save = summarize_baseline(base_save)
    print("  the bare loops around ideal --save: misses " + halves(base_save))
    b_short = summarize_baseline(base_short)
    print("  the bare loops on the short slice, around ideal (inside the bare loops "
          "above): misses " + halves(base_short))
    b2k = summarize_baseline(base2k)
    for s in base2k:
        if "ticks" in s:
            print(f"  2 kHz loop {s['loop']} {s['half']}: {s['ticks']} ticks, misses "
                  f"{pct(s['deadline_miss_fraction'])}, lateness p99 "
                  f"{ms(s['lateness_p99_ms'])}, CPU {share(s['cpu_fraction'])}")
    rows = [["run", "figure", "goal", "measured", "baseline", "ratio", "met?"]]
    for name, out in runs.items():
        if name in ("arm7_hard twin+adaptive", "ideal 2 kHz", "ideal --save"):
            continue
        rows += timing_rows(name, out, b)
    rows += ise_rows(ise)
    rows += goal_rows(runs, b, b_save, b2k, lock, ise, b_short)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    print()
    for j, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
        if j == 0:
            print("  ".join("-" * w for w in widths))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"T": T_rt, "T_ise": T_ise, "baseline": base,
                       "transport_baseline": tbase, "transport_baseline_fifo": tbase_f,
                       "transport_baseline_hold": tbase_h,
                       "baseline_save": base_save, "baseline_2khz": base2k,
                       "baseline_short_slice": base_short, **runs,
                       "ise": ise, "lockstep_wall": lock, "host_steal": pr.steal,
                       "loadavg_end": os.getloadavg()}, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
