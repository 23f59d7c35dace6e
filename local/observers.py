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
:mod:`telerecon.local.cascade`: m stages of this loop, each bridging d/m.

In the loop each method's correction is one small helper that numba inlines,
returning (a1, a2, g), the terms added to x1', to x2' and to the window
integrand: :func:`_proposed` (also ``no_torque``, with etahat_d = 0),
:func:`_hgp` and :func:`_twin`; r_d is :func:`_delayed_error` and the twin's
PD terms are :func:`~telerecon.remote.pd.pd_torque` and
:func:`~telerecon.remote.pd.pd_residual`, the plant's own law.  The gains are
the rows ``KP, ALPHA, K, THETA, C1, C2, PD_KP, PD_KD`` of one (8, n) array.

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

import hashlib
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from telerecon.jit import njit
from telerecon.remote.pd import PDLaw, pd_residual, pd_torque
from telerecon.robot.dynamics import (
    Dynamics,
    mujoco_accel,
    mujoco_friction_accel,
    per_joint,
    twolink_accel,
)
from telerecon.robot.regressor import base_accel

PROPOSED, NO_TORQUE, HGP, TWIN = 0, 1, 2, 3
KINDS = {"proposed": PROPOSED, "no_torque": NO_TORQUE, "hgp": HGP, "twin": TWIN}
BLOWUP = 1e6  # |x| beyond this (rad, rad/s) is a blown-up observer
SCRATCH = 16  #: rows of the observer loop's per-step scratch (its caller's, (SCRATCH, n))

#: rows of the gain array (one column per joint): the predictive observer's Kp and
#: alpha, the SMDO's scale k, the high-gain predictor's theta, c1, c2, and the
#: remote's PD gains kp, kd (used by the twin only)
KP, ALPHA, K, THETA, C1, C2, PD_KP, PD_KD = range(8)
#: the config key behind each row, in row order
GAIN_ROWS = ("local.Kp", "local.alpha", "smdo.k", "local.hgp_theta", "local.hgp_c1",
             "local.hgp_c2", "controller.kp", "controller.kd")
#: how an observer's loop may run (see :func:`observe_kernel`)
KERNELS = ("auto", "compiled", "interpreted")


# The model's forward dynamics, as a global the loop below calls by name.  The
# loop is compiled once per compiled accel (the analytic arm's, and MuJoCo's
# through its C API), each copy bound to its own; interpreted copies of the
# same code are bound to any other model's accel (see observe_kernel).
_ACCEL = twolink_accel


# The per-method corrections.  Each returns (a1, a2, g): the terms added to x1'
# and x2' over the step and the window integrand g (S = int g).  numba inlines
# them into the loop; the interpreted loop calls their Python source.  The
# operation order is the loop's: floating point does not reassociate.


@njit(inline="always", cache=True)
def _delayed_error(q1d, q2d, x1d, x2d, S, alpha):
    """r_d = (q2d - x2(t-d)) + alpha (q1d - x1(t-d)) - S (rad/s), eq. 16."""
    return (q2d - x2d) + alpha * (q1d - x1d) - S


@njit(inline="always", cache=True)
def _proposed(Kp, k, eta, rd):
    """eq. 16: x2' gains k etahat_d + Kp r_d, and so does the window integrand."""
    return 0.0, k * eta + Kp * rd, Kp * rd + k * eta


@njit(inline="always", cache=True)
def _hgp(k, theta, c1, c2, eta, e):
    """High-gain predictor: theta c1 e on x1', k etahat_d + theta^2 c2 e on x2'; no window."""
    return theta * c1 * e, k * eta + theta * theta * c2 * e, 0.0


@njit(inline="always", cache=True)
def _twin(Kp, rd):
    """Twin: Kp_twin r_d on x2' and in the window (its torque enters through u instead)."""
    return 0.0, Kp * rd, Kp * rd


