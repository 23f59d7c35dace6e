"""The reproduction's typed results, and the measurements that make them from a run.

A run's metrics (``telerecon.metrics``' dict per method) are read once, into
:class:`MethodNumbers`; the rules, the text and the figures read attributes
of these dataclasses, never nested dicts.  The field names are the metrics'
and the JSON's, so ``reproduction.json`` keeps its keys.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from telerecon.engine import CaseResult
from telerecon.local.registry import BASELINES, PAPER
from telerecon.robot import MujocoModel, compile_model, load_spec

from .plan import TEXT

METHODS = PAPER
Setting = tuple[float, str]  # (sim.gravity, smdo.variant)


# ---------------------------------------------------------------------- how a number reads


def fmt(v: float | None, nd: int = 4) -> str:
    if v is None:
        return "diverged"
    if v == 0 or 1e-3 <= abs(v) < 1e4:
        return f"{v:.{nd}g}"
    return f"{v:.3e}"


def and_list(items: Iterable[str], empty: str = TEXT["nowhere"]) -> str:
    """'a', 'a and b', 'a, b and c'; ``empty`` for none."""
    items = list(items)
    if not items:
        return empty
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def ise_ratio(a: float | None, b: float | None) -> float | None:
    """a / b, or None when either diverged."""
    return a / b if a is not None and b is not None and b != 0 else None


# ---------------------------------------------------------------------- the dataclasses


@dataclass(frozen=True)
class MethodNumbers:
    """One method in one run: its ISE of eps1 (None if it diverged) and when it diverged."""

    ise_q: float | None
    diverged: bool
    diverged_at: float | None
    peak_q_err: float | None = None  # max |q - x1| for t >= 2d

    @classmethod
    def of(cls, metrics: Mapping[str, Any]) -> MethodNumbers:
        return cls(metrics["ise_q"], metrics["diverged"], metrics["diverged_at"],
                   metrics.get("peak_q_err"))

    def status(self) -> str:
        """As the tables show it: its ISE, or when it diverged."""
        return f"diverged at {self.diverged_at:.1f} s" if self.diverged else fmt(self.ise_q)


def _pick(res: CaseResult, names: Iterable[str]) -> dict[str, MethodNumbers]:
    return {m: MethodNumbers.of(res.metrics[m]) for m in names if m in res.metrics}


@dataclass(frozen=True)
class RunNumbers:
    """A preset's run at one setting: its delay and gains, the paper's methods, the baselines."""

    delay: float
    Kp: float
    theta: float  # local.hgp_theta
    methods: dict[str, MethodNumbers]  # the paper's (PAPER), those that ran
    baselines: dict[str, MethodNumbers]

    @classmethod
    def of(cls, res: CaseResult) -> RunNumbers:
        cfg = res.config
        return cls(cfg.channel.delay, cfg.local.Kp, cfg.local.hgp_theta,
                   _pick(res, METHODS), _pick(res, BASELINES))

    @property
    def every(self) -> dict[str, MethodNumbers]:
        """The paper's methods, then the baselines."""
        return {**self.methods, **self.baselines}


@dataclass(frozen=True)
class SmdoGains:
    lambda1: float
    lambda3: float
    lambda5: float
    k: float


@dataclass(frozen=True)
class Motion:
    """What sets a constant-velocity extrapolation's error (see :func:`motion_numbers`)."""

    acc_rms: float | None  # rad/s^2, t >= 2d; None if nothing settled
    rms_e1: dict[str, float]  # rad, per method that converged


@dataclass(frozen=True)
class SettingNumbers:
    """Every number the claims and the text use at one setting (gravity x SMDO reading)."""

    gravity: float
    variant: str
    tau_rel: float | None  # settled rms(tau - tau_hat)/rms(tau), worst joint (ideal run)
    peak_at: float | None  # when the proposed observer's peak |e1| is reached (ideal run)
    ideal: RunNumbers
    compare: RunNumbers
    smdo: SmdoGains
    ramp_end: float | None  # the paper reference's ramp, None for another reference
    dt: float
    e2: dict[str, float]  # rms e2 per situation (Fig. 5)
    situations: dict[str, MethodNumbers]  # the proposed observer per situation (Figs. 6-7)
    delays: dict[float, MethodNumbers]  # the proposed observer per delay (Fig. 8)
    motion: Motion  # the compare run's


@dataclass(frozen=True)
class TunedGains:
    """One point of the SMDO gain search and its settled torque error."""

    variant: str
    lambda1: float
    lambda2: float
    lambda3: float
    lambda4: float
    rel: float


