"""Local-side observers that reconstruct the present state from delayed samples.

All methods share one compiled loop, :func:`_observe`, and differ only in the
correction terms it adds to the nominal dynamics.  Writing ``f(x1, x2, u) =
Mbar^-1(x1) (u - Cbar(x1, x2) x2 - Gbar(x1))``:

``proposed`` (paper eq. 16)::

    x1' = x2
    x2' = f(x1, x2, 0) + k etahat_d + Kp r_d
    r_d = (q2d - x2(t-d)) + alpha (q1d - x1(t-d)) - S
    S   = int_{t-d}^{t} [Kp r_d + k etahat_d] dsigma

``no_torque``: the same with etahat_d = 0 (in the dynamics and in S).

``hgp``, the single-stage high-gain predictor for a delayed output (the paper's
reference [15], not printed there; the spec's reading)::

    e   = q1d - x1(t-d)
    x1' = x2 + theta c1 e
    x2' = f(x1, x2, 0) + k etahat_d + theta^2 c2 e

With ``torque_input = "tau"`` (Remark 3) ``k etahat_d`` is replaced by
``Mbar^-1(x1) tauhat_d``: ``f(x1, x2, tauhat_d)``.

``twin`` (beyond the paper; a predictive display).  The local side knows what
the paper's observers ignore: the reference q_r it commanded and the PD law
the remote runs.  So it runs the nominal model of the robot under that law,
and only what the nominal model cannot know comes from the delayed link::

    u   = kp (q_r(t) - x1) + kd (qd_r(t) - x2)          the remote's PD, on the estimate
        + [tauhat_d - kp (q_r(t-d) - q1d) - kd (qd_r(t-d) - q2d)]
                                                        disturbance and model error, as
                                                        the SMDO saw them d ago
    x1' = x2
    x2' = f(x1, x2, u) + Kp_twin r_d
    r_d = (q2d - x2(t-d)) + alpha (q1d - x1(t-d)) - S,   S = int_{t-d}^{t} Kp_twin r_d

The PD part is held over each step, as the remote holds it.  The closed loop
it models is stable, so the prediction error decays on its own; r_d is the
paper's delayed-error correction (its window term counts only the correction
injected over the last d seconds, since the input is predicted, not delayed).
Everything it reads is on the local side at time t: the received samples
(t - d) and the reference it sent itself.

``cascade`` (the paper's remedy for large delays, its reference [39]) is
:class:`Cascade`: m stages of this loop, each bridging d/m.

Discretisation (our choice; the paper gives none).  Every delayed quantity
(the received sample, the own history x(t-d), the window sum S) is evaluated
once at the start of each step and held over it, and the state is advanced by
classic RK4 with that held input.  This is the zero-order-hold counterpart of
the plant's RK4 step, so with d = 0, a perfect model and the true torque the
observer reproduces the plant to rounding.  The window integral is a
difference of prefix sums kept in a ring buffer, left rectangle rule:
``S_i = dt * sum_{j=i-A}^{i-1} g_j = P_i - P_{i-A}`` with A the age of the
sample in use (D on a constant link).  The cost of a step does not depend on
d, and the window follows a delay that varies.

Before the first sample arrives (``valid`` False) r_d = 0, etahat_d = 0 and
e = 0: the observer runs open loop on its model.

Divergence: if the state stops being finite or exceeds ``BLOWUP`` the observer
freezes at its last finite state and records the step; the metrics then report
the time the error first crossed their threshold.  Nothing downstream ever
sees a NaN.
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import numpy as np
from numba import njit

from telerecon.robot.dynamics import Dynamics, mujoco_accel, per_joint, twolink_accel

PROPOSED, NO_TORQUE, HGP, TWIN = 0, 1, 2, 3
KINDS = {"proposed": PROPOSED, "no_torque": NO_TORQUE, "hgp": HGP, "twin": TWIN}
BLOWUP = 1e6  # |x| beyond this (rad, rad/s) is a blown-up observer


# The model's forward dynamics, as a global the loop below calls by name.  The
# loop is compiled once per compiled accel (the analytic arm's, and MuJoCo's
# through its C API), each copy bound to its own; interpreted copies of the
# same code are bound to any other model's accel (see observe_kernel).
_ACCEL = twolink_accel


def _observe(kind, valid, age, q1d, q2d, eta_d, tau_d, use_tau, gains, dt, p,
             qr, qdr, qr_d, qdr_d, x1, x2, h1, h2, hp, P, pos, status, out1, out2):
    """Advance an observer over a chunk; state arrays are updated in place.

    ``age[i]`` is how many steps old the sample in use at step i is (d / dt on
    a constant link; the actual age of the newest arrival on a packet link).
    ``gains`` has the rows (Kp, alpha, k, theta, c1, c2, kp, kd) and a column
    per joint; the last two rows are the
    remote PD gains, which only the twin uses, with the commanded reference
    ``qr, qdr`` now and ``qr_d, qdr_d`` when the sample was sent.

    ``h1, h2, hp`` are ring buffers of H rows holding, for each past step,
    x1, x2 and the prefix sum P of the window term g (``P_k = dt sum_{j<k}
    g_j``), so a window of any length A is ``P_k - P_{k-A}``: O(1) per step
    whatever the delay, and correct when the delay varies.  ``pos`` (one
    element) is the ring index, ``status`` = (steps done, step at which the
    observer blew up or -1).  A sample older than H - 1 steps is not used.
    """
    n = x1.shape[0]
    H = h1.shape[0]
    a1 = np.zeros(n)
    a2 = np.zeros(n)
    u = np.zeros(n)
    g = np.zeros(n)
    # RK4 scratch, allocated once per chunk (views or a helper call per step
    # cost numba three times the arithmetic)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    y1 = np.empty(n)
    y2 = np.empty(n)
    v2 = np.empty(n)
    v3 = np.empty(n)
    t1 = np.empty(n)
    t2 = np.empty(n)
    b1 = np.empty(n)
    b2 = np.empty(n)
    for i in range(valid.shape[0]):
        for j in range(n):
            out1[i, j] = x1[j]
            out2[i, j] = x2[j]
        r = pos[0]
        A = age[i]
        have = valid[i] and 0 <= A < H
        rd_slot = (r - A) % H  # where step (now - A) was written
        # inputs held over this step
        for j in range(n):
            Kp, alpha, k, theta = gains[0, j], gains[1, j], gains[2, j], gains[3, j]
            c1, c2, kp, kd = gains[4, j], gains[5, j], gains[6, j], gains[7, j]
            if A > 0:
                x1d = h1[rd_slot, j]
                x2d = h2[rd_slot, j]
                Sj = P[j] - hp[rd_slot, j]
            else:
                x1d = x1[j]
                x2d = x2[j]
                Sj = 0.0
            eta_in = eta_d[i, j] if (have and (kind == PROPOSED or kind == HGP)
                                     and not use_tau) else 0.0
            u[j] = tau_d[i, j] if (have and (kind == PROPOSED or kind == HGP)
                                   and use_tau) else 0.0
            if kind == TWIN:
                # the PD law the remote runs, on the present estimate and the present
                # reference, held over the step as the remote holds it; plus what the
                # nominal model misses, seen d ago: tauhat_d - PD(received sample)
                w_d = (tau_d[i, j] - kp * (qr_d[i, j] - q1d[i, j])
                       - kd * (qdr_d[i, j] - q2d[i, j])) if have else 0.0
                u[j] = kp * (qr[i, j] - x1[j]) + kd * (qdr[i, j] - x2[j]) + w_d
                rd = ((q2d[i, j] - x2d) + alpha * (q1d[i, j] - x1d) - Sj) if have else 0.0
                a1[j] = 0.0
                a2[j] = Kp * rd
                g[j] = Kp * rd
            elif kind == HGP:
                e = (q1d[i, j] - x1d) if have else 0.0
                a1[j] = theta * c1 * e
                a2[j] = k * eta_in + theta * theta * c2 * e
            else:
                rd = ((q2d[i, j] - x2d) + alpha * (q1d[i, j] - x1d) - Sj) if have else 0.0
                a1[j] = 0.0
                a2[j] = k * eta_in + Kp * rd
                g[j] = Kp * rd + k * eta_in
        if kind < HGP and use_tau:
            # Remark 3: the window term uses Mbar^-1(x1) tauhat_d in place of k etahat_d
            for j in range(n):
                b1[j] = 0.0
            _ACCEL(x1, b1, u, p, t1)  # Mbar^-1 (u - G) at zero velocity
            _ACCEL(x1, b1, b1, p, t2)  # Mbar^-1 (-G)
            for j in range(n):
                g[j] += t1[j] - t2[j]
        for j in range(n):
            h1[r, j] = x1[j]
            h2[r, j] = x2[j]
            hp[r, j] = P[j]
            if kind != HGP:
                P[j] += dt * g[j]
        pos[0] = (r + 1) % H
        if status[1] < 0:
            for j in range(n):
                b1[j] = x1[j]
                b2[j] = x2[j]
            # classic RK4 of x1' = x2 + a1, x2' = accel(x1, x2, u) + a2, inputs held
            _ACCEL(x1, x2, u, p, k1)
            for j in range(n):
                y1[j] = x1[j] + 0.5 * dt * (x2[j] + a1[j])
                y2[j] = x2[j] + 0.5 * dt * (k1[j] + a2[j])
                v2[j] = y2[j]
            _ACCEL(y1, y2, u, p, k2)
            for j in range(n):
                y1[j] = x1[j] + 0.5 * dt * (v2[j] + a1[j])
                y2[j] = x2[j] + 0.5 * dt * (k2[j] + a2[j])
                v3[j] = y2[j]
            _ACCEL(y1, y2, u, p, k3)
            for j in range(n):
                y1[j] = x1[j] + dt * (v3[j] + a1[j])
                y2[j] = x2[j] + dt * (k3[j] + a2[j])
            _ACCEL(y1, y2, u, p, k4)
            for j in range(n):
                x1[j] += dt / 6.0 * (x2[j] + 2.0 * v2[j] + 2.0 * v3[j] + y2[j] + 6.0 * a1[j])
                x2[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j] + 6.0 * a2[j])
            ok = True
            for j in range(n):
                if not (abs(x1[j]) < BLOWUP and abs(x2[j]) < BLOWUP):
                    ok = False
            if not ok:
                for j in range(n):
                    x1[j] = b1[j]
                    x2[j] = b2[j]
                status[1] = status[0]
        status[0] += 1


# One source, two ways to run it.  Compiled (and cached on disk) for the
# analytic model, whose accel is a numba function named as a global; numba's
# cache cannot hold a signature with a function-typed argument across
# processes, so the model is not passed in.  Interpreted for any other model
# (MuJoCo's accel is a Python callable): a copy of the same code objects bound
# to globals in which _ACCEL is that model's accel.
def _bound(accel, name: str):
    """The observer loop's code with ``_ACCEL`` bound to ``accel``, as its own function.

    A distinct name matters: numba keys its disk cache by the function's name,
    so each bound copy caches apart.
    """
    g = dict(_observe.__globals__)
    g["_ACCEL"] = accel
    fn = types.FunctionType(_observe.__code__, g, name)
    fn.__qualname__ = name
    return fn


_observe_jit = njit(cache=True, error_model="numpy", nogil=True)(_observe)
_observe_mujoco_jit = njit(cache=True, error_model="numpy", nogil=True)(
    _bound(mujoco_accel, "_observe_mujoco"))
#: the compiled observer loop for each compiled accel
COMPILED = {twolink_accel: _observe_jit, mujoco_accel: _observe_mujoco_jit}


def interpreted(accel):
    """The observer loop's source, run by Python, calling ``accel`` for the dynamics."""
    return _bound(accel, "_observe_interpreted")


