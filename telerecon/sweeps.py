"""Headless sweeps: a grid of config values, run on all cores or a Dask cluster.

A sweep is the Cartesian product of a scenario's own ``[cases]``, the
``--grid`` keys and ``--seeds``.  Cases that share a plant trajectory (the
same :func:`~telerecon.cache.remote_key`) form one *task*, so the robot is
simulated once per task however many delays, gains or methods observe it.

Results are a directory of Parquet parts, one per finished task, each written
under a temporary name and renamed when complete.  A sweep started again with
the same arguments skips the tasks whose part exists, so a killed sweep
resumes with no duplicate rows.  ``_sweep.json`` in the directory records the
arguments; a different sweep into the same directory is refused.  Its name
starts with ``_``, and the temporary parts' with ``.``, so every Parquet
dataset reader skips them, as it skips ``_common_metadata``: the directory
opens with ``pandas.read_parquet(dir)``, ``pyarrow.parquet.read_table(dir)``,
``pyarrow.dataset.dataset(dir)``, ``polars.read_parquet(dir + "/*.parquet")``
and duckdb's ``read_parquet('dir/*.parquet')``.  (A directory written before
the rename holds ``sweep.json``; resuming into it renames that file.)  Every
part has the one schema of :func:`result_schema`, so a column that is all
null in one part (no divergence, a failed case) keeps its real type.

Each row is one (case, method): the swept keys by their dotted names,
``seed``, ``method``, the metrics of ``run --json`` (``ise_q``, ``ise_qd``,
``peak_q_err``, ``diverged``, ``diverged_at``, and the SMDO's
``tau_rel_rmse``, ``tau_rel_rmse_settled``), ``elapsed_s`` (the task's wall
time shared over its cases), ``status`` (``ok``, ``diverged``, ``failed``) and
``error``.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from telerecon.config import (
    Config,
    ConfigError,
    Scenario,
    apply_overrides,
    cut,
    parse_value,
    valid_keys,
)
from telerecon.files import atomic_path, atomic_write_text
from telerecon.supervisor import die_with_parent

METRIC_COLUMNS = ["ise_q", "ise_qd", "peak_q_err", "diverged", "diverged_at"]
SMDO_COLUMNS = ["tau_rel_rmse", "tau_rel_rmse_settled"]
#: the sweep's arguments; a leading ``_`` keeps it out of every Parquet dataset reader
MANIFEST = "_sweep.json"
#: its name before it moved out of the readers' way: renamed on resume
LEGACY_MANIFEST = "sweep.json"
#: a row's columns besides the swept keys, in order (see :func:`result_schema`)
ROW_COLUMNS = ["seed", "method", "case", "case_id", *METRIC_COLUMNS, *SMDO_COLUMNS,
               "elapsed_s", "status", "error"]


# ---------------------------------------------------------------------- the grid


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["channel.delay=0.5,1", "local.Kp=1:5:2"]`` to ``{key: [values]}``.

    ``START:STOP:STEP`` includes STOP when it lies on the grid (within 1e-9 of
    a step), so ``0.25:4:0.25`` is the 16 values 0.25 ... 4.
    """
    grid: dict[str, list[Any]] = {}
    keys = valid_keys()
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise ConfigError(f"--grid expects KEY=V1,V2,... or KEY=START:STOP:STEP, got {item!r}")
        if key not in keys:
            from telerecon.config import _unknown

            raise _unknown(key, keys)
        if key in grid:
            raise ConfigError(f"--grid names {key} twice")
        if ":" in text and not text.strip().startswith(("[", '"', "'")):
            parts = text.split(":")
            if len(parts) != 3:
                raise ConfigError(f"--grid {key}: a range is START:STOP:STEP, got {text!r}")
            try:
                start, stop, step = (float(p) for p in parts)
            except ValueError:
                raise ConfigError(f"--grid {key}: START:STOP:STEP must be numbers, "
                                  f"got {text!r}") from None
            if not all(math.isfinite(v) for v in (start, stop, step)) or step <= 0 \
                    or stop < start:
                raise ConfigError(f"--grid {key}: need START <= STOP and STEP > 0, got {text!r}")
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            if n > 100_000:
                raise ConfigError(f"--grid {key}: {n} values is too many")
            # round to the step's decimals so 0.1 * 3 is 0.3, as a user typed it
            digits = max(0, -int(math.floor(math.log10(step))) + 6)
            grid[key] = [round(start + i * step, digits) for i in range(n)]
        else:
            grid[key] = [parse_value(v) for v in text.split(",") if v.strip()]
        if not grid[key]:
            raise ConfigError(f"--grid {key}: no values")
    return grid