@dataclass(frozen=True)
class TunedResult:
    """The SMDO gain search at one gravity, the runs with its best gains, and phi measured."""

    best: TunedGains
    evaluated: int
    printed: float  # the printed gains' settled torque error
    phi: tuple[float, float]  # Assumption 2's phi: (max, 99th percentile)
    phi_at: float  # when phi's maximum is reached
    runs: dict[str, MethodNumbers]  # the proposed observer, per tuned preset

    def to_json(self) -> dict[str, Any]:
        # reproduction.json's "tuned_smdo" entry (phi_at and the runs are listed elsewhere)
        return {"best": asdict(self.best), "evaluated": self.evaluated,
                "printed": self.printed, "phi": self.phi}


@dataclass(frozen=True)
class FairRow:
    """One method's best gain from the fair budget at one delay and gravity."""

    gravity: float
    delay: float
    method: str
    gain: str | None  # the key searched ("Kp", "hgp_theta"); None for a baseline
    best_gain: float | None
    best_ise: float | None  # None if no gain converged
    converged: int
    tried: int


@dataclass(frozen=True)
class SpeedRow:
    """One method against a faster reference (joint b's omega_b) at one gravity."""

    gravity: float
    omega_b: float
    method: str
    ise_q: float | None
    diverged_at: float | None
    diverged: bool
    delay: float
    Kp: float

    @property
    def numbers(self) -> MethodNumbers:
        return MethodNumbers(self.ise_q, self.diverged, self.diverged_at)


# ---------------------------------------------------------------------- measurements


def true_eta(res: CaseResult) -> np.ndarray:
    """eta = k^-1 M^-1(q) tau of the true plant, at every sample."""
    cfg = res.config
    plant = MujocoModel(compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt))
    M = plant.mass_matrix_batch(res.remote.q)
    return np.linalg.solve(M, res.remote.tau[..., None])[..., 0] / cfg.smdo.k


def e2_rms(res: CaseResult) -> float:
    """RMS over joints of e2 = eta - etahat for t >= 2d (the settled part); NaN if T < 2d."""
    settled = res.remote.t >= 2 * res.config.channel.delay
    if not settled.any():
        return float("nan")  # nothing has settled: no number, and no warning about it
    e2 = true_eta(res)[settled] - res.remote.eta_hat[settled]
    return float(np.sqrt(np.mean(e2**2)))


def peak_time(res: CaseResult, method: str) -> float | None:
    """When ``peak_q_err`` (max |q - x1| over joints for t >= 2d) is reached; None if diverged."""
    m = res.metrics[method]
    if m["diverged"] or m["peak_q_err"] is None:
        return None
    t = res.remote.t
    # the same start index as telerecon.metrics.method_metrics
    settle = int(np.searchsorted(t, 2.0 * res.config.channel.delay - 1e-9 * res.config.sim.dt))
    e = np.abs(res.remote.q - res.local.x1[method])[settle:].max(axis=1)
    return float(t[settle + int(np.argmax(e))])


def sgn_rate(variant: str, lambda3: float, k: float) -> float:
    """How fast the sgn term can move etahat: l3 (printed reading) or k l3 (k_scaled)."""
    return lambda3 * (k if variant == "k_scaled" else 1.0)


def motion_numbers(res: CaseResult) -> Motion:
    """What sets a constant-velocity extrapolation's error, for t >= 2d.

    Extrapolating q over an age a at constant velocity errs by the integral of
    (t - s) qdd(s) over the last a seconds, at most a^2/2 max|qdd|; so the
    rms acceleration of the arm (rad/s^2, qdd from the sampled qd), against
    each method's rms angle error (rad) over the same span.
    """
    t, q = res.remote.t, res.remote.q
    settled = t >= 2 * res.config.channel.delay
    if not settled.any():
        return Motion(None, {})
    qdd = np.gradient(res.remote.qd, res.config.sim.dt, axis=0)[settled]
    rms = {m: float(np.sqrt(np.mean((q - x)[settled] ** 2))) for m, x in res.local.x1.items()
           if not res.metrics[m]["diverged"]}
    return Motion(float(np.sqrt(np.mean(qdd**2))), rms)


def phi_stats(res: CaseResult) -> tuple[float, float, float]:
    """Assumption 2's phi, measured: |d/dt eta + k l5 eta| for t >= 2 s (max, 99th pct, t of max).

    A jump of tau (no bounded derivative, which Assumption 2 needs) sets the
    maximum but not the 99th percentile, so the report gives both.
    """
    cfg = res.config
    eta = true_eta(res)
    deta = np.gradient(eta, cfg.sim.dt, axis=0)
    late = res.remote.t >= 2.0
    v = np.abs(deta + cfg.smdo.k * cfg.smdo.lambda5 * eta)[late]
    t = res.remote.t[late]
    return float(v.max()), float(np.percentile(v, 99)), float(t[np.argmax(v.max(axis=1))])
