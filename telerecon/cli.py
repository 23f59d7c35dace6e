"""The ``telerecon`` command line (also ``python -m telerecon``).

    telerecon --version
    telerecon list
    telerecon keys [--names]          # every --set key: type, default, meaning
    telerecon run SCENARIO_OR_TOML [--set KEY=VALUE ...] [--json]
                  [--save FILE.rrd | --headless | --spawn | --serve | --connect URL]

Bad input (an unknown scenario or key, a malformed value or file) prints one
line on stderr and exits with status 2, leaving no output file behind.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

# The command line never renders with MuJoCo, whose import otherwise loads an OpenGL
# library (40 ms); a user's own MUJOCO_GL wins, and the processes it starts inherit it
os.environ.setdefault("MUJOCO_GL", "disable")

from telerecon.api import add_viewer_args, plan_sweep, run_logged, viewer_from_args
from telerecon.config import (
    ECHO_MAX,
    ConfigError,
    describe_keys,
    list_presets,
    load_scenario,
    parse_set,
    shown,
    valid_keys,
)


class _ArrowAsksNoPandas:
    """pyarrow's first conversion of a Python list (the Rerun SDK converts lists for every
    archetype it logs, a sweep its rows) imports pandas where it is installed, to ask
    whether the list is a pandas object: 0.3-0.45 s of every command that records or
    writes a table, for a question telerecon's lists answer no.  In the command line's own
    process (:func:`main` without ``argv``), once pyarrow is imported, the question is
    asked with pandas hidden: pyarrow then treats lists as it does where pandas is not
    installed (``make demo``'s install), and still imports pandas for what needs it
    (``Table.to_pandas``).  A program that calls ``main(argv)`` keeps its own pyarrow."""

    def __init__(self) -> None:
        self.asking = False

    def find_spec(self, name, path=None, target=None):
        if self.asking:
            if name == "pandas":
                raise ModuleNotFoundError("pandas hidden from pyarrow's question", name=name)
            return None
        if name != "pyarrow":
            return None
        sys.meta_path.remove(self)
        import importlib.util

        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def exec_then_ask(module) -> None:
                exec_module(module)
                if "pandas" not in sys.modules:  # a plug-in's pandas: asked as it is
                    self.asking = True  # now the finder of no pandas, for this call only
                    sys.meta_path.insert(0, self)
                    try:
                        module.array([])
                    finally:
                        sys.meta_path.remove(self)
                        self.asking = False

            spec.loader.exec_module = exec_then_ask
        return spec


class _Exit(Exception):
    """argparse is done (``--help``, ``--version``): return this status from :func:`main`."""

    def __init__(self, status: int) -> None:
        super().__init__(status)
        self.status = status


def _cut_quoted(message: str) -> str:
    """argparse's message with every overlong quoted value cut, as config errors cut theirs."""
    return re.sub(f"'([^']{{{ECHO_MAX + 1},}})'", lambda m: shown(m.group(1)), message)

#: runs of at least this many steps (about a minute of wall time here) get a word on stderr
LONG_RUN_STEPS = 10_000_000


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit status 2.

    Its exits (``--help``, ``--version``) return from :func:`main` instead of
    leaving the interpreter, so ``main`` behaves the same in a process and in a test.
    """

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ConfigError(_cut_quoted(message))

    def exit(self, status: int = 0, message: str | None = None) -> None:  # type: ignore[override]
        if message:
            self._print_message(message, sys.stderr)
        raise _Exit(status)



class _Version(argparse.Action):
    """argparse's version action, with the version looked up only when asked for."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        import telerecon

        print(f"telerecon {telerecon.__version__}")
        parser.exit()


def _parser() -> argparse.ArgumentParser:
    """The command line's parser, built once for each value of the two defaults it reads
    from the machine ($TELERECON_CACHE, the cores): building it takes ~10 ms (argparse's
    translation look-ups), which the tests that run ``main`` in process paid per call.
    Parsing leaves a parser as it was."""
    return _built_parser(os.environ.get("TELERECON_CACHE"), os.cpu_count() or 1)


@functools.cache
def _built_parser(cache: str | None, cores: int) -> argparse.ArgumentParser:
    ap = _Parser(prog="telerecon", description="Reconstruct a remote robot's present state "
                 "from delayed measurements (Shen & Jin 2024 and beyond).")
    ap.add_argument("--version", action=_Version, nargs=0, help="show the version and exit")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the bundled scenario presets")
    keys = sub.add_parser("keys", help="every config key --set accepts: type, default, meaning")
    keys.add_argument("--names", action="store_true", help="the bare keys, one a line")
    run = sub.add_parser("run", help="run a scenario and print its metrics")
    run.add_argument("scenario", help="preset name (see 'telerecon list') or path to a TOML file")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config field, e.g. --set channel.delay=1 (TOML value)")
    run.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_viewer_args(run)
    run.add_argument("--cache", metavar="DIR", default=cache,
                     help="keep remote trajectories here and replay them when the remote "
                     "config repeats (default: $TELERECON_CACHE, else none)")
    run.add_argument("--chunk", type=int, default=None, metavar="STEPS",
                     help="process the run in chunks of this many steps (default: one chunk)")

    sw = sub.add_parser("sweep", help="run a grid of cases headless; results as Parquet")
    sw.add_argument("scenario", help="preset name or path to a TOML file")
    sw.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2|START:STOP:STEP",
                    help="a swept key; several --grid make a Cartesian product")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--seeds", type=int, default=None, metavar="N",
                    help="repeat every case for seeds sim.seed ... sim.seed + N - 1")
    sw.add_argument("--workers", type=int, default=cores, metavar="N",
                    help="parallel workers (default: this machine's cores)")
    sw.add_argument("--executor", choices=["local", "dask"], default="local")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="dask scheduler to connect to "
                    "(default: start a LocalCluster)")
    sw.add_argument("--out", required=True, metavar="RESULTS.parquet",
                    help="results directory (Parquet parts; resumable)")
    sw.add_argument("--csv", metavar="FILE.csv", help="also write every row to one CSV file")

    rp = sub.add_parser("report", help="run every experiment of the paper and write "
                        "docs/REPRODUCTION.md with its figures")
    rp.add_argument("--out", default="docs", metavar="DIR")
    rp.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="applied to every run (e.g. sim.T=10 for a quick look)")

    _live_parsers(sub)

    sm = sub.add_parser("summarize", help="summary table (and plot) of sweep results")
    sm.add_argument("results", metavar="RESULTS.parquet")
    sm.add_argument("--by", metavar="KEY[,KEY...]", help="swept key(s) to group by (default: "
                    "the first); the first is the plot's x axis, the others split the series")
    sm.add_argument("--plot", metavar="FILE.png", help="plot ISE against the key per method")
    sm.add_argument("--save", metavar="FILE.rrd", help="log the summary to a Rerun recording")
    return ap