@dataclass
class SweepCase:
    """One point of the grid."""

    case_id: str  #: stable id from the overrides
    overrides: dict[str, Any]  #: dotted key -> value (grid, scenario cases and seed)
    config: Config | None  #: None when the overrides are invalid
    error: str | None = None
    seed: int | None = None  #: sim.seed of the case, also when the overrides are invalid


def _case_id(overrides: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(overrides, sort_keys=True).encode()).hexdigest()[:16]


def expand(scenario: Scenario, grid: dict[str, list[Any]], seeds: int | None) -> list[SweepCase]:
    """Every case of the sweep, in a stable order."""
    axes: dict[str, list[Any]] = dict(scenario.cases)
    for k, v in grid.items():
        axes[k] = v  # the command line wins over the preset's own cases
    if seeds is not None:
        if seeds < 1:
            raise ConfigError("--seeds must be at least 1")
        base = scenario.config.sim.seed
        axes["sim.seed"] = [base + i for i in range(seeds)]
    keys = list(axes)
    out = []
    for values in itertools.product(*(axes[k] for k in keys)) if keys else [()]:
        overrides = dict(zip(keys, values, strict=True))
        try:
            cfg, err = apply_overrides(scenario.config, overrides), None
        except ConfigError as e:
            cfg, err = None, str(e)
        seed = overrides.get("sim.seed", scenario.config.sim.seed)
        if isinstance(seed, bool) or not isinstance(seed, int):
            seed = None  # an invalid seed is that row's error, not a seed
        out.append(SweepCase(_case_id(overrides), overrides, cfg, err, seed))
    return out


@dataclass
class Task:
    """Cases that share one plant trajectory (or one invalid case)."""

    task_id: str
    cases: list[SweepCase] = field(default_factory=list)


def group(cases: list[SweepCase]) -> list[Task]:
    """Tasks in first-appearance order; each invalid case is a task of its own."""
    from telerecon.cache import remote_key

    tasks: dict[str, Task] = {}
    for c in cases:
        key = c.case_id if c.config is None else remote_key(c.config)
        tasks.setdefault(key, Task("")).cases.append(c)
    for t in tasks.values():
        t.task_id = hashlib.sha256(",".join(c.case_id for c in t.cases).encode()).hexdigest()[:16]
    return list(tasks.values())


# ---------------------------------------------------------------------- running


def _config_value(cfg: Config, key: str) -> Any:
    return functools.reduce(getattr, key.split("."), cfg)


def column_kinds(cases: list[SweepCase], swept: list[str]) -> dict[str, str]:
    """One type per swept column, so every part of a sweep has the same schema.

    The type is the config field's: a value of a valid case is taken as the
    config holds it (``local.Kp=1,5`` is a float column), an invalid case's as
    typed.  Numbers stay numbers (``float``, or ``int`` when all are
    integers); lists and tables are JSON text; a column that mixes kinds
    (``0.5,-1,abc``) is written as text throughout.
    """
    kinds = {}
    for k in swept:
        vals = [c.overrides[k] if c.config is None else _config_value(c.config, k)
                for c in cases if k in c.overrides]
        if vals and all(isinstance(v, bool) for v in vals):
            kinds[k] = "bool"
        elif vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            kinds[k] = "int"
        elif vals and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            kinds[k] = "float"
        else:
            kinds[k] = "str"
    return kinds