def _observe(kind, valid, age, q1d, q2d, eta_d, tau_d, use_tau, gains, dt, p,
             qr, qdr, qr_d, qdr_d, x1, x2, h1, h2, hp, P, pos, status, out1, out2, scratch):
    """Advance an observer over a chunk; state arrays are updated in place.

    ``age[i]`` is how many steps old the sample in use at step i is (d / dt on
    a constant link; the actual age of the newest arrival on a packet link).
    ``gains`` has the rows ``KP, ALPHA, K, THETA, C1, C2, PD_KP, PD_KD`` and a
    column per joint; the last two are the remote PD gains, which only the
    twin uses, with the commanded reference ``qr, qdr`` now and ``qr_d,
    qdr_d`` when the sample was sent.

    ``h1, h2, hp`` are ring buffers of H rows holding, for each past step,
    x1, x2 and the prefix sum P of the window term g (``P_k = dt sum_{j<k}
    g_j``), so a window of any length A is ``P_k - P_{k-A}``: O(1) per step
    whatever the delay, and correct when the delay varies.  ``pos`` (one
    element) is the ring index, ``status`` = (steps done, step at which the
    observer blew up or -1).  A sample older than H - 1 steps is not used.
    """
    n = x1.shape[0]
    H = h1.shape[0]
    # the per-step rows, SCRATCH of the caller's (SCRATCH, n) array: the live side calls
    # this once a tick, where allocating sixteen arrays cost more than the arithmetic
    # (a helper call per step costs numba three times the arithmetic: the rows are local)
    a1 = scratch[0]
    a2 = scratch[1]
    u = scratch[2]
    g = scratch[3]
    for j in range(n):
        a1[j] = 0.0
        a2[j] = 0.0
        u[j] = 0.0
        g[j] = 0.0
    k1 = scratch[4]
    k2 = scratch[5]
    k3 = scratch[6]
    k4 = scratch[7]
    y1 = scratch[8]
    y2 = scratch[9]
    v2 = scratch[10]
    v3 = scratch[11]
    t1 = scratch[12]
    t2 = scratch[13]
    b1 = scratch[14]
    b2 = scratch[15]
    for i in range(valid.shape[0]):
        for j in range(n):
            out1[i, j] = x1[j]
            out2[i, j] = x2[j]
        r = pos[0]
        A = age[i]
        have = valid[i] and 0 <= A < H
        rd_slot = (r - A) % H  # where step (now - A) was written
        # the torque that arrived drives the paper's observers (not no_torque, not the twin)
        arrived = have and (kind == PROPOSED or kind == HGP)
        # inputs held over this step
        for j in range(n):
            if A > 0:
                x1d = h1[rd_slot, j]
                x2d = h2[rd_slot, j]
                Sj = P[j] - hp[rd_slot, j]
            else:
                x1d = x1[j]
                x2d = x2[j]
                Sj = 0.0
            eta_in = eta_d[i, j] if (arrived and not use_tau) else 0.0
            u[j] = tau_d[i, j] if (arrived and use_tau) else 0.0
            if kind == TWIN:
                # the PD law the remote runs, on the present estimate and the present
                # reference, held over the step as the remote holds it; plus what the
                # nominal model misses, seen d ago: tauhat_d - PD(received sample)
                kp = gains[PD_KP, j]
                kd = gains[PD_KD, j]
                w_d = pd_residual(kp, kd, tau_d[i, j], qr_d[i, j], q1d[i, j], qdr_d[i, j],
                                  q2d[i, j]) if have else 0.0
                u[j] = pd_torque(kp, kd, qr[i, j], x1[j], qdr[i, j], x2[j]) + w_d
                rd = _delayed_error(q1d[i, j], q2d[i, j], x1d, x2d, Sj,
                                    gains[ALPHA, j]) if have else 0.0
                a1[j], a2[j], g[j] = _twin(gains[KP, j], rd)
            elif kind == HGP:
                e = (q1d[i, j] - x1d) if have else 0.0
                a1[j], a2[j], g[j] = _hgp(gains[K, j], gains[THETA, j], gains[C1, j],
                                          gains[C2, j], eta_in, e)
            else:
                rd = _delayed_error(q1d[i, j], q2d[i, j], x1d, x2d, Sj,
                                    gains[ALPHA, j]) if have else 0.0
                a1[j], a2[j], g[j] = _proposed(gains[KP, j], gains[K, j], eta_in, rd)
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
# to globals in which _ACCEL is that model's accel and each inlined helper is
# its Python source.
def _bound(accel, name: str, python: bool = False):
    """The observer loop's code with ``_ACCEL`` bound to ``accel``, as its own function.

    A distinct name matters: numba keys its disk cache by the function's name,
    so each bound copy caches apart.  With ``python`` the numba helpers the
    loop calls are replaced by their Python functions (the same arithmetic,
    without a dispatcher call per joint and step).
    """
    names = {}
    if python:
        for key in _observe.__code__.co_names:
            py_func = getattr(_observe.__globals__.get(key), "py_func", None)
            if py_func is not None:
                names[key] = py_func
    names["_ACCEL"] = accel
    return _with_globals(_observe, name, names)


