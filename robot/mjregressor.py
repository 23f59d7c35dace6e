"""Any MJCF arm as linear in its inertial parameters, from MuJoCo's own kinematics.

Each moving body b has ten standard inertial parameters in its own frame, about
its own origin (the frame ``xpos``/``xmat`` give)::

    pi_b = (m,  h_x, h_y, h_z,  I_xx, I_yy, I_zz, I_xy, I_xz, I_yz)

with h = m c the first moment (c the centre of mass) and I the rotational
inertia about the origin; every joint adds its armature.  The generalised
momentum and the rest of the torque are linear in them::

    M(q) qd = P(q, qd) pi                       (armature column: qd_j)
    tau - d/dt(M(q) qd) = W(q, qd) pi           (armature column: 0)

because the spatial momentum of body b at a fixed point is I_b v_b, linear in
pi_b, and ``tau_j = cdof_j . sum_b (d/dt(I_b v_b) - I_b g)`` over the bodies
moved by joint j, so ``tau_j - d/dt(p_j) = -cdofdot_j . sum_b I_b v_b - cdof_j
. sum_b I_b g`` (Newton-Euler, in MuJoCo's com-based spatial quantities:
``cdof``, ``cdof_dot``, ``cvel`` after ``mj_kinematics``, ``mj_comPos``,
``mj_comVel``).  Each joint's motion axis and each body's velocity are moved
to the body's origin and frame, where the momentum has its simplest form:
angular ``I w + h x v``, linear ``m v - h x w``.  Neither P nor W needs qdd:
that is what the adaptive twin's filtered regression needs.  Passive forces
(damping, springs) are not identified; they are the nominal model's.

``tests/test_adaptive_mjcf.py`` checks ``P pi = M qd`` against ``mj_fullM``
and ``W pi = qfrc_bias - Mdot qd`` against MuJoCo on arm3 and arm7.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from telerecon.jit import njit
from telerecon.robot.mjc import address, call2

#: inertial parameters per body, in this order
BODY_PARAMS = ("m", "hx", "hy", "hz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")
NB = len(BODY_PARAMS)
BODY_UNITS = ("kg", "kg m", "kg m", "kg m", *["kg m^2"] * 6)
#: the scales of a payload (``basis("payload")``): its mass as a fraction of the arm's
#: moving mass, and its radius of gyration about the last body's origin (m)
PAYLOAD_MASS = 0.1
PAYLOAD_REACH = 0.1
#: MuJoCo's stages that give every quantity P and W need
STAGES = ("mj_kinematics", "mj_comPos", "mj_comVel")


def body_vector(mass: float, ipos, iquat, inertia) -> np.ndarray:
    """``pi_b`` of one body from MuJoCo's fields (kg, m, unit quaternion, kg m^2)."""
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(iquat, float))
    R = R.reshape(3, 3)
    c = np.asarray(ipos, float)
    Io = R @ np.diag(inertia) @ R.T + mass * (c @ c * np.eye(3) - np.outer(c, c))
    h = mass * c
    return np.array([mass, *h, Io[0, 0], Io[1, 1], Io[2, 2], Io[0, 1], Io[0, 2], Io[1, 2]])


