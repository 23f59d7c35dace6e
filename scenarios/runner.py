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
import hashlib
import json
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from channel import ConstantDelay, PacketChannel, link_model
from channel.packets import default_max_age
from local import Cascade, Observer, ObserverChunk
from remote import SMDO, LaggedReference, PaperReference, Plant, SinesReference
from robot import (
    Dynamics,
    MujocoModel,
    TwoLinkModel,
    compile_model,
    is_two_link,
    load_spec,
    resolve_mjcf,
    scale_masses,
    two_link_spec,
)
from scenarios.config import Config, ConfigError, NominalConfig, Scenario
from scenarios.metrics import method_metrics, smdo_metrics


def build_nominal(cfg: Config) -> Dynamics:
    """The observers' model from ``cfg.nominal`` (perturbed through MjSpec for ``mujoco``).

    For the two-link arm, ``m_a ... l_b`` set its masses and lengths; for any
    MJCF, ``mass_scale`` and ``body_mass_scale`` scale masses and inertias.
    Joint limits are left out of the observers' model (they would act on the
    estimate, not on the robot).
    """
    n = cfg.nominal
    spec = load_spec(cfg.robot.mjcf)
    two = is_two_link(spec)
    defaults = NominalConfig()
    if not two and any(getattr(n, k) != getattr(defaults, k) for k in ("m_a", "m_b", "l_a",
                                                                        "l_b")):
        raise ConfigError("nominal.m_a, m_b, l_a, l_b describe the two-link arm; for "
                          f"{cfg.robot.mjcf} use nominal.mass_scale or nominal.body_mass_scale")
    if n.backend == "analytic":
        if not two:
            raise ConfigError(f"nominal.backend = 'analytic' is the two-link arm's model; "
                              f"{cfg.robot.mjcf} needs nominal.backend = 'mujoco'")
        f = n.body_mass_scale
        return TwoLinkModel(n.m_a * n.mass_scale * f.get("link_a", 1.0),
                            n.m_b * n.mass_scale * f.get("link_b", 1.0), n.l_a, n.l_b,
                            cfg.sim.gravity)
    if two:
        spec = two_link_spec(cfg.robot.mjcf, n.m_a, n.m_b, n.l_a, n.l_b)
    if n.mass_scale != 1.0 or n.body_mass_scale:
        try:
            spec = scale_masses(spec, n.mass_scale, n.body_mass_scale)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    model = compile_model(spec, cfg.sim.gravity, cfg.sim.dt)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return MujocoModel(model)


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
        if len(chunks) == 1:
            return chunks[0]
        return RemoteChunk(**{f.name: np.concatenate([getattr(c, f.name) for c in chunks])
                              for f in dataclasses.fields(RemoteChunk)})


def sent_reference(cfg: Config) -> PaperReference | SinesReference:
    """The reference the local side commands."""
    r = cfg.reference
    if r.kind == "sines":
        return SinesReference(tuple(r.offset), tuple(r.amplitude), tuple(r.omega),
                              tuple(r.phase))
    return PaperReference(r.ramp_rate, r.ramp_end, r.amplitude_b, r.omega_b)


def commanded_reference(cfg: Config):
    """The reference as the remote receives it: delayed by the forward link, if at all."""
    ref = sent_reference(cfg)
    d_f = cfg.channel.forward.delay
    return LaggedReference(ref, d_f) if d_f > 0 else ref