def _with_globals(template, name: str, names: dict):
    """A copy of function ``template`` named ``name`` whose globals are its own with
    ``names`` replacing theirs (the observer loop bound to a model, the one-tick entries
    bound to a loop)."""
    fn = types.FunctionType(template.__code__, {**template.__globals__, **names}, name)
    fn.__qualname__ = name
    return fn


def sources_tag() -> str:
    """A digest of the files the compiled loops call into: the models' accels, the PD law.

    numba's disk cache checks only the time stamp of the file that defines a
    function, not of the functions it calls: a loop cached against an older
    accel in robot/dynamics.py would load and run that old code (with
    MuJoCo's addresses laid out differently: a crash).  The digest is part of
    each compiled loop's name, so the cache is keyed by those files too.
    """
    from telerecon.remote import pd
    from telerecon.robot import dynamics, mjc, regressor

    robot = Path(dynamics.__file__).parent
    h = hashlib.sha1(usedforsecurity=False)
    # mjregressor (the adaptive twin's) by its file: importing it costs a run without it
    for path in (dynamics.__file__, mjc.__file__, robot / "mjregressor.py", pd.__file__,
                 regressor.__file__):
        h.update(Path(path).read_bytes())
    return h.hexdigest()[:12]


_TAG = sources_tag()
_observe_jit = njit(cache=True, error_model="numpy", nogil=True)(
    _bound(twolink_accel, f"_observe_{_TAG}"))
_observe_mujoco_jit = njit(cache=True, error_model="numpy", nogil=True)(
    _bound(mujoco_accel, f"_observe_mujoco_{_TAG}"))
# the two-link arm in its base parameters (the adaptive twin's model)
_observe_base_jit = njit(cache=True, error_model="numpy", nogil=True)(
    _bound(base_accel, f"_observe_base_{_TAG}"))
# an MJCF arm with its joints' identified friction (the adaptive twin's "friction")
_observe_mujoco_friction_jit = njit(cache=True, error_model="numpy", nogil=True)(
    _bound(mujoco_friction_accel, f"_observe_mujoco_friction_{_TAG}"))
#: the compiled observer loop for each compiled accel
COMPILED = {twolink_accel: _observe_jit, mujoco_accel: _observe_mujoco_jit,
            base_accel: _observe_base_jit, mujoco_friction_accel: _observe_mujoco_friction_jit}


# bound to each compiled loop in turn (_compiled_with), as _ACCEL is in the loop itself
_LOOP = None


def _tick(kind, valid, age, rx, use_tau, gains, dt, p, qr, qdr, qr_d, qdr_d, xs, hist, ints,
          out1, out2, scratch):  # pragma: no cover - compiled
    """The loop (``_LOOP``: a compiled :func:`_observe`) on an observer's state packed in a
    few arrays: ``rx`` (4, N, n) the received q, qd, etahat, tauhat; ``xs`` (3, n) x1, x2,
    P; ``hist`` (3, H, n) h1, h2, hp; ``ints`` pos then status.  The same call on views
    of them, so the same numbers; a third of the arguments to convert on each call (the
    live local side calls it once a tick, where converting them was most of the cost)."""
    _LOOP(kind, valid, age, rx[0], rx[1], rx[2], rx[3], use_tau, gains, dt, p, qr, qdr, qr_d,
          qdr_d, xs[0], xs[1], hist[0], hist[1], hist[2], xs[2], ints[0:1], ints[1:3], out1,
          out2, scratch)


