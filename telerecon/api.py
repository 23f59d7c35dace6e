"""The public Python API of telerecon; the command line is a thin layer over it.

    from telerecon import api

    sc = api.scenario("compare", {"sim.gravity": 0.0})    # a preset, a TOML path, or a Config
    results = api.run(sc)                                 # list of CaseResult, one per case
    r = results[0]
    r.remote.q, r.local.x1["proposed"], r.metrics["proposed"]["ise_q"]
    api.run(sc, viewer=api.Viewer(save="compare.rrd"))    # the same run, logged to Rerun
    api.sweep(sc, {"channel.delay": [0.5, 1.0]}, out="results.parquet")

Plug-in observers: register a factory under a name and it runs beside the
built-in ones, in ``local.methods``, in sweeps, in the metrics and in the
Rerun view (see :func:`register_observer` and docs/API.md).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from telerecon._lazy import lazy_names
from telerecon.config import Config, ConfigError, Scenario, apply_overrides, cut, load_scenario
from telerecon.local.registry import register_observer, registered_observers

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.engine import Case, CaseResult, ChunkCallback, RemoteCache

# the engine (MuJoCo, numba) loads when a run starts, not when the command line does
__getattr__ = lazy_names(__name__, {"CaseResult": "telerecon.engine"})

__all__ = ["CaseResult", "Config", "ConfigError", "Scenario", "Viewer", "add_viewer_args",
           "register_observer", "registered_observers", "run", "scenario", "script_args",
           "sweep", "viewer_from_args"]

#: steps per chunk of a run paced to wall-clock time (0.1 s of sim time at 1 ms)
LIVE_CHUNK = 100
#: steps per chunk of a live run that is not paced (about 30 ms of compute each for
#: `ideal`; smaller chunks cost more: 1000 steps made a 100 s run 10 % slower)
LIVE_BATCH = 5000
#: a live viewer gets what is new about this often (s of wall-clock time)
LIVE_INTERVAL_S = 0.1
#: a recording estimated larger than this is announced on stderr, with a log.every that fits
RECORDING_WARN_BYTES = 2e9


def scenario(source: str | Config | Scenario, overrides: dict[str, Any] | None = None,
             name: str | None = None) -> Scenario:
    """A scenario from a preset name, a TOML path, a :class:`Config` or a Scenario.

    ``overrides`` are dotted keys, as ``--set`` takes them.
    """
    if isinstance(source, Scenario):
        cfg = apply_overrides(source.config, overrides or {})
        return Scenario(name or source.name, source.description, cfg, dict(source.cases))
    if isinstance(source, Config):
        return Scenario(name or "custom", "", apply_overrides(source, overrides or {}))
    sc = load_scenario(source, overrides)
    if name:
        sc.name = name
    return sc


@dataclass
class Viewer:
    """Where a run's recording goes: at most one of these (none: no recording)."""

    save: str | None = None  #: an .rrd file
    spawn: bool = False  #: a native viewer (falls back to ``fallback_save`` without a display)
    #: the web viewer, served from this machine until the process ends (``telerecon run``:
    #: until Ctrl-C); see :attr:`Run.sink`
    serve: bool = False
    connect: str | None = None  #: a running viewer's URL, ``rerun+http://HOST:PORT/proxy``
    web_port: int = 9090
    grpc_port: int = 9876
    bind: str = "127.0.0.1"  #: the address ``serve`` listens on (``0.0.0.0``: every interface)
    realtime: bool = False  #: pace the run to wall-clock time
    #: where ``spawn`` saves without a display (default: a new file under ``recordings/``)
    fallback_save: str | None = None

    @property
    def any(self) -> bool:
        return bool(self.save or self.spawn or self.serve or self.connect)


