"""Compiled rigid-body kernels for a tree of 1-dof joints: M(q), M(q)^-1 u and its q-derivative.

The computed-torque model (25) of a robot arm is xdot = [v; M(q)^-1 u]: only the
joint-space inertia matters. M(q) comes from the composite-rigid-body algorithm (one
pass for the inertia each joint carries, then per joint one walk up to the root). Its
derivative follows from M(q) a = u at fixed u, d a / dq = -M^-1 d(M(q) a)/dq, and M(q) a
is the recursive Newton-Euler algorithm at v = 0 without gravity, whose q-derivative is
one forward-mode pass per joint (Featherstone, *Rigid Body Dynamics Algorithms*, 2008:
X_i(q) = X_J(q_i) X_T, dX_i/dq_i = -crm(S_i) X_i), each over the joints that move with j
and, on the way back, j's ancestors, after one pass for the accelerations and forces
themselves. Written for numba (``nopython``, ``nogil``) so that the
solver's and CII's sequential loops run as machine code outside the interpreter
(`cofc_drake.kernels.compiler`); checked against pinocchio's CRBA and ABA derivatives to 1e-10
(``tests/test_multibody_kernels.py``).

A `Tree` is read from a `PinocchioModel` (itself rebuilt from, and checked against, a
Drake MultibodyPlant): per joint its parent, the fixed pose of its frame in the
parent's (rotation, translation), its axis, whether it is prismatic, the mass, centre
of mass and rotational inertia about it of what it carries, and its armature.
Spatial vectors are [angular; linear] in the joint's frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from cofc_drake.kernels.qp import cholesky, cholesky_inverse, cholesky_solve
from cofc_drake.kernels.source import FieldSource


@dataclasses.dataclass(frozen=True)
class Tree:
    """The kinematic tree and inertias of a model of n 1-dof joints, parents first."""

    parent: np.ndarray  # (n,) int: the parent joint, -1 for the world
    rotation: np.ndarray  # (n, 3, 3): joint frame (at q = 0) in the parent's
    translation: np.ndarray  # (n, 3)
    axis: np.ndarray  # (n, 3): unit axis in the joint's frame
    prismatic: np.ndarray  # (n,) int: 1 prismatic, 0 revolute
    mass: np.ndarray  # (n,)
    com: np.ndarray  # (n, 3): centre of mass in the joint's frame
    inertia: np.ndarray  # (n, 3, 3): rotational inertia about the centre of mass
    armature: np.ndarray  # (n,): rotor inertia added to M's diagonal

    def arrays(self) -> tuple:
        """The arrays the kernels take, the last `below` (n, n) int: below[j, i] = 1 when
        joint i is j or moves with it (a descendant), which the recursions skip by."""
        n = len(self.parent)
        below = np.zeros((n, n), dtype=np.int64)
        for i in range(n):
            k = i
            while k >= 0:
                below[k, i] = 1
                k = int(self.parent[k])
        return (self.parent, self.rotation, self.translation, self.axis, self.prismatic, self.mass,
                self.com, self.inertia, self.armature, below)

    def field_source(self) -> FieldSource:
        """f = [v; M(q)^-1 u] of the model (25) on this tree, and its Jacobian, as the
        source of `cofc_drake.kernels.compiler` (the tree's numbers written exactly, so a change of
        the model changes the module and its cache entry)."""
        lines = ["from cofc_drake.kernels.multibody import acceleration, acceleration_jacobian", ""]
        names = []
        for i, array in enumerate(self.arrays()):
            values = np.asarray(array)
            dtype = "np.int64" if values.dtype.kind in "iub" else "np.float64"
            numbers = ", ".join(repr(v) for v in values.ravel().tolist())
            names.append(f"TREE_{i}")
            lines.append(f"TREE_{i} = np.array([{numbers}], dtype={dtype}).reshape({values.shape})")
        lines += ["", "", "@njit(cache=True, nogil=True)", "def tree():",
                  f"    return ({', '.join(names)})"]
        n = len(self.parent)
        body = (f"    for i in range({n}):\n        out[i] = X[{n} + i]\n"
                f"    acceleration(tree(), X[:{n}], U, out[{n}:])")
        extra = f'''

@njit(cache=True, nogil=True)
def field_jacobian(X, U, T, out, jac):
    """f and [f_x, f_u] (n, n + m) of xdot = [v; M(q)^-1 u]."""
    nq = {n}
    d_q = np.empty((nq, nq))
    inverse = np.empty((nq, nq))
    jac[:, :] = 0.0
    for i in range(nq):
        out[i] = X[nq + i]
        jac[i, nq + i] = 1.0
    acceleration_jacobian(tree(), X[:nq], U, out[nq:], d_q, inverse)
    for i in range(nq):
        for j in range(nq):
            jac[nq + i, j] = d_q[i, j]
            jac[nq + i, 2 * nq + j] = inverse[i, j]
'''
        return FieldSource(body, 2 * n, preamble="\n".join(lines), extra=extra)


def tree_of(model) -> Tree:
    """The `Tree` of a pinocchio model of 1-dof revolute and prismatic joints (joint i's
    velocity index i - 1, as `PinocchioModel` builds it)."""
    n = model.njoints - 1
    parent, prismatic = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    rotation, translation, axis = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
    mass, com, inertia = np.empty(n), np.empty((n, 3)), np.empty((n, 3, 3))
    for i in range(1, n + 1):
        joint = model.joints[i]
        name = joint.shortname()
        if joint.nv != 1 or joint.idx_v != i - 1:
            raise ValueError(f"joint {i} ({name}) is not a 1-dof joint in velocity order")
        kind = name.removeprefix("JointModel")
        if kind in ("RX", "RY", "RZ", "PX", "PY", "PZ"):
            unit = np.zeros(3)
            unit["XYZ".index(kind[1])] = 1.0
        elif kind in ("RevoluteUnaligned", "PrismaticUnaligned"):
            unit = np.asarray(joint.extract().axis, float)
        else:
            raise ValueError(f"joint {i} is a {name}; the compiled kernels take revolute and "
                             "prismatic joints")
        parent[i - 1] = model.parents[i] - 1
        prismatic[i - 1] = int(kind.startswith("P"))
        placement = model.jointPlacements[i]
        rotation[i - 1], translation[i - 1], axis[i - 1] = placement.rotation, placement.translation, unit
        body = model.inertias[i]
        mass[i - 1], com[i - 1], inertia[i - 1] = body.mass, body.lever, body.inertia
    return Tree(parent, rotation, translation, axis, prismatic, mass, com, inertia,
                np.array(model.armature, dtype=float))


@njit(cache=True, nogil=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, nogil=True)
def _poses(q, rotation, translation, axis, prismatic, R, p):
    """Pose of each joint's frame in its parent's at q: R (n, 3, 3), p (n, 3)."""
    for i in range(q.shape[0]):
        a0, a1, a2 = axis[i, 0], axis[i, 1], axis[i, 2]
        if prismatic[i]:
            for r in range(3):
                p[i, r] = translation[i, r] + q[i] * (rotation[i, r, 0] * a0 + rotation[i, r, 1] * a1
                                                      + rotation[i, r, 2] * a2)
                for c in range(3):
                    R[i, r, c] = rotation[i, r, c]
            continue
        # Rodrigues: R_J = I + sin q [a]x + (1 - cos q) [a]x^2
        s, c1 = math.sin(q[i]), 1.0 - math.cos(q[i])
        j00 = 1.0 - c1 * (a1 * a1 + a2 * a2)
        j11 = 1.0 - c1 * (a0 * a0 + a2 * a2)
        j22 = 1.0 - c1 * (a0 * a0 + a1 * a1)
        j01, j10 = -s * a2 + c1 * a0 * a1, s * a2 + c1 * a0 * a1
        j02, j20 = s * a1 + c1 * a0 * a2, -s * a1 + c1 * a0 * a2
        j12, j21 = -s * a0 + c1 * a1 * a2, s * a0 + c1 * a1 * a2
        for r in range(3):
            t0, t1, t2 = rotation[i, r, 0], rotation[i, r, 1], rotation[i, r, 2]
            p[i, r] = translation[i, r]
            R[i, r, 0] = t0 * j00 + t1 * j10 + t2 * j20
            R[i, r, 1] = t0 * j01 + t1 * j11 + t2 * j21
            R[i, r, 2] = t0 * j02 + t1 * j12 + t2 * j22


@njit(cache=True, nogil=True)
def _to_child(R, p, w, v, w_out, v_out):
    """A motion vector [w; v] in the parent's frame, in the child's: R' w, R' (v - p x w)."""
    t0, t1, t2 = _cross(p[0], p[1], p[2], w[0], w[1], w[2])
    d0, d1, d2 = v[0] - t0, v[1] - t1, v[2] - t2
    for r in range(3):
        w_out[r] = R[0, r] * w[0] + R[1, r] * w[1] + R[2, r] * w[2]
        v_out[r] = R[0, r] * d0 + R[1, r] * d1 + R[2, r] * d2


@njit(cache=True, nogil=True)
def _add_to_parent(R, p, n0, n1, n2, f0, f1, f2, n_parent, f_parent):
    """Adds a force [n; f] in the child's frame to the parent's: R f, R n + p x (R f)."""
    g0 = R[0, 0] * f0 + R[0, 1] * f1 + R[0, 2] * f2
    g1 = R[1, 0] * f0 + R[1, 1] * f1 + R[1, 2] * f2
    g2 = R[2, 0] * f0 + R[2, 1] * f1 + R[2, 2] * f2
    t0, t1, t2 = _cross(p[0], p[1], p[2], g0, g1, g2)
    f_parent[0] += g0
    f_parent[1] += g1
    f_parent[2] += g2
    n_parent[0] += R[0, 0] * n0 + R[0, 1] * n1 + R[0, 2] * n2 + t0
    n_parent[1] += R[1, 0] * n0 + R[1, 1] * n1 + R[1, 2] * n2 + t1
    n_parent[2] += R[2, 0] * n0 + R[2, 1] * n1 + R[2, 2] * n2 + t2


@njit(cache=True, nogil=True)
def _inertia_times(mass, com, inertia, alpha, acc, n_out, f_out):
    """[n; f] = I [alpha; acc]: f = m (acc - c x alpha), n = I_c alpha + c x f."""
    t0, t1, t2 = _cross(com[0], com[1], com[2], alpha[0], alpha[1], alpha[2])
    f0, f1, f2 = mass * (acc[0] - t0), mass * (acc[1] - t1), mass * (acc[2] - t2)
    f_out[0], f_out[1], f_out[2] = f0, f1, f2
    t0, t1, t2 = _cross(com[0], com[1], com[2], f0, f1, f2)
    n_out[0] = inertia[0, 0] * alpha[0] + inertia[0, 1] * alpha[1] + inertia[0, 2] * alpha[2] + t0
    n_out[1] = inertia[1, 0] * alpha[0] + inertia[1, 1] * alpha[1] + inertia[1, 2] * alpha[2] + t1
    n_out[2] = inertia[2, 0] * alpha[0] + inertia[2, 1] * alpha[1] + inertia[2, 2] * alpha[2] + t2


@njit(cache=True, nogil=True)
def _projected(axis, prismatic, torque, force):
    """S' [n; f]: the joint's share of a force."""
    side = force if prismatic else torque
    return axis[0] * side[0] + axis[1] * side[1] + axis[2] * side[2]


@njit(cache=True, nogil=True)
def mass_matrix(tree, q, M):
    """M(q) (n, n) into M by the composite-rigid-body algorithm; returns the poses (R, p)
    for further passes.

    Per joint, children first, the inertia of what it carries (its body and every body
    that moves with it) about the joint's origin in its frame: mass m, first moment
    h = sum m c and rotational inertia I = sum (I_c + m (|c|^2 1 - c c')), each child's
    added to its parent's through the pose (R, p): h -> R h + m p, I -> R I R' + 2 (p'g) 1
    - p g' - g p' + m (|p|^2 1 - p p') with g = R h. Then per joint i the force [n; f]
    that a unit acceleration of i needs on what it carries ([I a; a x h] for an axis a of
    rotation, [h x a; m a] of translation), projected on i's axis (M[i, i], with the
    rotor's armature) and, carried to each ancestor j's frame in turn (R f, R n + p x R f),
    on j's (M[i, j] = M[j, i]); joints on different branches do not couple."""
    parent, rotation, translation, axis, prismatic, mass, com, inertia, armature, _ = tree
    n = q.shape[0]
    R, p = np.empty((n, 3, 3)), np.empty((n, 3))
    _poses(q, rotation, translation, axis, prismatic, R, p)
    cm, ch, ci = np.empty(n), np.empty((n, 3)), np.empty((n, 3, 3))
    rotated = np.empty((3, 3))
    for i in range(n):
        m = mass[i]
        c0, c1, c2 = com[i, 0], com[i, 1], com[i, 2]
        cm[i] = m
        ch[i, 0], ch[i, 1], ch[i, 2] = m * c0, m * c1, m * c2
        squared = c0 * c0 + c1 * c1 + c2 * c2
        for r in range(3):
            for s in range(3):
                ci[i, r, s] = inertia[i, r, s] - m * com[i, r] * com[i, s]
            ci[i, r, r] += m * squared
    for i in range(n - 1, 0, -1):  # children come after their parents
        k = parent[i]
        if k < 0:
            continue
        rot, m = R[i], cm[i]
        g0 = rot[0, 0] * ch[i, 0] + rot[0, 1] * ch[i, 1] + rot[0, 2] * ch[i, 2]
        g1 = rot[1, 0] * ch[i, 0] + rot[1, 1] * ch[i, 1] + rot[1, 2] * ch[i, 2]
        g2 = rot[2, 0] * ch[i, 0] + rot[2, 1] * ch[i, 1] + rot[2, 2] * ch[i, 2]
        d0, d1, d2 = p[i, 0], p[i, 1], p[i, 2]
        cm[k] += m
        ch[k, 0] += g0 + m * d0
        ch[k, 1] += g1 + m * d1
        ch[k, 2] += g2 + m * d2
        for r in range(3):  # I R'
            for s in range(3):
                rotated[r, s] = ci[i, r, 0] * rot[s, 0] + ci[i, r, 1] * rot[s, 1] + ci[i, r, 2] * rot[s, 2]
        shift = 2.0 * (d0 * g0 + d1 * g1 + d2 * g2) + m * (d0 * d0 + d1 * d1 + d2 * d2)
        d, g = (d0, d1, d2), (g0, g1, g2)
        for r in range(3):
            for s in range(3):
                value = rot[r, 0] * rotated[0, s] + rot[r, 1] * rotated[1, s] + rot[r, 2] * rotated[2, s]
                value -= d[r] * g[s] + g[r] * d[s] + m * d[r] * d[s]
                if r == s:
                    value += shift
                ci[k, r, s] += value
    M[:, :] = 0.0
    for i in range(n):
        a0, a1, a2 = axis[i, 0], axis[i, 1], axis[i, 2]
        h0, h1, h2 = ch[i, 0], ch[i, 1], ch[i, 2]
        if prismatic[i]:
            f0, f1, f2 = cm[i] * a0, cm[i] * a1, cm[i] * a2
            n0, n1, n2 = _cross(h0, h1, h2, a0, a1, a2)
            M[i, i] = a0 * f0 + a1 * f1 + a2 * f2 + armature[i]
        else:
            n0 = ci[i, 0, 0] * a0 + ci[i, 0, 1] * a1 + ci[i, 0, 2] * a2
            n1 = ci[i, 1, 0] * a0 + ci[i, 1, 1] * a1 + ci[i, 1, 2] * a2
            n2 = ci[i, 2, 0] * a0 + ci[i, 2, 1] * a1 + ci[i, 2, 2] * a2
            f0, f1, f2 = _cross(a0, a1, a2, h0, h1, h2)
            M[i, i] = a0 * n0 + a1 * n1 + a2 * n2 + armature[i]
        j = i
        while parent[j] >= 0:
            rot, d = R[j], p[j]
            e0 = rot[0, 0] * f0 + rot[0, 1] * f1 + rot[0, 2] * f2
            e1 = rot[1, 0] * f0 + rot[1, 1] * f1 + rot[1, 2] * f2
            e2 = rot[2, 0] * f0 + rot[2, 1] * f1 + rot[2, 2] * f2
            t0, t1, t2 = _cross(d[0], d[1], d[2], e0, e1, e2)
            m0 = rot[0, 0] * n0 + rot[0, 1] * n1 + rot[0, 2] * n2 + t0
            m1 = rot[1, 0] * n0 + rot[1, 1] * n1 + rot[1, 2] * n2 + t1
            m2 = rot[2, 0] * n0 + rot[2, 1] * n1 + rot[2, 2] * n2 + t2
            f0, f1, f2, n0, n1, n2 = e0, e1, e2, m0, m1, m2
            j = parent[j]
            b0, b1, b2 = axis[j, 0], axis[j, 1], axis[j, 2]
            value = b0 * f0 + b1 * f1 + b2 * f2 if prismatic[j] else b0 * n0 + b1 * n1 + b2 * n2
            M[i, j] = value
            M[j, i] = value
    return R, p


@njit(cache=True, nogil=True)
def _torque_derivatives(tree, R, p, qdd, d_tau):
    """d_tau (n, n), row j = d(M(q) qdd)/dq_j at fixed qdd: Newton-Euler at v = 0 once for the
    accelerations and forces, then per joint j its forward-mode derivative, over the
    joints that move with j (forward) and those plus j's ancestors (backward)."""
    parent, _, _, axis, prismatic, mass, com, inertia, _, below = tree
    n = qdd.shape[0]
    work = np.zeros((8, n, 3))
    w, v, torque, force = work[0], work[1], work[2], work[3]  # accelerations, total forces
    dw, dv, d_torque, d_force = work[4], work[5], work[6], work[7]  # their derivatives
    for i in range(n):
        k = parent[i]
        if k >= 0:
            _to_child(R[i], p[i], w[k], v[k], w[i], v[i])
        target = v[i] if prismatic[i] else w[i]
        target[0] += axis[i, 0] * qdd[i]
        target[1] += axis[i, 1] * qdd[i]
        target[2] += axis[i, 2] * qdd[i]
        _inertia_times(mass[i], com[i], inertia[i], w[i], v[i], torque[i], force[i])
    for i in range(n - 1, 0, -1):  # the force on i, children included
        k = parent[i]
        if k >= 0:
            _add_to_parent(R[i], p[i], torque[i, 0], torque[i, 1], torque[i, 2], force[i, 0], force[i, 1],
                           force[i, 2], torque[k], force[k])
    for j in range(n):
        a0, a1, a2 = axis[j, 0], axis[j, 1], axis[j, 2]
        for i in range(n):
            if below[i, j] and not below[j, i]:  # an ancestor: its acceleration does not change
                d_torque[i, 0] = d_torque[i, 1] = d_torque[i, 2] = 0.0
                d_force[i, 0] = d_force[i, 1] = d_force[i, 2] = 0.0
        for i in range(j, n):
            if not below[j, i]:
                continue
            if i == j:  # d(X_j a_parent)/dq_j = -S_j x a_j (S_j x S_j = 0)
                t0, t1, t2 = _cross(a0, a1, a2, w[j, 0], w[j, 1], w[j, 2])
                if prismatic[j]:
                    dw[j, 0] = dw[j, 1] = dw[j, 2] = 0.0
                    dv[j, 0], dv[j, 1], dv[j, 2] = -t0, -t1, -t2
                else:
                    dw[j, 0], dw[j, 1], dw[j, 2] = -t0, -t1, -t2
                    t0, t1, t2 = _cross(a0, a1, a2, v[j, 0], v[j, 1], v[j, 2])
                    dv[j, 0], dv[j, 1], dv[j, 2] = -t0, -t1, -t2
            else:
                k = parent[i]
                _to_child(R[i], p[i], dw[k], dv[k], dw[i], dv[i])
            _inertia_times(mass[i], com[i], inertia[i], dw[i], dv[i], d_torque[i], d_force[i])
        for i in range(n - 1, -1, -1):
            if not (below[j, i] or below[i, j]):  # neither moves with j nor carries it
                d_tau[j, i] = 0.0
                continue
            d_tau[j, i] = _projected(axis[i], prismatic[i], d_torque[i], d_force[i])
            k = parent[i]
            if k < 0:
                continue
            _add_to_parent(R[i], p[i], d_torque[i, 0], d_torque[i, 1], d_torque[i, 2], d_force[i, 0],
                           d_force[i, 1], d_force[i, 2], d_torque[k], d_force[k])
            if i == j:  # d(X_j' F_j)/dq_j = X_j' (S_j x* F_j)
                c0, c1, c2 = _cross(a0, a1, a2, force[j, 0], force[j, 1], force[j, 2])
                if prismatic[j]:
                    _add_to_parent(R[j], p[j], c0, c1, c2, 0.0, 0.0, 0.0, d_torque[k], d_force[k])
                else:
                    e0, e1, e2 = _cross(a0, a1, a2, torque[j, 0], torque[j, 1], torque[j, 2])
                    _add_to_parent(R[j], p[j], e0, e1, e2, c0, c1, c2, d_torque[k], d_force[k])


@njit(cache=True, nogil=True)
def acceleration(tree, q, u, out):
    """out = M(q)^-1 u; False (out NaN) if M is not positive definite (a non-finite q)."""
    n = q.shape[0]
    M, L = np.empty((n, n)), np.empty((n, n))
    mass_matrix(tree, q, M)
    if not cholesky(M, L):
        out[:] = np.nan
        return False
    cholesky_solve(L, u, out)
    return True


@njit(cache=True, nogil=True)
def acceleration_jacobian(tree, q, u, out, d_q, inverse):
    """out = a = M(q)^-1 u, d_q = da/dq (n, n) = -M^-1 d(M(q) a)/dq, inverse = M^-1 (= da/du)."""
    n = q.shape[0]
    M, L = np.empty((n, n)), np.empty((n, n))
    R, p = mass_matrix(tree, q, M)
    if not cholesky(M, L):
        out[:] = np.nan
        d_q[:] = np.nan
        inverse[:] = np.nan
        return False
    cholesky_solve(L, u, out)
    cholesky_inverse(L, inverse)
    d_tau = np.empty((n, n))
    _torque_derivatives(tree, R, p, out, d_tau)
    for r in range(n):  # -M^-1 d_tau' (row j of d_tau is d tau / dq_j)
        for j in range(n):
            value = 0.0
            for k in range(n):
                value += inverse[r, k] * d_tau[j, k]
            d_q[r, j] = -value
    return True