def _cell(value: Any, kind: str) -> Any:
    if value is None:
        return None
    if kind == "float":
        return float(value)
    if kind == "str":
        return value if isinstance(value, str) else json.dumps(value)
    return value


def _rows_for(case: SweepCase, swept: list[str], kinds: dict[str, str], methods: list[str],
              metrics: dict | None, elapsed: float, error: str | None,
              label: str) -> list[dict[str, Any]]:
    rows = []
    for m in methods:
        row: dict[str, Any] = {k: _cell(case.overrides.get(k), kinds[k]) for k in swept}
        row["seed"] = case.seed
        row["method"] = m
        row["case"] = label
        row["case_id"] = case.case_id
        met = (metrics or {}).get(m, {})
        for col in METRIC_COLUMNS:
            row[col] = met.get(col)
        sm = (metrics or {}).get("smdo", {})
        for col in SMDO_COLUMNS:
            row[col] = sm.get(col)
        row["elapsed_s"] = elapsed
        if error is not None:
            row["status"], row["error"] = "failed", error
        elif met.get("failed"):  # this method's observer failed; the others of the case did not
            row["status"], row["error"] = "failed", met["failed"]
        else:
            row["status"] = "diverged" if met.get("diverged") else "ok"
            row["error"] = None
        rows.append(row)
    return rows


def run_task(task: Task, swept: list[str], kinds: dict[str, str], methods_fallback: list[str],
             threads: bool = False) -> list[dict[str, Any]]:
    """Run one task; never raises for a case's own failure (that is a row).

    ``threads=False`` keeps the task on one core: the sweep's workers are the
    parallelism.
    """
    from telerecon.engine import Case, run_cases

    t0 = time.perf_counter()
    good = [c for c in task.cases if c.config is not None]
    rows: list[dict[str, Any]] = []
    results: dict[str, Any] = {}
    error = None
    if good:
        try:
            res = run_cases([Case(",".join(f"{k}={v}" for k, v in c.overrides.items()),
                                  c.overrides, c.config) for c in good], threads=threads,
                            keep=False)  # rows need only the metrics: memory independent of T
            results = {c.case_id: r for c, r in zip(good, res, strict=True)}
        except Exception as e:  # noqa: BLE001 - a crash of one task is a result, not the end
            error = f"{type(e).__name__}: {e}"
    elapsed = (time.perf_counter() - t0) / max(1, len(task.cases))
    for c in task.cases:
        label = ",".join(f"{k}={v}" for k, v in c.overrides.items())
        methods = c.config.local.methods if c.config is not None else methods_fallback
        if c.config is None:
            rows += _rows_for(c, swept, kinds, methods, None, elapsed, c.error, label)
        elif error is not None:
            rows += _rows_for(c, swept, kinds, methods, None, elapsed, error, label)
        else:
            rows += _rows_for(c, swept, kinds, methods, results[c.case_id].metrics, elapsed,
                              None, label)
    return rows


# ---------------------------------------------------------------------- storage


_ARROW_KINDS = {"bool": "bool_", "int": "int64", "float": "float64", "str": "string"}