def _compiled_with(template, loop, name: str):
    """``template`` (:func:`_tick`, :func:`_group`) compiled with ``loop`` as its
    ``_LOOP``, under a name of its own (numba caches each function by its name)."""
    return njit(cache=True, error_model="numpy", nogil=True)(
        _with_globals(template, name, {"_LOOP": loop}))


#: the packed one-tick entry of each compiled loop (Observer.step_into)
TICK = {loop: _compiled_with(_tick, loop, f"_tick{i}_{_TAG}")
        for i, loop in enumerate(COMPILED.values())}


def _group(kinds, valid, age, rx, use_tau, gains, dt, p, qr, qdr, qr_d, qdr_d, xs, hist, ints,
           slot, out, scratch):  # pragma: no cover - compiled
    """One tick of M observers of one loop (``_LOOP``) and one model's ``p`` in one call
    (:class:`ObserverGroup`): observer m is :func:`_tick` on row m of ``kinds``,
    ``use_tau``, ``gains``, ``xs``, ``hist``, ``ints``, its estimates into ``out[slot[m]]``
    (x1, x2).  The references are for the one twin among them (the others never read
    them).  The same loop on the same arguments as M calls of :func:`_tick`: the same
    numbers, and one call's conversion of arguments instead of M."""
    for m in range(kinds.shape[0]):
        s = slot[m]
        _LOOP(kinds[m], valid, age, rx[0], rx[1], rx[2], rx[3], use_tau[m], gains[m], dt, p,
              qr, qdr, qr_d, qdr_d, xs[m, 0], xs[m, 1], hist[m, 0], hist[m, 1], hist[m, 2],
              xs[m, 2], ints[m, 0:1], ints[m, 1:3], out[s, 0], out[s, 1], scratch)


#: the one-tick entry of each compiled loop for a group of observers (ObserverGroup)
GROUP = {loop: _compiled_with(_group, loop, f"_group{i}_{_TAG}")
         for i, loop in enumerate(COMPILED.values())}


class ObserverGroup:
    """Observers of one compiled loop stepped one tick by one compiled call (the live
    local side's tick: :meth:`telerecon.local.online.OnlineLocal.step_one`).

    Their states move into stacked arrays (each observer's attributes stay views of
    its rows, so :meth:`Observer.step` runs on them as before).  Which observers fit:
    :meth:`fits`.  ``slots[m]`` is observer m's row of the estimates block that its
    compiled entry (local/fasttick.py ``ONE_GROUP``, the group's :data:`GROUP` call within
    it) writes.
    """

    def __init__(self, observers: list, slots: list[int]) -> None:
        o0 = observers[0]
        self.observers = observers
        self.kernel = o0._kernel  # the members' compiled loop (local/fasttick.py's key)
        self.p = o0.model.accel_kernel[1]
        self.dt = o0.dt
        self.kinds = np.array([o.kind for o in observers], np.int64)
        self.use_tau = np.array([o.use_tau for o in observers], np.bool_)
        self.gains = np.stack([o.gains for o in observers])
        self.xs = np.stack([o._xs for o in observers])
        self.hist = np.stack([o._hist for o in observers])
        self.ints = np.stack([o._ints for o in observers])
        self.slot = np.array(slots, np.int64)
        for m, o in enumerate(observers):
            o._adopt(self.gains[m], self.xs[m], self.hist[m], self.ints[m])
        twins = [o for o in observers if o.reference is not None]
        self.twin = twins[0] if twins else None
        self._scratch = np.zeros((SCRATCH, o0.model.n))

    @staticmethod
    def fits(observers: list) -> bool:
        """Whether these observers can be one group: plain :class:`Observer` s with a
        compiled one-tick loop, the same loop, dt, model parameters (the same array)
        and history length, and at most one with a reference (pure: evaluated ahead)."""
        if not observers or not all(type(o) is Observer and o._tick is not None and
                                    o._packed_state() for o in observers):
            return False
        o0 = observers[0]
        refs = [o for o in observers if o.reference is not None]
        return (all(o._kernel is o0._kernel and o.dt == o0.dt and
                    o.model.accel_kernel[1] is o0.model.accel_kernel[1] and
                    o._hist.shape == o0._hist.shape for o in observers)
                and len(refs) <= 1 and (not refs or refs[0]._tick_reference() is not None))


