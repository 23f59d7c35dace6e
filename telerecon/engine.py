"""The engine: wire remote -> channel -> local, in chunks, and score the result.

Data flows one way.  :class:`~telerecon.remote.pipeline.RemotePipeline`
(plant + SMDO) depends on nothing local, so its trajectory is computed once
per remote config and reused by every case that differs only in the channel
or the local side (:func:`run_cases` groups cases that way).
:class:`~telerecon.local.pipeline.LocalPipeline` (channel + observers)
consumes remote chunks.  Both are driven chunk by chunk; a batch run is a
single chunk and gives the same numbers bit for bit.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from telerecon.cache import RemoteCache, RemoteReplay, remote_key
from telerecon.config import Config, ConfigError, Scenario
from telerecon.local.observers import Observer, ObserverChunk
from telerecon.local.pipeline import LocalChunk, LocalPipeline
from telerecon.local.registry import BUILT_IN, IDENTIFYING
from telerecon.metrics import (
    MethodScore,
    ParamScore,
    SMDOScore,
    method_metrics,
    param_metrics,
    smdo_metrics,
)
from telerecon.remote.pipeline import RemoteChunk, RemotePipeline

__all__ = ["Case", "CaseResult", "ChunkCallback", "LocalChunk", "RemoteCache", "RemoteChunk",
           "STREAM_CHUNK", "chunk_sizes", "kept_bytes", "observe", "run_cases", "run_scenario",
           "scenario_cases", "score", "simulate_remote"]


def _built(stage, cfg: Config):
    """``stage(cfg)``, with a config that does not fit the robot as a :class:`ConfigError`.

    The local side goes through :func:`_local_pipeline`: a plug-in that cannot
    be built fails alone.
    """
    if stage is LocalPipeline:
        return _local_pipeline(cfg)
    return _stage(stage, cfg)


def _stage(stage, cfg: Config):
    try:
        return stage(cfg)
    except ConfigError:
        raise
    except ValueError as e:  # gains, a state or a model that do not fit the robot
        raise ConfigError(str(e)) from None


def chunk_sizes(total: int, chunk: int | None) -> Iterator[int]:
    """Split ``total`` steps into chunks of at most ``chunk`` (one chunk if None)."""
    chunk = total if not chunk else chunk
    done = 0
    while done < total:
        n = min(chunk, total - done)
        yield n
        done += n


# ------------------------------------------------- one method's fault fails that method only


class ObserverFault(Exception):
    """One method's observer raised or returned the wrong shape: only its own rows fail."""


def _checked_step(name: str, obs: Any, rx: dict, n: int, n_joints: int) -> ObserverChunk:
    """``obs.step(rx)``, with a fault or an output not (n, n_joints) as an :class:`ObserverFault`.

    A plug-in's bug must not end the other methods of its case, nor broadcast
    a (n,) or (n, 1) estimate into a plausible but wrong ISE.
    """
    from telerecon.local.registry import factory

    who = f"plug-in {name!r}" if factory(name) is not None else f"method {name!r}"
    try:
        out = obs.step(rx)
    except ObserverFault:
        raise
    except Exception as e:  # noqa: BLE001 - any bug of the method is its own failure
        raise ObserverFault(f"{who} raised {type(e).__name__}: {e}") from e
    want = (n, n_joints)
    try:
        x1 = np.asarray(out.x1, dtype=float)  # no copy for a float array
        x2 = np.asarray(out.x2, dtype=float)
    except (AttributeError, TypeError, ValueError) as e:
        raise ObserverFault(f"{who} returned {type(out).__name__}, not an ObserverChunk of "
                            f"float arrays x1, x2 ({e})") from None
    if x1.shape != want or x2.shape != want:
        raise ObserverFault(f"{who} returned x1 of shape {x1.shape} and x2 of shape "
                            f"{x2.shape}; expected {want} (samples, joints) each")
    params = getattr(out, "params", None)
    if params is not None:
        try:
            params = np.asarray(params, dtype=float)
        except (TypeError, ValueError) as e:
            raise ObserverFault(f"{who} returned params that are not a float array ({e})"
                                ) from None
        if params.ndim != 2 or len(params) != n:
            raise ObserverFault(f"{who} returned params of shape {params.shape}; expected "
                                f"({n}, parameters)")
    if x1 is out.x1 and x2 is out.x2 and params is getattr(out, "params", None):
        return out
    return ObserverChunk(x1=x1, x2=x2, params=params)