def result_schema(swept: list[str], kinds: dict[str, str]):
    """The one pyarrow schema of every part of a sweep: swept keys, then :data:`ROW_COLUMNS`.

    Written explicitly rather than inferred from the rows, so a part whose
    ``diverged_at`` or ``error`` is all null still has a float or string
    column, and the parts form one dataset for every reader.
    """
    import pyarrow as pa

    floats = pa.list_(pa.float64())
    fixed = {"seed": pa.int64(), "method": pa.string(), "case": pa.string(),
             "case_id": pa.string(), "ise_q": pa.float64(), "ise_qd": pa.float64(),
             "peak_q_err": pa.float64(), "diverged": pa.bool_(), "diverged_at": pa.float64(),
             "tau_rel_rmse": floats, "tau_rel_rmse_settled": floats,
             "elapsed_s": pa.float64(), "status": pa.string(), "error": pa.string()}
    assert list(fixed) == ROW_COLUMNS
    return pa.schema([pa.field(k, getattr(pa, _ARROW_KINDS[kinds[k]])()) for k in swept]
                     + [pa.field(k, t) for k, t in fixed.items()])


class ResultStore:
    """A directory of Parquet parts, one per task, written atomically.

    Nothing is created until :meth:`open` (called when the sweep starts to
    run, after its executor is up): a sweep refused before it starts leaves no
    directory, manifest or part behind.
    """

    def __init__(self, path: str | os.PathLike, manifest: dict[str, Any]) -> None:
        self.path = Path(path)
        self.manifest = manifest
        self.schema = None  #: set by :func:`run_sweep` (see :func:`result_schema`)
        try:
            if self.path.exists() and not self.path.is_dir():
                raise ConfigError(f"--out {self.path} exists and is not a results directory")
            found = [n for n in (MANIFEST, LEGACY_MANIFEST) if (self.path / n).is_file()]
        except OSError as e:  # a name too long, a folder we may not look into
            raise ConfigError(f"--out {str(self.path)[:300]}: {e.strerror or e}") from None
        if found:  # the new name wins if, oddly, both are there
            m = self.path / found[0]
            try:
                old = json.loads(m.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, ValueError) as e:
                raise ConfigError(f"{m} is not a sweep manifest ({e})") from None
            if old != manifest:
                raise ConfigError(f"{self.path} holds the results of a different sweep; "
                                  "use another --out or remove it")

    def open(self) -> None:
        """Create the directory and its manifest; drop what a killed sweep half wrote."""
        m = self.path / MANIFEST
        if not m.is_file():
            try:
                self.path.mkdir(parents=True, exist_ok=True)
                legacy = self.path / LEGACY_MANIFEST
                if legacy.is_file():
                    os.replace(legacy, m)  # checked equal in __init__; out of the readers' way
                else:
                    atomic_write_text(m, json.dumps(self.manifest, indent=1, sort_keys=True))
            except OSError as e:  # /proc, /sys, a read-only disk: nothing has run yet
                raise ConfigError(f"--out {str(self.path)[:300]}: cannot write there "
                                  f"({e.strerror or e})") from None
        for stale in self.path.glob(".*.partial*"):
            stale.unlink()  # a part a killed sweep was writing: redone below

    def part(self, task_id: str) -> Path:
        return self.path / f"part-{task_id}.parquet"

    def done(self, task_id: str) -> bool:
        return self.part(task_id).is_file()

    def write(self, task_id: str, rows: list[dict[str, Any]]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.open()
        table = pa.Table.from_pylist(rows, schema=self.schema)
        with atomic_path(self.part(task_id)) as tmp:
            pq.write_table(table, tmp)


#: the columns that make a Parquet file telerecon sweep results
_REQUIRED = ("method", "status", "ise_q")


def _read_part(f: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(f)
    except (pa.ArrowException, OSError) as e:
        raise ConfigError(f"{f} is not a Parquet file of sweep results "
                          f"({str(e).splitlines()[0][:200]})") from None


def read_results(path: str | os.PathLike):
    """All rows of a results directory (or a single Parquet file) as a pyarrow Table.

    Anything else (a TOML, CSV or Rerun file, a Parquet file of other data) is
    a :class:`ConfigError` that says what it is not.
    """
    import pyarrow as pa

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no results at {p}")
    if p.is_file():
        table = _read_part(p)
    else:
        parts = sorted(p.glob("part-*.parquet"))
        if not parts:
            raise ConfigError(f"{p} holds no finished results yet")
        # permissive: a directory written before the explicit schema may have null columns
        table = pa.concat_tables([_read_part(f) for f in parts], promote_options="permissive")
    missing = [c for c in _REQUIRED if c not in table.column_names]
    if missing:
        raise ConfigError(f"{p} is not telerecon sweep results (no column "
                          f"{', '.join(repr(c) for c in missing)})")
    return table


# ---------------------------------------------------------------------- executors


class Progress:
    """Cases done / total, rate and ETA: a bar on a terminal, periodic lines otherwise."""

    def __init__(self, total: int, stream=None, every_s: float = 5.0) -> None:
        self.total, self.done = total, 0
        self.stream = sys.stderr if stream is None else stream  # the one in use now
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.every_s = every_s
        self._last = 0.0

    def advance(self, n: int, skipped: bool = False) -> None:
        self.done += n
        if skipped:
            self.t0 = time.perf_counter()  # the rate counts the work done now
            self._skipped = getattr(self, "_skipped", 0) + n
        self._show()

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        fresh = self.done - getattr(self, "_skipped", 0)
        rate = fresh / el if el > 0 else 0.0
        left = self.total - self.done
        eta = f"{left / rate:.0f} s" if rate > 0 else "?"
        return f"{self.done}/{self.total} cases  {rate:.2f} cases/s  ETA {eta}"

    def _show(self, final: bool = False) -> None:
        if self.tty:
            width = 30
            fill = int(width * self.done / max(1, self.total))
            self.stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {self.line()}   ")
            if final:
                self.stream.write("\n")
            self.stream.flush()
        else:
            now = time.perf_counter()
            if final or now - self._last >= self.every_s:
                self._last = now
                print(f"sweep: {self.line()}", file=self.stream, flush=True)

    def finish(self) -> None:
        self._show(final=True)


def _warm_up() -> None:
    """Load every compiled kernel in this process (from numba's disk cache)."""
    from telerecon.config import Config
    from telerecon.engine import Case, run_cases

    run_cases([Case("", {}, apply_overrides(Config(), {"sim.T": 0.01, "channel.delay": 0.0}))])


#: how often a worker checks that its parent is alive where the OS cannot tell it (s)
PARENT_POLL_S = 0.5


def _watch_parent(parent: int) -> None:
    """End this worker once ``parent`` is gone (it is re-parented, so getppid changes)."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int, deathsig: bool = True) -> None:
    """Make a pool worker die with the sweep that started it.

    A SIGKILLed sweep runs no cleanup, so its workers would live on under
    init, computing rows nobody writes.  On Linux the kernel sends them
    SIGKILL when the parent dies (PR_SET_PDEATHSIG, through
    :func:`~telerecon.supervisor.die_with_parent`); everywhere a daemon thread
    also polls the parent.  Ctrl-C is the parent's to handle: it stops the
    workers itself, so they ignore SIGINT instead of each printing a traceback.
    ``deathsig=False`` leaves the thread alone (to test it).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if deathsig:  # no prctl (not Linux): the thread below still watches
        die_with_parent(parent, signal.SIGKILL)
    elif os.getppid() != parent:  # the parent died before this worker started
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="telerecon-watch-parent").start()


def _local_executor(workers: int):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    # Where fork exists, workers are forked from this process once its kernels
    # are loaded, so they start warm instead of importing and loading again
    # (about a second each).  The parent has started no threads and holds no
    # MuJoCo state the workers use.  Elsewhere, spawn.
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    if method == "fork":
        _warm_up()
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(method),
                               initializer=_worker_init, initargs=(os.getpid(),))