def body_fields(p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """MuJoCo's ``(mass, ipos, iquat, inertia)`` of ``pi_b`` (the inverse of :func:`body_vector`;
    ``p`` must be physically consistent, :func:`consistent`)."""
    m, c, quat, w = bodies_fields(np.asarray(p, float)[None])
    return float(m[0]), c[0], quat[0], w[0]


#: where each entry of a body's rotational inertia about its frame sits in ``pi_b``
_IO = np.array([4, 7, 8, 7, 5, 9, 8, 9, 6])


def bodies_fields(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`body_fields` of each row of ``P`` (k, 10): masses (k,), ``ipos`` (k, 3),
    ``iquat`` (k, 4), ``inertia`` (k, 3).  The bodies' eigendecompositions and
    determinants in one call each (numpy runs the same LAPACK routine on each matrix of
    a stack: the floats of one call per body, at a seventh of the calls on arm7)."""
    m = P[:, 0]
    c = P[:, 1:4] / m[:, None]
    Io = P.take(_IO, axis=1).reshape(-1, 3, 3)
    # each body's c @ c: a stack of vector products is numpy's dot of each, as for one
    cc = np.matmul(c[:, None, :], c[:, :, None])[:, 0, 0]
    Ic = Io - m[:, None, None] * (cc[:, None, None] * np.eye(3) - c[:, :, None] * c[:, None, :])
    w, V = np.linalg.eigh(Ic)
    flip = np.linalg.det(V) < 0
    V[flip, :, 0] = -V[flip, :, 0]
    quat = np.empty((len(P), 4))
    for b in range(len(P)):
        mujoco.mju_mat2Quat(quat[b], V[b].ravel())
    return m, c, quat, w


@njit(cache=True)
def pseudo_inertia(p, off, J):  # pragma: no cover - compiled
    """J (4 x 4) of ``p[off:off + 10]``: ``[[tr(I)/2 E - I, h], [h^T, m]]`` (Wensing et al.
    2017; linear in pi_b), the matrix :func:`consistent` checks."""
    tr = 0.5 * (p[off + 4] + p[off + 5] + p[off + 6])
    J[0, 0] = tr - p[off + 4]
    J[1, 1] = tr - p[off + 5]
    J[2, 2] = tr - p[off + 6]
    J[0, 1] = J[1, 0] = -p[off + 7]
    J[0, 2] = J[2, 0] = -p[off + 8]
    J[1, 2] = J[2, 1] = -p[off + 9]
    for r in range(3):
        J[r, 3] = J[3, r] = p[off + 1 + r]
    J[3, 3] = p[off]


@njit(cache=True)
def consistent(p, off, margin):  # pragma: no cover - compiled
    """Whether ``p[off:off + 10]`` is a rigid body's: the pseudo-inertia
    ``[[tr(I)/2 E - I, h], [h^T, m]]`` positive definite (positive mass, a centre of
    mass, principal moments that satisfy the triangle inequality; Wensing et al.
    2017), each Cholesky pivot above ``margin`` times its diagonal entry."""
    J = np.empty((4, 4))
    pseudo_inertia(p, off, J)
    for k in range(4):
        if not np.isfinite(J[k, k]):
            return False
    for k in range(4):  # Cholesky in place
        d = J[k, k]
        for m in range(k):
            d -= J[k, m] * J[k, m]
        if not d > margin * J[k, k] or not d > 0.0:
            return False
        d = np.sqrt(d)
        J[k, k] = d
        for r in range(k + 1, 4):
            s = J[r, k]
            for m in range(k):
                s -= J[r, m] * J[k, m]
            J[r, k] = s / d
    return True


@njit(cache=True, inline="always")
def _to_body(R, x, y, z):  # pragma: no cover - compiled
    """R^T (x, y, z): a world vector in the body's frame (R row-major, body to world)."""
    return (R[0] * x + R[3] * y + R[6] * z, R[1] * x + R[4] * y + R[7] * z,
            R[2] * x + R[5] * y + R[8] * z)


@njit(cache=True, inline="always")
def _motion(R, o, s):  # pragma: no cover - compiled
    """A motion vector at the com point (MuJoCo's rot:lin) at the body's origin o (relative
    to that point), in the body's frame."""
    w0, w1, w2 = s[0], s[1], s[2]
    v0 = s[3] + w1 * o[2] - w2 * o[1]
    v1 = s[4] + w2 * o[0] - w0 * o[2]
    v2 = s[5] + w0 * o[1] - w1 * o[0]
    a = _to_body(R, w0, w1, w2)
    b = _to_body(R, v0, v1, v2)
    return a[0], a[1], a[2], b[0], b[1], b[2]


@njit(cache=True, inline="always")
def _momentum_dot(s0, s1, s2, s3, s4, s5, w0, w1, w2, v0, v1, v2, sign, row,
                  col):  # pragma: no cover - compiled
    """row[col:col + 10] += sign * (axis s) . (body momentum per parameter) at velocity (w, v)."""
    row[col] += sign * (s3 * v0 + s4 * v1 + s5 * v2)
    # h: v x s_w - w x s_v
    row[col + 1] += sign * ((v1 * s2 - v2 * s1) - (w1 * s5 - w2 * s4))
    row[col + 2] += sign * ((v2 * s0 - v0 * s2) - (w2 * s3 - w0 * s5))
    row[col + 3] += sign * ((v0 * s1 - v1 * s0) - (w0 * s4 - w1 * s3))
    row[col + 4] += sign * (s0 * w0)
    row[col + 5] += sign * (s1 * w1)
    row[col + 6] += sign * (s2 * w2)
    row[col + 7] += sign * (s0 * w1 + s1 * w0)
    row[col + 8] += sign * (s0 * w2 + s2 * w0)
    row[col + 9] += sign * (s1 * w2 + s2 * w1)


@njit(cache=True)
def momentum_rows(topo, gravity, xpos, xmat, subtree_com, cdof, cvel, cdof_dot, qvel, Pm,
                  W):  # pragma: no cover - compiled
    """P and W (nv, NPI) at the state MuJoCo's buffers hold (module docstring).  ``topo``
    (pairs, 4) lists (parameter block, body, dof, root body) for each body and each joint
    that moves it (MuJoCo's com-based quantities are about the root's subtree centre of
    mass); ``gravity`` is the model's (m/s^2)."""
    nv = Pm.shape[0]
    npi = Pm.shape[1]
    for j in range(nv):
        for k in range(npi):
            Pm[j, k] = 0.0
            W[j, k] = 0.0
    o = np.empty(3)
    for r in range(topo.shape[0]):
        blk, b, j, root = topo[r, 0], topo[r, 1], topo[r, 2], topo[r, 3]
        R = xmat[b]
        for c in range(3):
            o[c] = xpos[b, c] - subtree_com[root, c]
        col = NB * blk
        w0, w1, w2, v0, v1, v2 = _motion(R, o, cvel[b])
        s0, s1, s2, s3, s4, s5 = _motion(R, o, cdof[j])
        t0, t1, t2, t3, t4, t5 = _motion(R, o, cdof_dot[j])
        g0, g1, g2 = _to_body(R, -gravity[0], -gravity[1], -gravity[2])
        _momentum_dot(s0, s1, s2, s3, s4, s5, w0, w1, w2, v0, v1, v2, 1.0, Pm[j], col)
        _momentum_dot(t0, t1, t2, t3, t4, t5, w0, w1, w2, v0, v1, v2, -1.0, W[j], col)
        # gravity: the momentum a pure linear velocity -g would have, along s
        W[j, col] += s3 * g0 + s4 * g1 + s5 * g2
        W[j, col + 1] += g1 * s2 - g2 * s1
        W[j, col + 2] += g2 * s0 - g0 * s2
        W[j, col + 3] += g0 * s1 - g1 * s0
    arm = npi - nv
    for j in range(nv):
        Pm[j, arm + j] = qvel[j]


@njit(cache=True)
def rows_at(stages, m_addr, d_addr, qpos, qvel, q, qd, topo, gravity, xpos, xmat, com, cdof,
            cvel, cdof_dot, Pm, W):  # pragma: no cover - compiled
    """Set (q, qd) in MuJoCo's buffers, run :data:`STAGES`, then :func:`momentum_rows`."""
    for j in range(q.shape[0]):
        qpos[j] = q[j]
        qvel[j] = qd[j]
    for k in range(stages.shape[0]):
        call2(stages[k], m_addr, d_addr)
    momentum_rows(topo, gravity, xpos, xmat, com, cdof, cvel, cdof_dot, qvel, Pm, W)


class MjcfParameters:
    """The inertial parameters of a MuJoCo arm (module docstring) and the way back to its
    fields.

    Parameters
    ----------
    model : mujoco.MjModel
        The model (hinge and slide joints, nq == nv).  It is copied: :meth:`apply`
        changes the copy, :attr:`model`, never the caller's; :meth:`rows` use another
        copy, :attr:`kinematics`, which nothing changes.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        if model.nq != model.nv:
            raise ValueError("only hinge and slide joints are supported (nq == nv)")
        self.model = copy.deepcopy(model)
        m = self.model
        # the rows come from a copy of its own: the frame MuJoCo refers its com-based
        # quantities to moves with the masses, which would change the rows' rounding
        self.kinematics = copy.deepcopy(model)
        self.data = mujoco.MjData(self.kinematics)
        #: the bodies that move (not welded to the world)
        self.bodies = [b for b in range(1, m.nbody) if m.body_weldid[b] != 0]
        self.nv = m.nv
        #: number of identified inertial parameters: ten per moving body, one armature per dof
        self.npi = NB * len(self.bodies) + m.nv
        topo = []
        for blk, b in enumerate(self.bodies):
            for j in range(m.nv):
                a = b
                while a != 0 and a != m.dof_bodyid[j]:
                    a = m.body_parentid[a]
                if a == m.dof_bodyid[j]:
                    topo.append((blk, b, j, m.body_rootid[b]))
        self.topo = np.array(topo, dtype=np.int64).reshape(-1, 4)
        self._fields = (m.body_mass.copy(), m.body_ipos.copy(), m.body_iquat.copy(),
                        m.body_inertia.copy(), m.dof_armature.copy())
        #: the parameters the model was built with (where identification starts)
        self.nominal = self.vector()
        #: each parameter's name and unit ("forearm.m [kg]", "elbow.armature [kg m^2]")
        self.names = tuple(f"{m.body(b).name or f'body{b}'}.{p} [{u}]" for b in self.bodies
                           for p, u in zip(BODY_PARAMS, BODY_UNITS, strict=True)) + tuple(
            f"{m.joint(m.dof_jntid[j]).name or f'dof{j}'}.armature [kg m^2]"
            for j in range(m.nv))
        s = [address(n) for n in STAGES]
        self.stages = None if None in s else np.array(s, dtype=np.intp)
        # passive forces are the nominal model's, computed where there are any
        self.passive = bool(np.any(m.dof_damping) or np.any(m.jnt_stiffness)
                            or np.any(m.body_gravcomp) or m.opt.viscosity or m.opt.density)

    def vector(self) -> np.ndarray:
        """``pi`` of :attr:`model` now."""
        m = self.model
        out = [body_vector(m.body_mass[b], m.body_ipos[b], m.body_iquat[b], m.body_inertia[b])
               for b in self.bodies]
        return np.concatenate([*out, m.dof_armature.copy()])

    def scale(self) -> np.ndarray:
        """A magnitude per parameter, for relative units: per body its mass, mass times its
        radius of gyration about the origin r (first moments) and m r^2 (inertias); per
        dof its armature, or a thousandth of the joint's inertia where it has none."""
        out = []
        for blk in range(len(self.bodies)):
            p = self.nominal[NB * blk:NB * (blk + 1)]
            m = max(p[0], 1e-9)
            r = max(np.sqrt(max(p[4] + p[5] + p[6], 0.0) / (2.0 * m)), 1e-3)
            out += [m, m * r, m * r, m * r] + [m * r * r] * 6
        M = np.zeros((self.nv, self.nv))
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        mujoco.mj_fullM(self.model, d, M)
        arm = self.nominal[NB * len(self.bodies):]
        out += list(np.where(arm > 0, arm, 1e-3 * np.diag(M)))
        return np.array(out)

    def basis(self, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
        """The parameters identified, rho, with pi = B rho + :meth:`fixed`:
        ``(B, rho0, sigma, names)``.

        ``"inertial"``: rho = pi, every body's ten and every armature (sigma:
        :meth:`scale`).  ``"scale"``: one factor per body that multiplies its
        nominal mass, first moment and inertia together (it stays a rigid body's
        for any factor above zero, and the centre of mass stays), then the
        armatures; rho0 = (1, ..., 1, armature).  ``"payload"``: the last body's ten
        (on a serial arm the one at the flange, which carries whatever tool or load
        the arm holds: MuJoCo numbers bodies depth first, so the last is a leaf), then
        the armatures; every other body is its nominal (:meth:`fixed`); its scales are a
        payload's (:data:`PAYLOAD_MASS`, :data:`PAYLOAD_REACH`).
        """
        nb, nv = len(self.bodies), self.nv
        sigma = self.scale()
        if kind == "inertial":
            return np.eye(self.npi), self.nominal.copy(), sigma, self.names
        if kind == "payload":
            keep = np.r_[np.arange(NB * (nb - 1), NB * nb), np.arange(NB * nb, self.npi)]
            B = np.zeros((self.npi, len(keep)))
            B[keep, np.arange(len(keep))] = 1.0
            # the last body's scales are a payload's, not its nominal's: a flange is light
            # and small, what it carries need not be, and the scales are the RLS's prior
            # widths (measured on arm7_real, "friction", 10 s: the first moment's error
            # 0.79 of the nominal's with the flange's scales, 0.21 with these)
            sigma = sigma.copy()
            m0 = sigma[NB * (nb - 1)]
            m = max(m0, PAYLOAD_MASS * sum(self.nominal[NB * b] for b in range(nb)))
            r = max(sigma[NB * (nb - 1) + 1] / m0, PAYLOAD_REACH)
            sigma[NB * (nb - 1):NB * nb] = [m, m * r, m * r, m * r] + [m * r * r] * 6
            return B, self.nominal[keep], sigma[keep], tuple(self.names[k] for k in keep)
        if kind != "scale":
            raise ValueError(f"the parameters are 'scale', 'inertial' or 'payload', not "
                             f"{kind!r}")
        B = np.zeros((self.npi, nb + nv))
        for blk in range(nb):
            B[NB * blk:NB * (blk + 1), blk] = self.nominal[NB * blk:NB * (blk + 1)]
        B[NB * nb:, nb:] = np.eye(nv)
        names = tuple(n.split(".")[0] + ".scale [1]" for n in self.names[:NB * nb:NB])
        return (B, np.r_[np.ones(nb), self.nominal[NB * nb:]], np.r_[np.ones(nb), sigma[NB * nb:]],
                names + self.names[NB * nb:])

    def fixed(self, kind: str) -> np.ndarray:
        """The part of pi that ``kind`` does not identify (pi = B rho + this): the nominal
        of every body but the last for ``"payload"``, else 0."""
        out = np.zeros(self.npi)
        if kind == "payload":
            k = NB * (len(self.bodies) - 1)
            out[:k] = self.nominal[:k]
        return out

    def bodies_in(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """Where ``kind``'s rho holds whole bodies (``"inertial"``, ``"payload"``): the
        first rho index of each ten-parameter block, and the index into :attr:`bodies`
        of the body it is; then the rho indices of the armatures (at least 0).  Empty for
        ``"scale"``."""
        nb = len(self.bodies)
        if kind == "inertial":
            return (NB * np.arange(nb), np.arange(nb)), NB * nb + np.arange(self.nv)
        if kind == "payload":
            return (np.array([0]), np.array([nb - 1])), NB + np.arange(self.nv)
        return (np.zeros(0, np.int64), np.zeros(0, np.int64)), np.zeros(0, np.int64)

    def apply(self, pi: np.ndarray) -> None:
        """Write ``pi`` into :attr:`model`'s fields; a body (or armature) at its nominal value
        gets its original fields back, bit for bit."""
        m = self.model
        mass, ipos, iquat, inertia, arm = self._fields
        nb = len(self.bodies)
        P = pi[:NB * nb].reshape(nb, NB)
        moved = ~np.all(P == self.nominal[:NB * nb].reshape(nb, NB), axis=1)
        ids = np.asarray(self.bodies, np.int64)
        b = ids[~moved]
        m.body_mass[b], m.body_ipos[b] = mass[b], ipos[b]
        m.body_iquat[b], m.body_inertia[b] = iquat[b], inertia[b]
        if moved.any():
            b = ids[moved]
            m.body_mass[b], m.body_ipos[b], m.body_iquat[b], m.body_inertia[b] = \
                bodies_fields(P[moved])
        a = pi[NB * nb:]
        m.dof_armature[:] = np.where(a == self.nominal[NB * nb:], arm, a)

    def rows(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(P, W)`` (nv, npi) at one state (rad or m, and their rates), by the compiled
        :func:`rows_at` the identification calls (the bindings where MuJoCo's library
        cannot be found)."""
        m, d = self.kinematics, self.data
        P = np.empty((self.nv, self.npi))
        W = np.empty((self.nv, self.npi))
        q = np.ascontiguousarray(q, dtype=float)
        qd = np.ascontiguousarray(qd, dtype=float)
        buffers = (self.topo, m.opt.gravity, d.xpos, d.xmat, d.subtree_com, d.cdof, d.cvel,
                   d.cdof_dot)
        if self.stages is not None:
            rows_at(self.stages, m._address, d._address, d.qpos, d.qvel, q, qd, *buffers, P, W)
            return P, W
        d.qpos[:] = q
        d.qvel[:] = qd
        for s in STAGES:
            getattr(mujoco, s)(m, d)
        momentum_rows(*buffers, d.qvel, P, W)
        return P, W


def merged_vector(model: mujoco.MjModel) -> np.ndarray:
    """pi of ``model`` with every body welded to a moving one (no joint: a payload, a tool)
    merged into it, in its frame: ten per moving body that has a joint, then the armatures.

    The arm as a model without those bodies identifies it (``adaptive``'s truth when the
    remote's file has a payload the local side's lacks).  ``model`` is not changed."""
    m = model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    roots = [b for b in range(1, m.nbody) if m.body_weldid[b] == b]
    out = []
    for r in roots:
        R = d.xmat[r].reshape(3, 3)
        total = np.zeros(NB)
        for b in range(1, m.nbody):
            if m.body_weldid[b] != r or m.body_mass[b] == 0.0:
                continue
            Rb = R.T @ d.ximat[b].reshape(3, 3)  # the body's principal axes in r's frame
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, Rb.ravel())
            total += body_vector(m.body_mass[b], R.T @ (d.xipos[b] - d.xpos[r]), quat,
                                 m.body_inertia[b])
        out.append(total)
    return np.concatenate([*out, m.dof_armature.copy()])


__all__ = ["BODY_PARAMS", "MjcfParameters", "bodies_fields", "body_fields", "body_vector",
           "consistent", "merged_vector", "momentum_rows", "pseudo_inertia", "rows_at"]