class _Broken:
    """Stands in for a plug-in whose factory raised: its first step fails with why."""

    def __init__(self, error: str) -> None:
        self.error = error

    def step(self, rx: dict) -> ObserverChunk:
        raise ObserverFault(self.error)


def _local_pipeline(cfg: Config) -> LocalPipeline:
    """The local side of ``cfg``; a plug-in whose factory raises fails alone, as in its step.

    The config itself may still be refused (a :class:`ConfigError` for the
    case): only when building the other methods alone succeeds is the fault
    the plug-in's.
    """
    from dataclasses import replace

    from telerecon.local.pipeline import make_observer
    from telerecon.local.registry import factory
    from telerecon.robot.nominal import build_nominal

    try:
        return _stage(LocalPipeline, cfg)
    except Exception:
        plugins = [m for m in cfg.local.methods if factory(m) is not None]
        if not plugins:
            raise
        failed = {}
        for m in plugins:
            try:
                make_observer(m, cfg, build_nominal(cfg))
            except Exception as e:  # noqa: BLE001 - the plug-in's own failure
                failed[m] = f"plug-in {m!r} raised {type(e).__name__} when built: {e}"
        if not failed:
            raise
        rest = [m for m in cfg.local.methods if m not in failed]
        pipe = _stage(LocalPipeline, replace(cfg, local=replace(cfg.local, methods=rest)))
        pipe.observers = {m: pipe.observers[m] if m in pipe.observers else _Broken(failed[m])
                          for m in cfg.local.methods}
        return pipe


def _failed_metrics(error: str) -> dict[str, Any]:
    """The metrics of a method whose observer failed: no numbers, and why."""
    return {"ise_q": None, "ise_qd": None, "peak_q_err": None, "diverged": False,
            "diverged_at": None, "failed": error}


@dataclass
class CaseResult:
    """One case of a scenario: the trajectories and their metrics.

    ``remote`` and ``local`` are None when the run kept only the metrics
    (``run_cases(..., keep=False)``).
    """

    label: str
    overrides: dict[str, Any]
    config: Config
    remote: RemoteChunk | None
    local: LocalChunk | None
    metrics: dict[str, Any] = field(default_factory=dict)
    #: where the remote trajectory came from: "simulated", "memory" or "disk"
    remote_source: str = "simulated"
    #: method -> why its observer failed (it raised, or returned the wrong shape); its
    #: x1/x2 are NaN from that chunk on and its metrics say ``"failed"``
    failed: dict[str, str] = field(default_factory=dict)


#: observers are stepped on a thread pool when a chunk has at least this many samples
PARALLEL_MIN_STEPS = 4_096
#: a lean run of one case is cut into PIPELINE_CHUNKS chunks of at least this many steps
#: (and at most STREAM_CHUNK), the plant one chunk ahead of the observers (run_cases)
PIPELINE_MIN_STEPS = 4_096
PIPELINE_CHUNKS = 8
#: the plant runs ahead on a thread of its own only in chunks of at least this many steps:
#: a hand-over costs ~0.2 ms a chunk, more than a short chunk's plant (compare on 1.5 s in
#: one-step chunks took 1.11 s with the thread and 0.55 s without, in 32-step chunks 0.31 s
#: and 0.22 s; in 512-step chunks the thread won, 0.07 s against 0.11 s)
AHEAD_MIN_STEPS = 256
#: steps per chunk of a run that keeps only its metrics: memory is then bounded by the
#: chunk, not by T (about 65 s of sim time at 1 ms; large enough for the thread pool)
STREAM_CHUNK = 65_536