class RemotePipeline:
    """Plant and SMDO: the remote side as one stage."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        try:
            self._build(cfg)
        except ValueError as e:  # gains or a state that do not fit the robot
            raise ConfigError(str(e)) from None

    def _build(self, cfg: Config) -> None:
        s = cfg.sim
        self.plant = Plant(
            cfg.robot.mjcf, s.dt, s.gravity, s.q0, s.qd0, cfg.controller.kp, cfg.controller.kd,
            commanded_reference(cfg), cfg.disturbance.amplitude, np.random.default_rng(s.seed))
        m = cfg.smdo
        self.smdo = SMDO(build_nominal(cfg), [m.lambda1, m.lambda2, m.lambda3, m.lambda4,
                                              m.lambda5], m.k, m.variant, s.dt, s.qd0)
        fwd = cfg.channel.forward
        self.forward = None
        if not fwd.is_constant:
            # commands cross a packet link of their own: the PD follows what has arrived,
            # and holds the first reference until then
            self.sent = sent_reference(cfg)
            self.forward = PacketChannel(link_model(fwd, s.dt), s.dt,
                                         default_max_age(fwd, s.dt) * 10,
                                         np.random.default_rng([s.seed, 0xF0F0]))
            self._k = 0

    def _received_reference(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        t = (self._k + np.arange(n)) * self.cfg.sim.dt
        self._k += n
        q, qd = self.sent(t)
        rx = self.forward.step({"q": q, "qd": qd})
        q0, qd0 = self.sent(np.zeros(1))
        keep = rx["valid"][:, None]
        return np.where(keep, rx["q"], q0), np.where(keep, rx["qd"], qd0)

    def step(self, n: int) -> RemoteChunk:
        p = self.plant.step(n, None if self.forward is None else self._received_reference(n))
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
    age: np.ndarray  #: (N,) age of the sample in use, in steps (0 where there is none)
    x1: dict[str, np.ndarray]  #: per method, reconstructed angles
    x2: dict[str, np.ndarray]  #: per method, reconstructed velocities


def max_age_steps(cfg: Config) -> int:
    """The oldest sample the observers use, in steps."""
    if cfg.channel.is_constant:
        return cfg.delay_steps
    if cfg.local.max_age > 0:
        return round(cfg.local.max_age / cfg.sim.dt)
    return default_max_age(cfg.channel, cfg.sim.dt)


def make_observer(method: str, cfg: Config, model: Dynamics) -> Observer | Cascade:
    """The local method ``method`` of ``cfg``, on the nominal ``model``."""
    from local.registry import factory, import_plugins

    import_plugins(cfg.local.plugins)  # a worker process may not have them yet
    plugin = factory(method)
    if plugin is not None:
        return plugin(cfg, model)
    s, loc = cfg.sim, cfg.local
    common = dict(alpha=loc.alpha, k=cfg.smdo.k, theta=loc.hgp_theta, c1=loc.hgp_c1,
                  c2=loc.hgp_c2, torque_input=loc.torque_input,
                  max_age_steps=max_age_steps(cfg))
    # what the local side itself commanded, as the remote receives it (the forward
    # link's delay is the local side's own to know), and the remote's PD gains
    ref = commanded_reference(cfg)
    if method == "cascade":
        return Cascade(loc.cascade_stages, loc.cascade_stage, model, cfg.delay_steps, s.dt,
                       s.q0, s.qd0, Kp=loc.Kp, **common,
                       predicted_input=loc.cascade_input == "predicted",
                       pd=(cfg.controller.kp, cfg.controller.kd), reference=ref,
                       twin_Kp=loc.twin_Kp)
    if method == "twin":
        return Observer("twin", model, cfg.delay_steps, s.dt, s.q0, s.qd0, Kp=loc.twin_Kp,
                        **common, pd=(cfg.controller.kp, cfg.controller.kd), reference=ref)
    return Observer(method, model, cfg.delay_steps, s.dt, s.q0, s.qd0, Kp=loc.Kp, **common)


class LocalPipeline:
    """The channel and every selected observer."""

    def __init__(self, cfg: Config) -> None:
        loc = cfg.local
        self.cfg = cfg
        if cfg.channel.is_constant:
            self.channel: ConstantDelay | PacketChannel = ConstantDelay(cfg.delay_steps)
        else:
            # the link's own stream, independent of the disturbance's
            rng = np.random.default_rng([cfg.sim.seed, 0x11CC])
            self.channel = PacketChannel(link_model(cfg.channel, cfg.sim.dt), cfg.sim.dt,
                                         max_age_steps(cfg), rng)
        model = build_nominal(cfg)
        # one model per observer: a MuJoCo model holds an MjData, and observers run in threads
        try:
            self.observers = {m: make_observer(m, cfg, model.clone()) for m in loc.methods}
        except ValueError as e:  # gains that do not fit the robot
            raise ConfigError(str(e)) from None

    def link_stats(self) -> dict[str, Any]:
        """``metrics.link``: what the link did over the run so far."""
        dt = self.cfg.sim.dt
        if isinstance(self.channel, PacketChannel):
            return self.channel.stats.to_dict(dt)
        sent = self.channel.sent
        D = self.channel.steps
        return {"sent": sent, "delivered": max(0, sent - D), "lost": 0,
                "in_flight": min(sent, D), "duplicated": 0,
                "reordered": 0, "max_age_s": round(D * dt, 9) if sent > D else 0.0}

    def receive(self, remote: RemoteChunk) -> dict[str, np.ndarray]:
        """What the channel delivers over this chunk."""
        return self.channel.step({"q": remote.q, "qd": remote.qd, "eta_hat": remote.eta_hat,
                                  "tau_hat": remote.tau_hat})

    @staticmethod
    def assemble(rx: dict[str, np.ndarray], outs: dict[str, ObserverChunk]) -> LocalChunk:
        return LocalChunk(valid=rx["valid"], q_d=rx["q"], qd_d=rx["qd"], eta_d=rx["eta_hat"],
                          age=rx["age"], x1={m: o.x1 for m, o in outs.items()},
                          x2={m: o.x2 for m, o in outs.items()})

    def step(self, remote: RemoteChunk) -> LocalChunk:
        rx = self.receive(remote)
        return self.assemble(rx, {m: o.step(rx) for m, o in self.observers.items()})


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
    #: where the remote trajectory came from: "simulated", "memory" or "disk"
    remote_source: str = "simulated"


#: observers are stepped on a thread pool when a chunk has at least this many samples
PARALLEL_MIN_STEPS = 20_000


def _step_observers(jobs: list[tuple[int, str, Observer]], rxs: dict[int, dict],
                    n: int, threads: bool = True) -> dict[tuple[int, str], ObserverChunk]:
    """Step every (case, method) observer over its received chunk.

    The compiled observer loop releases the GIL, so large chunks run on all
    cores.  Each observer owns its state, so the numbers do not depend on the
    scheduling; small (live) chunks stay on this thread, where a pool would
    cost more than it saves.
    """
    workers = min(len(jobs), os.cpu_count() or 1)
    if (not threads or n < PARALLEL_MIN_STEPS or workers < 2
            or not all(getattr(o, "compiled", False) for _, _, o in jobs)):
        return {(i, m): o.step(rxs[i]) for i, m, o in jobs}
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {(i, m): pool.submit(o.step, rxs[i]) for i, m, o in jobs}
        return {key: f.result() for key, f in futures.items()}


def _concat_local(chunks: list[LocalChunk]) -> LocalChunk:
    if len(chunks) == 1:
        return chunks[0]
    cat = np.concatenate
    methods = chunks[0].x1.keys()
    return LocalChunk(valid=cat([c.valid for c in chunks]), q_d=cat([c.q_d for c in chunks]),
                      qd_d=cat([c.qd_d for c in chunks]), eta_d=cat([c.eta_d for c in chunks]),
                      age=cat([c.age for c in chunks]),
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


#: bump when the remote side's numerics change, so old disk caches are not reused
REMOTE_FORMAT = 1


def remote_key(cfg: Config) -> str:
    """Everything the remote trajectory depends on (channel and local excluded).

    Includes the MJCF's content, not just its name, so an edited robot file
    is a different key.
    """
    d = cfg.to_dict()
    for k in ("channel", "local", "metrics", "log"):
        d.pop(k)
    d["robot"]["mjcf_sha256"] = hashlib.sha256(resolve_mjcf(cfg.robot.mjcf).read_bytes()
                                               ).hexdigest()
    d["format"] = REMOTE_FORMAT
    return json.dumps(d, sort_keys=True)


@dataclass(frozen=True)
class Case:
    """One case of a scenario, before it runs."""

    label: str
    overrides: dict[str, Any]
    config: Config


#: ``on_chunk(case_index, start, remote_chunk, local_chunk)``, called as each chunk is done
ChunkCallback = Callable[[int, int, RemoteChunk, LocalChunk], None]


class RemoteReplay:
    """A recorded remote trajectory served in chunks, in place of a :class:`RemotePipeline`."""

    def __init__(self, cfg: Config, trajectory: RemoteChunk) -> None:
        self.cfg = cfg
        self.trajectory = trajectory
        self.k = 0

    def step(self, n: int) -> RemoteChunk:
        sl = slice(self.k, self.k + n)
        self.k += n
        return RemoteChunk(**{f.name: getattr(self.trajectory, f.name)[sl]
                              for f in dataclasses.fields(RemoteChunk)})


class RemoteCache:
    """Finished remote trajectories by :func:`remote_key`: in memory, and on disk if asked.

    The remote trajectory depends only on the robot, controller, reference,
    disturbance, SMDO, nominal model, seed, dt and T, so any later run with
    the same remote config replays it instead of simulating again.  Files are
    ``<sha256 of the key>.npz`` under ``directory``; the key is stored inside
    and checked on load, so a collision or a stale file is never used.
    """

    def __init__(self, directory: str | os.PathLike | None = None, keep: int = 4) -> None:
        self.directory = Path(directory) if directory else None
        self.keep = keep
        self._mem: dict[str, RemoteChunk] = {}

    def _path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz"

    def get(self, key: str) -> tuple[RemoteChunk | None, str]:
        """``(trajectory, "memory" | "disk")`` or ``(None, "simulated")``."""
        if key in self._mem:
            return self._mem[key], "memory"
        if self.directory is not None and self._path(key).is_file():
            with np.load(self._path(key)) as f:
                if str(f["key"]) == key:
                    traj = RemoteChunk(**{fl.name: f[fl.name]
                                          for fl in dataclasses.fields(RemoteChunk)})
                    self._remember(key, traj)
                    return traj, "disk"
        return None, "simulated"

    def _remember(self, key: str, traj: RemoteChunk) -> None:
        self._mem[key] = traj
        while len(self._mem) > self.keep:
            self._mem.pop(next(iter(self._mem)))

    def put(self, key: str, traj: RemoteChunk) -> None:
        self._remember(key, traj)
        if self.directory is not None and not self._path(key).is_file():
            self.directory.mkdir(parents=True, exist_ok=True)
            tmp = self._path(key).with_suffix(".partial.npz")
            np.savez(tmp, key=np.array(key), **{f.name: getattr(traj, f.name)
                                                for f in dataclasses.fields(RemoteChunk)})
            os.replace(tmp, self._path(key))  # never a half-written file under the real name


def run_cases(cases: list[Case], chunk: int | None = None,
              on_chunk: ChunkCallback | None = None,
              cache: RemoteCache | None = None, threads: bool = True) -> list[CaseResult]:
    """Run cases side by side, chunk by chunk, and score them.

    Cases that share a remote config share one :class:`RemotePipeline`: the
    plant is simulated once however many delays or methods observe it, and
    with a ``cache`` not at all when it was simulated before.  All cases
    advance in lockstep, so a live viewer sees every case grow at once.  A
    single chunk (``chunk=None``) is the batch run; any chunking gives the
    same numbers bit for bit.  ``threads`` lets large chunks step the
    observers on all cores.
    """
    keys = [remote_key(c.config) for c in cases]
    remotes: dict[str, RemotePipeline | RemoteReplay] = {}
    sources: dict[str, str] = {}
    for k, c in zip(keys, cases, strict=True):
        if k not in remotes:
            traj, sources[k] = cache.get(k) if cache is not None else (None, "simulated")
            remotes[k] = RemotePipeline(c.config) if traj is None else RemoteReplay(c.config,
                                                                                    traj)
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
        active = [(i, k, loc) for i, (k, loc) in enumerate(zip(keys, locals_, strict=True))
                  if k in fresh]
        rxs = {i: loc.receive(fresh[k]) for i, k, loc in active}
        jobs = [(i, m, obs) for i, _, loc in active for m, obs in loc.observers.items()]
        outs = _step_observers(jobs, rxs, n, threads)
        for i, k, loc in active:
            part = loc.assemble(rxs[i], {m: outs[i, m] for m in loc.observers})
            local_parts[i].append(part)
            if on_chunk is not None:
                on_chunk(i, start, fresh[k], part)
        start += n
    remote_all = {k: RemoteChunk.concat(v) for k, v in remote_parts.items()}
    if cache is not None:
        for k, traj in remote_all.items():
            cache.put(k, traj)
    results = []
    for c, k, parts in zip(cases, keys, local_parts, strict=True):
        local = _concat_local(parts)
        metrics = score(c.config, remote_all[k], local)
        metrics["link"] = locals_[len(results)].link_stats()
        results.append(CaseResult(c.label, c.overrides, c.config, remote_all[k], local,
                                  metrics, sources[k]))
    return results


def scenario_cases(scenario: Scenario) -> list[Case]:
    return [Case(label, overrides, cfg) for label, overrides, cfg in scenario.expand()]


def run_scenario(scenario: Scenario, chunk: int | None = None,
                 on_chunk: ChunkCallback | None = None,
                 cache: RemoteCache | None = None) -> list[CaseResult]:
    """Run every case of ``scenario`` (see :func:`run_cases`)."""
    return run_cases(scenario_cases(scenario), chunk, on_chunk, cache)