def _live_parsers(sub) -> None:
    """``remote``, ``local``, ``link`` and ``live`` (telerecon/live.py)."""
    def common(p, listen=True, duration="run this long (s; default sim.T)"):
        p.add_argument("scenario", help="preset name or path to a TOML file")
        p.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE")
        if listen:
            p.add_argument("--listen", required=True, metavar="HOST:PORT",
                           help="UDP address this process receives on")
            p.add_argument("--peer", required=True, metavar="HOST:PORT",
                           help="UDP address this process sends to")
        p.add_argument("--lockstep", action="store_true",
                       help="advance on the link's TICKs, not the wall clock")
        p.add_argument("--json", action="store_true",
                       help="print this process's statistics as one JSON object when it ends")
        p.add_argument("--duration", type=float, default=None, metavar="S", help=duration)
        p.add_argument("--control", action="store_true", help=argparse.SUPPRESS)
        p.add_argument("--control-fd", type=int, default=None, help=argparse.SUPPRESS)

    def viewer(p):
        g = p.add_mutually_exclusive_group()
        g.add_argument("--save", metavar="FILE.rrd", help="save this side's recording")
        g.add_argument("--connect", metavar="URL", help="stream to a running viewer")
        g.add_argument("--headless", action="store_true", help="no recording (default)")
        p.add_argument("--recording-id", default=None,
                       help="log into this recording (the other side uses the same id)")

    rm = sub.add_parser("remote", help="the remote robot live: plant + SMDO at wall-clock "
                        "rate, state packets out, commands in (UDP)")
    common(rm)
    viewer(rm)
    rm.add_argument("--truth", metavar="FILE", help="write the true trajectory here")
    rm.add_argument("--cmd-log", metavar="FILE", help=argparse.SUPPRESS)
    rm.add_argument("--clock-offset", type=float, default=0.0, metavar="S",
                    help="add this to every time stamp (tests: a second host's clock)")

    lo = sub.add_parser("local", help="the observers live on their own clock: state packets "
                        "in, commands out (UDP)")
    common(lo)
    viewer(lo)
    lo.add_argument("--estimates", metavar="FILE", help="write every tick's estimates here")
    lo.add_argument("--rx-log", metavar="FILE", help=argparse.SUPPRESS)
    lo.add_argument("--operator", choices=["keyboard"], default=None,
                    help="keys in this terminal nudge the target of a joint")
    lo.add_argument("--clock", choices=["shared", "sync"], default="shared",
                    help="shared: one host's monotonic clock; sync: estimate the remote's "
                    "offset from the command/state exchange (NTP's four time stamps)")
    lo.add_argument("--quiet", action="store_true", help=QUIET_HELP)
    lo.add_argument("--console-fd", type=int, default=None, help=argparse.SUPPRESS)

    lk = sub.add_parser("link", help="user-space link emulator: a UDP relay both ways with "
                        "the scenario's seeded link models")
    # the relay outlives its two sides (they end first, and `live` stops it): in real
    # time it runs until a signal unless told a duration; in lockstep it counts sim.T's TICKs
    common(lk, listen=False, duration="run this long (s); default: until Ctrl-C (SIGINT) or "
           "SIGTERM, or sim.T with --lockstep")
    lk.add_argument("--up", required=True, metavar="LISTEN,TARGET",
                    help="local -> remote: listen here, forward there (HOST:PORT,HOST:PORT)")
    lk.add_argument("--down", required=True, metavar="LISTEN,TARGET",
                    help="remote -> local: listen here, forward there")
    lk.add_argument("--packet-log", metavar="PREFIX", help=argparse.SUPPRESS)
    lk.add_argument("--rt-priority", type=int, default=None, metavar="N", help=RT_PRIORITY_HELP)

    lv = sub.add_parser("live", help="remote, link and local as three processes on loopback, "
                        "in real time (or --lockstep)")
    lv.add_argument("scenario", help="preset name or path to a TOML file")
    lv.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE")
    lv.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    lv.add_argument("--lockstep", action="store_true", help="no wall clock: ticks advance when "
                    "the link has delivered what is due (equals `run` bit for bit)")
    lv.add_argument("--clock", choices=["shared", "sync"], default="shared")
    lv.add_argument("--clock-offset", type=float, default=0.0, metavar="S",
                    help="give the remote's clock this offset (to test --clock sync)")
    lv.add_argument("--operator", choices=["keyboard"], default=None,
                    help="keys in this terminal nudge the target of a joint (the local side)")
    lv.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="the link's " + RT_PRIORITY_HELP)
    lv.add_argument("--quiet", action="store_true", help=QUIET_HELP)
    add_viewer_args(lv)