def kept_bytes(cases: list[Case], keep: bool = True, cache: bool = False,
               chunked: bool = False, keys: list[str] | None = None,
               built: dict[int, LocalPipeline] | None = None) -> int:
    """Bytes of trajectory that :func:`run_cases` would hold at its peak.

    Per step: a remote trajectory has t and 8 arrays of n joints (10 when its sensors
    are not perfect); a case's
    local side has ``valid``, ``age``, 3 received arrays and x1, x2 per
    method, and P values per method that identifies P parameters.  A chunked
    run concatenates its chunks at the end, so its peak holds them twice
    (``tests/test_memory.py`` checks the estimate against a real run).
    ``keys`` are the cases' :func:`remote_key` where the caller has them.  The local
    pipelines built to count the parameters are put in ``built`` (case index ->
    pipeline) where given, for the run to use rather than build them again.
    """
    keys = keys if keys is not None else [remote_key(c.config) for c in cases]
    built = {} if built is None else built
    remote: dict[str, Config] = {}
    local = 0
    for i, (c, k) in enumerate(zip(cases, keys, strict=True)):
        cfg = c.config
        n = len(cfg.sim.q0)
        remote.setdefault(k, cfg)
        if keep:
            # the observers name their parameters; only build them where one may have any
            # (a sweep of many cases would otherwise build every pipeline twice)
            npar = 0
            if any(m in IDENTIFYING or m not in BUILT_IN for m in cfg.local.methods):
                built[i] = _local_pipeline(cfg)
                npar = sum(map(len, built[i].parameter_names.values()))
            local += cfg.steps * (9 + 24 * n + 16 * n * len(cfg.local.methods) + 8 * npar)
    # 8 arrays of n joints, and 2 more (what the sensors measured) unless they are perfect
    from telerecon.remote.sensor import perfect

    rem = sum(cfg.steps * (8 + (64 + (0 if perfect(cfg.sensor) else 16)) * len(cfg.sim.q0))
              for cfg in remote.values())
    return (2 if chunked else 1) * (local + (rem if keep or cache else 0))


