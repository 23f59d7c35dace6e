"""``adaptive``: the twin on a model of the arm and a PD stiffness identified online from
the delayed stream (docs/BEYOND.md has the equations and the results).

The analytic two-link arm is linear in five base parameters, ``tau = Y pi``
(:mod:`telerecon.robot.regressor`); any MJCF arm in each body's ten inertial
parameters and its joints' armatures (:mod:`telerecon.robot.mjregressor`), of which
:class:`MjcfIdentification` identifies one scale per body (or all ten, or the last
body's ten).  No qdd is
received, so the regression uses the momentum form ``tau = d/dt(P(q, qd) pi) +
W(q, qd) pi``, over the gap between each two samples used and through one first-order
low-pass filter (:func:`_filter_rows`), which needs no derivative of anything measured.
Whatever the link does (loss, jitter, reordering, duplicates, a varying delay, a low
rate), each sample enters once, at the remote step it was taken at, if it is newer than
every sample used so far (:func:`_new_sample`); the equation over a gap of k steps takes
the PD torques the remote held in it from what both ends say (the arm's own integral of
its velocity, a cubic through the error and its rate), and none is made across a gap
above :data:`GAP_MAX`.  The torque is not the SMDO's tauhat (made with the nominal model, it
fits the nominal model) but the remote's PD law on the received sample and the
reference the local side sent: ``Y pi - kp (q_r - q) = kd (qd_r - qd) + w``, solved for
pi and kp (kd stays at its belief: only ratios are identifiable, and only ratios
matter) by recursive least squares with forgetting, relative to a scale, every
``every`` steps of the remote's time (a sample that passes several such times forgets
as much).  The twin runs on the estimate while it is an arm's (two-link: positive
inertias, M(q) positive definite for every q, gravity terms of the nominal's sign,
kp > 0, else the nominal model; MJCF: every body a rigid body's, else, for
``"scale"``, as far towards it as that holds and, with whole bodies identified, the
rigid arm nearest it in the RLS's metric, :func:`_project`), and on the estimate it
takes the disturbance as unknown
(w_d = 0).  An estimate made from data through step i is used from step i + 1, and
only once it has moved by :data:`MOVE` and while it predicts the regression's rows it
has not seen better than the nominal model does (:func:`_gate`); the twin on the nominal
model runs beside it and is given out wherever it has predicted what arrived better
(:func:`_select`), and when the estimate falls back to the nominal model the twin takes
that twin's state (:meth:`AdaptiveTwin._sync`).  When the model in use has moved and passes
a test on what has arrived, the twin's present is recomputed from the newest sample
(:meth:`AdaptiveTwin._reanchor`).  Per step the cost is the filters (O(1),
compiled; only for a new sample); the twin's loop then runs segment by segment between
parameter changes.
"""

from __future__ import annotations

import hashlib
import types
import typing
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numba import types as nbtypes
from numba.experimental import structref

from telerecon.jit import njit
from telerecon.local.fasttick import T_ADAPT, _age, _maximum, _ref_at, _take, late_at
from telerecon.local.observers import PD_KP, Observer, ObserverChunk, sources_tag
from telerecon.local.stages.adaptive import AdaptiveParameters
from telerecon.remote.pd import PDLaw
from telerecon.robot.dynamics import MujocoModel
from telerecon.robot.mjc import address, call2
from telerecon.robot.mjregressor import (
    NB,
    MjcfParameters,
    consistent,
    merged_vector,
    pseudo_inertia,
    rows_at,
)
from telerecon.robot.regressor import NFR, NPI, V0, TwoLinkBaseModel, momentum_rows

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


#: the most an identified two-link base parameter or PD stiffness may differ from the
#: nominal model's, as a factor either way
PRIOR = 4.0


@njit(cache=True)
def _consistent(pi, nominal):  # pragma: no cover - compiled
    """robot.regressor.is_consistent, compiled."""
    for k in range(NPI):
        if not np.isfinite(pi[k]):
            return False
    if pi[0] <= 0.0 or pi[1] <= 0.0 or pi[2] <= 0.0:
        return False
    if pi[0] * pi[1] - pi[2] * pi[2] <= 1e-3 * pi[0] * pi[1]:
        return False
    for k in range(3, NPI):
        if pi[k] * np.sign(nominal[k]) < 0.0:
            return False
    # a vendor's model is not off by more than PRIOR either way: an estimate that is has
    # been misled (by friction, noisy velocities) and would drive the twin off
    for k in range(NPI):
        if nominal[k] != 0.0 and not (nominal[k] / PRIOR <= pi[k] * np.sign(nominal[k])
                                      <= abs(nominal[k]) * PRIOR):
            return False
    return True


#: the largest |lambda dt| of the twin's stiffest mode an estimate with friction may give
#: (:func:`_stiff`): RK4's stability interval on the negative real axis ends at 2.785
STIFF_MAX = 2.0


@njit(cache=True)
def _stiff(pi, kd, dt):  # pragma: no cover - compiled
    """Whether the twin's RK4 at ``dt`` would be unstable on the arm ``pi`` (the base
    parameters, then friction b, f if there are nine) under the PD law's damping ``kd``: the largest
    eigenvalue of M(q)^-1 D, D = diag(kd + b + f / V0) (the velocity gain, the smooth
    sign at its steepest), times dt, above :data:`STIFF_MAX` at some q_b.  An estimate
    near the edge of the consistent set (pi0 pi1 ~ pi2^2: an almost singular M) has a
    tiny inertia in some direction, and the damping over it a rate RK4 at 1 ms cannot
    follow: the twin blows up (measured on hard_real with its lossy link: at 15.5 s,
    pi0 pi1 - pi2^2 = 0.0026 kg^2 m^4)."""
    d1 = kd[0]
    d2 = kd[1]
    if pi.shape[0] >= NPI + NFR:  # with friction
        d1 += pi[NPI] + pi[NPI + 2] / V0
        d2 += pi[NPI + 1] + pi[NPI + 3] / V0
    for k in range(9):
        c = -1.0 + 0.25 * k
        m11 = pi[0] + pi[1] + 2.0 * pi[2] * c
        m12 = pi[1] + pi[2] * c
        m22 = pi[1]
        det = m11 * m22 - m12 * m12
        tr = d1 * m22 + d2 * m11
        disc = tr * tr - 4.0 * det * d1 * d2
        lam = (tr + np.sqrt(max(disc, 0.0))) / (2.0 * det)
        if not lam * dt <= STIFF_MAX:
            return True
    return False


@njit(cache=True)
def _rows(q, qd, i, Pm, W):  # pragma: no cover - compiled
    """P (momentum) and W (the rest) of the received sample i: tau = d/dt(P pi) + W pi."""
    momentum_rows(q[i, 1], qd[i, 0], qd[i, 1], Pm, W)
    s01 = np.sin(q[i, 0] + q[i, 1])
    W[0, 3] = np.sin(q[i, 0])
    W[0, 4] = s01
    W[1, 3] = 0.0
    W[1, 4] = s01
    if Pm.shape[1] > NPI:  # the joints' friction (b qd + f tanh(qd / V0)): no momentum
        for r in range(2):
            for j in range(2):
                Pm[r, NPI + j] = 0.0
                Pm[r, NPI + 2 + j] = 0.0
                W[r, NPI + j] = qd[i, j] if j == r else 0.0
                W[r, NPI + 2 + j] = np.tanh(qd[i, j] / V0) if j == r else 0.0


#: identified parameters: the five base parameters, then the PD stiffness of each joint
NP = NPI + 2
#: what each of the NP identified values is, with its unit (the one list the logs, the
#: metrics and the docs name them by)
PARAMETER_NAMES: tuple[str, ...] = (
    "pi0 (m_a+m_b) l_a^2 [kg m^2]", "pi1 m_b l_b^2 [kg m^2]", "pi2 m_b l_a l_b [kg m^2]",
    "pi3 (m_a+m_b) g l_a [N m]", "pi4 m_b g l_b [N m]", "kp[0] [N m/rad]", "kp[1] [N m/rad]")
#: local.adaptive_parameters = "friction": the base parameters, each joint's viscous
#: friction b and Coulomb friction f (robot.regressor.V0's smooth sign), the stiffnesses
FRICTION_NAMES: tuple[str, ...] = (
    *PARAMETER_NAMES[:NPI], "b[0] viscous [N m s/rad]", "b[1] viscous [N m s/rad]",
    "f[0] Coulomb [N m]", "f[1] Coulomb [N m]", *PARAMETER_NAMES[NPI:])
#: the scales the friction is identified relative to (its nominal is 0): b (N m s/rad),
#: f (N m), about 1 % of the believed kd = 10 and of the gravity torque (~7 N m) on hard;
#: with the default gain (100) a prior of ~1 N m s/rad, ~1 N m, wide against any joint's
FRICTION_SCALE = (0.1, 0.1)
#: an MJCF arm's friction scales (local.adaptive_parameters = "friction"), per joint as a
#: fraction of the believed kd: b (N m s/rad) and f (N m, per rad/s of kd); arm7_real's
#: true b are 2-4 % of its kd.  Only the prior (gain times this, squared) and where the
#: projection starts depend on it
MJCF_FRICTION_SCALE = 0.05
#: the longest gap (s) between two samples taken by the remote across which the regression
#: makes an equation (_filter_rows); after a longer one the filters start afresh from the
#: next sample.  Across a gap the remote's W (Coriolis, gravity) is taken on the trapezoid
#: of its two ends, O(gap^3): measured (hard T = 40 s, arm7_hard T = 20 s, a link of one
#: packet per gap), gaps of 0.1 s still help on both arms (ISE 0.00029 against the twin's
#: 0.0026 on hard, 0.0055 against 0.023 on arm7), but from 0.2 s arm7's estimate is worse
#: than the nominal model (0.085 against 0.077) while hard's still gains up to 0.5 s
GAP_MAX = 0.1
#: the relative change of an estimate that is passed on to the twin (smaller ones wait)
MOVE = 2e-3
#: the change of the model in use (in units of each parameter's scale) that re-anchors
#: the twin (AdaptiveTwin._reanchor)
ANCHOR_MOVE = 0.1
#: the time constant (s) of the running sums of the regression's a priori squared errors,
#: the estimate's and the nominal model's, that gate the estimate (:func:`_gate`)
GATE_TAU = 1.0
#: the rows (joints x update times) counted before the gate lets an estimate through
GATE_ROWS = 20
#: the factor by which the estimate's sum must be below the nominal model's to get
#: through: noisy velocities bias an estimate towards the noise, and an exact nominal's
#: a priori error is the noise's (hard, 17-bit encoder, jittery 100 Hz link: through at
#: 1, 1.009 x twin); at 2 the first estimates on a clean jittery link wait too long
#: (hard, T = 6 s, d = 1 s: 0.70 x twin against 0.60 x at 1 and 1.5)
GATE_MARGIN = 1.5
#: once through, the estimate stays until its sum is above this times the nominal's
GATE_KEEP = 2.0
#: the most re-anchorings tried per delay: the first estimates come in steps, and each
#: waits for a try.  Measured (adaptive / twin, and its cost in twins, at 1, 2, 4): hard
#: 0.092, 0.077, 0.075 (3.1, 3.5, 3.6), at d = 4 s 0.098 at 2 against 0.080 at 4; on a
#: jittery 100 Hz link, T = 6 s, d = 1 s, 0.71, 0.62, 0.60; arm7_real 0.318 at each,
#: but 17, 37, 53 re-anchorings (5.9, 5.7, 7.5 twins)
ANCHOR_RATE = 4
#: the shortest stretch of arrived samples (steps) a model is tested on before it re-anchors
ANCHOR_TEST = 50
#: the longest such test, as a fraction 1/ANCHOR_SPAN of the sample's age
ANCHOR_SPAN = 8


@njit(cache=True, inline="always")
def _filter_rows(Pm, W, tau, err, q, qd, ed, kd, filt, first, a, dt, k,
                 mid):  # pragma: no cover - compiled
    """One step of the regression's filters, over the ``k`` >= 1 remote steps from the
    previous sample used to this one (:func:`_new_sample` says which samples are used).

    Over one step the held torque tau_{i-1} moves the momentum by
    p_i - p_{i-1} = dt tau_{i-1} - dt (W_{i-1} + W_i) / 2, to O(dt^3).  Over k steps,
    h = k dt, it moves by p_i - p_{i-k} = dt sum_m tau_m - h (W_{i-k} + W_i) / 2 (the
    trapezoid, to O(h^3)), the sum over the k torques the remote held in between, each
    its PD law kp e + kd e' on a state that has not arrived (e = q_r - q, e' =
    qd_r - qd).  Divided by h (a rate, as at k = 1), the sum is that of the line between
    the two ends, w0 x_{i-k} + w1 x_i with w0 = (k + 1) / (2 k), w1 = (k - 1) / (2 k)
    (1 and 0 at k = 1: the held torque), corrected where the ends say more:

    * kd e': the line misses a light joint's quick moves in the gap (on arm7 at 50 Hz
      the mean PD torque over a gap was 16 % off).  The arm integrates its own
      velocity: dt sum qd_m = q_i - q_{i-k} - dt (qd_i - qd_{i-k}) / 2 to O(dt^2); the
      reference's velocity, which moves slowly, stays on the line;
    * kp e: the cubic through both ends' e and e' (Hermite, O(h^5)), the line's sum
      minus dt (k - 1/k) (e'_i - e'_{i-k}) / 12; on e, not on q alone, where the
      reference's curvature and the arm's, which tracks it, cancel.

    Measured on hard and arm7_hard (the mean PD torque over gaps of 10 to 100 steps,
    against the remote's own): 0.15-0.2 % (hard) and 9-20 % (arm7) off on the line,
    0.0006-0.009 % and 0.08-2 % with both corrections.  The same first-order filter
    runs on each side, its gain ``a`` = 1 - exp(-lam h) the gap's (zero at the first
    sample), so the filtered equation holds as exactly, from the first sample on and
    whatever the arm did before it, however unevenly the samples are spaced.

    ``tau`` is the damping torque kd e' of this sample (with any known passive force),
    ``err`` its e, ``q``, ``qd`` its state, ``ed`` its e'.  ``filt`` holds the filtered
    regressor row (P_i - P_{i-k}) / h + (W_{i-k} + W_i) / 2 (n x npi), the filtered tau
    and err over the gap (n each), then the previous sample's P, W (n x npi each), tau,
    err, q, qd, ed (n each); flattened.  ``Pm`` becomes the filtered row, ``mid`` the
    filtered tau then err.  With ``first`` only the previous sample is replaced: the
    filters keep what they hold, and no equation joins them."""
    n, npi = Pm.shape
    m = n * npi
    GZ, GT, GE = 0, m, m + n
    PX, PW, PT, PE = m + 2 * n, 2 * m + 2 * n, 3 * m + 2 * n, 3 * m + 3 * n
    PQ, PV, PD = 3 * m + 4 * n, 3 * m + 5 * n, 3 * m + 6 * n
    h = k * dt
    w0 = 0.5 * (k + 1) / k
    w1 = 0.5 * (k - 1) / k
    for r in range(n):
        for c in range(npi):
            s = r * npi + c
            if not first:
                z = (Pm[r, c] - filt[PX + s]) / h + 0.5 * (filt[PW + s] + W[r, c])
                filt[GZ + s] += a * (z - filt[GZ + s])
            filt[PX + s] = Pm[r, c]
            filt[PW + s] = W[r, c]
            Pm[r, c] = filt[GZ + s]
        if not first:
            if k == 1:  # the torque held over the step, known exactly
                tb = filt[PT + r]
                eb = filt[PE + r]
            else:
                tb = (w0 * filt[PT + r] + w1 * tau[r]
                      + kd[r] * (0.5 * (filt[PV + r] + qd[r]) - (q[r] - filt[PQ + r]) / h))
                eb = (w0 * filt[PE + r] + w1 * err[r]
                      - dt * (k - 1.0 / k) * (ed[r] - filt[PD + r]) / 12.0)
            filt[GT + r] += a * (tb - filt[GT + r])
            filt[GE + r] += a * (eb - filt[GE + r])
        filt[PT + r] = tau[r]
        filt[PE + r] = err[r]
        filt[PQ + r] = q[r]
        filt[PV + r] = qd[r]
        filt[PD + r] = ed[r]
        mid[r] = filt[GT + r]
        mid[n + r] = filt[GE + r]