def interpreted(accel):
    """The observer loop's source, run by Python, calling ``accel`` for the dynamics."""
    return _bound(accel, "_observe_interpreted", python=True)


def observe_kernel(model: Dynamics, kernel: str = "auto"):
    """The observer loop for ``model``.

    Parameters
    ----------
    model : Dynamics
        The nominal model whose ``accel_kernel`` the loop calls.
    kernel : {"auto", "compiled", "interpreted"}
        ``"auto"``: compiled where the model's accel is, else interpreted.
        ``"compiled"``: the compiled loop, or ``ValueError`` if the model has
        none.  ``"interpreted"``: the same source run by Python (slow; the same
        arithmetic, for tests and tracing).
    """
    if kernel not in KERNELS:
        raise ValueError(f"kernel is one of {', '.join(KERNELS)}, not {kernel!r}")
    accel, _ = model.accel_kernel
    loop = COMPILED.get(accel) if model.compiled and kernel != "interpreted" else None
    if loop is None and kernel == "compiled":
        raise ValueError(f"{model!r} has no compiled observer loop")
    return loop if loop is not None else interpreted(accel)


@dataclass
class ObserverChunk:
    """Output of :meth:`Observer.step` for N samples."""

    x1: np.ndarray  #: reconstructed angles, (N, n) (rad)
    x2: np.ndarray  #: reconstructed velocities, (N, n) (rad/s)
    #: (N, P) the parameters in use at each step, for an observer that identifies some
    #: (its ``parameter_names`` name the columns, with their units); None otherwise
    params: np.ndarray | None = None