def _stop_pool(pool) -> None:
    """Cancel what has not started and end the workers now, not after their tasks.

    ``shutdown(cancel_futures=True)`` alone waits for the running tasks (a
    task can take seconds), and so does the interpreter's exit; a Ctrl-C
    must not.  What is done is already written, part by part.
    """
    # Not future.cancel() first: the pool's manager thread then fails the cancelled
    # futures of the broken pool with a traceback (CPython 3.11).  Ending the workers
    # breaks the pool, which fails every pending future itself.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=1.0)
        if p.is_alive():
            p.kill()
    pool.shutdown(wait=True)


def check_dask(scheduler: str | None) -> None:
    """Refuse ``--executor dask`` now, before anything runs or is written, if it cannot work.

    Without the extra, or with a scheduler that refuses connections, this is
    a one-line :class:`ConfigError` (Dask itself would retry for its timeout).
    """
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError("--executor dask needs the 'dask' extra: pip install -e '.[dask]'"
                          ) from None
    if scheduler:
        _check_scheduler(scheduler)


def _check_scheduler(scheduler: str) -> None:
    """A tcp:// scheduler that refuses connections fails now, not after Dask's retries."""
    import socket
    from urllib.parse import urlsplit

    u = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    try:
        host, port = u.hostname, u.port
    except ValueError:
        raise ConfigError(f"--scheduler {cut(scheduler)!r}: not an address "
                          "like tcp://HOST:8786") from None
    if u.scheme not in ("tcp", "tls"):
        return  # another of Dask's transports (inproc, ucx, ws): Dask's own check, below
    if not host:
        raise ConfigError(f"--scheduler {cut(scheduler)!r}: not an address like "
                          "tcp://HOST:8786")
    try:
        with socket.create_connection((host, port or 8786), timeout=5):
            pass
    except OSError as e:
        raise ConfigError(f"--scheduler {cut(scheduler)}: cannot reach a Dask scheduler "
                          f"({e.strerror or e})") from None