def _available_bytes() -> int | None:
    """MemAvailable of this machine (None where /proc/meminfo is not there)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _check_memory(cases: list[Case], keys: list[str], keep: bool, cache: bool,
                  chunk: int | None, built: dict[int, LocalPipeline]) -> None:
    """Refuse up front a run whose kept trajectories would not fit in memory (the local
    pipelines built for the estimate are put in ``built``, see :func:`kept_bytes`)."""
    steps = max(c.config.steps for c in cases)
    need = kept_bytes(cases, keep, cache, chunked=chunk is not None and chunk < steps,
                      keys=keys, built=built)
    have = _available_bytes()
    if have is None or need <= 0.8 * have:
        return
    what = "its trajectories" if keep else "the remote trajectory for the cache"
    raise ConfigError(
        f"sim.T = {cases[0].config.sim.T:g} s is {steps:,} steps: keeping {what} would take "
        f"~{need / 1e9:,.1f} GB, more than the {have / 1e9:.1f} GB available; a headless "
        "'telerecon run' (or telerecon.run(..., keep=False)) keeps only the metrics and "
        "runs in bounded memory" + (" without --cache" if cache else ""))


def _step_observers(jobs: list[tuple[int, str, Observer]], rxs: dict[int, dict],
                    n: int, threads: bool = True,
                    failed: dict[int, dict[str, str]] | None = None
                    ) -> dict[tuple[int, str], ObserverChunk]:
    """Step every (case, method) observer over its received chunk.

    The compiled observer loop releases the GIL, so large chunks run on all
    cores.  Each observer owns its state, so the numbers do not depend on the
    scheduling; small (live) chunks stay on this thread, where a pool would
    cost more than it saves.  An observer that fails is recorded in
    ``failed[case][method]`` and gives NaN from then on; the others go on.
    """
    failed = {} if failed is None else failed

    def one(i: int, m: str, o: Any) -> tuple[ObserverChunk, str | None]:
        # a case's own length: a case with a shorter sim.T has fewer samples left
        ni, nj = rxs[i]["q"].shape
        if m not in failed.get(i, {}):
            try:
                return _checked_step(m, o, rxs[i], ni, nj), None
            except ObserverFault as e:
                err = str(e)
        else:
            err = None
        nan = np.full((ni, nj), np.nan)
        return ObserverChunk(x1=nan, x2=nan.copy()), err

    workers = min(len(jobs), os.cpu_count() or 1)
    if (not threads or n < PARALLEL_MIN_STEPS or workers < 2
            or not all(getattr(o, "compiled", False) for _, _, o in jobs)):
        done = {(i, m): one(i, m, o) for i, m, o in jobs}
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = {(i, m): pool.submit(one, i, m, o) for i, m, o in jobs}
            done = {key: f.result() for key, f in futures.items()}
    for (i, m), (_, err) in done.items():
        if err is not None:
            failed.setdefault(i, {})[m] = err
    return {key: chunk for key, (chunk, _) in done.items()}


def simulate_remote(cfg: Config, chunk: int | None = None) -> RemoteChunk:
    """The remote trajectory of ``cfg`` (depends only on the remote part of the config)."""
    pipe = _built(RemotePipeline, cfg)
    return RemoteChunk.concat([pipe.step(n) for n in chunk_sizes(cfg.steps, chunk)])


def observe(cfg: Config, remote: RemoteChunk, chunk: int | None = None) -> LocalChunk:
    """Run the channel and the observers of ``cfg`` over a remote trajectory."""
    pipe = _built(LocalPipeline, cfg)
    parts, start = [], 0
    for n in chunk_sizes(cfg.steps, chunk):
        sl = slice(start, start + n)
        parts.append(pipe.step(remote.slice(sl)))
        start += n
    return LocalChunk.concat(parts)


def score(cfg: Config, remote: RemoteChunk, local: LocalChunk) -> dict[str, Any]:
    """Metrics of every method, and of the SMDO."""
    out: dict[str, Any] = {}
    for m in local.x1:
        out[m] = method_metrics(remote.t, remote.q, remote.qd, local.x1[m], local.x2[m],
                                cfg.sim.dt, cfg.channel.delay, cfg.metrics.diverge_threshold)
    if local.params:
        pipe = _built(LocalPipeline, cfg)  # the names and the truth, not the observers' state
        names, truth = pipe.parameter_names, pipe.parameter_truth
        for m, params in local.params.items():
            if m in out and m in names:
                out[m]["params"] = param_metrics(names[m], truth[m], remote.t, params)
    out["smdo"] = smdo_metrics(remote.t, remote.tau, remote.tau_hat, cfg.channel.delay)
    return out


@dataclass(frozen=True)
class Case:
    """One case of a scenario, before it runs."""

    label: str
    overrides: dict[str, Any]
    config: Config


#: ``on_chunk(case_index, start, remote_chunk, local_chunk)``, called as each chunk is done
ChunkCallback = Callable[[int, int, RemoteChunk, LocalChunk], None]


def run_cases(cases: list[Case], chunk: int | None = None,
              on_chunk: ChunkCallback | None = None,
              cache: RemoteCache | None = None, threads: bool = True,
              keep: bool = True) -> list[CaseResult]:
    """Run cases side by side, chunk by chunk, and score them.

    Cases that share a remote config share one :class:`RemotePipeline`: the
    plant is simulated once however many delays or methods observe it, and
    with a ``cache`` not at all when it was simulated before.  All cases
    advance in lockstep, so a live viewer sees every case grow at once.  A
    single chunk (``chunk=None``) is the batch run; any chunking gives the
    same numbers bit for bit.  ``threads`` lets large chunks step the
    observers on all cores.

    The metrics are accumulated chunk by chunk.  With ``keep=False`` the
    trajectories are not kept (``CaseResult.remote``/``.local`` are None):
    memory is then bounded by the chunk (``STREAM_CHUNK`` steps unless
    ``chunk`` says otherwise), whatever the length of the run; a ``cache``
    still keeps the remote trajectory, which it needs whole.  A run whose kept
    trajectories would not fit in this machine's memory is refused up front
    (:class:`ConfigError`, with the estimate).
    """
    keys = [remote_key(c.config) for c in cases]  # each reads and hashes the MJCF: once
    built: dict[int, LocalPipeline] = {}
    _check_memory(cases, keys, keep, cache is not None, chunk, built)
    total = max(c.config.steps for c in cases)
    if chunk is None and not keep:
        # a lean run of one case in a few chunks, so that the plant's next chunk is
        # simulated while the observers take this one: on two cores the observers' time
        # hides behind the plant's.  Not a kept run (its parts and their concatenation
        # would double its memory), nor several cases (a sweep's task: there the
        # observers outweigh the one plant, and more chunks cost more than they hide:
        # benchmarks/sweep_scaling.py's one worker took 4.7 s against 4.1 s).  Any
        # chunking gives the same numbers bit for bit.
        chunk = (min(STREAM_CHUNK, max(PIPELINE_MIN_STEPS, -(-total // PIPELINE_CHUNKS)))
                 if threads and len(cases) == 1 else STREAM_CHUNK)
    remotes: dict[str, RemotePipeline | RemoteReplay] = {}
    sources: dict[str, str] = {}
    for k, c in zip(keys, cases, strict=True):
        if k not in remotes:
            traj, sources[k] = cache.get(k) if cache is not None else (None, "simulated")
            remotes[k] = (_built(RemotePipeline, c.config) if traj is None
                          else RemoteReplay(c.config, traj))
    locals_ = [built[i] if i in built else _built(LocalPipeline, c.config)
               for i, c in enumerate(cases)]
    # the remote parts are kept for the caller, or for a cache that has not seen them
    keep_remote = {k: keep or (cache is not None and sources[k] == "simulated")
                   for k in remotes}
    remote_parts: dict[str, list[RemoteChunk]] = {k: [] for k in remotes}
    local_parts: list[list[LocalChunk]] = [[] for _ in cases]
    scores = [_scores(c.config, loc) for c, loc in zip(cases, locals_, strict=True)]
    steps = {k: c.config.steps for k, c in zip(keys, cases, strict=True)}  # T is keyed
    failed: dict[int, dict[str, str]] = {}  # case -> method -> why its observer failed
    sizes = list(chunk_sizes(total, chunk))

    def simulate(start: int, n: int) -> dict[str, RemoteChunk]:
        return {k: pipe.step(min(n, steps[k] - start)) for k, pipe in remotes.items()
                if steps[k] > start}

    # one thread simulates the plants, chunk after chunk in order, one chunk ahead of
    # the rest (chunks of AHEAD_MIN_STEPS or more); everything else (links, observers,
    # scores, callbacks) stays on this one
    ahead = (ThreadPoolExecutor(max_workers=1)
             if threads and len(sizes) > 1 and sizes[0] >= AHEAD_MIN_STEPS else None)
    nxt = ahead.submit(simulate, 0, sizes[0]) if ahead is not None else None
    start = 0
    try:
        for idx, n in enumerate(sizes):
            fresh = nxt.result() if nxt is not None else simulate(start, n)
            if ahead is not None and idx + 1 < len(sizes):
                nxt = ahead.submit(simulate, start + n, sizes[idx + 1])
            for k, part in fresh.items():
                if keep_remote[k]:
                    remote_parts[k].append(part)
            active = [(i, k, loc) for i, (k, loc) in enumerate(zip(keys, locals_, strict=True))
                      if k in fresh]
            rxs = {i: loc.receive(fresh[k]) for i, k, loc in active}
            jobs = [(i, m, obs) for i, _, loc in active for m, obs in loc.observers.items()]
            outs = _step_observers(jobs, rxs, n, threads, failed)
            for i, k, loc in active:
                part = loc.assemble(rxs[i], {m: outs[i, m] for m in loc.observers})
                _score_chunk(scores[i], fresh[k], part)
                if keep:
                    local_parts[i].append(part)
                if on_chunk is not None:
                    on_chunk(i, start, fresh[k], part)
            start += n
            # let this chunk go before the next is made: a lean run holds at most two
            fresh = rxs = outs = part = None
    finally:
        if ahead is not None:  # an error or an interrupt: the next chunk is not wanted
            ahead.shutdown(wait=True, cancel_futures=True)
    remote_all = {k: RemoteChunk.concat(v) for k, v in remote_parts.items() if v}
    if cache is not None:
        for k, traj in remote_all.items():
            cache.put(k, traj)
    results = []
    for i, (c, k) in enumerate(zip(cases, keys, strict=True)):
        methods, smdo, params = scores[i]
        metrics: dict[str, Any] = {m: s.result() for m, s in methods.items()}
        for m, ps in params.items():
            metrics[m]["params"] = ps.result()
        metrics["smdo"] = smdo.result()
        metrics["link"] = locals_[i].link_stats()
        results.append(CaseResult(c.label, c.overrides, c.config,
                                  remote_all.get(k) if keep else None,
                                  LocalChunk.concat(local_parts[i]) if keep else None,
                                  metrics, sources[k]))
    for i, r in enumerate(results):  # a failed method's metrics say why, not NaN's numbers
        r.failed = failed.get(i, {})
        r.metrics.update({m: _failed_metrics(err) for m, err in r.failed.items()})
    return results


_Scores = tuple[dict[str, MethodScore], SMDOScore, dict[str, ParamScore]]


def _scores(cfg: Config, local: LocalPipeline) -> _Scores:
    """The running metrics of one case: one per method, the SMDO's, and one per method
    that identifies parameters (against the truth, which only the metrics see)."""
    s = cfg.sim
    methods = {m: MethodScore(s.dt, cfg.channel.delay, cfg.metrics.diverge_threshold)
               for m in cfg.local.methods}
    truth = local.parameter_truth
    params = {m: ParamScore(names, truth[m]) for m, names in local.parameter_names.items()}
    return methods, SMDOScore(len(s.q0), s.dt, cfg.channel.delay), params


def _score_chunk(scores: _Scores, remote: RemoteChunk, local: LocalChunk) -> None:
    methods, smdo, params = scores
    for m, sc in methods.items():
        sc.add(remote.t, remote.q, remote.qd, local.x1[m], local.x2[m])
    smdo.add(remote.t, remote.tau, remote.tau_hat)
    for m, ps in params.items():
        if m in local.params:
            ps.add(remote.t, local.params[m])
        else:  # its observer failed: NaN, outside every tolerance
            ps.add(remote.t, np.full((len(remote.t), len(ps.names)), np.nan))


def scenario_cases(scenario: Scenario) -> list[Case]:
    return [Case(label, overrides, cfg) for label, overrides, cfg in scenario.expand()]


def run_scenario(scenario: Scenario, chunk: int | None = None,
                 on_chunk: ChunkCallback | None = None,
                 cache: RemoteCache | None = None, keep: bool = True) -> list[CaseResult]:
    """Run every case of ``scenario`` (see :func:`run_cases`)."""
    return run_cases(scenario_cases(scenario), chunk, on_chunk, cache, keep=keep)