@njit(cache=True, inline="always")
def _new_sample(valid, age, step0, i, count, every, phase, gap_max):  # pragma: no cover
    """Whether row i brings a sample the regression has not used; (new, k, first, updates).

    The sample in use at local step ``step0 + i`` was taken at remote step
    s = step0 + i - age[i].  A packet link hands on the newest sample that has arrived
    and holds it until a newer one does (channel/packets.py: a packet older than the one
    in use, overtaken, never reaches the observer), so a row may repeat the last sample
    (held, or a duplicate), skip remote steps (a lower rate, loss, a packet overtaken)
    or have none (``valid`` False).  A sample enters the regression once, at its own
    time stamp s, and only if it is newer than every sample used so far: the filters
    run forward in the remote's time.  ``count`` is (samples used, remote step of the
    newest used, -1 before any, and (that + ``phase``) // ``every``), updated here.  For
    a new sample: k = s - last, the remote steps since the last sample used; ``first``,
    whether it starts the filters afresh (the first sample, or a gap above ``gap_max``
    steps, across which no equation is made); ``updates``, how many update times it
    passes (multiples of ``every`` of s + ``phase``: on a constant link of D = ``phase``
    steps, the local steps that are multiples of ``every``), each of which costs one
    forgetting step."""
    if not valid[i]:
        return False, 0, False, 0
    s = step0 + i - age[i]
    last = count[1]
    if s <= last:
        return False, 0, False, 0
    k = s - last
    first = count[0] == 0 or k > gap_max
    u = (s + phase) // every
    updates = u - count[2]
    count[0] += 1
    count[1] = s
    count[2] = u
    return True, k, first, updates


@njit(cache=True, inline="always")
def _phi_row(Pm, mid, scale, r, phi):  # pragma: no cover - compiled
    """Row r of the regression in theta's units: phi = (Pm[r] scale, -err_r at kp_r)."""
    n, npi = Pm.shape
    for k in range(npi):
        phi[k] = Pm[r, k] * scale[k]
    for j in range(n):
        phi[npi + j] = -mid[n + r] * scale[npi + j] if j == r else 0.0


@njit(cache=True, inline="always")
def _regress(Pm, mid, scale, theta, P, P0tr, mu, phi, Pphi, Lam):  # pragma: no cover - compiled
    """RLS on theta = (pi, kp) / scale, one row per joint:
    Y pi - kp (q_r - q) = kd (qd_r - qd) (+ passive forces).  With a ``Lam`` of P's
    shape (not 0 x 0) the information matrix Lam = P^-1 is kept beside P: a row phi
    with forgetting f makes P' = (P - P phi phi^T P / (f + phi^T P phi)) / f, so
    Lam' = f Lam + phi phi^T.  (theta - theta_rls)^T Lam (theta - theta_rls) is then the
    least-squares cost of theta up to a constant: what :func:`_project` minimises."""
    n = Pm.shape[0]
    NPT = theta.shape[0]
    info = Lam.shape[0] > 0
    for r in range(n):
        _phi_row(Pm, mid, scale, r, phi)
        e = mid[r]
        den = 0.0
        for k in range(NPT):
            e -= phi[k] * theta[k]
            Pphi[k] = 0.0
            for m in range(NPT):
                Pphi[k] += P[k, m] * phi[m]
            den += phi[k] * Pphi[k]
        tr = 0.0
        for k in range(NPT):
            tr += P[k, k]
        # forgetting only while the covariance is below its start: no wind-up
        f = mu if tr < P0tr else 1.0
        den += f
        for k in range(NPT):
            theta[k] += Pphi[k] / den * e
        for k in range(NPT):
            for m in range(NPT):
                P[k, m] = (P[k, m] - Pphi[k] * Pphi[m] / den) / f
                if info:
                    Lam[k, m] = f * Lam[k, m] + phi[k] * phi[m]


@njit(cache=True, inline="always")
def _gate(Pm, mid, scale, theta, nominal, P, gate, f, phi):  # pragma: no cover - compiled
    """Add this update time's rows to the gate's running sums, each first decayed by ``f``:
    ``gate`` = (the estimate's a priori squared error, the nominal model's, rows counted,
    their decayed count, the rows' phi' P phi; then whether the estimate is through,
    :func:`_gated`). The errors are those of the regression's equation (:func:`_regress`,
    N m) on rows the estimate has not yet seen; phi' P phi times the estimate's mean
    squared error is the part of it the estimate's own uncertainty explains. The estimate
    is passed on only while its error, and its uncertainty, are both below the nominal
    model's error (:func:`_gated`): an out-of-sample test on what has arrived, at once,
    where the twins' own test (:func:`_select`) waits a delay for the present they
    predicted. With noisy velocities the first updates fit the noise (hard with a 17-bit
    encoder: kp 30 -> 22.6 N m/rad at the first update); they fail this, as the first
    estimates from a model error the parameters cannot take (joint friction) do, whose
    twin drove off (hard with every error class at once: diverged)."""
    n = Pm.shape[0]
    NPT = theta.shape[0]
    for k in range(5):
        if k != 2:
            gate[k] *= f
    for r in range(n):
        _phi_row(Pm, mid, scale, r, phi)
        e = mid[r]
        e0 = mid[r]
        v = 0.0
        for k in range(NPT):
            e -= phi[k] * theta[k]
            e0 -= phi[k] * (nominal[k] / scale[k] if scale[k] != 0.0 else 1.0)
            s = 0.0
            for m in range(NPT):
                s += P[k, m] * phi[m]
            v += phi[k] * s
        gate[0] += e * e
        gate[1] += e0 * e0
        gate[2] += 1.0
        gate[3] += 1.0
        gate[4] += v


@njit(cache=True, inline="always")
def _gated(gate):  # pragma: no cover - compiled
    """Whether the estimate passes :func:`_gate`'s test, with hysteresis: once through,
    it stays until its error is above :data:`GATE_KEEP` times the nominal model's (each
    fall back to the nominal model costs the twin its re-anchored present: flapping at
    the edge cost hard on a jittery link 0.71 against 0.51 x twin)."""
    if gate[2] < GATE_ROWS:
        ok = False
    elif gate[5] > 0.0:
        ok = gate[0] < GATE_KEEP * gate[1]
    else:
        ok = (GATE_MARGIN * gate[0] < gate[1]
              and GATE_MARGIN * gate[4] * gate[0] / gate[3] < gate[1])
    gate[5] = 1.0 if ok else 0.0
    return ok


@njit(cache=True, inline="always")
def _estimate(theta, scale, P, P0tr, excited, phi):  # pragma: no cover - compiled
    """The estimate in its own units, phi = theta scale, and which parameters the data have
    excited (variance once below 0.9 of its start; for the logs and the tests).  Where
    the data do not excite a parameter its estimate does not move from the nominal
    start: the covariance only grows there, up to its start."""
    NPT = theta.shape[0]
    for k in range(NPT):
        if P[k, k] < 0.9 * P0tr / NPT:
            excited[k] = True
        phi[k] = theta[k] * scale[k]


@njit(cache=True, inline="always")
def _record(i, used, nominal, out, changed, at_nominal):  # pragma: no cover - compiled
    same = True
    nom = True
    for k in range(used.shape[0]):
        out[i, k] = used[k]
        if i > 0 and used[k] != out[i - 1, k]:
            same = False
        if used[k] != nominal[k]:
            nom = False
    changed[i] = not same
    at_nominal[i] = nom


def _identify(valid, age, q, qd, err, ed, tau, kd, step0, phase, gap_max, dt, lam, mu, every,
              warm, scale, nominal, theta, P, P0tr, filt, count, excited, used, gate, out,
              changed, at_nominal, work):  # pragma: no cover
    """Filter the received samples and update the RLS estimate; ``out[i]`` is the pi in use
    from step i + 1 (module docstring), ``changed[i]`` whether it differs from
    ``out[i - 1]`` (i >= 1), ``at_nominal[i]`` whether it is the nominal model's.
    ``err`` is the PD law's angle error q_r - q, ``ed`` its rate qd_r - qd and ``tau``
    its damping torque kd (qd_r - qd) on each received sample (``kd`` the believed
    damping), ``age`` its age (steps).  Each sample is used once, at the remote step it
    was taken at (:func:`_new_sample`), over the gap from the last one used
    (:func:`_filter_rows`).  State arrays change in place:
    ``filt`` (:func:`_filter_rows`); ``count`` (3,) (:func:`_new_sample`);
    ``excited`` (NP,) bool, which parameters the data have excited; ``used`` (NP,)
    the pi in use; ``gate`` (3,) :func:`_gate`'s sums.  theta is relative to ``scale``
    (the nominal, but where that is 0).
    With nine model parameters (local.adaptive_parameters = "friction") the four after
    the base parameters are the joints' friction b, f (:func:`_rows`); an estimate of
    them below 0 is used as 0 (the nearest friction that dissipates).  ``work``: the
    scratch rows (:meth:`TwoLinkIdentification.scratch`), each written before it is read."""
    NPT = theta.shape[0]
    npi = NPT - 2
    a1 = 1.0 - np.exp(-lam * dt)
    # _regress keeps no information matrix (no_info); mid: F[tau], F[err] over the last gap
    no_info, Pm, W, phi, Pphi, mid = work
    for i in range(valid.shape[0]):
        new, gap, first, updates = _new_sample(valid, age, step0, i, count, every, phase,
                                             gap_max)
        if new:
            _rows(q, qd, i, Pm, W)
            a = a1 if gap == 1 else 1.0 - np.exp(-lam * (gap * dt))
            _filter_rows(Pm, W, tau[i], err[i], q[i], qd[i], ed[i], kd, filt, first, a, dt,
                         gap, mid)
            if not first and count[0] > warm and updates > 0:
                _gate(Pm, mid, scale, theta, nominal, P, gate, np.exp(-gap * dt / GATE_TAU), phi)
                # forgetting by the remote's time: once per update time the gap passed
                _regress(Pm, mid, scale, theta, P, P0tr, mu if updates == 1 else
                         mu ** updates, phi, Pphi, no_info)
                # the estimate is used while it is an arm's, else the nominal model
                _estimate(theta, scale, P, P0tr, excited, phi)
                for k in range(NPI, npi):  # friction: at least 0 (projected, not refused)
                    if phi[k] < 0.0:
                        phi[k] = 0.0
                # an arm's, with stiffnesses within PRIOR of the believed ones
                ok = (_consistent(phi, nominal) and nominal[npi] / PRIOR < phi[npi]
                      < nominal[npi] * PRIOR and nominal[npi + 1] / PRIOR < phi[npi + 1]
                      < nominal[npi + 1] * PRIOR)
                # and one the twin can integrate (an almost singular M under the PD law's
                # damping, with or without friction: hard_real's scale parameters blew
                # the twin up at 12.2 s, pi0 pi1 - pi2^2 = 0.0013 kg^2 m^4)
                if ok:
                    ok = not _stiff(phi[:npi], kd, dt)
                # and one that predicts the equation better than the nominal model
                ok = ok and _gated(gate)
                # a new estimate replaces the one in use only when some parameter has moved
                # by more than MOVE of itself (friction, which starts at 0: of its scale):
                # each change costs the twin a segment
                moved = False
                for k in range(NPT):
                    thr = MOVE * abs(used[k])
                    if NPI <= k < npi:
                        thr = max(thr, MOVE * scale[k])
                    moved = moved or abs(phi[k] - used[k]) > thr
                for k in range(NPT):
                    if not ok:
                        used[k] = nominal[k]
                    elif moved:
                        used[k] = phi[k]
        _record(i, used, nominal, out, changed, at_nominal)


#: how far inside the set of rigid bodies an MJCF body's estimate must be to be used
#: (relative Cholesky pivot of its pseudo-inertia, :func:`robot.mjregressor.consistent`)
MARGIN = 1e-6


#: bisection steps towards an estimate that is not a rigid arm's (2^-20 of the way)
BISECTIONS = 20


@njit(cache=True)
def _arm(phi, nr, npi, nblocks, bptr, bidx, bval, pif):  # pragma: no cover - compiled
    """Whether rho = phi[:nr] (pi = B rho) is a rigid arm's and the stiffnesses
    phi[nr:] are above zero: every body's pseudo-inertia positive definite, every
    armature at least zero."""
    for k in range(npi):
        pif[k] = 0.0
    for c in range(nr):
        for k in range(bptr[c], bptr[c + 1]):
            pif[bidx[k]] += bval[k] * phi[c]
    for blk in range(nblocks):
        if not consistent(pif, NB * blk, MARGIN):
            return False
    for k in range(NB * nblocks, npi):
        if not pif[k] >= 0.0:
            return False
    for k in range(nr, phi.shape[0]):
        if not phi[k] > 0.0:
            return False
    return True