QUIET_HELP = ("no status line on stderr (by default the local side's link, packets per "
              "second, loss, clock offset and deadline misses, updated in place on a "
              "terminal, a line a second otherwise, and its events as they happen)")
RT_PRIORITY_HELP = ("relay under SCHED_FIFO at priority N (1-99; root or CAP_SYS_NICE): "
                    "packets leave on time, the nodes' ticks wait for it")


def _fmt(v: float | None, spec: str = ".4f") -> str:
    return "-" if v is None else format(v, spec)


def _gain(v: float | list[float]) -> str:
    """A gain as the config holds it: one value, or one per joint."""
    return f"{v:g}" if isinstance(v, int | float) else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def format_table(name: str, description: str, cases: list) -> str:
    lines = [f"scenario {name}: {description}"]
    for res in cases:
        cfg = res.config
        sm = cfg.smdo
        # the reading and the gains: "printed" names the equation, not the paper's gains
        gains = ", ".join(_gain(v) for v in (sm.lambda1, sm.lambda2, sm.lambda3, sm.lambda4,
                                             sm.lambda5))
        head = (f"d = {cfg.channel.delay:g} s, Kp = {_gain(cfg.local.Kp)}, g = {cfg.sim.gravity:g} "
                f"m/s^2, disturbance = {cfg.disturbance.amplitude:g} N m, SMDO "
                f"{sm.variant} reading, l = {gains}, T = {cfg.sim.T:g} s")
        lines += ["", f"[{res.label}] {head}" if res.label else head]
        w = max(10, *(len(m) for m in res.metrics))  # extrapolate2 is 12 characters
        lines.append(f"  {'method':<{w}} {'ISE q':>12} {'ISE qd':>12} {'peak|e1| t>2d':>14}  "
                     "status")
        for m, met in res.metrics.items():
            if m in ("smdo", "link", "realtime"):
                continue
            status = (f"failed: {met['failed']}" if met.get("failed")
                      else f"diverged at t = {met['diverged_at']:.3f} s" if met["diverged"]
                      else "ok")
            lines.append(f"  {m:<{w}} {_fmt(met['ise_q']):>12} {_fmt(met['ise_qd']):>12} "
                         f"{_fmt(met['peak_q_err']):>14}  {status}")
        sm = res.metrics["smdo"]
        rel = ", ".join(_fmt(v, ".3f") for v in sm["tau_rel_rmse"])
        settled = sm["tau_rel_rmse_settled"]
        extra = f" (t >= 2d: {', '.join(_fmt(v, '.3f') for v in settled)})" if settled else ""
        lines.append(f"  SMDO torque error rms(tau - tau_hat)/rms(tau) per joint: {rel}{extra}")
        link = res.metrics.get("link")
        if link and not cfg.channel.is_constant:
            lines.append(f"  link: {link['sent']} sent, {link['delivered']} delivered, "
                         f"{link['lost']} lost, {link['reordered']} reordered, "
                         f"{link['duplicated']} duplicated; oldest sample in use "
                         f"{link['max_age_s']:g} s")
    lines.append("  (ISE q in rad^2 s, ISE qd in rad^2/s, peak in rad)")
    return "\n".join(lines)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _cmd_run(args: argparse.Namespace) -> int:
    overrides = parse_set(args.overrides)
    scenario = load_scenario(args.scenario, overrides)
    if args.chunk is not None and args.chunk < 1:
        raise ConfigError("--chunk must be a positive number of steps")
    viewer = viewer_from_args(args, scenario.name)
    from telerecon.engine import scenario_cases  # a run loads the engine anyway

    cases = scenario_cases(scenario)  # each case validated once, here
    steps = max(c.config.steps for c in cases)
    if steps >= LONG_RUN_STEPS:
        print(f"telerecon: a long run ({steps:,} steps): it streams in chunks and keeps only "
              "the metrics, so its memory does not grow with sim.T; Ctrl-C stops it",
              file=sys.stderr, flush=True)

    shown = []  # the URL, printed when the server is up (a long run can be watched live)

    def opened(info):
        if info.url:
            shown.append(info.url)
            print(f"telerecon: web viewer at {info.url}", file=sys.stderr, flush=True)

    # the command line prints metrics only: keep no trajectories, so memory does not grow
    # with sim.T (the recording, if any, is logged chunk by chunk as the run goes)
    done = _interruptible(lambda check: run_logged(
        scenario, viewer=viewer, chunk=args.chunk, cache=args.cache, on_open=opened,
        on_chunk=lambda *_: check(), cases=cases, keep=False))
    results = done.results
    if args.json:
        out: dict[str, Any] = {"scenario": scenario.name,
                               "config": scenario.config.to_dict(),
                               "elapsed_s": done.elapsed_s}
        if scenario.cases:
            out["cases"] = [{"label": r.label, "set": r.overrides, "config": r.config.to_dict(),
                             "metrics": r.metrics} for r in results]
        else:
            out["metrics"] = results[0].metrics
        print(json.dumps(_json_safe(out)))
    else:
        print(format_table(scenario.name, scenario.description, results))
        print(f"  ran in {done.elapsed_s:.2f} s", flush=True)
    where = done.where
    if where and args.serve and any(url in where for url in shown):
        where = "telerecon: run done; serving the web viewer above (Ctrl-C to stop)"  # once
    if where:
        print(where, file=sys.stderr, flush=True)
    if args.serve:
        return _serve_forever(done)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from telerecon import sweeps as sw

    plan = plan_sweep(args.scenario, sw.parse_grid(args.grid), out=args.out, seeds=args.seeds,
                      workers=args.workers, executor=args.executor, scheduler=args.scheduler,
                      overrides=parse_set(args.overrides), csv=args.csv)
    # refusals before the first line (and before anything is written): then they are the only one
    if args.executor == "dask":
        sw.check_dask(args.scheduler)
    if args.csv:
        sw.check_writable(args.csv, "--csv")
    if args.executor != "dask":  # a Dask run opens it once its scheduler answers
        plan.store.open()
    total = plan.total
    print(f"sweep {plan.scenario.name}: {total} cases in {len(plan.tasks)} tasks (one plant "
          f"trajectory each), {args.workers} {args.executor} worker(s) -> {args.out}",
          file=sys.stderr)
    progress = sw.Progress(total)
    t0 = time.perf_counter()
    try:
        ran = plan.run(progress)
    except KeyboardInterrupt:
        progress.finish()
        plan.write_csv()
        print(f"telerecon: interrupted; {progress.done} of {total} cases are saved in "
              f"{args.out}; run the same command again to finish", file=sys.stderr)
        return 130
    progress.finish()
    elapsed = time.perf_counter() - t0
    plan.write_csv()
    status = plan.table().column("status").to_pylist()
    print(f"done: {ran} task(s) run now, {len(plan.tasks) - ran} already there; {len(status)} "
          f"rows ({status.count('ok')} ok, {status.count('diverged')} diverged, "
          f"{status.count('failed')} failed) in {elapsed:.1f} s", file=sys.stderr)
    return 0


