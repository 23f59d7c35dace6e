"""``adaptive``: the twin on a model of the arm and a PD stiffness identified online from
the delayed stream (docs/BEYOND.md has the equations and the results).

The analytic two-link arm is linear in five base parameters, ``tau = Y pi``
(:mod:`telerecon.robot.regressor`).  No qdd is received, so the regression uses
the momentum form ``tau = d/dt(P(q, qd) pi) + W(q, qd) pi`` through one
first-order low-pass filter F = lam / (s + lam), which needs no derivative of
anything measured: ``F[tau] = (lam (P - F[P]) + F[W]) pi``.  The torque is not
the SMDO's tauhat (made with the nominal model, it fits the nominal model) but
the remote's PD law on the received sample and the reference the local side
sent: ``Y pi - kp (q_r - q) = kd (qd_r - qd) + w``, solved for pi and kp (kd
stays at its belief: only ratios are identifiable, and only ratios matter) by
recursive least squares with forgetting, relative to the nominal start, every
``every`` steps.  The twin runs on the estimate while it is a point-mass arm's
(positive inertias, M(q) positive definite for every q, gravity terms of the
nominal's sign, kp > 0), else on the nominal model; on the estimate it takes
the disturbance as unknown (w_d = 0).  An estimate made from data through step
i is used from step i + 1, and only once it has moved by :data:`MOVE`.  Per
step the cost is the filters (O(1), compiled); the twin's loop then runs
segment by segment between parameter changes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from telerecon.local.observers import PD_KP, Observer, ObserverChunk
from telerecon.remote.pd import PDLaw
from telerecon.robot.regressor import NPI, TwoLinkBaseModel, momentum_rows

if TYPE_CHECKING:  # pragma: no cover
    from telerecon.config import Config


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
    return True


@njit(cache=True)
def _rows(q, qd, i, Pm, W):  # pragma: no cover - compiled
    """P (momentum) and W (the rest) of the received sample i: tau = d/dt(P pi) + W pi."""
    momentum_rows(q[i, 1], qd[i, 0], qd[i, 1], Pm, W)
    s01 = np.sin(q[i, 0] + q[i, 1])
    W[0, 3] = np.sin(q[i, 0])
    W[0, 4] = s01
    W[1, 3] = 0.0
    W[1, 4] = s01


#: identified parameters: the five base parameters, then the PD stiffness of each joint
NP = NPI + 2
#: what each of the NP identified values is, with its unit (the one list the logs, the
#: metrics and the docs name them by)
PARAMETER_NAMES: tuple[str, ...] = (
    "pi0 (m_a+m_b) l_a^2 [kg m^2]", "pi1 m_b l_b^2 [kg m^2]", "pi2 m_b l_a l_b [kg m^2]",
    "pi3 (m_a+m_b) g l_a [N m]", "pi4 m_b g l_b [N m]", "kp[0] [N m/rad]", "kp[1] [N m/rad]")
#: the relative change of an estimate that is passed on to the twin (smaller ones wait)
MOVE = 1e-3


@njit(cache=True)
def identify(valid, q, qd, err, tau, step0, dt, lam, mu, every, warm, nominal, theta, P, P0tr,
             filt, count, excited, used, out, changed, at_nominal):  # pragma: no cover
    """Filter the received samples and update the RLS estimate; ``out[i]`` is the pi in use
    from step i + 1 (module docstring), ``changed[i]`` whether it differs from
    ``out[i - 1]`` (i >= 1), ``at_nominal[i]`` whether it is the nominal model's.
    ``err`` is the PD law's angle error q_r - q and ``tau`` its damping torque
    kd (qd_r - qd) on each received sample.  State arrays change in place:
    ``filt`` holds F[P] (2 x 5), F[W] (2 x 5), F[tau] (2) and F[err] (2),
    flattened; ``count`` (1,) the valid samples so far; ``excited`` (NPI,) bool,
    which parameters the data have excited; ``used`` (NPI,) the pi in use."""
    a = 1.0 - np.exp(-lam * dt)
    Pm = np.empty((2, NPI))
    W = np.empty((2, NPI))
    phi = np.empty(NP)
    Pphi = np.empty(NP)
    mid = np.empty(4)  # F[tau], F[err] at i + 1/2
    FP, FW, FT, FE = 0, 2 * NPI, 4 * NPI, 4 * NPI + 2
    for i in range(valid.shape[0]):
        if valid[i]:
            _rows(q, qd, i, Pm, W)
            if count[0] == 0:  # the filters start at the first sample: no start-up step
                for r in range(2):
                    for k in range(NPI):
                        filt[FP + r * NPI + k] = Pm[r, k]
                        filt[FW + r * NPI + k] = W[r, k]
                    filt[FT + r] = tau[i, r]
                    filt[FE + r] = err[i, r]
            for r in range(2):
                for k in range(NPI):
                    # F[d/dt P] as the filter's own step, (F[P]_{i+1} - F[P]_i) / dt, a
                    # derivative at i + 1/2; the other filtered signals are taken there too
                    # (the mean of i and i + 1): exact to O(dt^2), not O(lam dt)
                    s = FP + r * NPI + k
                    step = a * (Pm[r, k] - filt[s])
                    filt[s] += step
                    s = FW + r * NPI + k
                    old = filt[s]
                    filt[s] += a * (W[r, k] - filt[s])
                    Pm[r, k] = step / dt + 0.5 * (old + filt[s])  # the filtered regressor row
                old = filt[FT + r]
                filt[FT + r] += a * (tau[i, r] - filt[FT + r])
                mid[r] = 0.5 * (old + filt[FT + r])
                old = filt[FE + r]
                filt[FE + r] += a * (err[i, r] - filt[FE + r])
                mid[2 + r] = 0.5 * (old + filt[FE + r])
            count[0] += 1
            if count[0] > warm and (step0 + i) % every == 0:
                for r in range(2):
                    # theta = (pi, kp) / nominal: Y pi - kp (q_r - q) = kd (qd_r - qd)
                    for k in range(NPI):
                        phi[k] = Pm[r, k] * nominal[k]
                    for j in range(2):
                        phi[NPI + j] = -mid[2 + r] * nominal[NPI + j] if j == r else 0.0
                    e = mid[r]
                    den = 0.0
                    for k in range(NP):
                        e -= phi[k] * theta[k]
                        Pphi[k] = 0.0
                        for m in range(NP):
                            Pphi[k] += P[k, m] * phi[m]
                        den += phi[k] * Pphi[k]
                    tr = 0.0
                    for k in range(NP):
                        tr += P[k, k]
                    # forgetting only while the covariance is below its start: no wind-up
                    f = mu if tr < P0tr else 1.0
                    den += f
                    for k in range(NP):
                        theta[k] += Pphi[k] / den * e
                    for k in range(NP):
                        for m in range(NP):
                            P[k, m] = (P[k, m] - Pphi[k] * Pphi[m] / den) / f
                # the estimate is used while it is an arm's, else the nominal model.  Where
                # the data do not excite a parameter its estimate does not move from the
                # nominal start (the covariance only grows there, up to its start); which
                # parameters the data have excited is recorded (variance once below 0.9 of
                # its start) for the logs and the tests
                for k in range(NP):
                    if P[k, k] < 0.9 * P0tr / NP:
                        excited[k] = True
                    phi[k] = theta[k] * nominal[k]
                ok = _consistent(phi, nominal) and phi[NPI] > 0.0 and phi[NPI + 1] > 0.0
                # a new estimate replaces the one in use only when some parameter has moved
                # by more than MOVE of itself: each change costs the twin a segment
                moved = False
                for k in range(NP):
                    moved = moved or abs(phi[k] - used[k]) > MOVE * abs(used[k])
                for k in range(NP):
                    if not ok:
                        used[k] = nominal[k]
                    elif moved:
                        used[k] = phi[k]
        same = True
        nom = True
        for k in range(NP):
            out[i, k] = used[k]
            if i > 0 and used[k] != out[i - 1, k]:
                same = False
            if used[k] != nominal[k]:
                nom = False
        changed[i] = not same
        at_nominal[i] = nom


class AdaptiveTwin:
    """The twin (:class:`~telerecon.local.observers.Observer` ``"twin"``) on a model it
    identifies from what has arrived (module docstring).

    Parameters
    ----------
    base : TwoLinkBaseModel
        The nominal model, where identification starts; the twin's copy changes.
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
    """

    #: the columns of :attr:`ObserverChunk.params <telerecon.local.observers.ObserverChunk>`
    parameter_names: tuple[str, ...] = PARAMETER_NAMES

    @staticmethod
    def true_parameters(cfg: Config) -> np.ndarray:
        """The remote's true values (module-level :func:`true_parameters`): for the
        logger and the metrics, never called by the observer."""
        return true_parameters(cfg)

    def __init__(self, base: TwoLinkBaseModel, delay_steps: int, dt: float, x0, xd0, *,
                 gain: float, forgetting: float, every: int, filter_rate: float,
                 **kwargs) -> None:
        self.model = base.clone()
        self.twin = Observer("twin", self.model, delay_steps, dt, x0, xd0, **kwargs)
        # the believed stiffness is where the gains' identification starts
        self.nominal = np.r_[base.pi, self.twin.pd.kp]
        self.kd = self.twin.pd.kd.copy()
        self.dt = float(dt)
        self.gain = float(gain)
        self.mu = float(forgetting)
        self.every = int(every)
        self.lam = float(filter_rate)
        # the filters start at the first sample, off by d/dt(P) pi there; that decays as
        # exp(-lam t): ten time constants leave 5e-5 of it
        self.warm = int(round(10.0 / self.lam / self.dt))
        self.theta = np.ones(NP)
        self.P = np.eye(NP) * self.gain
        self.P0tr = NP * self.gain
        self.filt = np.zeros(4 * NPI + 4)
        self.count = np.zeros(1, dtype=np.int64)
        self.excited = np.zeros(NP, dtype=np.bool_)
        self.used = self.nominal.copy()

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
    def estimate(self) -> np.ndarray:
        """The base parameters the twin runs on now."""
        return self.model.pi.copy()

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
        damp = np.ascontiguousarray(self.kd * (qdr_d - qd))
        pis = np.empty((N, NP))
        changed = np.empty(N, np.bool_)
        at_nominal = np.empty(N, np.bool_)
        identify(valid, q, qd, err, damp, int(self.twin.status[0]), self.dt, self.lam, self.mu,
                 self.every, self.warm, self.nominal, self.theta, self.P, self.P0tr, self.filt,
                 self.count, self.excited, self.used, pis, changed, at_nominal)
        gains = self.twin.gains
        # step i runs on what step i - 1's data gave: the first row is what is in use now
        now = np.r_[self.model.pi, gains[PD_KP]]
        prev = np.vstack([now[None], pis[:-1]])
        changed[0] = bool(np.any(pis[0] != now))
        cuts = np.flatnonzero(changed[:-1]) + 1
        x1 = np.empty((N, 2))
        x2 = np.empty((N, 2))
        # tauhat is the SMDO's, made with the nominal model: tauhat - PD is the nominal
        # model's error, not the identified one's.  Once identified, the twin takes the
        # disturbance as unknown (w_d = 0: the torque it is fed is the PD law's own)
        ident = np.r_[bool(np.any(now != self.nominal)), ~at_nominal[:-1]]
        fed = prev[:, NPI:] * err + damp
        rx = {**received, "tau_hat": np.where(ident[:, None], fed, received["tau_hat"])}
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, N], strict=True):
            self.model.pi[:] = prev[a, :NPI]
            gains[PD_KP] = prev[a, NPI:]
            seg = {k: v[a:b] for k, v in rx.items()}
            seg["reference"] = tuple(r[a:b] for r in refs)
            out = self.twin.step(seg)
            x1[a:b] = out.x1
            x2[a:b] = out.x2
        self.model.pi[:] = pis[-1, :NPI]
        gains[PD_KP] = pis[-1, NPI:]
        return ObserverChunk(x1=x1, x2=x2, params=prev)


def true_parameters(cfg: Config) -> np.ndarray:
    """The values the remote really has of what ``adaptive`` identifies, (P,).

    For the logs and the metrics only: the observer never calls it (it knows
    only what has arrived).  For the two-link arm, the base parameters of the
    arm the remote simulates, ``cfg.robot.mjcf`` (kg m^2, kg m^2, kg m^2, N m,
    N m, in :data:`PARAMETER_NAMES`' order), with each link's own inertia about
    its hinge and the hinge-a armature included, then the remote's PD
    stiffness ``controller.kp`` per joint (N m/rad).  Raises ``ValueError``
    for a robot with no truth here.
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
    return np.r_[pi, PDLaw(cfg.controller.kp, cfg.controller.kd, 2).kp]
