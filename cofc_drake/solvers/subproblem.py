"""The constrained linear-quadratic subproblem (5), solved exactly over the whole horizon.

Around a nominal (u*, x*), in discrete time, with dx_0 = 0::

    min  sum_k [ l_x' dx_k + l_u' du_k + 1/2 dx_k' l_xx dx_k + du_k' l_ux dx_k
                 + 1/2 du_k' (l_uu + mu I) du_k ]  +  phi_x' dx_N + 1/2 dx_N' phi_xx dx_N
    s.t. dx_{k+1} = A_k dx_k + B_k du_k,   u_min - u*_k <= du_k <= u_max - u*_k

is one sparse QP in z = [du_0, dx_1, du_1, ..., dx_N] with banded equality
constraints, solved by proxsuite's sparse ProxQP. Its solution satisfies the
coupled conditions (11)-(13) *with* the du term of (12): with R from (11),
r_k = l_x + A' r_{k+1} + (l_xu + A' R_{k+1} B) du_k reproduces the subproblem's
co-state as lambda_k = R_k dx_k + r_k, and the cQP (13) with that r returns du_k.
The proximal subproblem (`cofc_drake.solvers.proximal`) uses it for problems with running state
terms and more than `DENSE_LIMIT` inputs in all.
"""

from __future__ import annotations

import numpy as np
import proxsuite
import scipy.sparse as sp


def solve_lq_subproblem(model, lower, upper, mu: float, *, eps_abs: float = 1e-10,
                        max_iterations: int = 10_000):
    """Returns (du (N, m), dx (N+1, n), converged) of the subproblem above.

    Args:
        model: The `Linearization` (A, B and the cost derivatives).
        lower, upper: Bounds of du (N, m).
        mu: The proximal weight added to l_uu.
    """
    a, b, lx, lu, lxx, lux, luu = model.a, model.b, model.lx, model.lu, model.lxx, model.lux, model.luu
    phi_x, phi_xx = model.phi_x, model.phi_xx
    num_knots, n, m = b.shape
    block = m + n  # [du_k, dx_{k+1}]
    size = num_knots * block

    def du_index(k):
        return k * block

    def dx_index(k):  # dx_k for k >= 1
        return (k - 1) * block + m

    rows, cols, vals = [], [], []
    g = np.zeros(size)

    def add(r0, c0, matrix):
        rr, cc = np.nonzero(matrix)
        rows.extend(r0 + rr)
        cols.extend(c0 + cc)
        vals.extend(matrix[rr, cc])

    for k in range(num_knots):
        iu = du_index(k)
        add(iu, iu, luu[k] + mu * np.eye(m))
        g[iu:iu + m] = lu[k]
        if k > 0:
            ix = dx_index(k)
            add(ix, ix, lxx[k])
            add(iu, ix, lux[k])
            add(ix, iu, lux[k].T)
            g[ix:ix + n] += lx[k]
    ix = dx_index(num_knots)
    add(ix, ix, phi_xx)
    g[ix:ix + n] += phi_x
    hessian = sp.csc_matrix((vals, (rows, cols)), shape=(size, size))
    hessian = 0.5 * (hessian + hessian.T)

    rows, cols, vals = [], [], []
    for k in range(num_knots):  # dx_{k+1} - A_k dx_k - B_k du_k = 0
        r0 = k * n
        add(r0, dx_index(k + 1), np.eye(n))
        add(r0, du_index(k), -b[k])
        if k > 0:
            add(r0, dx_index(k), -a[k])
    equality = sp.csc_matrix((vals, (rows, cols)), shape=(num_knots * n, size))

    select = sp.lil_matrix((num_knots * m, size))
    for k in range(num_knots):
        for j in range(m):
            select[k * m + j, du_index(k) + j] = 1.0
    select = select.tocsc()

    qp = proxsuite.proxqp.sparse.QP(size, num_knots * n, num_knots * m)
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = max_iterations
    qp.settings.verbose = False
    qp.init(hessian, g, equality, np.zeros(num_knots * n), select, lower.ravel(), upper.ravel())
    qp.solve()
    z = qp.results.x
    du = np.array([z[du_index(k):du_index(k) + m] for k in range(num_knots)])
    du = np.clip(du, lower, upper)
    dx = np.zeros((num_knots + 1, n))
    for k in range(num_knots):  # re-integrate: exactly consistent with the linear dynamics
        dx[k + 1] = a[k] @ dx[k] + b[k] @ du[k]
    converged = qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    return du, dx, converged