def _cmd_summarize(args: argparse.Namespace) -> int:
    from telerecon import summary
    from telerecon import sweeps as sw

    if args.plot and not args.plot.endswith(".png"):
        raise ConfigError(f"--plot expects a .png file name, got {args.plot!r}")
    if args.save and not args.save.endswith(".rrd"):
        raise ConfigError(f"--save expects a .rrd file name, got {args.save!r}")
    by, rows = summary.summarize(sw.read_results(args.results), args.by)
    print(summary.format_summary(by, rows))
    if args.plot:
        summary.plot_summary(by, rows, args.plot)
        print(f"plot saved to {args.plot}", file=sys.stderr)
    if args.save:
        summary.log_summary(by, rows, args.save)
        print(f"summary recording saved to {args.save}", file=sys.stderr)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    # the reproduction is content (telerecon.scenarios), imported only when asked for
    from telerecon.scenarios.reproduction.report import generate

    sets = parse_set(args.overrides)
    load_scenario("ideal", sets)  # bad overrides fail here, before anything runs
    cmd = "telerecon report" + "".join(f" --set {s}" for s in args.overrides) + (
        f" --out {args.out}" if args.out != "docs" else "")
    t0 = time.perf_counter()
    generate(args.out, sets, command=cmd)
    print(f"report written to {Path(args.out) / 'REPRODUCTION.md'} in "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


def format_keys() -> str:
    """``telerecon keys``: every key with its type, default and meaning, in aligned columns."""
    rows = [("KEY", "TYPE", "DEFAULT", "MEANING")]
    rows += [(k.key, k.type, k.default, k.meaning) for k in describe_keys()]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}"
                     .rstrip() for r in rows)