def _dask_client(scheduler: str | None, workers: int):
    check_dask(scheduler)
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:  # reachable, but not a scheduler
            raise ConfigError(f"--scheduler {cut(scheduler)}: no Dask scheduler answered "
                              f"({str(e).splitlines()[0][:200]})") from None
    # The cluster's processes inherit SIGINT ignored (a disposition survives exec; a
    # signal mask does not survive multiprocessing's spawn).  So a Ctrl-C reaches this
    # process only and _end_cluster ends them; a worker that died of it instead would
    # leave this process waiting for results no one computes.  The cost: a Ctrl-C in
    # the second the cluster takes to start is not seen.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    # the workers' scratch space (Dask's default: ./dask-scratch-space, left behind in
    # the user's folder) in a temporary folder, removed by _remove_scratch once closed
    # (Dask's temporary-directory too: the scheduler makes its own scratch space from it)
    scratch = tempfile.mkdtemp(prefix="telerecon-dask-")
    try:
        with dask.config.set({"temporary-directory": scratch}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, local_directory=scratch)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    cluster.telerecon_scratch = scratch
    return Client(cluster), cluster


def _remove_scratch(cluster) -> None:
    """Remove the closed LocalCluster's temporary scratch folder (see _dask_client)."""
    scratch = getattr(cluster, "telerecon_scratch", None)
    if scratch:
        shutil.rmtree(scratch, ignore_errors=True)


def _end_cluster(cluster) -> None:
    """Kill a LocalCluster's processes now: closing it politely waits seconds for busy workers."""
    import psutil  # a dependency of distributed

    pids = set()
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(nanny, "process", None), "pid", None)
        if pid:
            pids.add(pid)
    for pid in pids:
        try:
            procs = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
        except psutil.NoSuchProcess:
            continue
        for p in procs:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass


def run_sweep(tasks: list[Task], swept: list[str], methods: list[str], store: ResultStore, *,
              workers: int = 1, executor: str = "local", scheduler: str | None = None,
              progress: Progress | None = None,
              on_rows: Callable[[list[dict[str, Any]]], None] | None = None) -> int:
    """Run the tasks not yet in ``store``; return the number of tasks run now."""
    todo = [t for t in tasks if not store.done(t.task_id)]
    kinds = column_kinds([c for t in tasks for c in t.cases], swept)
    store.schema = result_schema(swept, kinds)
    if progress is not None:
        progress.advance(sum(len(t.cases) for t in tasks if store.done(t.task_id)), True)

    def finished(task: Task, rows: list[dict[str, Any]]) -> None:
        store.write(task.task_id, rows)
        if on_rows is not None:
            on_rows(rows)
        if progress is not None:
            progress.advance(len(task.cases))

    if not todo:
        return 0
    if executor == "dask":
        client, cluster = _dask_client(scheduler, workers)
        try:
            store.open()  # only now: a scheduler that is not there leaves nothing behind
            from distributed import as_completed

            futures: dict = {}
            futures = {client.submit(run_task, t, swept, kinds, methods, pure=False): t
                       for t in todo}
            try:
                for fut in as_completed(futures):
                    finished(futures[fut], fut.result())
            except BaseException:
                if cluster is not None:  # first: its workers got the Ctrl-C too
                    _end_cluster(cluster)
                client.cancel(list(futures))
                raise
        finally:
            client.close()
            if cluster is not None:
                try:
                    cluster.close()
                finally:
                    _remove_scratch(cluster)
    elif workers <= 1:
        store.open()
        for t in todo:
            finished(t, run_task(t, swept, kinds, methods))
    else:
        from concurrent.futures import as_completed as cf_completed

        store.open()
        pool = _local_executor(workers)
        futs: dict = {}
        try:
            futs = {pool.submit(run_task, t, swept, kinds, methods): t for t in todo}
            for fut in cf_completed(futs):
                finished(futs[fut], fut.result())
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)
    return len(todo)


def check_writable(path: str | os.PathLike, flag: str) -> None:
    """Refuse a ``flag`` file that cannot be written, before the sweep runs and not after.

    A probe file is written and removed in the nearest folder that exists.
    """
    p = Path(path)
    try:
        folder = next(a for a in p.absolute().parents if a.exists())
        if p.name and len(p.name.encode()) > 255:
            raise OSError(errno.ENAMETOOLONG, os.strerror(errno.ENAMETOOLONG))
        probe = folder / f".telerecon-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"{flag} {str(p)[:300]}: cannot write there ({e.strerror or e})"
                          ) from None


def write_csv(store_path: Path, csv_path: Path) -> None:
    """All finished rows as one CSV (lists as JSON), written atomically."""
    import pyarrow.csv as pcsv

    table = read_results(store_path)
    cols = {}
    for name in table.column_names:
        col = table.column(name)
        if str(col.type).startswith("list"):
            cols[name] = [json.dumps(v) if v is not None else None for v in col.to_pylist()]
        else:
            cols[name] = col
    import pyarrow as pa

    try:
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(csv_path) as tmp:
            pcsv.write_csv(pa.table(cols), tmp)
    except OSError as e:  # the Parquet results are written; only the copy failed
        raise ConfigError(f"--csv {str(csv_path)[:300]}: cannot write there "
                          f"({e.strerror or e}); the results are in {store_path}") from None


# ---------------------------------------------------------------------- summary


def manifest(scenario_arg: str, sets: dict[str, Any], grid: dict[str, list[Any]],
             seeds: int | None) -> dict[str, Any]:
    return {"scenario": scenario_arg, "set": sets, "grid": grid, "seeds": seeds}


def swept_keys(scenario: Scenario, grid: dict[str, list[Any]], seeds: int | None) -> list[str]:
    keys = list(dict.fromkeys([*scenario.cases, *grid]))
    if seeds is not None and "sim.seed" not in keys:
        keys.append("sim.seed")
    return [k for k in keys if k != "sim.seed"]


def total_cases(tasks: Iterable[Task]) -> int:
    return sum(len(t.cases) for t in tasks)