def observe_kernel(model: Dynamics):
    """The observer loop for ``model``: compiled where its accel is, else interpreted."""
    accel, _ = model.accel_kernel
    loop = COMPILED.get(accel) if model.compiled else None
    return loop if loop is not None else interpreted(accel)


class Cascade:
    """m observers in a chain, each bridging d/m of the delay.

    Stage 1 is driven by the received samples, which are d old, and
    reconstructs the state d/m later (d - d/m old).  Stage i is driven by
    stage i-1's estimate as if it were a sample d/m old, and reconstructs d/m
    further ahead.  The last stage reconstructs the present.  All stages take
    the torque information that arrived (etahat_d, tauhat_d) and the same
    ``valid`` mask, so none runs ahead of the first arrival.  When D = d/dt is
    not divisible by m, the first D mod m stages bridge one step more.  With
    m = 1 it is the single-stage observer, bit for bit.

    Parameters
    ----------
    stages : int
        m.
    stage : {"proposed", "hgp"}
        The structure of each stage.
    delay_steps : int
        D, the whole delay in steps.
    **kwargs
        Passed to each stage's :class:`Observer`.
    """

    def __init__(self, stages: int, stage: str, model: Dynamics, delay_steps: int, dt: float,
                 x0, xd0, *, predicted_input: bool = False, pd: tuple[float, float] = (0.0, 0.0),
                 reference=None, twin_Kp: float = 1.0, **kwargs) -> None:
        if stages < 1:
            raise ValueError("a cascade needs at least one stage")
        if stage not in ("proposed", "hgp"):
            raise ValueError(f"a cascade stage is 'proposed' or 'hgp', not {stage!r}")
        base, extra = divmod(delay_steps, stages)
        self.delays = [base + (1 if i < extra else 0) for i in range(stages)]
        self.model = model
        self.dt = dt
        self.predicted = predicted_input
        if not predicted_input:
            self.stages = [Observer(stage, model, Di, dt, x0, xd0, **kwargs)
                           for Di in self.delays]
            return
        if reference is None:
            raise ValueError("a cascade with predicted input needs the reference and PD gains")
        # stage i's present lags the real one by the delay the later stages bridge
        self.lags = [sum(self.delays[i + 1:]) for i in range(stages)]
        self.pd, self.reference = pd, reference
        kwargs = {k: v for k, v in kwargs.items() if k != "Kp"}
        self.stages = [Observer("twin", model, Di, dt, x0, xd0, Kp=twin_Kp, pd=pd,
                                reference=reference, reference_lag=lag * dt, **kwargs)
                       for Di, lag in zip(self.delays, self.lags, strict=True)]
        self._k = 0

    @property
    def compiled(self) -> bool:
        return all(s.compiled for s in self.stages)

    @property
    def blown_at(self) -> int | None:
        steps = [s.blown_at for s in self.stages if s.blown_at is not None]
        return min(steps) if steps else None

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        n = len(received["valid"])
        rest = sum(self.delays[1:])
        age = received.get("age")
        age = np.full(n, sum(self.delays), np.int64) if age is None else age
        # stage 1 bridges what the later stages do not; they bridge d/m each
        first = {**received, "age": np.maximum(age - rest, 0)}
        later = [np.full(n, Di, np.int64) for Di in self.delays[1:]]
        if not self.predicted:
            out = self.stages[0].step(first)
            for s, a in zip(self.stages[1:], later, strict=True):
                out = s.step({**received, "q": out.x1, "qd": out.x2, "age": a})
            return out
        # Predicted input: every stage models the remote PD on its own estimate, at its
        # own time, plus the one unknown part the link tells, w = tauhat - PD, seen at
        # t - d on the received sample.  A twin stage computes w from its inputs as
        # tau - PD(its reference d_i ago, its input sample); for stage i > 1 that input
        # is stage i-1's estimate, so its tau is set to make w the received one.
        t = (self._k + np.arange(n)) * self.dt
        self._k += n
        kp, kd = self.pd
        qr, qdr = self.reference(np.maximum(t - age * self.dt, 0.0))
        valid = received["valid"][:, None]
        w = np.where(valid, received["tau_hat"] - kp * (qr - received["q"])
                     - kd * (qdr - received["qd"]), 0.0)
        out = self.stages[0].step(first)
        for s, lag_prev, a in zip(self.stages[1:], self.lags[:-1], later, strict=True):
            qr_i, qdr_i = self.reference(np.maximum(t - lag_prev * self.dt, 0.0))
            tau = w + kp * (qr_i - out.x1) + kd * (qdr_i - out.x2)
            out = s.step({**received, "q": out.x1, "qd": out.x2, "tau_hat": tau, "age": a})
        return out