def valid_keys_text() -> str:
    """``telerecon keys --names``: the bare keys, one a line."""
    return "\n".join(valid_keys())


def _error(message: str) -> int:
    """Bad input: one line on stderr, exit status 2."""
    line = " ".join(message.splitlines()) or "bad input"
    print(f"telerecon: error: {line}", file=sys.stderr)
    return 2


def _interruptible(fn):
    """``fn(check)``, stopped by Ctrl-C (SIGINT) or SIGTERM (``kill``, ``timeout``) alike.

    The run then unwinds: a recording being written is removed, a served
    viewer is stopped, rather than a hidden ``.partial`` file left behind.  A
    signal raises KeyboardInterrupt wherever Python is; where that is inside a
    callback that swallows it (numba's compiler calls back into Python through
    ctypes), ``check``, called at every chunk, stops the run at the next one,
    and the swallowed exception is not printed as a traceback.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return fn(lambda *_: None)
    got: list[int] = []

    def interrupt(signum, frame):
        got.append(signum)
        raise KeyboardInterrupt

    def check(*_):
        if got:
            raise KeyboardInterrupt

    def unraisable(u):
        # after an interrupt, numba's compiler objects, or a Rerun stream the signal caught
        # in its __init__, left half-built fail in their destructors: that is the
        # interrupt's echo, not a new error
        echo = got and getattr(u.object, "__module__", "").startswith(("llvmlite", "numba",
                                                                        "rerun"))
        if not (isinstance(u.exc_value, KeyboardInterrupt) or echo):
            hook(u)

    old = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    hook, sys.unraisablehook = sys.unraisablehook, unraisable
    try:
        return fn(check)
    except BaseException:
        if got:  # what failed after a signal failed because of it (numba, swallowing the
            raise KeyboardInterrupt from None  # interrupt mid-compile, then fails itself)
        raise
    finally:
        if not got:  # interrupted, the filter stays for the destructors at exit
            sys.unraisablehook = hook
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _live_error():
    from telerecon.channel.realtime import LiveError

    return LiveError


def _cmd_process(args: argparse.Namespace) -> int:
    from telerecon import live

    sc = load_scenario(args.scenario, parse_set(args.overrides))
    if sc.cases:
        raise ConfigError(f"scenario {sc.name!r} has cases; a live process runs one case")
    _check_live_numbers(args)
    return {"remote": live.cmd_remote, "local": live.cmd_local,
            "link": live.cmd_link}[args.command](args, sc)


def _cmd_live(args: argparse.Namespace) -> int:
    import uuid

    from telerecon import live

    sc = load_scenario(args.scenario, parse_set(args.overrides))
    if sc.cases:
        raise ConfigError(f"scenario {sc.name!r} has cases; live runs one case")
    _check_live_numbers(args)
    viewer = viewer_from_args(args, sc.name)
    if args.realtime:
        raise ConfigError("--realtime: a live run is real time already")
    if args.operator and not (sys.stdin.isatty()):
        raise ConfigError("--operator keyboard needs a terminal; stdin is not one")
    if args.operator and args.lockstep:
        raise ConfigError("--operator: a lockstep run has no wall clock to steer by")
    sink = None
    rid = f"{sc.name}-live-{uuid.uuid4().hex[:8]}"
    connect = None
    from telerecon.sinks import check_save_path, has_display

    save = viewer.save
    if viewer.spawn and not has_display():
        from telerecon.api import fresh_recording

        save = viewer.fallback_save or fresh_recording(sc.name)
        print(f"telerecon: no display for --spawn; saving to {save} instead", file=sys.stderr)
    if save:
        check_save_path(save)
    elif viewer.spawn or viewer.serve or viewer.connect:
        from telerecon.engine import Case
        from telerecon.rrlog import blueprint, joint_names
        from telerecon.sinks import Sink

        sink = Sink(sc.name, spawn=viewer.spawn, serve=viewer.serve, connect=viewer.connect,
                    web_port=viewer.web_port, grpc_port=viewer.grpc_port, bind=viewer.bind)
        case = Case("", {}, sc.config)
        sink.open(blueprint([case], joint_names(sc.config)), recording_id=rid)
        connect = sink.grpc_url
    ok = False
    out = None
    try:
        out = _interruptible(lambda check: live.run_live(
            args.scenario, args.overrides, sc, lockstep=args.lockstep, save=save,
            connect=connect, recording_id=rid, clock_offset=args.clock_offset,
            clock=args.clock, stop=lambda: check() or False, operator=args.operator,
            rt_priority=args.rt_priority, quiet=args.quiet))
        if save or sink is not None:
            live.log_errors(out, sc, save=save, sink=sink, recording_id=rid)
        ok = True
    finally:
        where = sink.close(ok) if sink is not None else None
        if out is not None:
            live.cleanup(out)
    out["scenario"] = sc.name
    out["config"] = sc.config.to_dict()
    out = {k: v for k, v in out.items() if not k.startswith("_")}
    if args.json:
        print(json.dumps(_json_safe(out)))
    else:
        from types import SimpleNamespace

        res = SimpleNamespace(label="", config=sc.config, metrics=out["metrics"])
        print(format_table(sc.name, sc.description, [res]))
        print(format_realtime(out["metrics"]))
        print(f"  ran in {out['elapsed_s']:.2f} s", flush=True)
    for side in ("remote", "local"):  # a process's own stderr line is not shown by live
        logged = out["metrics"]["realtime"][side].get("logging")
        if logged:
            from telerecon.logthread import drop_note

            note = drop_note(f"telerecon: the {side} process", logged)
            if note:
                print(note, file=sys.stderr)
    if save:
        from telerecon.sinks import viewer_command

        print(f"recording saved to {save}; open it with: {viewer_command()} {save}",
              file=sys.stderr)
    if where:
        print(where, file=sys.stderr, flush=True)
    if args.serve and sink is not None:
        from telerecon.api import Run

        done = Run([], 0.0)
        done.sink = sink
        return _serve_forever(done)
    return 0


def _check_live_numbers(args: argparse.Namespace) -> None:
    d = getattr(args, "duration", None)
    if d is not None and not (math.isfinite(d) and d > 0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {d!r}")
    off = getattr(args, "clock_offset", 0.0)
    if not math.isfinite(off) or abs(off) > 1e6:
        raise ConfigError(f"--clock-offset must be a finite number of seconds (|x| <= 1e6), "
                          f"got {off!r}")
    if getattr(args, "rt_priority", None) is not None:  # before any process is started
        from telerecon.channel.realtime import check_rt_priority

        check_rt_priority(args.rt_priority)


def format_realtime(m: dict) -> str:
    """The live run's timing lines."""
    r = m["realtime"]
    lines = [f"  live ({r['mode']}): aligned {r['aligned_ticks']} ticks"]
    for side in ("remote", "local"):
        s = r[side]
        lines.append(f"    {side:<6} {s['ticks']} ticks, {s['deadline_misses']} deadline misses, "
                     f"lateness p50 {s['lateness_p50_ms']} ms, p99 {s['lateness_p99_ms']} ms, "
                     f"{s['malformed_dropped']} malformed dropped")
    for d in ("down", "up"):
        x = r.get(f"transport_added_{d}")
        if x:
            lines.append(f"    transport added beyond the emulated delay ({d}): p50 "
                         f"{x['p50_ms']} ms, p99 {x['p99_ms']} ms")
    prio = r["link"].get("rt_priority")
    lines.append(f"    link release lateness p99 {r['link']['release_late_p99_ms']} ms, "
                 + (f"SCHED_FIFO priority {prio}" if prio else "default scheduler"))
    return "\n".join(lines)