def fresh_recording(name: str, folder: str = "recordings") -> str:
    """A recording name under ``folder`` that no file has yet: ``NAME-YYYYmmdd-HHMMSS.rrd``.

    The recordings a run saves when nobody asked for a file never replace
    another (``make demo``'s ``recordings/ideal.rrd``, an earlier run's).
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(folder) / f"{name}-{stamp}.rrd"
    k = 2
    while path.exists():
        path = Path(folder) / f"{name}-{stamp}-{k}.rrd"
        k += 1
    return str(path)


class Pacer:
    """Hold a run to wall-clock time: sim time t is not passed before t seconds have."""

    def __init__(self, dt: float, clock=time.perf_counter, sleep=time.sleep) -> None:
        self.dt = dt
        self.clock, self.sleep = clock, sleep
        self.t0 = clock()

    def wait(self, steps_done: int) -> None:
        ahead = steps_done * self.dt - (self.clock() - self.t0)
        if ahead > 0:
            self.sleep(ahead)


@dataclass
class Run:
    """What :func:`run_logged` did: the results and where the recording went."""

    results: list[CaseResult]
    elapsed_s: float
    where: str | None = None  #: a line telling the user where the recording is
    url: str | None = None  #: the web viewer's URL, with ``serve``
    #: the recording's :class:`telerecon.sinks.Sink`; with ``serve`` it serves until
    #: ``sink.stop()`` or the end of the process
    sink: Any = None

    @property
    def serving(self) -> bool:
        """Whether the web viewer is still being served."""
        return self.sink is not None and self.sink.serving

    def stop(self) -> None:
        """Stop serving the web viewer (with ``serve``); no-op otherwise."""
        if self.sink is not None:
            self.sink.stop()


def run(source: str | Config | Scenario | dict[str, Config],
        overrides: dict[str, Any] | None = None, *, viewer: Viewer | None = None,
        chunk: int | None = None, cache: RemoteCache | str | None = None,
        on_chunk: ChunkCallback | None = None, name: str | None = None,
        keep: bool = True) -> list[CaseResult]:
    """Run every case of a scenario; return one :class:`CaseResult` per case.

    ``source`` is a preset name, a TOML path, a Config, a Scenario, or a dict
    ``{label: Config}`` of cases to run side by side (one recording, one plant
    run for the cases that share a remote config).

    Each result holds the remote trajectory (``.remote``: t, q, qd, tau,
    tau_hat, ...), what the local side had and made (``.local``: valid, q_d,
    age, x1[method], x2[method]) as (N,) / (N, n) arrays, and ``.metrics``.
    With a ``viewer`` the run is logged to Rerun as it goes.  ``keep=False``
    keeps only the metrics (``.remote`` and ``.local`` are None): memory is
    then independent of the run's length.  A run whose trajectories would not
    fit in memory is refused up front with an estimate (:class:`ConfigError`).
    """
    from telerecon.engine import Case

    if isinstance(source, dict):
        cases = [Case(label, {}, apply_overrides(cfg, overrides or {}))
                 for label, cfg in source.items()]
        return run_logged(Scenario(name or "cases", "", cases[0].config), viewer=viewer,
                          chunk=chunk, cache=cache, on_chunk=on_chunk, cases=cases,
                          keep=keep).results
    return run_logged(scenario(source, overrides, name), viewer=viewer, chunk=chunk,
                      cache=cache, on_chunk=on_chunk, keep=keep).results


def run_logged(sc: Scenario, *, viewer: Viewer | None = None, chunk: int | None = None,
               cache: RemoteCache | str | None = None,
               on_chunk: ChunkCallback | None = None,
               on_open: Callable[[Run], None] | None = None,
               cases: list[Case] | None = None, keep: bool = True) -> Run:
    """:func:`run` with the details the command line reports (timing, sink, URL)."""
    from telerecon.engine import RemoteCache, run_cases, scenario_cases

    viewer = viewer or Viewer()
    cases = cases if cases is not None else scenario_cases(sc)
    save, spawn = viewer.save, viewer.spawn
    if spawn:  # the sinks import Rerun (0.5 s): a headless run never loads them
        from telerecon.sinks import has_display
    if spawn and not has_display():
        save = viewer.fallback_save or fresh_recording(sc.name)
        spawn = False
        print(f"telerecon: no display for --spawn; saving to {save} instead", file=sys.stderr)
    live = spawn or viewer.serve or viewer.connect is not None
    if chunk is None and viewer.realtime:
        chunk = LIVE_CHUNK
    elif chunk is None and live:
        chunk = LIVE_BATCH
    logger = None
    callbacks = [] if on_chunk is None else [on_chunk]
    info = Run([], 0.0)
    ok = False
    # from the moment a sink exists, whatever stops the run (an error, Ctrl-C, SIGTERM)
    # closes it: a recording being written is removed, a served viewer is stopped
    try:
        if save or spawn or viewer.serve or viewer.connect:
            from telerecon.rrlog import RerunLogger, blueprint, joint_names
            from telerecon.sinks import Sink

            sink = Sink(sc.name, save=save, spawn=spawn, serve=viewer.serve,
                        connect=viewer.connect, web_port=viewer.web_port,
                        grpc_port=viewer.grpc_port, bind=viewer.bind)
            info.sink = sink
            rec = sink.open(blueprint(cases, joint_names(cases[0].config)))
            info.url = sink.url
            every = sorted({c.config.log.every for c in cases})
            if save and every != [1]:
                e = "/".join(map(str, every))
                sink.detail = f"one step in {e} kept: log.every = {e}"
            logger = RerunLogger(rec, cases, interval_s=LIVE_INTERVAL_S if live else None)
            callbacks.insert(0, logger.on_chunk)
            size = logger.estimated_bytes()
            if size > RECORDING_WARN_BYTES:
                every = max(c.config.log.every for c in cases)
                print(f"telerecon: this recording will hold about {size / 1e9:.1f} GB "
                      f"(log.every = {every}); --set log.every="
                      f"{math.ceil(every * size / 1e9)} keeps it near 1 GB", file=sys.stderr)
        if on_open is not None:
            on_open(info)
        if viewer.realtime:
            pacer = Pacer(sc.config.sim.dt)

            def pace(i, start, remote, local):
                if i == len(cases) - 1:
                    pacer.wait(start + len(remote.t))

            callbacks.append(pace)

        def each(i, start, remote, local):
            for cb in callbacks:
                cb(i, start, remote, local)

        if isinstance(cache, str):
            cache = RemoteCache(cache)
        t0 = time.perf_counter()
        results = run_cases(cases, chunk, each if callbacks else None, cache, keep=keep)
        if logger is not None:
            logger.flush()
            # the legends move to the corners the curves left free, now that they are known
            rec.send_blueprint(logger.final_blueprint())
        ok = True
    finally:
        info.where = info.sink.close(ok) if info.sink is not None else None
    info.results = results
    info.elapsed_s = time.perf_counter() - t0
    return info


@dataclass
class SweepPlan:
    """A sweep ready to run: its tasks (one plant trajectory each) and where rows go."""

    scenario: Scenario
    tasks: list
    swept: list[str]
    store: Any  #: the :class:`telerecon.sweeps.ResultStore` of ``out``
    workers: int
    executor: str
    scheduler: str | None
    csv: str | None

    @property
    def total(self) -> int:
        """Cases in the sweep (rows are cases times methods)."""
        from telerecon import sweeps as sw

        return sw.total_cases(self.tasks)

    def run(self, progress=None) -> int:
        """Run what is not in the results yet; return how many tasks ran now."""
        from telerecon import sweeps as sw

        return sw.run_sweep(self.tasks, self.swept, self.scenario.config.local.methods,
                            self.store, workers=self.workers, executor=self.executor,
                            scheduler=self.scheduler, progress=progress)

    def write_csv(self) -> None:
        """Write every row so far to ``csv``, if one was asked for and any part is there."""
        from telerecon import sweeps as sw

        if self.csv and any(self.store.path.glob("part-*.parquet")):
            sw.write_csv(self.store.path, Path(self.csv))

    def table(self):
        """The results so far, as a pyarrow Table."""
        from telerecon import sweeps as sw

        return sw.read_results(self.store.path)


def plan_sweep(source: str | Config | Scenario, grid: dict[str, Iterable[Any]] | None = None,
               *, out: str, seeds: int | None = None, workers: int = 1,
               executor: str = "local", scheduler: str | None = None,
               overrides: dict[str, Any] | None = None, csv: str | None = None) -> SweepPlan:
    """Check a sweep's arguments and expand it into tasks, without running anything.

    :func:`sweep` runs the plan; the command line shows its size first.
    """
    from telerecon import sweeps as sw

    sets = dict(overrides or {})
    grid = {k: list(v) for k, v in (grid or {}).items()}
    both = set(sets) & set(grid)
    if both:
        raise ConfigError(f"{sorted(both)[0]} is both --set and --grid")
    if workers < 1:
        raise ConfigError("--workers must be at least 1")
    if executor not in ("local", "dask"):
        raise ConfigError(f"the executor is 'local' or 'dask', got {executor!r}")
    if scheduler and executor != "dask":
        raise ConfigError("--scheduler goes with --executor dask")
    if csv and not csv.endswith(".csv"):
        raise ConfigError(f"--csv expects a .csv file name, got {csv!r}")
    # a preset's [cases] may hold invalid values: in a sweep each is a failed row
    sc = (load_scenario(source, sets, validate_cases=False) if isinstance(source, str)
          else scenario(source, sets))
    tasks = sw.group(sw.expand(sc, grid, seeds))
    label = source if isinstance(source, str) else sc.name
    store = sw.ResultStore(out, sw.manifest(label, sets, grid, seeds))
    return SweepPlan(sc, tasks, sw.swept_keys(sc, grid, seeds), store, workers, executor,
                     scheduler, csv)


def sweep(source: str | Config | Scenario, grid: dict[str, Iterable[Any]] | None = None, *,
          out: str, seeds: int | None = None, workers: int = 1, executor: str = "local",
          scheduler: str | None = None, overrides: dict[str, Any] | None = None,
          csv: str | None = None, progress: bool = False):
    """Run a grid of cases headless into a resumable Parquet results directory.

    ``grid`` maps dotted keys to values (their Cartesian product, times the
    preset's own ``[cases]`` and ``seeds``).  Returns the results as a pyarrow
    Table, one row per case and method.
    """
    from telerecon import sweeps as sw

    plan = plan_sweep(source, grid, out=out, seeds=seeds, workers=workers, executor=executor,
                      scheduler=scheduler, overrides=overrides, csv=csv)
    plan.run(sw.Progress(plan.total) if progress else None)
    plan.write_csv()
    return plan.table()


# ---------------------------------------------------------------------- scripts


def add_viewer_args(parser: argparse.ArgumentParser) -> None:
    """The standard viewer flags of every telerecon script and of ``telerecon run``."""
    sink = parser.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="FILE.rrd", help="save the Rerun recording to a file")
    sink.add_argument("--headless", action="store_true", help="no viewer and no recording")
    sink.add_argument("--spawn", action="store_true", help="open the Rerun viewer (falls back "
                      "to saving a file when there is no display)")
    sink.add_argument("--serve", action="store_true", help="serve the web viewer (on "
                      "127.0.0.1 unless --bind says otherwise) until Ctrl-C")
    sink.add_argument("--connect", metavar="URL", help="stream to a running viewer, "
                      "e.g. rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--web-port", type=int, default=9090, help="web viewer port (--serve)")
    parser.add_argument("--grpc-port", type=int, default=9876,
                        help="port of the data stream the web viewer reads (--serve)")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDRESS",
                        help="address --serve listens on (default 127.0.0.1, this machine "
                        "only; 0.0.0.0 for every interface)")
    parser.add_argument("--realtime", action="store_true",
                        help="pace the run to wall-clock time (a 100 s scenario takes 100 s)")


def script_args(doc: str) -> tuple[argparse.Namespace, dict[str, Any]]:
    """A scenario script's command line: the viewer flags and ``--set KEY=VALUE``.

    Returns the parsed arguments and the ``--set`` overrides as a dict.  Bad
    input (an unknown key, a bad value, a missing file) then ends the script
    with one line on stderr and exit status 2, as the command line does.
    """
    from telerecon.config import parse_set

    sys.excepthook = _one_line_errors
    p = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set sim.gravity=0")
    add_viewer_args(p)
    args = p.parse_args()
    return args, parse_set(args.overrides)


def _one_line_errors(kind, exc, tb):
    if issubclass(kind, ConfigError | FileNotFoundError):
        print(f"{Path(sys.argv[0]).name}: error: {exc}", file=sys.stderr, flush=True)
        os._exit(2)  # nothing has been written yet: bad input fails before any work
    sys.__excepthook__(kind, exc, tb)


def viewer_from_args(args: argparse.Namespace, name: str) -> Viewer:
    """The :class:`Viewer` the flags ask for.

    With none of them: the native viewer where there is a display, else nothing
    is recorded, said on stderr (a run leaves a file only when asked: ``--save``,
    or ``--spawn`` without a display, which saves a new file under
    ``recordings/``, :func:`fresh_recording`).
    Flags that cannot work (a port out of range, a bind address that is not
    one, a URL that is not a viewer's) are a :class:`ConfigError` here,
    before anything runs.
    """
    import ipaddress

    from telerecon.sinks import check_connect_url, check_port, has_display

    if args.save is not None and not args.save.endswith(".rrd"):
        raise ConfigError(f"--save expects a .rrd file name, got {cut(args.save)!r}")
    check_port(args.web_port, "--web-port")
    check_port(args.grpc_port, "--grpc-port")
    try:
        ipaddress.ip_address(args.bind)
    except ValueError:
        raise ConfigError(f"--bind expects an IP address such as 127.0.0.1, got "
                          f"{cut(args.bind)!r}") from None
    if args.connect is not None:
        check_connect_url(args.connect)
    if args.serve:
        import atexit

        atexit.register(_serve_at_exit)
    v = Viewer(save=args.save, spawn=args.spawn, serve=args.serve, connect=args.connect,
               web_port=args.web_port, grpc_port=args.grpc_port, bind=args.bind,
               realtime=args.realtime)
    if not (v.any or args.headless):
        if has_display():
            v.spawn = True
        else:
            print("telerecon: no display and no viewer flag: nothing recorded (--save "
                  "FILE.rrd keeps the recording, --serve serves the web viewer)",
                  file=sys.stderr)
    return v


def _serve_at_exit() -> None:
    """A script run with ``--serve``: at its end, keep serving until Ctrl-C or SIGTERM.

    Without this the server would stop with the script, and a viewer opened
    after a short run would find nothing.  (``telerecon run`` stops its own
    server first, so this finds nothing to wait for.)
    """
    from telerecon.sinks import serving, wait_for_stop

    up = serving()
    if not up:
        return
    for s in up:
        print(f"{Path(sys.argv[0]).name}: serving the web viewer at {s.url} (Ctrl-C to stop)",
              file=sys.stderr, flush=True)
    try:
        wait_for_stop(lambda: bool(serving()))
    finally:
        for s in up:
            s.stop()