@dataclass
class ObserverChunk:
    """Output of :meth:`Observer.step` for N samples."""

    x1: np.ndarray  #: reconstructed angles, (N, n) (rad)
    x2: np.ndarray  #: reconstructed velocities, (N, n) (rad/s)


class Observer:
    """A local observer as a stage: consumes received samples, produces estimates.

    Parameters
    ----------
    method : {"proposed", "no_torque", "hgp"}
        Which observer.
    model : Dynamics
        Nominal model.
    delay_steps : int
        The nominal delay D = d / dt of the link (steps): the age of every
        sample on a constant link.
    max_age_steps : int, optional
        The oldest sample the observer will use (default D); its history holds
        that many steps.  On a link whose delay varies, older samples are held
        out and the observer runs on its model until a fresher one arrives.
    reference_lag : float, optional
        The twin models the commanded reference seen this many seconds late
        (a cascade stage whose present lags the real one); default 0.
    dt : float
        Step (s).
    x0, xd0 : array_like
        Initial estimate x1(0), x2(0) (rad, rad/s).
    Kp, alpha : float
        Gains of the predictive observer.
    k : float
        The SMDO's scale (etahat estimates k^-1 M^-1 tau).
    theta, c1, c2 : float
        Gains of the high-gain predictor.
    torque_input : {"eta", "tau"}
        Use k etahat_d (eq. 16) or Mbar^-1(x1) tauhat_d (Remark 3).
    """

    def __init__(self, method: str, model: Dynamics, delay_steps: int, dt: float, x0, xd0,
                 Kp: float, alpha: float, k: float, theta: float = 1.0, c1: float = 2.0,
                 c2: float = 1.0, torque_input: str = "eta",
                 pd: tuple[float, float] = (0.0, 0.0), reference=None,
                 max_age_steps: int | None = None, reference_lag: float = 0.0) -> None:
        if method not in KINDS:
            raise ValueError(f"unknown observer {method!r}")
        if method == "twin" and reference is None:
            raise ValueError("the twin needs the commanded reference and the PD gains")
        self.method = method
        self.kind = KINDS[method]
        self.model = model
        self.dt = float(dt)
        self.use_tau = torque_input == "tau"
        # one row per gain, one column per joint: scalars apply to every joint
        self.gains = np.stack([per_joint(v, model.n, name) for name, v in (
            ("local.Kp", Kp), ("local.alpha", alpha), ("smdo.k", k), ("local.hgp_theta", theta),
            ("local.hgp_c1", c1), ("local.hgp_c2", c2), ("controller.kp", pd[0]),
            ("controller.kd", pd[1]))])
        self.reference = reference
        self.reference_lag = float(reference_lag)
        n = model.n
        self.x1 = np.array(x0, dtype=float)
        self.x2 = np.array(xd0, dtype=float)
        self.delay_steps = int(delay_steps)
        H = max(int(max_age_steps if max_age_steps is not None else delay_steps), 0) + 1
        self.h1 = np.tile(self.x1, (H, 1))
        self.h2 = np.tile(self.x2, (H, 1))
        self.hp = np.zeros((H, n))
        self.P = np.zeros(n)
        self.pos = np.zeros(1, dtype=np.int64)
        self.status = np.array([0, -1], dtype=np.int64)
        self._kernel = observe_kernel(model)

    @property
    def compiled(self) -> bool:
        """Whether this observer runs the compiled loop (which releases the GIL)."""
        return self._kernel in COMPILED.values()

    @property
    def blown_at(self) -> int | None:
        """Step at which the state blew up and was frozen, or None."""
        return None if self.status[1] < 0 else int(self.status[1])

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        """Consume received samples: ``valid``, ``q``, ``qd``, ``eta_hat``, ``tau_hat``."""
        valid = received["valid"]
        N, n = len(valid), self.model.n
        out1 = np.empty((N, n))
        out2 = np.empty((N, n))
        _, p = self.model.accel_kernel

        def c(a):
            return np.ascontiguousarray(a, dtype=float)

        age = received.get("age")
        age = (np.full(N, self.delay_steps, dtype=np.int64) if age is None
               else np.ascontiguousarray(age, dtype=np.int64))
        if self.reference is not None:
            # what the local side commanded: its own record, not a remote sample
            t = (self.status[0] + np.arange(N)) * self.dt
            # a cascade stage's present lags the real one: it sees the reference late
            qr, qdr = self.reference(np.maximum(t - self.reference_lag, 0.0))
            qr_d, qdr_d = self.reference(np.maximum(t - age * self.dt - self.reference_lag, 0.0))
        else:
            qr = qdr = qr_d = qdr_d = np.zeros((0, n))
        self._kernel(self.kind, np.ascontiguousarray(valid, dtype=np.bool_), age, c(received["q"]),
                     c(received["qd"]), c(received["eta_hat"]), c(received["tau_hat"]),
                     self.use_tau, self.gains, self.dt, p, c(qr), c(qdr), c(qr_d), c(qdr_d),
                     self.x1, self.x2, self.h1, self.h2, self.hp, self.P, self.pos, self.status,
                     out1, out2)
        return ObserverChunk(x1=out1, x2=out2)