class Observer:
    """A local observer as a stage: consumes received samples, produces estimates.

    Parameters
    ----------
    method : {"proposed", "no_torque", "hgp", "twin"}
        Which observer.
    model : Dynamics
        Nominal model.
    delay_steps : int
        The nominal delay D = d / dt of the link (steps): the age of every
        sample on a constant link.
    dt : float
        Step (s).
    x0, xd0 : array_like
        Initial estimate x1(0), x2(0) (rad, rad/s).
    Kp, alpha : float
        Gains of the predictive observer (the twin's Kp_twin for ``twin``).
    k : float
        The SMDO's scale (etahat estimates k^-1 M^-1 tau).
    theta, c1, c2 : float
        Gains of the high-gain predictor.
    torque_input : {"eta", "tau"}
        Use k etahat_d (eq. 16) or Mbar^-1(x1) tauhat_d (Remark 3).
    pd : PDLaw or (kp, kd), optional
        The remote's PD law (N m/rad, N m s/rad), which the twin models;
        default none (zero gains).
    reference : Reference, optional
        What the local side commanded, ``reference(t) -> (q_r, qd_r)``; the
        twin needs it.
    max_age_steps : int, optional
        The oldest sample the observer will use (default D); its history holds
        that many steps.  On a link whose delay varies, older samples are held
        out and the observer runs on its model until a fresher one arrives.
    reference_lag : float, optional
        The twin models the commanded reference seen this many seconds late
        (a cascade stage whose present lags the real one); default 0.
    kernel : {"auto", "compiled", "interpreted"}
        How the loop runs (:func:`observe_kernel`): by default compiled where
        the model allows it.  Both give the same numbers.
    """

    def __init__(self, method: str, model: Dynamics, delay_steps: int, dt: float, x0, xd0,
                 Kp: float, alpha: float, k: float, theta: float = 1.0, c1: float = 2.0,
                 c2: float = 1.0, torque_input: str = "eta",
                 pd: PDLaw | tuple[float, float] | None = None, reference=None,
                 max_age_steps: int | None = None, reference_lag: float = 0.0,
                 kernel: str = "auto") -> None:
        if method not in KINDS:
            raise ValueError(f"unknown observer {method!r}")
        if method == "twin" and reference is None:
            raise ValueError("the twin needs the commanded reference and the PD gains")
        self.method = method
        self.kind = KINDS[method]
        self.model = model
        self.dt = float(dt)
        self.use_tau = torque_input == "tau"
        n = model.n
        if not isinstance(pd, PDLaw):
            pd = PDLaw(*((0.0, 0.0) if pd is None else pd), n)
        self.pd = pd
        # one row per gain (KP, ALPHA, ..., PD_KD), one column per joint: scalars apply
        # to every joint
        self.gains = np.stack([per_joint(v, n, name) for name, v in zip(
            GAIN_ROWS, (Kp, alpha, k, theta, c1, c2, pd.kp, pd.kd), strict=True)])
        self.reference = reference
        self.reference_lag = float(reference_lag)
        # the state lives in three arrays (x1, x2, P; h1, h2, hp; pos, status), each
        # attribute a view of one: the one-tick path passes the three (step_into)
        self._xs = np.zeros((3, n))
        self._xs[0], self._xs[1] = np.asarray(x0, dtype=float), np.asarray(xd0, dtype=float)
        self.x1, self.x2, self.P = self._xs
        self.delay_steps = int(delay_steps)
        H = max(int(max_age_steps if max_age_steps is not None else delay_steps), 0) + 1
        self._hist = np.zeros((3, H, n))
        self._hist[0], self._hist[1] = self.x1, self.x2
        self.h1, self.h2, self.hp = self._hist
        self._ints = np.array([0, 0, -1], dtype=np.int64)
        self.pos, self.status = self._ints[0:1], self._ints[1:3]
        self._kernel = observe_kernel(model, kernel)
        self._tick = TICK.get(self._kernel)
        self._tick_ref = None  # the references of the one-tick path (step_into), from blocks
        self._none = np.zeros((0, n))
        self._scratch = np.zeros((SCRATCH, n))  # the loop's per-step rows

    def _packed_state(self) -> bool:
        """Whether x1, x2, P are still the rows of ``_xs`` (nobody rebound them)."""
        own = self._xs if self._xs.base is None else self._xs.base
        return self.x1.base is own and self.x2.base is own

    def _adopt(self, gains: np.ndarray, xs: np.ndarray, hist: np.ndarray,
               ints: np.ndarray) -> None:
        """Move the state into these arrays (rows of an :class:`ObserverGroup`'s, holding
        its values already): every attribute a view of them, as before."""
        self.gains, self._xs, self._hist, self._ints = gains, xs, hist, ints
        self.x1, self.x2, self.P = xs
        self.h1, self.h2, self.hp = hist
        self.pos, self.status = ints[0:1], ints[1:3]

    @property
    def compiled(self) -> bool:
        """Whether this observer runs the compiled loop (which releases the GIL)."""
        return self._kernel in COMPILED.values()

    @property
    def kernel_name(self) -> str:
        """``"compiled"`` or ``"interpreted"``: how this observer's loop runs."""
        return "compiled" if self.compiled else "interpreted"

    @property
    def blown_at(self) -> int | None:
        """Step at which the state blew up and was frozen, or None."""
        return None if self.status[1] < 0 else int(self.status[1])

    def references(self, N: int, age: np.ndarray) -> tuple[np.ndarray, ...]:
        """(q_r, qd_r) now and (q_r, qd_r) when each of the next ``N`` steps' sample was
        taken (``age`` steps before): what the local side commanded, its own record."""
        if N == 1 and self._tick_reference() is not None:
            # one tick: rows of blocks evaluated ahead, the same floats (local/fasttick.py)
            return self.tick_references(age)
        t = (self.status[0] + np.arange(N)) * self.dt
        # a cascade stage's present lags the real one: it sees the reference late
        qr, qdr = self.reference(np.maximum(t - self.reference_lag, 0.0))
        qr_d, qdr_d = self.reference(np.maximum(t - age * self.dt - self.reference_lag, 0.0))
        return qr, qdr, qr_d, qdr_d

    def tick_references(self, age: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`references` of one tick, for an observer whose reference is pure (its
        :meth:`_tick_reference` made): the one-tick paths' call, without the checks."""
        ref = self._tick_ref
        k = int(self.status[0])
        return (*ref.at(k), *ref.late(k, int(age[0])))

    def _tick_reference(self):
        """The block-evaluated reference of the one-tick path, or None (not pure)."""
        if self._tick_ref is None and self.reference is not None:
            from telerecon.local.fasttick import TickReference, is_pure

            self._tick_ref = (TickReference(self.reference, self.dt, self.reference_lag)
                              if is_pure(self.reference) else False)
        return self._tick_ref or None

    def step_into(self, received: dict[str, np.ndarray], out1: np.ndarray,
                  out2: np.ndarray, refs: tuple | None = None) -> None:
        """:meth:`step` for the live local side's one tick, without its set-up: ``received``
        holds C-contiguous arrays of the kernel's dtypes (``valid`` bool, ``age`` int64,
        the rest float64, one row each), ``out1``, ``out2`` two C-contiguous (1, n) arrays
        the estimates are written into.  The same kernel and arguments as :meth:`step`:
        the same numbers.  ``refs``: :meth:`references` of this tick, evaluated by the
        caller (as ``received["reference"]`` is for :meth:`step`)."""
        age = received["age"]
        if refs is not None:
            qr, qdr, qr_d, qdr_d = refs
        elif self.reference is not None:
            qr, qdr, qr_d, qdr_d = self.references(1, age)
        else:
            qr = qdr = qr_d = qdr_d = self._none
        rx = received.get("block")
        if self._tick is not None and rx is not None and self._packed_state():
            self._tick(self.kind, received["valid"], age, rx, self.use_tau, self.gains, self.dt,
                       self.model.accel_kernel[1], qr, qdr, qr_d, qdr_d, self._xs, self._hist,
                       self._ints, out1, out2, self._scratch)
            return
        self._kernel(self.kind, received["valid"], age, received["q"], received["qd"],
                     received["eta_hat"], received["tau_hat"], self.use_tau, self.gains,
                     self.dt, self.model.accel_kernel[1], qr, qdr, qr_d, qdr_d, self.x1,
                     self.x2, self.h1, self.h2, self.hp, self.P, self.pos, self.status,
                     out1, out2, self._scratch)

    def step(self, received: dict[str, np.ndarray],
             out: tuple[np.ndarray, np.ndarray] | None = None) -> ObserverChunk:
        """Consume received samples: ``valid``, ``q``, ``qd``, ``eta_hat``, ``tau_hat``
        (and optionally ``reference``: :meth:`references` of these steps).  ``out``: two
        C-contiguous (N, n) arrays to write the estimates into (else new ones)."""
        valid = received["valid"]
        N, n = len(valid), self.model.n
        out1, out2 = (np.empty((N, n)), np.empty((N, n))) if out is None else out
        _, p = self.model.accel_kernel

        def c(a):
            return np.ascontiguousarray(a, dtype=float)

        age = received.get("age")
        age = (np.full(N, self.delay_steps, dtype=np.int64) if age is None
               else np.ascontiguousarray(age, dtype=np.int64))
        if "reference" in received:  # evaluated by the caller for a longer chunk, sliced
            qr, qdr, qr_d, qdr_d = received["reference"]
        elif self.reference is not None:
            qr, qdr, qr_d, qdr_d = self.references(N, age)
        else:
            qr = qdr = qr_d = qdr_d = np.zeros((0, n))
        self._kernel(self.kind, np.ascontiguousarray(valid, dtype=np.bool_), age, c(received["q"]),
                     c(received["qd"]), c(received["eta_hat"]), c(received["tau_hat"]),
                     self.use_tau, self.gains, self.dt, p, c(qr), c(qdr), c(qr_d), c(qdr_d),
                     self.x1, self.x2, self.h1, self.h2, self.hp, self.P, self.pos, self.status,
                     out1, out2, self._scratch)
        return ObserverChunk(x1=out1, x2=out2)