def _serve_forever(done) -> int:
    """Keep the web viewer and its data up until Ctrl-C (SIGINT) or SIGTERM; then stop it.

    Status 0 when stopped by either signal (that is how serving ends), 1 if
    the server went away by itself.
    """
    from telerecon.sinks import wait_for_stop

    try:
        got = wait_for_stop(lambda: done.serving)
    finally:
        done.stop()
    if got is None:
        print("telerecon: error: the web viewer's server stopped by itself", file=sys.stderr)
        return 1
    print("telerecon: stopped serving", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line: ``argv``, or this process's own arguments when None."""
    if argv is not None:  # a program's call: its own pyarrow and its own collector
        return _main(argv)
    if "pyarrow" not in sys.modules:
        sys.meta_path.insert(0, _ArrowAsksNoPandas())
    try:
        return _main(None)
    finally:
        # the command's own process ends as this returns: its objects (numba's and MuJoCo's,
        # tens of thousands) are moved out of the collector's reach, so that the exit does
        # not collect and free one by one what the OS takes back anyway (0.1-0.3 s of every
        # command).  What an exit must do is done before: files committed and closed,
        # recordings flushed; atexit handlers still run.
        import gc

        gc.freeze()


def _main(argv: list[str] | None) -> int:
    try:
        args = _parser().parse_args(argv)
        if args.command == "list":
            for name, desc in list_presets():
                print(f"{name:<26} {desc}")
            return 0
        if args.command == "keys":
            print(valid_keys_text() if args.names else format_keys())
            return 0
        if args.command == "sweep":
            return _cmd_sweep(args)
        if args.command == "summarize":
            return _cmd_summarize(args)
        if args.command == "report":
            return _cmd_report(args)
        if args.command in ("remote", "local", "link"):
            return _cmd_process(args)
        if args.command == "live":
            return _cmd_live(args)
        return _cmd_run(args)
    except _Exit as e:
        return e.status
    except (ConfigError, FileNotFoundError) as e:
        return _error(str(e))
    except _live_error() as e:
        return _error(str(e))
    except MemoryError as e:  # a last guard: the config's bounds should have said so first
        return _error(f"out of memory ({e or 'an allocation failed'}); shorten sim.T or "
                      "raise sim.dt")
    except KeyboardInterrupt:
        print("telerecon: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `telerecon keys | head`: the reader left, nothing is wrong
        with contextlib.suppress(OSError, ValueError):  # no more writes to the closed pipe
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
