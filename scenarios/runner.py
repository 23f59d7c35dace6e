"""Wire remote -> channel -> local, in chunks, and score the result.

Data flows one way.  :class:`RemotePipeline` (plant + SMDO) depends on nothing
local, so its trajectory is computed once per remote config and reused by
every case that differs only in the channel or the local side
(:func:`run_scenario` groups cases that way).  :class:`LocalPipeline`
(channel + observers) consumes remote chunks.  Both are driven chunk by chunk;
a batch run is a single chunk and gives the same numbers bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from channel import ConstantDelay
from local import Observer
from remote import SMDO, PaperReference, Plant
from robot import Dynamics, MujocoModel, TwoLinkModel, compile_model, two_link_spec
from scenarios.config import Config, Scenario
from scenarios.metrics import method_metrics, smdo_metrics


def build_nominal(cfg: Config) -> Dynamics:
    """The observers' model from ``cfg.nominal`` (perturbed through MjSpec for ``mujoco``)."""
    n = cfg.nominal
    if n.backend == "analytic":
        return TwoLinkModel(n.m_a, n.m_b, n.l_a, n.l_b, cfg.sim.gravity)
    spec = two_link_spec(cfg.robot.mjcf, n.m_a, n.m_b, n.l_a, n.l_b)
    return MujocoModel(compile_model(spec, cfg.sim.gravity, cfg.sim.dt))