#: the margin of every body the projection makes (:func:`_project`): its pseudo-inertia
#: J - EPS J_nominal stays positive definite.  A body may then not shrink to a point or
#: a plane (J singular), where the twin's M(q) would be singular along a joint with no
#: armature left; EPS = 1e-3 is a body 3 % of the nominal's size along its thinnest axis
#: (J is a second moment), far below any real error of a vendor's model (arm7_hard's
#: truth is 1.25 J_nominal, arm7_real's flange and payload 8 J_nominal in mass)
EPS = 1e-3
#: the projection's log-barrier (:func:`_project`), relative: each call weights it by
#: BARRIER q / nu, q the least-squares cost where it starts and nu the barrier's order
#: (4 per body, 1 per armature), so the answer's cost is within BARRIER q of the
#: constrained minimum's (the log-barrier's duality gap, nu times its weight) and the
#: answer keeps off the set's edge in proportion: a fixed weight is either too small
#: for a large cost (the answer at the edge to rounding, where Newton's step stalls) or
#: too large for a small one
BARRIER = 1e-4
#: Newton steps of the projection per update (:func:`_project`): it starts from the
#: last update's answer, which the RLS moves little per update, and Newton converges
#: quadratically near it
PROJECT_STEPS = 3
#: how far towards the nominal the projection's next start is moved from an RLS
#: estimate that is inside the set (:func:`_project`)
CENTRE = 1e-3


@njit(cache=True)
def _cholesky(A, L):  # pragma: no cover - compiled
    """L L^T = A (lower, into ``L``; A unchanged); False if A is not positive definite."""
    n = A.shape[0]
    for k in range(n):
        d = A[k, k]
        for m in range(k):
            d -= L[k, m] * L[k, m]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        L[k, k] = d
        for r in range(k + 1, n):
            s = A[r, k]
            for m in range(k):
                s -= L[r, m] * L[k, m]
            L[r, k] = s / d
        for r in range(k):
            L[r, k] = 0.0
    return True


@njit(cache=True)
def _chol_solve(L, b, out):  # pragma: no cover - compiled
    """out = (L L^T)^-1 b."""
    n = L.shape[0]
    for k in range(n):
        s = b[k]
        for m in range(k):
            s -= L[k, m] * out[m]
        out[k] = s / L[k, k]
    for k in range(n - 1, -1, -1):
        s = out[k]
        for m in range(k + 1, n):
            s -= L[m, k] * out[m]
        out[k] = s / L[k, k]


@njit(cache=True, inline="always")
def _slack(t, cidx, cval, coff, k):  # pragma: no cover - compiled
    """Linear constraint k of the projection's set at theta = ``t``: sum of ``cval[k]``
    times t at ``cidx[k]`` (-1: none) minus ``coff[k]``; the set has it above 0."""
    v = -coff[k]
    for m in range(cidx.shape[1]):
        if cidx[k, m] >= 0:
            v += cval[k, m] * t[cidx[k, m]]
    return v


@njit(cache=True)
def _merit(t, traw, Lam, cidx, cval, coff, starts, base, scale, M, L,
           mu):  # pragma: no cover - compiled
    """The cost :func:`_project` minimises at theta = ``t``: (t - traw)^T Lam (t - traw)
    + ``mu`` (-log det of every body's J(t scale) - J(base), -log of every linear
    constraint's slack, :func:`_slack`); inf outside the set (a body's J - J(base) not
    positive definite, a slack not above 0)."""
    NPT = t.shape[0]
    c = 0.0
    for k in range(coff.shape[0]):
        v = _slack(t, cidx, cval, coff, k)
        if not v > 0.0:
            return np.inf
        c -= mu * np.log(v)
    d = np.empty(NB)
    for s in starts:
        for k in range(NB):
            d[k] = t[s + k] * scale[s + k] - base[s + k]
        pseudo_inertia(d, 0, M)
        if not _cholesky(M, L):
            return np.inf
        for k in range(4):
            c -= 2.0 * mu * np.log(L[k, k])
    q = 0.0
    for j in range(NPT):
        s = 0.0
        for m in range(NPT):
            s += Lam[j, m] * (t[m] - traw[m])
        q += (t[j] - traw[j]) * s
    return c + q


@njit(cache=True)
def _project(traw, Lam, x, bar, cidx, cval, coff, starts, base, scale, A, center,
             t):  # pragma: no cover - compiled
    """The rigid arm nearest the RLS estimate ``traw`` in the RLS's own metric, into
    ``t``: theta minimising (theta - traw)^T Lam (theta - traw) (Lam the information
    matrix, :func:`_regress`) over the arms whose bodies (blocks from ``starts``)
    have J(theta scale) - J(base) positive definite and that meet the linear
    constraints (:func:`_slack`: each armature and friction at least 0, an armature
    at least what RK4 needs); the stiffnesses are free.  That is the
    least-squares estimate among the rigid arms: a direction the data have not excited
    (a large P, a small Lam) costs almost nothing to move along, so the estimate
    becomes a body's by moving where the data say nothing, not by stopping short
    where they do.  The problem is convex (a quadratic over a convex set: J is linear
    in pi), with one minimum.

    If ``traw`` is inside the set it is the answer, exactly.  Else interior-point
    steps: :data:`PROJECT_STEPS` Newton steps (halved until the cost falls, Armijo)
    on the cost plus mu times -log det of every body's M = J - J(base) and -log of
    every constraint's slack (:func:`_merit`), from the last answer ``x`` (inside, and
    updated): the barrier is inf outside, so every answer is inside.  mu follows
    the barrier method's path, kept in ``bar[0]`` from call to call: from q / nu
    (q the least-squares cost at ``x``, nu the barrier's order) down by 10 each time
    Newton has centred on it, to :data:`BARRIER` q / nu.  Each body's barrier Hessian
    is tr(M^-1 A_i M^-1 A_j), ``A[i]`` the pseudo-inertia of parameter i's unit
    vector; the function is self-concordant, and Newton's method on it converges from
    anywhere inside, quadratically near the answer (Nesterov & Nemirovski).

    (Tried first: Gauss-Newton on the ten log-Cholesky coordinates of each body,
    Rucker & Wensing 2022, a rigid body for every value.  Where the minimum is on the
    set's edge, as it is for any body the data do not fully excite, it lies at
    infinity in those coordinates (a log of 0); the steps shrank with the Jacobian
    there and stalled, from different starts at costs up to 3 times apart.)"""
    NPT = x.shape[0]
    M = np.empty((4, 4))
    L4 = np.empty((4, 4))
    inside = np.isfinite(_merit(traw, traw, Lam, cidx, cval, coff, starts, base, scale, M, L4,
                                1.0))
    if inside:
        # the next call starts from it, a hair towards ``center`` (the nominal): raw may
        # be inside by a rounding error, where the barrier's Hessian is too large for
        # Newton's step; M is linear in theta, so this point's M is at least
        # CENTRE M(center) whatever raw's is
        for j in range(NPT):
            t[j] = traw[j]
            x[j] = (1.0 - CENTRE) * traw[j] + CENTRE * center[j]
        bar[0] = np.inf  # when it leaves the set, the path starts afresh
        return
    H = np.empty((NPT, NPT))
    L = np.empty((NPT, NPT))
    g = np.empty(NPT)
    dx = np.empty(NPT)
    Mi = np.empty((4, 4))
    C = np.empty((NB, 4, 4))
    d = np.empty(NB)
    e = np.zeros(4)
    col = np.empty(4)
    nu = 4.0 * starts.shape[0] + coff.shape[0]
    q = max(_merit(x, traw, Lam, cidx, cval, coff, starts, base, scale, M, L4, 0.0), 1e-300)
    mu = max(min(bar[0], q / nu), BARRIER * q / nu)
    for _ in range(PROJECT_STEPS):
        for j in range(NPT):  # the cost's gradient and Hessian: 2 Lam (x - traw), 2 Lam
            s = 0.0
            for m in range(NPT):
                s += Lam[j, m] * (x[m] - traw[m])
                H[j, m] = 2.0 * Lam[j, m]
            g[j] = 2.0 * s
        for k in range(coff.shape[0]):  # -mu log(slack_k), the slack linear in x
            v = _slack(x, cidx, cval, coff, k)
            for m1 in range(cidx.shape[1]):
                a = cidx[k, m1]
                if a < 0:
                    continue
                g[a] -= mu * cval[k, m1] / v
                for m2 in range(cidx.shape[1]):
                    b = cidx[k, m2]
                    if b >= 0:
                        H[a, b] += mu * cval[k, m1] * cval[k, m2] / (v * v)
        for s0 in starts:  # -mu log det M, M = J(x scale) - J(base)
            for k in range(NB):
                d[k] = x[s0 + k] * scale[s0 + k] - base[s0 + k]
            pseudo_inertia(d, 0, M)
            _cholesky(M, L4)
            for c in range(4):  # M^-1, a column at a time
                for r in range(4):
                    e[r] = 1.0 if r == c else 0.0
                _chol_solve(L4, e, col)
                for r in range(4):
                    Mi[r, c] = col[r]
            for i in range(NB):  # C_i = M^-1 A_i scale_i
                for r in range(4):
                    for c in range(4):
                        v = 0.0
                        for k in range(4):
                            v += Mi[r, k] * A[i, k, c]
                        C[i, r, c] = v * scale[s0 + i]
            for i in range(NB):
                tr = 0.0
                for r in range(4):
                    tr += C[i, r, r]
                g[s0 + i] -= mu * tr
                for j in range(i, NB):
                    v = 0.0
                    for r in range(4):
                        for c in range(4):
                            v += C[i, r, c] * C[j, c, r]
                    H[s0 + i, s0 + j] += mu * v
                    if j != i:
                        H[s0 + j, s0 + i] += mu * v
        # H is positive definite (Lam is, the barrier's Hessian is semidefinite); where
        # rounding says otherwise (an answer very near the edge), Levenberg's damping
        damp = 1e-12
        factored = _cholesky(H, L)
        while not factored and damp < 1.0:  # pragma: no cover - rounding only
            for j in range(NPT):
                H[j, j] *= 1.0 + damp
            damp *= 10.0
            factored = _cholesky(H, L)
        if not factored:  # pragma: no cover
            break
        _chol_solve(L, g, dx)
        dec = 0.0  # the Newton decrement, squared (g^T H^-1 g)
        for j in range(NPT):
            dec += g[j] * dx[j]
        # Newton's step, halved until the cost falls enough (Armijo); outside the set
        # the cost is inf, so every answer is inside
        c0 = _merit(x, traw, Lam, cidx, cval, coff, starts, base, scale, M, L4, mu)
        if dec < 1e-13 * abs(c0):  # at the minimum, to rounding
            if mu == BARRIER * q / nu:
                break
            mu = max(0.1 * mu, BARRIER * q / nu)
            continue
        a = 1.0
        ok = False
        for _half in range(60):
            for j in range(NPT):
                t[j] = x[j] - a * dx[j]
            if (_merit(t, traw, Lam, cidx, cval, coff, starts, base, scale, M, L4, mu)
                    <= c0 - 0.25 * a * dec):
                ok = True
                break
            a *= 0.5
        if not ok:  # no step lowers the cost (rounding, at the minimum): keep the answer
            break
        for j in range(NPT):
            x[j] = t[j]
        if dec < mu / 16.0:  # centred (Newton decrement of cost / mu below 1/4): on
            mu = max(0.1 * mu, BARRIER * q / nu)
    bar[0] = mu
    for j in range(NPT):
        t[j] = x[j]


