"""Compiled rigid-body kernels for a tree of 1-dof joints: M(q), M(q)^-1 u and its q-derivative.

The computed-torque model (25) of a robot arm is xdot = [v; M(q)^-1 u]: only the
joint-space inertia matters. Its derivative follows from M(q) a = u at fixed u,
d a / dq = -M^-1 d(M(q) a)/dq, and M(q) a is the recursive Newton-Euler algorithm at
v = 0 without gravity, whose q-derivative is one forward-mode pass per joint
(Featherstone, *Rigid Body Dynamics Algorithms*, 2008: X_i(q) = X_J(q_i) X_T,
dX_i/dq_i = -crm(S_i) X_i). Written for numba (``nopython``, ``nogil``) so that the
solver's and CII's sequential loops run as machine code outside the interpreter
(`cofc_drake.compiled`); checked against pinocchio's CRBA and ABA derivatives to 1e-10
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

from cofc_drake.compiled import STEPS_AND_JACOBIANS, FieldSource
from cofc_drake.compiled_qp import cholesky, cholesky_solve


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
        return (self.parent, self.rotation, self.translation, self.axis, self.prismatic, self.mass,
                self.com, self.inertia, self.armature)

    def field_source(self) -> FieldSource:
        """f = [v; M(q)^-1 u] of the model (25) on this tree, and its Jacobian, as the
        source of `cofc_drake.compiled` (the tree's numbers written exactly, so a change of
        the model changes the module and its cache entry)."""
        lines = ["from cofc_drake.multibody_kernels import acceleration, acceleration_jacobian", ""]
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
''' + STEPS_AND_JACOBIANS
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
def _inverse_dynamics(tree, R, p, qdd, derivative_joint, tau, work):
    """tau = M(q) qdd (v = 0, no gravity) when `derivative_joint` < 0; else d tau / d q_j at
    fixed qdd for j = `derivative_joint` (forward mode through the same recursion).
    `work` (8, n, 3) is scratch."""
    parent, _, _, axis, prismatic, mass, com, inertia, armature = tree
    n = qdd.shape[0]
    work[:, :, :] = 0.0
    w, v, dw, dv = work[0], work[1], work[2], work[3]  # accelerations and their derivatives
    torque, force, d_torque, d_force = work[4], work[5], work[6], work[7]
    j = derivative_joint
    for i in range(n):
        k = parent[i]
        if k >= 0:
            _to_child(R[i], p[i], w[k], v[k], w[i], v[i])
            if j >= 0:
                _to_child(R[i], p[i], dw[k], dv[k], dw[i], dv[i])
        a0, a1, a2 = axis[i, 0], axis[i, 1], axis[i, 2]
        if j == i:  # d(X_i a_parent)/dq_i = -S_i x (X_i a_parent)
            t0, t1, t2 = _cross(a0, a1, a2, w[i, 0], w[i, 1], w[i, 2])
            if prismatic[i]:
                dv[i, 0] -= t0
                dv[i, 1] -= t1
                dv[i, 2] -= t2
            else:
                dw[i, 0] -= t0
                dw[i, 1] -= t1
                dw[i, 2] -= t2
                t0, t1, t2 = _cross(a0, a1, a2, v[i, 0], v[i, 1], v[i, 2])
                dv[i, 0] -= t0
                dv[i, 1] -= t1
                dv[i, 2] -= t2
        target = v[i] if prismatic[i] else w[i]
        target[0] += a0 * qdd[i]
        target[1] += a1 * qdd[i]
        target[2] += a2 * qdd[i]
        _inertia_times(mass[i], com[i], inertia[i], w[i], v[i], torque[i], force[i])
        if j >= 0:
            _inertia_times(mass[i], com[i], inertia[i], dw[i], dv[i], d_torque[i], d_force[i])
    for i in range(n - 1, -1, -1):
        nt, ft = (d_torque[i], d_force[i]) if j >= 0 else (torque[i], force[i])
        side = ft if prismatic[i] else nt
        tau[i] = (axis[i, 0] * side[0] + axis[i, 1] * side[1] + axis[i, 2] * side[2]
                  + (armature[i] * qdd[i] if j < 0 else 0.0))
        k = parent[i]
        if k < 0:
            continue
        # the force on i, children included, goes to the parent (the derivative below needs it)
        _add_to_parent(R[i], p[i], torque[i, 0], torque[i, 1], torque[i, 2], force[i, 0], force[i, 1],
                       force[i, 2], torque[k], force[k])
        if j < 0:
            continue
        _add_to_parent(R[i], p[i], d_torque[i, 0], d_torque[i, 1], d_torque[i, 2], d_force[i, 0],
                       d_force[i, 1], d_force[i, 2], d_torque[k], d_force[k])
        if j == i:  # d(X_i' f_i)/dq_i = X_i' (S_i x* f_i)
            a0, a1, a2 = axis[i, 0], axis[i, 1], axis[i, 2]
            c0, c1, c2 = _cross(a0, a1, a2, force[i, 0], force[i, 1], force[i, 2])
            if prismatic[i]:
                _add_to_parent(R[i], p[i], c0, c1, c2, 0.0, 0.0, 0.0, d_torque[k], d_force[k])
            else:
                e0, e1, e2 = _cross(a0, a1, a2, torque[i, 0], torque[i, 1], torque[i, 2])
                _add_to_parent(R[i], p[i], e0, e1, e2, c0, c1, c2, d_torque[k], d_force[k])


@njit(cache=True, nogil=True)
def mass_matrix(tree, q, M):
    """M(q) (n, n) into M, column by column from the recursion with unit accelerations;
    returns the poses and the scratch for further passes."""
    n = q.shape[0]
    R, p = np.empty((n, 3, 3)), np.empty((n, 3))
    work = np.empty((8, n, 3))
    _poses(q, tree[1], tree[2], tree[3], tree[4], R, p)
    unit, column = np.zeros(n), np.empty(n)
    for c in range(n):
        unit[c] = 1.0
        _inverse_dynamics(tree, R, p, unit, -1, column, work)
        unit[c] = 0.0
        for r in range(n):
            M[r, c] = column[r]
    for r in range(n):  # exactly symmetric
        for c in range(r + 1, n):
            mean = 0.5 * (M[r, c] + M[c, r])
            M[r, c] = mean
            M[c, r] = mean
    return R, p, work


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
    R, p, work = mass_matrix(tree, q, M)
    if not cholesky(M, L):
        out[:] = np.nan
        d_q[:] = np.nan
        inverse[:] = np.nan
        return False
    cholesky_solve(L, u, out)
    unit, column, dtau = np.zeros(n), np.empty(n), np.empty(n)
    for c in range(n):
        unit[c] = 1.0
        cholesky_solve(L, unit, column)
        unit[c] = 0.0
        for r in range(n):
            inverse[r, c] = column[r]
    for j in range(n):
        _inverse_dynamics(tree, R, p, out, j, dtau, work)
        cholesky_solve(L, dtau, column)
        for r in range(n):
            d_q[r, j] = -column[r]
    return True