@dataclass
class RemoteChunk:
    """What the remote side produced over a chunk (all (N,) or (N, n))."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    q_ref: np.ndarray
    w: np.ndarray
    eta_hat: np.ndarray
    tau_hat: np.ndarray
    qd_hat: np.ndarray

    @staticmethod
    def concat(chunks: list[RemoteChunk]) -> RemoteChunk:
        return RemoteChunk(**{f.name: np.concatenate([getattr(c, f.name) for c in chunks])
                              for f in dataclasses.fields(RemoteChunk)})


class RemotePipeline:
    """Plant and SMDO: the remote side as one stage."""

    def __init__(self, cfg: Config) -> None:
        s, r = cfg.sim, cfg.reference
        self.cfg = cfg
        self.plant = Plant(
            cfg.robot.mjcf, s.dt, s.gravity, s.q0, s.qd0, cfg.controller.kp, cfg.controller.kd,
            PaperReference(r.ramp_rate, r.ramp_end, r.amplitude_b, r.omega_b),
            cfg.disturbance.amplitude, np.random.default_rng(s.seed))
        m = cfg.smdo
        self.smdo = SMDO(build_nominal(cfg), [m.lambda1, m.lambda2, m.lambda3, m.lambda4,
                                              m.lambda5], m.k, m.variant, s.dt, s.qd0)

    def step(self, n: int) -> RemoteChunk:
        p = self.plant.step(n)
        e = self.smdo.step(p.q, p.qd)
        return RemoteChunk(t=p.t, q=p.q, qd=p.qd, tau=p.tau, q_ref=p.q_ref, w=p.w,
                           eta_hat=e.eta_hat, tau_hat=e.tau_hat, qd_hat=e.qd_hat)


@dataclass
class LocalChunk:
    """What the local side had and made over a chunk."""

    valid: np.ndarray  #: (N,) a sample had arrived
    q_d: np.ndarray  #: received angles q(t - d) (0 before the first arrival)
    qd_d: np.ndarray  #: received velocities
    eta_d: np.ndarray  #: received etahat(t - d)
    x1: dict[str, np.ndarray]  #: per method, reconstructed angles
    x2: dict[str, np.ndarray]  #: per method, reconstructed velocities


class LocalPipeline:
    """The channel and every selected observer."""

    def __init__(self, cfg: Config) -> None:
        s, loc = cfg.sim, cfg.local
        self.cfg = cfg
        self.channel = ConstantDelay(cfg.delay_steps)
        model = build_nominal(cfg)
        self.observers = {
            m: Observer(m, model, cfg.delay_steps, s.dt, s.q0, s.qd0, loc.Kp, loc.alpha,
                        cfg.smdo.k, loc.hgp_theta, loc.hgp_c1, loc.hgp_c2, loc.torque_input)
            for m in loc.methods
        }

    def step(self, remote: RemoteChunk) -> LocalChunk:
        rx = self.channel.step({"q": remote.q, "qd": remote.qd, "eta_hat": remote.eta_hat,
                                "tau_hat": remote.tau_hat})
        outs = {m: o.step(rx) for m, o in self.observers.items()}
        return LocalChunk(valid=rx["valid"], q_d=rx["q"], qd_d=rx["qd"], eta_d=rx["eta_hat"],
                          x1={m: o.x1 for m, o in outs.items()},
                          x2={m: o.x2 for m, o in outs.items()})


def chunk_sizes(total: int, chunk: int | None) -> Iterator[int]:
    """Split ``total`` steps into chunks of at most ``chunk`` (one chunk if None)."""
    chunk = total if not chunk else chunk
    done = 0
    while done < total:
        n = min(chunk, total - done)
        yield n
        done += n


@dataclass
class CaseResult:
    """One case of a scenario: the trajectories and their metrics."""

    label: str
    overrides: dict[str, Any]
    config: Config
    remote: RemoteChunk
    local: LocalChunk
    metrics: dict[str, Any] = field(default_factory=dict)


def _concat_local(chunks: list[LocalChunk]) -> LocalChunk:
    cat = np.concatenate
    methods = chunks[0].x1.keys()
    return LocalChunk(valid=cat([c.valid for c in chunks]), q_d=cat([c.q_d for c in chunks]),
                      qd_d=cat([c.qd_d for c in chunks]), eta_d=cat([c.eta_d for c in chunks]),
                      x1={m: cat([c.x1[m] for c in chunks]) for m in methods},
                      x2={m: cat([c.x2[m] for c in chunks]) for m in methods})


def simulate_remote(cfg: Config, chunk: int | None = None) -> RemoteChunk:
    """The remote trajectory of ``cfg`` (depends only on the remote part of the config)."""
    pipe = RemotePipeline(cfg)
    return RemoteChunk.concat([pipe.step(n) for n in chunk_sizes(cfg.steps, chunk)])


def observe(cfg: Config, remote: RemoteChunk, chunk: int | None = None) -> LocalChunk:
    """Run the channel and the observers of ``cfg`` over a remote trajectory."""
    pipe = LocalPipeline(cfg)
    parts, start = [], 0
    for n in chunk_sizes(cfg.steps, chunk):
        sl = slice(start, start + n)
        part = RemoteChunk(**{f.name: getattr(remote, f.name)[sl]
                              for f in dataclasses.fields(RemoteChunk)})
        parts.append(pipe.step(part))
        start += n
    return _concat_local(parts)


def score(cfg: Config, remote: RemoteChunk, local: LocalChunk) -> dict[str, Any]:
    """Metrics of every method, and of the SMDO."""
    out: dict[str, Any] = {}
    for m in local.x1:
        out[m] = method_metrics(remote.t, remote.q, remote.qd, local.x1[m], local.x2[m],
                                cfg.sim.dt, cfg.channel.delay, cfg.metrics.diverge_threshold)
    out["smdo"] = smdo_metrics(remote.t, remote.tau, remote.tau_hat, cfg.channel.delay)
    return out


def remote_key(cfg: Config) -> str:
    """Everything the remote trajectory depends on (channel and local excluded)."""
    d = cfg.to_dict()
    for k in ("channel", "local", "metrics", "log"):
        d.pop(k)
    return json.dumps(d, sort_keys=True)


@dataclass(frozen=True)
class Case:
    """One case of a scenario, before it runs."""

    label: str
    overrides: dict[str, Any]
    config: Config


#: ``on_chunk(case_index, start, remote_chunk, local_chunk)``, called as each chunk is done
ChunkCallback = Callable[[int, int, RemoteChunk, LocalChunk], None]


def run_cases(cases: list[Case], chunk: int | None = None,
              on_chunk: ChunkCallback | None = None) -> list[CaseResult]:
    """Run cases side by side, chunk by chunk, and score them.

    Cases that share a remote config share one :class:`RemotePipeline`: the
    plant is simulated once however many delays or methods observe it.  All
    cases advance in lockstep, so a live viewer sees every case grow at once.
    A single chunk (``chunk=None``) is the batch run; any chunking gives the
    same numbers bit for bit.
    """
    keys = [remote_key(c.config) for c in cases]
    remotes: dict[str, RemotePipeline] = {}
    for k, c in zip(keys, cases, strict=True):
        if k not in remotes:
            remotes[k] = RemotePipeline(c.config)
    locals_ = [LocalPipeline(c.config) for c in cases]
    remote_parts: dict[str, list[RemoteChunk]] = {k: [] for k in remotes}
    local_parts: list[list[LocalChunk]] = [[] for _ in cases]
    steps = {k: remotes[k].cfg.steps for k in remotes}
    start = 0
    for n in chunk_sizes(max(steps.values()), chunk):
        fresh = {}
        for k, pipe in remotes.items():
            m = min(n, steps[k] - start)
            if m > 0:
                fresh[k] = pipe.step(m)
                remote_parts[k].append(fresh[k])
        for i, (k, loc) in enumerate(zip(keys, locals_, strict=True)):
            if k in fresh:
                part = loc.step(fresh[k])
                local_parts[i].append(part)
                if on_chunk is not None:
                    on_chunk(i, start, fresh[k], part)
        start += n
    remote_all = {k: RemoteChunk.concat(v) for k, v in remote_parts.items()}
    results = []
    for c, k, parts in zip(cases, keys, local_parts, strict=True):
        local = _concat_local(parts)
        results.append(CaseResult(c.label, c.overrides, c.config, remote_all[k], local,
                                  score(c.config, remote_all[k], local)))
    return results


def scenario_cases(scenario: Scenario) -> list[Case]:
    return [Case(label, overrides, cfg) for label, overrides, cfg in scenario.expand()]


def run_scenario(scenario: Scenario, chunk: int | None = None,
                 on_chunk: ChunkCallback | None = None) -> list[CaseResult]:
    """Run every case of ``scenario`` (see :func:`run_cases`)."""
    return run_cases(scenario_cases(scenario), chunk, on_chunk)