@njit(cache=True)
def _stiff_mjcf(pi, phi, nr, nfr, kd, v0, dt, q, stages, m_addr, d_addr, qpos, qvel, topo,
                gravity, xpos, xmat, com, cdof, cvel, cdof_dot, Pf,
                Wf):  # pragma: no cover - compiled
    """:func:`_stiff` for an MJCF arm with the inertial parameters ``pi`` (and, the last
    ``nfr`` of rho = ``phi[:nr]``, each joint's b then f): whether the largest eigenvalue
    of M(q)^-1 D, D = diag(kd + b + f / V0), times dt is above :data:`STIFF_MAX` at the
    sample's ``q``.  M's column j is P(q, e_j) pi (the momentum rows at a unit
    velocity); the eigenvalue by 40 power iterations (M^-1 D is similar to the positive
    definite D^1/2 M^-1 D^1/2).  A body the data do not excite may drift to where the
    inertia about a joint is tiny; the armatures' floor in the projection
    (:meth:`MjcfIdentification._constraints`) rules that out at every q where every
    joint has an armature, and this test, at the one q, where one has none.  An
    estimate that fails it is not used: the model in use stays the last one that
    passed."""
    n = q.shape[0]
    M = np.empty((n, n))
    e = np.zeros(n)
    for j in range(n):
        e[j] = 1.0
        rows_at(stages, m_addr, d_addr, qpos, qvel, q, e, topo, gravity, xpos, xmat, com,
                cdof, cvel, cdof_dot, Pf, Wf)
        e[j] = 0.0
        for r in range(n):
            s = 0.0
            for k in range(pi.shape[0]):
                s += Pf[r, k] * pi[k]
            M[r, j] = s
    L = np.empty((n, n))
    if not _cholesky(M, L):
        return True
    D = np.empty(n)
    for j in range(n):
        D[j] = kd[j]
        if nfr > 0:
            D[j] += phi[nr - nfr + j] + phi[nr - nfr // 2 + j] / v0
    x = np.ones(n)
    y = np.empty(n)
    lam = 0.0
    for _ in range(40):
        for j in range(n):
            y[j] = D[j] * x[j]
        _chol_solve(L, y, x)
        lam = 0.0
        for j in range(n):
            lam = max(lam, abs(x[j]))
        if not lam > 0.0 or not np.isfinite(lam):
            return True
        for j in range(n):
            x[j] /= lam
    return not lam * dt <= STIFF_MAX


def _identify_mjcf(valid, age, q, qd, err, ed, tau, kd, step0, phase, gap_max, dt, lam, mu, every,
                   warm, scale, nominal, theta, P, P0tr, filt, count, excited, used, out,
                   changed, at_nominal, bptr, bidx, bval,
                   stages, m_addr, d_addr, qpos, qvel, topo, nblocks, gravity, xpos, xmat, com,
                   cdof, cvel, cdof_dot, passive, qfrc_passive, fixed, has_fixed, project, cidx,
                   cval, coff, starts, base, A, center, Lam, x, bar, nfr,
                   v0, work):  # pragma: no cover - compiled
    """:func:`identify` for any MJCF arm (:mod:`telerecon.robot.mjregressor`), on parameters
    rho with pi = B rho (B in compressed columns: ``bptr``, ``bidx``, ``bval``) and
    theta = rho / scale.  The rows come from MuJoCo's kinematics at each received
    sample (its buffers, by address); the passive forces (``passive``: mj_passive's
    address, 0 for none) are the nominal model's.  The model in use is always a rigid
    arm's (:func:`_arm`).  With ``project`` (rho whole bodies: ``"inertial"``,
    ``"payload"``) the estimate used is the RLS estimate's projection onto the rigid
    arms in the RLS's metric (:func:`_project`; state ``Lam``, ``x``, ``bar``; ``cidx``,
    ``cval``, ``coff``, ``starts``, ``base``, ``A``, ``center`` its set), a rigid arm's by
    construction; else (``"scale"``) an estimate that is not one is used only as far
    towards it as the arm stays one.  The last ``nfr`` (0 or 2 n) of rho are each
    joint's viscous b then Coulomb f (W columns qd_j and tanh(qd_j / ``v0``), no
    momentum; B has no entries there).  With ``has_fixed``, pi = B rho + ``fixed``: the
    fixed part's torque is known and moves to the equation's other side.  The samples
    used, and the gaps between them, are :func:`_identify`'s.  ``work``: the scratch rows
    (:meth:`MjcfIdentification.scratch`), each written before it is read."""
    n = q.shape[1]
    NPT = theta.shape[0]
    nr = NPT - n
    npi = NB * nblocks + n
    a1 = 1.0 - np.exp(-lam * dt)
    # no_info: _regress keeps no information matrix; Pm, W: with a fixed part one more
    # column, its (filtered) torque (pi = B rho + fixed)
    no_info, Pf, Wf, Pm, W, Preg, traw, phi, Pphi, pif, cand, mid, rhs = work
    for i in range(valid.shape[0]):
        new, gap, first, updates = _new_sample(valid, age, step0, i, count, every, phase,
                                             gap_max)
        if new:
            rows_at(stages, m_addr, d_addr, qpos, qvel, q[i], qd[i], topo, gravity, xpos, xmat,
                    com, cdof, cvel, cdof_dot, Pf, Wf)
            for r in range(n):
                for c in range(nr):
                    sp = 0.0
                    sw = 0.0
                    for k in range(bptr[c], bptr[c + 1]):
                        sp += Pf[r, bidx[k]] * bval[k]
                        sw += Wf[r, bidx[k]] * bval[k]
                    Pm[r, c] = sp
                    W[r, c] = sw
                for j in range(nfr // 2):  # friction: b qd_j + f tanh(qd_j / V0) on row j
                    W[r, nr - nfr + j] = qd[i, j] if j == r else 0.0
                    W[r, nr - nfr // 2 + j] = np.tanh(qd[i, j] / v0) if j == r else 0.0
                if has_fixed:
                    sp = 0.0
                    sw = 0.0
                    for k in range(npi):
                        sp += Pf[r, k] * fixed[k]
                        sw += Wf[r, k] * fixed[k]
                    Pm[r, nr] = sp
                    W[r, nr] = sw
                rhs[r] = tau[i, r]
            if passive != 0:  # M qdd + bias = tau + passive: the passive part is known
                call2(passive, m_addr, d_addr)
                for r in range(n):
                    rhs[r] += qfrc_passive[r]
            a = a1 if gap == 1 else 1.0 - np.exp(-lam * (gap * dt))
            _filter_rows(Pm, W, rhs, err[i], q[i], qd[i], ed[i], kd, filt, first, a, dt, gap,
                         mid)
            if not first and count[0] > warm and updates > 0 and project:
                if has_fixed:  # the fixed bodies' torque is known: to the other side
                    for r in range(n):
                        mid[r] -= Pm[r, nr]
                        for c in range(nr):
                            Preg[r, c] = Pm[r, c]
                    _regress(Preg, mid, scale, theta, P, P0tr, mu if updates == 1 else
                             mu ** updates, phi, Pphi, Lam)
                else:
                    _regress(Pm, mid, scale, theta, P, P0tr, mu if updates == 1 else
                             mu ** updates, phi, Pphi, Lam)
                _estimate(theta, scale, P, P0tr, excited, phi)
                for k in range(NPT):
                    traw[k] = theta[k]
                _project(traw, Lam, x, bar, cidx, cval, coff, starts, base, scale, A, center, cand)
                for k in range(NPT):
                    phi[k] = cand[k] * scale[k]
                ok = True  # a rigid arm by construction; the stiffnesses must be above 0
                for k in range(nr, NPT):
                    ok = ok and phi[k] > 0.0
                moved = False
                for k in range(NPT):
                    moved = moved or abs(phi[k] - used[k]) > MOVE * scale[k]
                if ok and moved:  # and one the twin's RK4 can integrate
                    for k in range(npi):
                        pif[k] = fixed[k] if has_fixed else 0.0
                    for c in range(nr):
                        for k in range(bptr[c], bptr[c + 1]):
                            pif[bidx[k]] += bval[k] * phi[c]
                    ok = not _stiff_mjcf(pif, phi, nr, nfr, kd, v0, dt, q[i], stages, m_addr,
                                         d_addr, qpos, qvel, topo, gravity, xpos, xmat, com,
                                         cdof, cvel, cdof_dot, Pf, Wf)
                if ok and moved:
                    for k in range(NPT):
                        used[k] = phi[k]
            elif not first and count[0] > warm and updates > 0:
                _regress(Pm, mid, scale, theta, P, P0tr, mu if updates == 1 else
                         mu ** updates, phi, Pphi, no_info)
                _estimate(theta, scale, P, P0tr, excited, phi)
                # the set of rigid arms is convex and the estimate in use is in it: where the
                # new one is not, go as far towards it as the set allows (bisection)
                if not _arm(phi, nr, npi, nblocks, bptr, bidx, bval, pif):
                    lo, hi = 0.0, 1.0
                    for _ in range(BISECTIONS):
                        t = 0.5 * (lo + hi)
                        for k in range(NPT):
                            cand[k] = used[k] + t * (phi[k] - used[k])
                        if _arm(cand, nr, npi, nblocks, bptr, bidx, bval, pif):
                            lo = t
                        else:
                            hi = t
                    for k in range(NPT):
                        phi[k] = used[k] + lo * (phi[k] - used[k])
                moved = False
                for k in range(NPT):
                    moved = moved or abs(phi[k] - used[k]) > MOVE * scale[k]
                if moved:
                    for k in range(NPT):
                        used[k] = phi[k]
        _record(i, used, nominal, out, changed, at_nominal)


def _tagged(fn, name: str):
    """``fn`` compiled and cached under a name that carries the digest of the files it calls
    into (:func:`~telerecon.local.observers.sources_tag`): numba's disk cache checks only
    the file that defines a function, so an edited regressor is a new kernel, not a stale
    one."""
    g = types.FunctionType(fn.__code__, fn.__globals__, name)
    g.__qualname__ = name
    g.__doc__ = fn.__doc__
    return njit(cache=True)(g)


_TAG = sources_tag()
identify = _tagged(_identify, f"identify_{_TAG}")
identify_mjcf = _tagged(_identify_mjcf, f"identify_mjcf_{_TAG}")


#: the time constant of the running mean of each twin's squared error on what arrives (s)
SELECT_TAU = 0.5
#: the nominal twin is given out once its running mean is below the identified one's
#: divided by this.  Measured over the robustness matrix (docs/robustness.md; 1 and 0.5 s
#: against 2 and 1 s before): hard with unmodelled friction 0.95-0.97 x twin (was
#: 1.0-1.2 x), arm7's cells within 1 % or better, the mass cells of hard 0.15 x twin
#: (0.13 x); favouring the nominal one (0.5) lost arm7's gains (0.29 -> 0.95 x twin),
#: which come before a delay has verified anything
SELECT_MARGIN = 1.0


@njit(cache=True)
def _select(valid, taken, e_id, e_nom, decay, state, out):  # pragma: no cover - compiled
    """Which twin's present to give at each step: the identified model's, unless the
    nominal model's twin has predicted what has arrived better (``out[i]`` True: the
    identified one).  ``e_id``, ``e_nom``: each twin's squared error on the sample in use
    at step i, against its own estimate for the step the sample was taken at; only a
    sample newer than every one before counts (each once, at its own time).  ``state``:
    the two running means, the newest sample's step, whether any has counted.  The
    running means decay by ``decay`` per remote step between counted samples."""
    for i in range(valid.shape[0]):
        out[i] = _count(valid[i], taken[i], e_id[i], e_nom[i], decay, state)


@njit(cache=True, inline="always")
def _count(valid, taken, e_id, e_nom, decay, state):  # pragma: no cover - compiled
    """:func:`_select` at one step: count the sample, then the choice."""
    if valid and taken > state[2]:
        f = decay ** (taken - state[2]) if state[3] > 0.0 else 0.0
        state[0] = f * state[0] + (1.0 - f) * e_id
        state[1] = f * state[1] + (1.0 - f) * e_nom
        state[2] = taken
        state[3] = 1.0
    return state[3] > 0.0 and state[0] <= SELECT_MARGIN * state[1]


@njit(cache=True)
def _errors_one(qr_d, q, qdr_d, qd, kd, err, ed, damp):  # pragma: no cover - compiled
    """:meth:`AdaptiveTwin.step_into`'s err = qr_d - q, ed = qdr_d - qd, damp = kd ed
    (rows of one step), numpy's operations element by element in one call."""
    for j in range(q.shape[1]):
        err[0, j] = qr_d[0, j] - q[0, j]
        ed[0, j] = qdr_d[0, j] - qd[0, j]
        damp[0, j] = kd[j] * ed[0, j]


@njit(cache=True)
def _model_moved(rho, kp, pis0, nominal, now):  # pragma: no cover - compiled
    """``now`` = (rho, kp), the model in use; whether it differs from ``pis0`` (the
    identification's last) and from ``nominal``: step_into's concatenate and two
    any(a != b) in one call."""
    k = len(rho)
    for i in range(k):
        now[i] = rho[i]
    for i in range(len(kp)):
        now[k + i] = kp[i]
    moved = False
    ident = False
    for i in range(len(now)):
        if pis0[i] != now[i]:
            moved = True
        if now[i] != nominal[i]:
            ident = True
    return moved, ident


@njit(cache=True)
def _received_one(src, block, fed, kp, err, damp):  # pragma: no cover - compiled
    """``block`` = ``src`` (4, 1, n), and with ``fed`` its tau_hat row kp err + damp:
    numpy's multiply, then add, element by element."""
    for r in range(4):
        for j in range(src.shape[2]):
            block[r, 0, j] = src[r, 0, j]
    if fed:
        for j in range(src.shape[2]):
            block[3, 0, j] = kp[j] * err[0, j]
            block[3, 0, j] = block[3, 0, j] + damp[0, j]


@njit(cache=True)
def _choose_rows(c0, c1, valid, age, step0, q, pred, past, decay, state,
                 out):  # pragma: no cover - compiled
    """:func:`_select` over rows [c0, c1) of a chunk, each twin's estimate for the step a
    sample was taken at read from this chunk's ``pred`` (2, N, n) or the ring ``past``
    (2, H, n; slot = step % H), the squared errors summed joint by joint."""
    H = past.shape[1]
    n = q.shape[1]
    for i in range(c0, c1):
        t = step0 + i - age[i]
        k = t - step0
        e0 = 0.0
        e1 = 0.0
        ok = valid[i] and age[i] < H
        if ok:
            for j in range(n):
                if k >= 0:
                    a = q[i, j] - pred[0, k, j]
                    b = q[i, j] - pred[1, k, j]
                else:
                    a = q[i, j] - past[0, t % H, j]
                    b = q[i, j] - past[1, t % H, j]
                e0 += a * a
                e1 += b * b
        out[i] = _count(ok, t, e0, e1, decay, state)


#: what :func:`_adaptive_one` leaves to Python, bits: a re-anchoring is to be tried before
#: the twins step (Python tries it, then calls again with ``part`` 1 or 2); the model in
#: use changes after this step (Python applies it: numpy's ``eigh``, for the same bits)
A_ANCHOR, A_APPLY = 1, 2
#: :class:`AdaptiveTwin`'s flags (int64): whether the twin holds the nominal twin's state
#: (``_synced``), whether the next step starts a segment (``_cut_next``), the step of the
#: last re-anchoring tried (``_tried``'s), and whether this tick's model is identified
F_SYNCED, F_CUT, F_TRIED_AT, F_IDENT = range(4)

# bound to each adaptive twin's two twin entries and its identification (_one_entry)
_TW = _PL = _IDENT = None


class _Fields(nbtypes.StructRef):
    """A struct's numba type with its fields' types as made, literals as their kinds."""

    def preprocess_fields(self, fields):
        return tuple((name, nbtypes.unliteral(typ)) for name, typ in fields)


@structref.register
class OneTickType(_Fields):
    """The numba type of :class:`OneTick`."""


class OneTick(structref.StructRefProxy):
    """What :func:`_adaptive_one` reads and writes besides the tick's own arrays, in one
    object: converting its hundred-odd arrays and numbers at each call (numba makes a
    reference-counted view of each array it is passed) was most of the call's cost.
    Made once (:meth:`AdaptiveTwin._one_buffers`); each array a view of the observer's
    own, none rebound afterwards."""


#: :class:`OneTick`'s fields, in :func:`_adaptive_one`'s order of use
ONE_TICK_FIELDS = ("late", "prog", "dt", "lag", "reanchor", "kd", "err", "ed", "damp", "pre",
                   "pis", "changed", "at_nominal", "post", "cur", "kp", "nominal", "flags",
                   "tried", "scale", "min_gap", "npi", "tw", "pl", "block", "rx_step", "rx_q",
                   "rx_qd", "pred", "x2", "p2", "past", "decay", "sel", "chosen")
structref.define_constructor(OneTick, OneTickType, ONE_TICK_FIELDS)
structref.define_boxing(OneTickType, OneTick)


@structref.register
class LoopTickType(_Fields):
    """The numba type of :class:`LoopTick`."""


class LoopTick(structref.StructRefProxy):
    """What :func:`_loop_step` takes beside a compiled loop's tick (``ext``), in one
    object: as a tuple, numba typed its fifteen members in Python at each call (150 us
    a tick on ``arm7_hard``).  Made once (:meth:`AdaptiveTwin.loop_step`)."""


LOOP_TICK_FIELDS = ("one", "q", "qd", "qr", "qdr", "lq", "lqd", "now", "out1", "out2", "s1",
                    "s2", "status", "prog", "back")
structref.define_constructor(LoopTick, LoopTickType, LOOP_TICK_FIELDS)
structref.define_boxing(LoopTickType, LoopTick)


def _adaptive_one(part, s, valid, age, q, qd, src, qr, qdr, qr_d, qdr_d, step0, now, out1,
                  out2, sv1, sv2):  # pragma: no cover - compiled
    """:meth:`AdaptiveTwin.step_into`'s tick in one call, the same operations in the same
    order: part 0 from the start (the sample's reference, with ``s.late``, at its time as
    ``TickReference.late`` evaluates it, into ``qr_d``, ``qdr_d``; the errors, the
    identification, the model in use, whether a re-anchoring is tried: then A_ANCHOR,
    before the twins); part 1 from the twins on (the twin fed, synced, both twins stepped
    on ``tw``'s and ``pl``'s packed state, the nominal twin's estimates also into ``sv1``,
    ``sv2``, the sample kept, the choice); part 2 the same but the choice, which Python
    makes after a re-anchoring.  ``s``: the :class:`OneTick` of the observer.  Returns the
    A_* bits."""
    err, damp, flags, tw, pl, pred, block = s.err, s.damp, s.flags, s.tw, s.pl, s.pred, s.block
    if part == 0:
        if s.late:  # (TickReference.late's)
            late_at(s.prog, step0, age[0], s.dt, s.lag, qr_d[0], qdr_d[0])
        _errors_one(qr_d, q, qdr_d, qd, s.kd, err, s.ed, damp)
        _IDENT(valid, age, q, qd, err, s.ed, damp, s.kd, step0, *s.pre, s.pis, s.changed,
               s.at_nominal, *s.post)
        ch, ident = _model_moved(s.cur, s.kp, s.pis[0], s.nominal, now)
        is_cut = flags[F_CUT] != 0
        flags[F_CUT] = ch
        flags[F_IDENT] = ident
        # _next_try of this step: numpy's max(|now - tried| / scale, initial 0) > MOVE, where
        # a NaN makes the max NaN and the test false
        if (s.reanchor and is_cut and ident and valid[0]
                and step0 - flags[F_TRIED_AT] >= s.min_gap):
            tried, scale = s.tried, s.scale
            m = 0.0
            nan = False
            for i in range(len(now)):
                d = abs(now[i] - tried[i]) / scale[i]
                if d != d:
                    nan = True
                elif d > m:
                    m = d
            if not nan and m > ANCHOR_MOVE:
                return A_ANCHOR
    ident = flags[F_IDENT] != 0
    _received_one(src, block, ident, now[s.npi:], err, damp)
    if ident:
        flags[F_SYNCED] = 0
    elif flags[F_SYNCED] == 0:  # AdaptiveTwin._sync: the nominal twin's state
        tw[5][...] = pl[5]
        tw[6][...] = pl[6]
        tw[7][...] = pl[7]
        flags[F_SYNCED] = 1
    _TW(tw[0], valid, age, block, tw[1], tw[2], tw[3], tw[4], qr, qdr, qr_d, qdr_d, tw[5], tw[6],
        tw[7], pred[0], s.x2, tw[8])
    _PL(pl[0], valid, age, src, pl[1], pl[2], pl[3], pl[4], qr, qdr, qr_d, qdr_d, pl[5], pl[6],
        pl[7], pred[1], s.p2, pl[8])
    for j in range(pred.shape[2]):  # (the method it stands for: OnlineLocal._served)
        sv1[0, j] = pred[1, 0, j]
        sv2[0, j] = s.p2[0, j]
    code = 0
    a = s.pis[0].view(np.int64)  # the model in use stays, to the bit, unless
    b = now.view(np.int64)
    for i in range(len(b)):
        if a[i] != b[i]:
            code = A_APPLY
            break
    if s.reanchor and valid[0]:  # AdaptiveTwin._keep of one step
        rx_step = s.rx_step
        taken = tw[7][1] - 1 - age[0]
        slot = taken % len(rx_step)
        rx_step[slot] = taken
        s.rx_q[slot] = q[0]
        s.rx_qd[slot] = qd[0]
    if part == 2:
        return code
    # AdaptiveTwin._choose of one step, on the twins' x1 as written (pred: x1, then p1)
    past, chosen = s.past, s.chosen
    _choose_rows(0, 1, valid, age, step0, q, pred, past, s.decay, s.sel, chosen)
    H = past.shape[1]
    for j in range(pred.shape[2]):
        past[0, step0 % H, j] = pred[0, 0, j]
        past[1, step0 % H, j] = pred[1, 0, j]
    if chosen[0]:
        out1[...] = pred[0]
        out2[...] = s.x2
    else:
        out1[...] = pred[1]
        out2[...] = s.p2
    return code


def _compiled_in_digest() -> str:
    """The digest of local/observers.py and local/fasttick.py, which the one-tick entries
    compile in (the twins' loops, the reference's evaluation; numba's cache checks only
    this file's time stamp)."""
    from telerecon.local import fasttick, observers

    h = hashlib.sha1(usedforsecurity=False)
    for path in (observers.__file__, fasttick.__file__):
        h.update(Path(path).read_bytes())
    return h.hexdigest()[:8]


_ENTRIES: dict = {}


def _one_entry(tw_tick, pl_tick, kernel):
    """:func:`_adaptive_one` compiled with the twins' packed entries
    (``observers.TICK``) and the identification's kernel, one per combination."""
    key = (tw_tick, pl_tick, kernel)
    fn = _ENTRIES.get(key)
    if fn is None:
        from telerecon.local import observers as obs

        ticks = list(obs.TICK.values())
        name = (f"_adaptive_one_{ticks.index(tw_tick)}{ticks.index(pl_tick)}_"
                f"{kernel.py_func.__name__}_{_compiled_in_digest()}")
        fn = _ENTRIES[key] = njit(cache=True, error_model="numpy", nogil=True)(
            obs._with_globals(_adaptive_one, name,
                              {"_TW": tw_tick, "_PL": pl_tick, "_IDENT": kernel}))
    return fn


# bound to an adaptive twin's entry (_loop_entry)
_ADAPT = None


def _loop_step(t_now, stamp, offset, have, newv, S, block, valid, age, rx, kinds, use_tau,
               gains, dt, p, refn, refa, late, tprog, xs, hist, ints, slot, out, scratch,
               orders, bk, bx0, bxd0, bs, bv, bhas, bslot, ext):  # pragma: no cover - compiled
    """``OnlineLocal.step_one`` of a tick where adaptive is the one observer stepped (the
    twin it stands for served), in one call, as a compiled loop's step (fasttick's
    ``_one_group``'s arguments, the group's unused; ``ext`` is the :class:`LoopTick` of
    :meth:`AdaptiveTwin.loop_step`): the sample chosen and written (``tick_prelude``),
    the twin's reference now evaluated as ``TickReference.at`` evaluates it (the same
    floats: fasttick's ``_ref_at``), then :meth:`AdaptiveTwin.step_into`'s compiled call
    (``_ADAPT``).  Where that leaves something to Python (A_ANCHOR, A_APPLY) its code and
    step go into ``back`` and the T_* code has T_ADAPT: Python does the rest
    (:meth:`AdaptiveTwin.loop_finish`)."""
    e = ext
    a, ok, fut = _age(t_now, stamp, offset, have, dt, S)
    code = _take(a, ok, fut, newv, S, block, valid, age)
    step0 = e.status[0]
    qr, qdr = e.qr, e.qdr
    _ref_at(e.prog[1:], _maximum(step0 * dt - e.prog[0], 0.0), qr[0], qdr[0])
    c = _ADAPT(0, e.one, valid, age, e.q, e.qd, rx, qr, qdr, e.lq, e.lqd, step0, e.now,
               e.out1, e.out2, e.s1, e.s2)
    if c & (A_ANCHOR | A_APPLY):
        e.back[0] = c
        e.back[1] = step0
        code |= T_ADAPT
    return code


_LOOP_STEPS: dict = {}


def _loop_entry(entry):
    """:func:`_loop_step` compiled with ``entry`` (:func:`_one_entry`'s), one per entry.
    Its name has the digests of what it compiles in (fasttick's, with the models' tag) and
    of this file: the compiled wait that calls it (local/tickloop.py ``step_wait``) is
    named by it, and numba's cache checks only the time stamp of tickloop.py for that."""
    fn = _LOOP_STEPS.get(entry)
    if fn is None:
        from telerecon.local import observers as obs
        from telerecon.local.fasttick import DIGEST

        own = hashlib.sha1(Path(__file__).read_bytes(), usedforsecurity=False).hexdigest()[:8]
        name = f"_loop_step{entry.py_func.__name__}_{DIGEST}_{own}"
        fn = _LOOP_STEPS[entry] = njit(cache=True, error_model="numpy", nogil=True)(
            obs._with_globals(_loop_step, name, {"_ADAPT": entry}))
    return fn


class _Identification:
    """The RLS state shared by both arms (theta relative to ``scale``, from ``nominal``)."""

    def __init__(self, nominal: np.ndarray, scale: np.ndarray, n: int, npi: int, *, gain: float,
                 forgetting: float, every: int, filter_rate: float, dt: float,
                 delay_steps: int) -> None:
        self.nominal = np.array(nominal, dtype=float)
        self.scale = np.array(scale, dtype=float)
        self.npi = npi
        self.mu = float(forgetting)
        self.every = int(every)
        self.lam = float(filter_rate)
        self.dt = float(dt)
        # updates at the remote steps s with s + D a multiple of ``every``: on a constant
        # link of D steps the local steps that are (_new_sample)
        self.phase = int(delay_steps)
        # no equation across a gap between samples longer than GAP_MAX
        self.gap_max = max(int(round(GAP_MAX / self.dt)), 1)
        # the filtered regression is exact from the first step (_filter_rows): only the
        # first sample, which only starts the filters, is not a row
        self.warm = 1
        # where a scale is 0 the parameter cannot move (phi = theta scale): theta 1 there
        self.theta = np.divide(self.nominal, self.scale, out=np.ones_like(self.nominal),
                               where=self.scale != 0)
        NPT = len(self.nominal)
        self.P = np.eye(NPT) * float(gain)
        self.P0tr = NPT * float(gain)
        self.filt = np.zeros(3 * n * npi + 7 * n)
        # samples used, remote step of the newest used, its update period (_new_sample)
        self.count = np.array([0, -1, (self.phase - 1) // self.every], dtype=np.int64)
        self.excited = np.zeros(NPT, dtype=np.bool_)
        self.used = self.nominal.copy()
        self._work: tuple | None = None  # the kernel's scratch (scratch), at its first run

    def _schedule(self) -> tuple:
        return (self.phase, self.gap_max, self.dt, self.lam, self.mu, self.every, self.warm)

    def _state(self) -> tuple:
        return (self.theta, self.P, self.P0tr, self.filt, self.count, self.excited, self.used)

    def args(self) -> tuple[tuple, tuple]:
        """The kernel's arguments besides the step's: those before ``out`` and those after
        ``at_nominal`` (every array the state's own, none rebound after construction)."""
        raise NotImplementedError

    def scratch(self) -> tuple[np.ndarray, ...]:
        """The kernel's scratch arrays (its ``work``): a live tick's call made them anew,
        fourteen allocations a tick on an MJCF arm."""
        raise NotImplementedError

    @property
    def work(self) -> tuple[np.ndarray, ...]:
        """:meth:`scratch`, made at the first run and kept."""
        if self._work is None:
            self._work = self.scratch()
        return self._work

    def run(self, valid, age, q, qd, err, ed, damp, kd, step0, out, changed,
            at_nominal) -> None:
        """The identification over these steps: each step's parameters into ``out``."""
        pre, post = self.args()
        self.kernel(valid, age, q, qd, err, ed, damp, kd, step0, *pre, out, changed,
                    at_nominal, *post)


class TwoLinkIdentification(_Identification):
    """The analytic two-link arm's five base parameters (:func:`identify`), with
    ``friction`` each joint's viscous and Coulomb friction after them (from 0)."""

    def __init__(self, base: TwoLinkBaseModel, kp: np.ndarray, friction: bool = False,
                 **kwargs) -> None:
        pi = base.pi[:NPI]
        if friction:
            fr = np.repeat(FRICTION_SCALE, 2)
            nominal = np.r_[pi, np.zeros(NFR), kp]
            scale = np.r_[pi, fr, kp]
        else:
            nominal = scale = np.r_[pi, kp]
        # theta = (pi, kp) / nominal: each parameter relative to where it starts
        super().__init__(nominal, scale, 2, len(nominal) - 2, **kwargs)
        self.theta = np.ones(len(nominal))  # exactly one, also where a nominal is 0
        if friction:
            self.theta[NPI:NPI + NFR] = 0.0  # no friction to start from
        self.gate = np.zeros(6)  # _gate's running sums and whether the estimate is through

    kernel = staticmethod(identify)

    def args(self) -> tuple[tuple, tuple]:
        return (*self._schedule(), self.scale, self.nominal, *self._state(), self.gate), \
            (self.work,)

    def scratch(self) -> tuple[np.ndarray, ...]:
        NPT = len(self.nominal)
        return (np.empty((0, 0)), np.empty((2, NPT - 2)), np.empty((2, NPT - 2)),
                np.empty(NPT), np.empty(NPT), np.empty(4))

    @staticmethod
    def apply(model: TwoLinkBaseModel, pi: np.ndarray) -> None:
        model.pi[:] = pi

    @staticmethod
    def current(model: TwoLinkBaseModel) -> np.ndarray:
        return model.pi


class MjcfIdentification(_Identification):
    """Any MJCF arm (:func:`identify_mjcf`): its inertial parameters and armature through a
    basis (:meth:`~telerecon.robot.mjregressor.MjcfParameters.basis`), ``kind``
    ``"inertial"`` (ten per body), ``"payload"`` (the last body's ten, the others
    nominal) or ``"scale"`` (one per body).  With whole bodies the estimate used is the
    RLS estimate projected onto the rigid arms (:func:`_project`)."""

    def __init__(self, params: MjcfParameters, kp: np.ndarray, kind: str,
                 kd: np.ndarray | None = None, **kwargs) -> None:
        self.params = params
        # "friction": the payload's parameters, then each joint's b and f (from 0), which
        # the twin's model carries (MujocoModel friction); B has no entries for them
        self.nfr = 2 * params.nv if kind == "friction" else 0
        bodies = "payload" if kind == "friction" else kind
        self.B, rho0, sigma, self.names = params.basis(bodies)
        if self.nfr:
            kd = np.ones(params.nv) if kd is None else np.asarray(kd, float)
            joints = [n.split(".")[0] for n in params.names[-params.nv:]]
            self.B = np.c_[self.B, np.zeros((params.npi, self.nfr))]
            rho0 = np.r_[rho0, np.zeros(self.nfr)]
            sigma = np.r_[sigma, np.tile(MJCF_FRICTION_SCALE * np.where(kd > 0, kd, 1.0), 2)]
            self.names = self.names + tuple(f"{j}.b viscous [N m s/rad]" for j in joints) + \
                tuple(f"{j}.f Coulomb [N m]" for j in joints)
        B = self.B
        cols = [np.flatnonzero(B[:, c]) for c in range(B.shape[1])]
        self._basis = (np.cumsum([0] + [len(c) for c in cols]).astype(np.int64),
                       np.concatenate(cols).astype(np.int64),
                       np.concatenate([B[c, k] for k, c in enumerate(cols)]))
        super().__init__(np.r_[rho0, kp], np.r_[sigma, np.where(kp > 0, kp, 1.0)], params.nv,
                         B.shape[1], **kwargs)
        d = params.data
        self._rho = rho0.copy()
        passive = address("mj_passive") if params.passive else 0
        if params.stages is None or passive is None:
            raise ValueError("adaptive on an MJCF arm needs MuJoCo's C library")
        self.fixed = params.fixed(bodies)
        has_fixed = self._has_fixed = bool(np.any(self.fixed))
        (starts, _), arms = params.bodies_in(bodies)
        NPT = len(self.nominal)
        project = len(starts) > 0
        # the projection's set (_project): each body above EPS of its nominal (base), and
        # linear constraints: each friction at least 0, each armature at least 0 or, on a
        # joint whose nominal has one, at least what keeps the twin's RK4 stable at any q
        base = np.zeros(NPT)
        for s in starts:
            base[s:s + NB] = EPS * rho0[s:s + NB]
        self.constraints = self._constraints(arms, rho0, self.scale,
                                             np.zeros(params.nv) if kd is None else kd)
        unit = np.empty((NB, 4, 4))  # the pseudo-inertia of each parameter's unit vector
        for i in range(NB):
            pseudo_inertia(np.eye(NB)[i], 0, unit[i])
        if has_fixed:  # one more filtered column, the fixed bodies' torque
            self.filt = np.zeros(3 * params.nv * (B.shape[1] + 1) + 7 * params.nv)
        # the RLS's information matrix (P^-1, P = gain I to start) and the projection's
        # last answer: the nominal, an armature or a friction of 0 just inside
        self.Lam = np.linalg.inv(self.P) if project else np.zeros((1, 1))
        self.x = self.theta.copy()
        held = np.r_[arms, B.shape[1] - self.nfr + np.arange(self.nfr)].astype(np.int64)
        self.x[held] = np.maximum(self.x[held], 1e-3)
        self.bar = np.array([np.inf])  # the barrier's weight (_project)
        center = self.x.copy()
        self._mj = (*self._basis, params.stages, params.kinematics._address, d._address,
                    d.qpos, d.qvel, params.topo, len(params.bodies),
                    params.kinematics.opt.gravity, d.xpos,
                    d.xmat, d.subtree_com, d.cdof, d.cvel, d.cdof_dot, passive, d.qfrc_passive,
                    self.fixed, has_fixed, project, *self.constraints,
                    np.asarray(starts, np.int64), base, unit, center, self.Lam, self.x,
                    self.bar, self.nfr, V0)

    def _constraints(self, arms, rho0, scale, kd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The projection's linear constraints (:func:`_slack`), in theta: (cidx, cval,
        coff), one row per armature, then per friction.

        A friction b or f: above 0.  An armature a_j: above 0 or, where the nominal's is
        well above it, above (kd_j + b_j + f_j / V0) dt / STIFF_MAX.  M(q) is diag(a) plus
        the bodies' part, positive semidefinite for rigid bodies at every q, so then
        lambda_max(M(q)^-1 D) dt <= max_j D_j dt / a_j <= STIFF_MAX for
        D = diag(kd + b + f / V0) at every q (:func:`_stiff`'s test, which a rigid arm
        whose data excite no inertia about a joint would otherwise fail: measured on
        arm7_real with "friction", the shoulder yaw's armature, which its slow motion
        does not excite, went to 0 and the twin blew up where the arm hangs straight).
        """
        nv, nfr = self.params.nv, self.nfr
        k0 = len(rho0) - nfr
        rows = []
        for j, a in enumerate(arms):
            floor = self.dt * float(kd[j]) / STIFF_MAX
            if rho0[a] > 2.0 * floor:  # in units of the armature's scale
                c = self.dt / (STIFF_MAX * scale[a])
                idx = [a, k0 + j, k0 + nv + j] if nfr else [a, -1, -1]
                val = ([1.0, -c * scale[k0 + j], -c * scale[k0 + nv + j] / V0] if nfr
                       else [1.0, 0.0, 0.0])
                rows.append((idx, val, floor / scale[a]))
            else:
                rows.append(([a, -1, -1], [1.0, 0.0, 0.0], 0.0))
        for k in range(k0, k0 + nfr):
            rows.append(([k, -1, -1], [1.0, 0.0, 0.0], 0.0))
        return (np.array([r[0] for r in rows], np.int64).reshape(-1, 3),
                np.array([r[1] for r in rows], float).reshape(-1, 3),
                np.array([r[2] for r in rows], float))

    kernel = staticmethod(identify_mjcf)

    def args(self) -> tuple[tuple, tuple]:
        return (*self._schedule(), self.scale, self.nominal, *self._state()), \
            (*self._mj, self.work)

    def scratch(self) -> tuple[np.ndarray, ...]:
        n, NPT = self.params.nv, len(self.nominal)
        nr = NPT - n
        npi = NB * len(self.params.bodies) + n
        nc = nr + 1 if self._has_fixed else nr
        return (np.empty((0, 0)), np.empty((n, npi)), np.empty((n, npi)), np.empty((n, nc)),
                np.empty((n, nc)), np.empty((n, nr)), np.empty(NPT), np.empty(NPT),
                np.empty(NPT), np.empty(npi), np.empty(NPT), np.empty(2 * n), np.empty(n))

    def apply(self, model: MujocoModel, rho: np.ndarray) -> None:
        if not np.array_equal(rho, self._rho):
            pi = self.B @ rho
            if self._has_fixed:  # (only then: + 0 would turn a -0.0 into 0.0)
                pi += self.fixed
            self.params.apply(pi)
            if self.nfr:
                k = len(rho) - self.nfr
                model.set_friction(rho[k:k + self.nfr // 2], rho[k + self.nfr // 2:])
            self._rho[:] = rho

    def current(self, model: MujocoModel) -> np.ndarray:
        return self._rho


class _Flag:
    """A bool attribute of an :class:`AdaptiveTwin` kept in its ``_flags`` (F_*), which the
    compiled tick (:func:`_adaptive_one`) reads and writes too."""

    def __init__(self, i: int) -> None:
        self.i = i

    def __get__(self, obj, objtype=None):
        return self if obj is None else bool(obj._flags[self.i])

    def __set__(self, obj, v: bool) -> None:
        obj._flags[self.i] = v


class AdaptiveTwin:
    """The twin (:class:`~telerecon.local.observers.Observer` ``"twin"``) on a model it
    identifies from what has arrived (module docstring).

    Parameters
    ----------
    base : TwoLinkBaseModel or MujocoModel
        The nominal model, where identification starts; the twin's copy changes (for an
        MJCF arm a copy of its ``MjModel``).
    delay_steps, dt, x0, xd0, Kp, kwargs
        As for the twin.
    gain : float
        RLS start covariance P0 = gain I, in the nominal's relative units; 0 switches
        identification off (the twin, bit for bit).
    forgetting : float
        RLS forgetting factor mu per update, in (0, 1].
    every : int
        Steps between updates.
    filter_rate : float
        The low-pass filter's bandwidth lam (1/s).
    parameters : {"scale", "inertial", "payload", "friction"}
        For an MJCF arm, what is identified besides the armature: one scale per body
        (its mass, first moment and inertia together), all ten of each body's
        inertial parameters, or (``"payload"``) the last body's ten, the others kept
        nominal; the two-link arm identifies its base parameters with ``"scale"`` or
        ``"inertial"``.  ``"friction"`` (two-link arm only): the base parameters and each
        joint's viscous friction b (N m s/rad) and Coulomb friction f (N m,
        f tanh(qd / V0)), which the twin's model then carries (:data:`FRICTION_NAMES`);
        on an MJCF arm ``"payload"``'s parameters and each joint's b and f.
    reanchor : bool
        Whether the twin's present is recomputed from the sample that has just
        arrived when the model in use has moved (:meth:`_reanchor`).
    """

    #: the columns of :attr:`ObserverChunk.params <telerecon.local.observers.ObserverChunk>`
    #: (for an MJCF arm the identification's own names: it depends on the arm)
    parameter_names: tuple[str, ...] = PARAMETER_NAMES
    _synced = _Flag(F_SYNCED)
    _cut_next = _Flag(F_CUT)

    @staticmethod
    def true_parameters(cfg: Config) -> np.ndarray:
        """The remote's true values (module-level :func:`true_parameters`): for the
        logger and the metrics, never called by the observer."""
        return true_parameters(cfg)

    def __init__(self, base: TwoLinkBaseModel | MujocoModel, delay_steps: int, dt: float, x0,
                 xd0, *, gain: float, forgetting: float, every: int, filter_rate: float,
                 parameters: str = "scale", reanchor: bool = True, **kwargs) -> None:
        rls = dict(gain=gain, forgetting=forgetting, every=every, filter_rate=filter_rate,
                   dt=dt, delay_steps=delay_steps)
        kinds = typing.get_args(AdaptiveParameters)  # config's list, the one list
        if parameters not in kinds:
            raise ValueError(f"adaptive identifies {', '.join(map(repr, kinds))}, not "
                             f"{parameters!r}")
        if isinstance(base, TwoLinkBaseModel) and parameters == "payload":
            raise ValueError("adaptive identifies a payload on an MJCF arm only "
                             "(nominal.backend = 'mujoco'): the two-link arm's base "
                             "parameters mix both links")
        if isinstance(base, TwoLinkBaseModel):
            # "scale" and "inertial" are the MJCF arm's: the two-link arm's base parameters
            # are each
            friction = parameters == "friction"
            self.model = (TwoLinkBaseModel(np.r_[base.pi[:NPI], np.zeros(NFR)]) if friction
                          else base.clone())
            self.twin = Observer("twin", self.model, delay_steps, dt, x0, xd0, **kwargs)
            # the believed stiffness is where the gains' identification starts
            self.ident = TwoLinkIdentification(base, self.twin.pd.kp, friction, **rls)
            if friction:
                self.parameter_names = FRICTION_NAMES
        else:
            params = MjcfParameters(base.model)  # a copy of the model, the twin's to change
            # with "friction" the twin's model carries each joint's identified b and f
            self.model = MujocoModel(params.model, base.evaluation,
                                     V0 if parameters == "friction" else None)
            self.twin = Observer("twin", self.model, delay_steps, dt, x0, xd0, **kwargs)
            self.ident = MjcfIdentification(params, self.twin.pd.kp, parameters,
                                            self.twin.pd.kd, **rls)
            self.parameter_names = self.ident.names + tuple(
                f"kp[{j}] [N m/rad]" for j in range(self.model.n))
        # the twin on the nominal model beside it (the ``twin`` method's), and the running
        # means that choose between the two (_select): an identified model that predicts
        # what arrives worse than the nominal one (biased by friction it cannot model,
        # misled by noisy velocities) is not given out
        self.plain = Observer("twin", base.clone(), delay_steps, dt, x0, xd0, **kwargs)
        # the step's state of the one-tick path's compiled call and the batch path alike
        # (F_*): _synced, _cut_next, _tried are views of these
        self._flags = np.zeros(4, np.int64)
        self._tried_p = np.empty(len(self.ident.nominal))
        self._synced = True  # whether the twin holds the nominal twin's state (_sync)
        H = self.twin.h1.shape[0]
        self._past = np.tile(np.asarray(x0, dtype=float), (2, H, 1))  # both twins' x1 by step
        self._sel = np.array([0.0, 0.0, -1.0, 0.0])
        self._decay = float(np.exp(-dt / SELECT_TAU))
        self._redo: list = []  # this chunk's re-anchorings for the choice: (row, step, x1)
        #: per step of the last chunk: whether the identified model's twin was given out
        self.chosen = np.zeros(0, np.bool_)
        self.nominal = self.ident.nominal
        self.kd = self.twin.pd.kd.copy()
        self.dt = float(dt)
        self.gain = float(gain)
        self.reanchor = bool(reanchor)
        self._kwargs = {k: v for k, v in kwargs.items() if k != "max_age_steps"}
        #: re-anchorings so far: (step, parameters in use then)
        self.anchors: list[tuple[int, np.ndarray]] = []
        # the last model tried (step, parameters): the next try needs a move from it
        self._tried = (-(1 << 62), self.nominal)
        # whether the model in use changes at the next chunk's first step (the last step of
        # this one changed it)
        self._cut_next = False
        # the samples that have arrived, by the step they were taken at (for the test)
        H = self.twin.h1.shape[0]
        self._rx_step = np.full(H, -1, dtype=np.int64)
        self._rx_q = np.zeros((H, self.model.n))
        self._rx_qd = np.zeros((H, self.model.n))
        self._one: dict | None = None  # the one-tick path's buffers (step_into)
        #: the last step's or chunk's estimates of the nominal twin (:attr:`plain`), x1 and
        #: x2 (N, n), where identification is on (:meth:`stands_for`)
        self.plain_out: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def _tried(self) -> tuple[int, np.ndarray]:
        return int(self._flags[F_TRIED_AT]), self._tried_p

    @_tried.setter
    def _tried(self, v: tuple[int, np.ndarray]) -> None:
        self._flags[F_TRIED_AT] = v[0]
        self._tried_p[:] = v[1]

    def stands_for(self, other) -> bool:
        """Whether the nominal twin beside this one (:attr:`plain`) is ``other`` over again
        (the ``twin`` method's observer, built from the same config): the same loop on
        the same ``MjModel``, the same gains, delay, reference and state.  Fed the same
        samples it gives the same numbers, bit for bit, so it can stand for ``other``,
        its estimates :attr:`plain_out` (``OnlineLocal``: one MJCF twin a tick less).
        Never where identification is off (the nominal twin does not run) or on the
        two-link arm (it runs the base-parameter model's loop, not the twin's)."""
        from telerecon.local.fasttick import is_pure

        pl = self.plain
        if not (self.gain != 0.0 and type(other) is Observer and other._kernel is pl._kernel
                and isinstance(pl.model, MujocoModel) and type(other.model) is MujocoModel):
            return False
        a, b = pl.model, other.model
        r, r0 = other.reference, pl.reference
        # the same reference, or a pure one (a function of time alone) of the same type,
        # which the same config makes for both (remote/pipeline.py commanded_reference)
        same = (a.model is b.model and a.evaluation == b.evaluation and a.v0 == b.v0
                and other.kind == pl.kind and other.use_tau == pl.use_tau and other.dt == pl.dt
                and other.delay_steps == pl.delay_steps
                and other.reference_lag == pl.reference_lag
                and (r is r0 or (type(r) is type(r0) and is_pure(r))))
        return same and all(np.array_equal(getattr(other, k), getattr(pl, k))
                            for k in ("gains", "_xs", "_hist", "_ints"))

    @property
    def compiled(self) -> bool:
        return self.twin.compiled

    @property
    def kernel_name(self) -> str:
        return self.twin.kernel_name

    @property
    def blown_at(self) -> int | None:
        return self.twin.blown_at

    @property
    def excited(self) -> np.ndarray:
        """Which parameters the data have excited so far (bool, one per parameter)."""
        return self.ident.excited

    @property
    def used(self) -> np.ndarray:
        """The latest estimate that passed the guard (parameters, then stiffnesses)."""
        return self.ident.used

    @property
    def estimate(self) -> np.ndarray:
        """The inertial (base) parameters the twin runs on now."""
        return self.ident.current(self.model).copy()

    def step(self, received: dict[str, np.ndarray]) -> ObserverChunk:
        valid = np.ascontiguousarray(received["valid"], dtype=np.bool_)
        N = len(valid)
        if self.gain == 0.0:  # identification off: the twin on the nominal model
            out = self.twin.step(received)
            return ObserverChunk(x1=out.x1, x2=out.x2, params=np.tile(self.nominal, (N, 1)))
        q = np.ascontiguousarray(received["q"], dtype=float)
        qd = np.ascontiguousarray(received["qd"], dtype=float)
        age = received.get("age")
        age = (np.full(N, self.twin.delay_steps, dtype=np.int64) if age is None
               else np.ascontiguousarray(age, dtype=np.int64))
        # the references the twin needs, for the whole chunk at once (each of its segments
        # below takes its slice: one evaluation, not two per segment)
        refs = self.twin.references(N, age)
        # the PD law the remote applied to the sample it sent, with the reference the local
        # side sent (as the remote received it): the true torque but for the disturbance
        if self.twin.reference_lag == 0.0:
            qr_d, qdr_d = refs[2], refs[3]
        else:
            t = (self.twin.status[0] + np.arange(N)) * self.dt
            qr_d, qdr_d = self.twin.reference(np.maximum(t - age * self.dt, 0.0))
        err = np.ascontiguousarray(qr_d - q)
        ed = np.ascontiguousarray(qdr_d - qd)
        damp = self.kd * ed
        NPT = len(self.nominal)
        npi = self.ident.npi
        pis = np.empty((N, NPT))
        changed = np.empty(N, np.bool_)
        at_nominal = np.empty(N, np.bool_)
        self.ident.run(valid, age, q, qd, err, ed, damp, self.kd, int(self.twin.status[0]), pis,
                       changed, at_nominal)
        gains = self.twin.gains
        # step i runs on what step i - 1's data gave: the first row is what is in use now
        now = np.concatenate((self.ident.current(self.model), gains[PD_KP]))
        prev = np.concatenate((now[None], pis[:-1]))
        changed[0] = bool(np.any(pis[0] != now))
        cuts = np.flatnonzero(changed[:-1]) + 1
        # the segments start where the model in use changes, and at the chunk's first step,
        # which is a change only if the last chunk's last step changed it
        is_cut = np.ones(len(cuts) + 1, np.bool_)
        is_cut[0] = self._cut_next
        self._cut_next = bool(changed[-1])
        n = self.model.n
        x1 = np.empty((N, n))
        x2 = np.empty((N, n))
        # tauhat is the SMDO's, made with the nominal model: tauhat - PD is the nominal
        # model's error, not the identified one's.  Once identified, the twin takes the
        # disturbance as unknown (w_d = 0: the torque it is fed is the PD law's own)
        ident = np.empty(N, np.bool_)
        ident[0] = bool(np.any(now != self.nominal))
        np.logical_not(at_nominal[:-1], out=ident[1:])
        fed = prev[:, npi:] * err + damp
        rx = {**received, "tau_hat": np.where(ident[:, None], fed, received["tau_hat"])}
        starts = np.concatenate((np.zeros(1, cuts.dtype), cuts))
        step0 = int(self.twin.status[0])
        # the segments where a re-anchoring may be tried (_reanchor's first two tests, here
        # for all of them at once): one at a time, as each try moves the next.  Only where
        # the model changes: a chunk's boundary is none (the batch has no segment there), so
        # the tries, and the numbers, do not depend on the chunking
        ok = is_cut & ident[starts] & valid[starts]
        cand = starts[ok] if self.reanchor else starts[:0]
        nxt = self._next_try(cand, prev, step0)
        p1 = np.empty((N, n))
        p2 = np.empty((N, n))
        done = 0  # the nominal twin has taken this chunk's steps before this one
        for a, b in zip(starts, np.concatenate((cuts, np.full(1, N, cuts.dtype))), strict=True):
            self.ident.apply(self.model, prev[a, :npi])
            gains[PD_KP] = prev[a, npi:]
            if a == nxt:
                self._reanchor(prev[a], a, valid, q, qd, age)
                cand = cand[cand > a]
                nxt = self._next_try(cand, prev, step0)
            seg = {k: v[a:b] for k, v in rx.items()}
            seg["reference"] = tuple(r[a:b] for r in refs)
            if ident[a]:
                self._synced = False
            elif not self._synced:  # the nominal twin up to here, then its state
                self._plain(received, refs, done, a, p1, p2)
                done = a
                self._sync()
            self.twin.step(seg, out=(x1[a:b], x2[a:b]))
        self._plain(received, refs, done, N, p1, p2)
        self.ident.apply(self.model, pis[-1, :npi])
        gains[PD_KP] = pis[-1, npi:]
        if self.reanchor:
            self._keep(valid, q, qd, age, int(self.twin.status[0]) - N)
        self.plain_out = (p1, p2)
        x1, x2 = self._choose(valid, q, age, step0, x1, x2, p1, p2)
        return ObserverChunk(x1=x1, x2=x2, params=prev)

    def step_into(self, received: dict[str, np.ndarray], out1: np.ndarray,
                  out2: np.ndarray, serve: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> np.ndarray:
        """:meth:`step` for one tick (the live local side's, ``OnlineLocal.step_one``):
        ``received`` and ``out1``, ``out2`` as :meth:`Observer.step_into` takes them;
        ``serve``: two more (1, n) arrays the nominal twin's estimates go into (the method
        it stands for, :meth:`stands_for`).  Returns the parameters in use, (1, P).  The
        same operations as :meth:`step` on a chunk of one step, where a chunk has one
        segment (the model changes, if at all, after its step): the same numbers, bit for
        bit, in one compiled call (:func:`_adaptive_one`), back in Python only to try a
        re-anchoring and to write a model that has changed."""
        tw = self.twin
        b = self._one
        if b is None:  # (what decides the path is fixed when the observer is built)
            if not self._one_path(received):
                r = self.step({k: v.copy() for k, v in received.items() if k != "block"})
                out1[:] = r.x1
                out2[:] = r.x2
                if serve is not None:
                    serve[0][:], serve[1][:] = self.plain_out
                return r.params
            b = self._one = self._one_buffers()
        valid, age, q, qd = received["valid"], received["age"], received["q"], received["qd"]
        step0 = int(tw.status[0])
        # the twin's references (tick_references): now from its blocks, the sample's at its
        # time in the compiled call where it can (b["late"]), else from blocks too
        qr, qdr = tw._tick_ref.at(step0)
        lq, lqd = b["late"] or tw._tick_ref.late(step0, int(age[0]))
        s1, s2 = b["plain"] if serve is None else serve
        now = np.empty(len(self.nominal))  # its own: returned, the parameters in use
        args = (b["state"], valid, age, q, qd, received["block"], qr, qdr, lq, lqd, step0, now,
                out1, out2, s1, s2)
        return self.finish_one(b["entry"](0, *args), args)

    def finish_one(self, code: int, args: tuple) -> np.ndarray:
        """The rest of :meth:`step_into`'s tick once its compiled call's part 0 has
        returned ``code`` (A_* bits) on ``args``: a re-anchoring tried and the call again,
        a model that has changed written, the choice.  Returns the parameters in use."""
        b, tw = self._one, self.twin
        self.plain_out = b["plain"]
        valid, age, q, qd, step0, now, out1, out2 = (args[1], args[2], args[3], args[4],
                                                     args[10], args[11], args[12], args[13])
        if code & A_ANCHOR:
            self._reanchor(now, 0, valid, q, qd, age)
            code = b["entry"](2 if self._redo else 1, *args)
        if code & A_APPLY:  # the model in use changes after this step
            npi = self.ident.npi
            self.ident.apply(self.model, b["pis"][-1, :npi])
            tw.gains[PD_KP] = b["pis"][-1, npi:]
        if self._redo:  # a re-anchoring at this step: _choose's own way
            x1, x2 = self._choose(valid, q, age, step0, b["x1"], b["x2"], b["p1"], b["p2"])
            out1[:] = x1
            out2[:] = x2
        else:
            self.chosen = b["chosen"]
        return now[None]

    def loop_step(self, received: dict[str, np.ndarray], out1: np.ndarray, out2: np.ndarray,
                  serve: tuple[np.ndarray, np.ndarray] | None, dt: float) -> tuple | None:
        """What a compiled loop needs to step this observer's ticks itself, as
        :meth:`step_into` steps them on the same arrays (local/tickloop.py's wait, which
        also chooses the sample: ``dt`` is its side's): its step (:func:`_loop_step` bound to
        this observer's entry) and the arguments it takes beside the tick's own.  None
        where it cannot: where :meth:`step_into` takes its Python path, the twin's reference
        is not one a compiled call evaluates, or the twin's ``dt`` is another.  Where the
        step returns before its end (T_ADAPT), :meth:`loop_finish` does the rest."""
        tw = self.twin
        if self._one is None:
            if not self._one_path(received):
                return None
            self._one = self._one_buffers()
        b = self._one
        prog = tw._tick_ref.program
        if not b["late"] or prog is None or tw.dt != dt:
            return None
        n = self.model.n
        # the twin's reference now, evaluated in the call (TickReference.at's rows)
        qr, qdr = np.zeros((1, n)), np.zeros((1, n))
        s1, s2 = b["plain"] if serve is None else serve
        now, back = np.empty(len(self.nominal)), np.zeros(2, np.int64)
        self.plain_out, self.chosen = b["plain"], b["chosen"]  # (finish_one's, set once)
        # step_into's args for loop_finish, step0 (10) a stand-in: the step's own, from back
        self._loop_args = (b["state"], received["valid"], received["age"], received["q"],
                           received["qd"], received["block"], qr, qdr, *b["late"], 0, now,
                           out1, out2, s1, s2)
        self._loop_back = back
        ext = LoopTick(b["state"], received["q"], received["qd"], qr, qdr, *b["late"], now,
                       out1, out2, s1, s2, tw.status, np.r_[tw._tick_ref.lag, prog], back)
        return _loop_entry(b["entry"]), ext

    def loop_finish(self) -> None:
        """:meth:`finish_one` of the tick the loop's step returned from (its code and step
        in :meth:`loop_step`'s ``back``), on the arrays it stepped."""
        code, step0 = self._loop_back.tolist()
        a = self._loop_args
        self.finish_one(code, (*a[:10], step0, *a[11:]))

    def _one_path(self, received: dict) -> bool:
        """Whether :meth:`step_into` runs its compiled call (fixed when the observer is
        built), or :meth:`step`."""
        tw, pl = self.twin, self.plain
        return not (self.gain == 0.0 or tw.reference_lag != 0.0 or tw._tick_reference() is None
                    or tw._tick is None or pl._tick is None or "block" not in received
                    or not (tw._packed_state() and pl._packed_state()))

    def _one_buffers(self) -> dict:
        """The buffers and arguments :meth:`step_into` reuses (one row each), and its
        compiled entry."""
        tw, pl = self.twin, self.plain
        n, NPT = self.model.n, len(self.nominal)
        pis, changed, at_nominal = np.empty((1, NPT)), np.empty(1, np.bool_), np.empty(1, np.bool_)
        err, ed, damp = np.empty((1, n)), np.empty((1, n)), np.empty((1, n))
        # each twin's x1 in one array (pred, as _choose stacks them): the identified's, the
        # nominal's
        pred = np.empty((2, 1, n))
        x2, p2, chosen = np.empty((1, n)), np.empty((1, n)), np.empty(1, np.bool_)
        pre, post = self.ident.args()
        # a parameter of scale 0 never moves (_next_try)
        scale = np.where(self.ident.scale != 0, self.ident.scale, np.inf)

        def packed(o: Observer) -> tuple:
            return (o.kind, o.use_tau, o.gains, o.dt, o.model.accel_kernel[1], o._xs, o._hist,
                    o._ints, o._scratch)

        prog = tw._tick_ref.program
        late = (np.empty((1, n)), np.empty((1, n))) if prog is not None else ()
        state = OneTick(prog is not None, np.zeros(1) if prog is None else prog, tw.dt,
                        tw._tick_ref.lag, self.reanchor, self.kd, err, ed, damp, pre, pis,
                        changed, at_nominal,
                        post, self.ident.current(self.model), tw.gains[PD_KP], self.nominal,
                        self._flags, self._tried_p, scale, tw.delay_steps // ANCHOR_RATE,
                        self.ident.npi, packed(tw), packed(pl), np.zeros((4, 1, n)),
                        self._rx_step, self._rx_q, self._rx_qd, pred, x2, p2, self._past,
                        self._decay, self._sel, chosen)
        return {"entry": _one_entry(tw._tick, pl._tick, self.ident.kernel), "state": state,
                "pis": pis, "x1": pred[0], "p1": pred[1], "x2": x2, "p2": p2, "chosen": chosen,
                "plain": (pred[1], p2), "late": late}

    def _plain(self, received, refs, a: int, b: int, p1, p2) -> None:
        """The nominal twin over rows [a, b) of this chunk, into ``p1``, ``p2``."""
        if b > a:
            seg = {k: v[a:b] for k, v in received.items()}
            seg["reference"] = tuple(r[a:b] for r in refs)
            self.plain.step(seg, out=(p1[a:b], p2[a:b]))

    def _sync(self) -> None:
        """The identification is back at the nominal model: the twin on it takes the
        nominal twin's state (its present, its record of the last steps and its
        corrections), which it would have had with this model all along.  Without this a
        twin that a misled estimate drove off stays off on the nominal model too (hard
        with friction the scale parameters cannot model: 0.7 rad after 40 s)."""
        tw, pl = self.twin, self.plain
        for name in ("x1", "x2", "h1", "h2", "hp", "P", "pos", "status"):
            getattr(tw, name)[...] = getattr(pl, name)
        self._synced = True

    def _choose(self, valid, q, age, step0, x1, x2, p1, p2):
        """The present of the twin that has predicted what arrived better (:func:`_select`):
        the identified model's (``x1``, ``x2``), or the nominal model's (``p1``, ``p2``:
        run beside it on the same samples, as the ``twin`` method).  From a re-anchoring
        on (:meth:`_reanchor`, at row a), the identified twin's predictions for the steps
        since its sample was taken are the re-anchored run's: a model that has replaced
        the twin's present is judged by what it predicts, not by what the model before it
        did (which on ``hard`` kept the nominal twin out for 0.6 s after the first
        re-anchoring, at 3e4 times the identified one's error).  Rows before a are judged
        as they were, so the choice does not depend on the chunking."""
        N, H = len(valid), self._past.shape[1]
        # each twin's x1 for the step a sample was taken at: in this chunk, or in the ring
        # of the last H steps (slot = step % H; at most H - 1 steps old, the observers' own
        # limit); the ring stays in place, so a chunk of one tick costs O(1), not O(H)
        pred = np.stack([x1, p1])
        self.chosen = np.empty(N, np.bool_)
        redo = self._redo
        self._redo = []
        cuts = [a for a, _, _ in redo]
        for c0, c1 in zip([0, *cuts], [*cuts, N], strict=True):
            while redo and redo[0][0] == c0:  # the re-anchoring at row c0
                _, t0, xs = redo.pop(0)
                steps = t0 + np.arange(len(xs))
                here = steps >= step0
                pred[0, steps[here] - step0] = xs[here]
                self._past[0, steps[~here] % H] = xs[~here]
            _choose_rows(c0, c1, valid, age, step0, q, pred, self._past, self._decay,
                         self._sel, self.chosen)
        m = min(N, H)  # this chunk's last steps into their ring slots
        self._past[:, (step0 + np.arange(N - m, N)) % H] = pred[:, N - m:]
        if self.chosen.all():
            return x1, x2
        c = self.chosen[:, None]
        return np.where(c, x1, p1), np.where(c, x2, p2)

    def _run(self, q: np.ndarray, qd: np.ndarray, start: int, A: int):
        """The twin's model from (q, qd) at step ``start`` over ``A`` steps under the PD law and
        the reference sent, no disturbance and no correction: the states at each step, the
        state after, or None if it blew up."""
        run = Observer("twin", self.model, self.twin.delay_steps, self.dt, q, qd,
                       max_age_steps=0, **self._kwargs)
        run.gains[:] = self.twin.gains
        run.status[0] = start
        none = np.zeros((A, self.model.n))
        out = run.step({"valid": np.zeros(A, np.bool_), "age": np.zeros(A, np.int64), "q": none,
                        "qd": none, "eta_hat": none, "tau_hat": none})
        return None if run.status[1] >= 0 else (out, run.x1, run.x2)

    def _keep(self, valid, q, qd, age, first: int) -> None:
        """Record the samples that arrived over these steps (step ``first`` on), by the
        step they were taken at."""
        # a later test needs samples taken at most 2 A <= 2 H steps before a later step,
        # which arrived no earlier: the last 2 H rows hold every one of them
        start = max(len(valid) - 2 * len(self._rx_step), 0)
        k = start + np.flatnonzero(valid[start:])
        taken = first + k - age[k]
        slot = taken % len(self._rx_step)
        self._rx_step[slot] = taken
        self._rx_q[slot] = q[k]
        self._rx_qd[slot] = qd[k]

    def _next_try(self, cand: np.ndarray, prev: np.ndarray, step0: int) -> int:
        """The first of the rows ``cand`` at which a re-anchoring is tried: a delay /
        :data:`ANCHOR_RATE` after the last try, with some parameter moved by
        :data:`ANCHOR_MOVE` since; -1 if none."""
        at, tried = self._tried
        ok = step0 + cand - at >= self.twin.delay_steps // ANCHOR_RATE
        # a parameter of scale 0 (a two-link base parameter that is 0, e.g. without
        # gravity) never moves: it counts 0, not the 0/0 = NaN that would hide the others
        scale = np.where(self.ident.scale != 0, self.ident.scale, np.inf)
        ok &= (np.abs(prev[cand] - tried) / scale).max(axis=1, initial=0.0) > ANCHOR_MOVE
        k = np.flatnonzero(ok)
        return int(cand[k[0]]) if len(k) else -1

    def _reanchor(self, params: np.ndarray, a: int, valid: np.ndarray, qs: np.ndarray,
                  qds: np.ndarray, ages: np.ndarray) -> None:
        """Recompute the twin's present from the sample that arrived now (row ``a`` of this
        chunk's ``valid``, ``qs``, ``qds``, ``ages``; ``A`` steps old),
        run forward under the model in use and the reference sent, with no disturbance:
        what the twin would hold had it had this model all along.  Its record of the last
        ``A`` steps becomes that run, with no correction injected over it, so its delayed
        error starts from zero.

        Tried (:meth:`_next_try`) when some parameter has moved by more than :data:`ANCHOR_MOVE`
        (in units of its scale) since the last try, at most :data:`ANCHOR_RATE` times
        per delay; done only if the model passes a test on what has arrived: run the
        same way from the oldest sample taken at most max(A / ANCHOR_SPAN, ANCHOR_TEST)
        steps before this one (and at least :data:`ANCHOR_TEST`), it lands closer to
        this one than the model of the last re-anchoring (at first the nominal) does. An
        early estimate from a few samples can be worse than the model it would replace;
        this keeps it out. Cost: per delay at most ANCHOR_RATE runs of the twin over d
        and twice as many over d / ANCHOR_SPAN, O(1) per step; in practice a few runs in
        all.
        """
        tw = self.twin
        now = int(tw.status[0])
        H = tw.h1.shape[0]
        A = int(ages[a])
        q, qd = qs[a], qds[a]
        if A <= 0 or A >= H or tw.status[1] >= 0:
            return
        last = self.anchors[-1][1] if self.anchors else self.nominal
        taken = now - A
        # the oldest sample taken in [lo, taken) that has arrived: in earlier chunks (the
        # record) or in this one before row a
        lo = max(taken - max(A // ANCHOR_SPAN, ANCHOR_TEST), 0)
        found = []  # (step taken, q, qd)
        rec = np.flatnonzero((self._rx_step >= lo) & (self._rx_step < taken))
        if len(rec):
            k = rec[np.argmin(self._rx_step[rec])]
            found.append((int(self._rx_step[k]), self._rx_q[k], self._rx_qd[k]))
        rows = np.flatnonzero(valid[:a])
        when = now - a + rows - ages[rows]
        rows, when = rows[(when >= lo) & (when < taken)], when[(when >= lo) & (when < taken)]
        if len(rows):
            k = int(np.argmin(when))
            found.append((int(when[k]), qs[rows[k]], qds[rows[k]]))
        if not found:
            return
        best, q_old, qd_old = min(found, key=lambda f: f[0])  # a tie: the record's
        V = taken - best
        if V < ANCHOR_TEST:
            return
        self._tried = (now, params.copy())
        errs = []
        for p in (params, last):  # the model in use, then the last one anchored
            self.ident.apply(self.model, p[:self.ident.npi])
            tw.gains[PD_KP] = p[self.ident.npi:]
            test = self._run(q_old, qd_old, best, V)
            errs.append(np.inf if test is None else np.abs(test[1] - q).max())
        self.ident.apply(self.model, params[:self.ident.npi])
        tw.gains[PD_KP] = params[self.ident.npi:]
        if not errs[0] < errs[1]:
            return
        run = self._run(q, qd, taken, A)
        if run is None:  # the model in use does not hold the arm up: keep the twin's
            return
        slots = (tw.pos[0] - A + np.arange(A)) % H
        tw.h1[slots] = run[0].x1
        tw.h2[slots] = run[0].x2
        tw.hp[slots] = tw.P
        tw.x1[:] = run[1]
        tw.x2[:] = run[2]
        self.anchors.append((now, params.copy()))
        # what the twin now says it would have predicted for the steps since the sample
        # was taken: the choice of twin judges the model from here on by these (_choose)
        self._redo.append((a, taken, run[0].x1))


def true_parameters(cfg: Config) -> np.ndarray:
    """The values the remote really has of what ``adaptive`` identifies, (P,), in the
    order of its ``parameter_names``.

    For the logs and the metrics only: the observer never calls it (it knows only
    what has arrived).  With ``nominal.backend = "analytic"`` the two-link arm's base
    parameters (:func:`_two_link_truth`); with ``"mujoco"`` the parameters of
    ``local.adaptive_parameters`` (:meth:`~telerecon.robot.mjregressor.MjcfParameters.basis`)
    of the arm the remote simulates: each body's true mass over its nominal one
    (``"scale"``; the nominal's scales scale mass, first moment and inertia alike),
    its ten true parameters (``"inertial"``) or the last body's (``"payload"``), then
    the true armatures; then the remote's PD stiffness ``controller.kp`` per joint
    (N m/rad); ``"friction"``: ``"payload"``'s, then each joint's ``dof_damping`` (b) and
    ``dof_frictionloss`` (f; MuJoCo's is a soft constraint, the model's f tanh(qd / V0):
    both f sign(qd) away from rest).  For ``"inertial"`` and ``"payload"`` a body the
    remote's file welds to a moving one (a payload, with no joint) is part of that
    body (:func:`~telerecon.robot.mjregressor.merged_vector`): what a model without it
    identifies.
    """
    if cfg.nominal.backend == "analytic":
        return _two_link_truth(cfg)
    from telerecon.robot.mjcf import compile_model, load_spec
    from telerecon.robot.nominal import build_nominal

    # the truth is the remote's own file, whatever nominal.mjcf the observer starts from
    remote = compile_model(load_spec(cfg.robot.mjcf), cfg.sim.gravity, cfg.sim.dt)
    true = MjcfParameters(remote)
    kp = PDLaw(cfg.controller.kp, cfg.controller.kd, true.nv).kp
    kind = cfg.local.adaptive_parameters
    if kind == "friction":  # the payload's, then the joints' damping and frictionloss
        fr = np.r_[remote.dof_damping, remote.dof_frictionloss]
        from telerecon.config import apply_overrides

        payload = apply_overrides(cfg, {"local.adaptive_parameters": "payload"})
        return np.r_[true_parameters(payload)[:-len(kp)], fr, kp]
    if kind in ("inertial", "payload"):
        pi = merged_vector(remote)
        nb = (len(pi) - true.nv) // NB
        if cfg.nominal.mjcf:
            have = len(MjcfParameters(build_nominal(cfg).model).bodies)
            if have != nb:
                raise ValueError(f"nominal.mjcf has {have} moving bodies, the remote's "
                                 f"robot {nb}: no true parameters")
        if kind == "payload":
            return np.r_[pi[NB * (nb - 1):], kp]
        return np.r_[pi, kp]
    nominal = None
    if kind == "scale" or cfg.nominal.mjcf:
        nominal = MjcfParameters(build_nominal(cfg).model)
        # body i of one is body i of the other: a nominal.mjcf of another body count
        # identifies parameters the remote's arm has no values of
        if len(nominal.bodies) != len(true.bodies):
            raise ValueError(f"nominal.mjcf has {len(nominal.bodies)} moving bodies, the "
                             f"remote's robot {len(true.bodies)}: no true parameters")
    nb = len(true.bodies)
    mass = slice(0, NB * nb, NB)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = true.nominal[mass] / nominal.nominal[mass]
    return np.r_[scale, true.nominal[NB * nb:], kp]


def _two_link_truth(cfg: Config) -> np.ndarray:
    """The values the remote really has of what ``adaptive`` identifies, (P,).

    For the logs and the metrics only: the observer never calls it (it knows
    only what has arrived).  For the two-link arm, the base parameters of the
    arm the remote simulates, ``cfg.robot.mjcf`` (kg m^2, kg m^2, kg m^2, N m,
    N m, in :data:`PARAMETER_NAMES`' order), with each link's own inertia about
    its hinge and the hinge-a armature included, then the remote's PD
    stiffness ``controller.kp`` per joint (N m/rad).  With
    ``local.adaptive_parameters = "friction"``, between the two: each hinge's
    ``damping`` (b, N m s/rad) and ``frictionloss`` (f, N m).  The f is
    approximate as a truth: MuJoCo's frictionloss is a soft constraint (a force up
    to f, with the solver's regularisation, that lets the joint creep), the model's
    f tanh(qd / V0) a smooth sign; both are f sign(qd) away from rest.  Raises
    ``ValueError`` for a robot with no truth here.
    """
    import mujoco

    from telerecon.robot.mjcf import compile_model, is_two_link, load_spec

    spec = load_spec(cfg.robot.mjcf)
    if not is_two_link(spec):
        raise ValueError(f"no true parameters of {cfg.robot.mjcf} for 'adaptive': it "
                         "identifies the two-link arm")
    m = compile_model(spec, cfg.sim.gravity, cfg.sim.dt)
    a, b = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("link_a", "link_b"))
    along = np.array([0.0, 0.0, -1.0])  # each link hangs along -z at q = 0, hinges about y
    for v in (m.body_ipos[a], m.body_ipos[b], m.body_pos[b]):
        if np.abs(v - along * (v @ along)).max() > 1e-12:
            raise ValueError(f"{cfg.robot.mjcf}: the base parameters need each mass centre "
                             "and link b's hinge on the link's axis (-z at q = 0)")
    dof_b = m.jnt_dofadr[m.body_jntadr[b]]
    if m.dof_armature[dof_b] != 0.0:
        raise ValueError(f"{cfg.robot.mjcf}: an armature on hinge b is not in the base "
                         "parameters of the two-link arm")

    def inertia_y(body: int) -> float:  # the body's inertia about its centre, hinge axis y
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, m.body_iquat[body])
        R = R.reshape(3, 3)
        return float((R @ np.diag(m.body_inertia[body]) @ R.T)[1, 1])

    m_a, m_b = float(m.body_mass[a]), float(m.body_mass[b])
    r_a, r_b = float(m.body_ipos[a] @ along), float(m.body_ipos[b] @ along)
    l_a = float(m.body_pos[b] @ along)
    g = float(cfg.sim.gravity)
    arm_a = float(m.dof_armature[m.jnt_dofadr[m.body_jntadr[a]]])
    pi = [inertia_y(a) + arm_a + m_a * r_a * r_a + m_b * l_a * l_a,
          inertia_y(b) + m_b * r_b * r_b, m_b * l_a * r_b, (m_a * r_a + m_b * l_a) * g,
          m_b * g * r_b]
    kp = PDLaw(cfg.controller.kp, cfg.controller.kd, 2).kp
    if cfg.local.adaptive_parameters != "friction":
        return np.r_[pi, kp]
    dofs = [m.jnt_dofadr[m.body_jntadr[k]] for k in (a, b)]
    return np.r_[pi, m.dof_damping[dofs], m.dof_frictionloss[dofs], kp]
