"""The subproblem (5) condensed onto the inputs, for costs with no running state term.

When the running cost depends on u only (l_x = 0, l_xx = 0, l_ux = 0, diagonal
l_uu) the states enter the linear-quadratic subproblem through dx_N alone::

    dx_N = sum_k S_k du_k,    S_k = A_{N-1} ... A_{k+1} B_k

and (5) becomes a box QP in the inputs whose Hessian is diagonal plus rank n::

    min_{lo <= du <= hi}  sum_k [ q_k' du_k + 1/2 du_k' D_k du_k ] + phi_x' z + 1/2 z' P z,   z = S du

(D_k = l_uu + mu I, q_k = l_u, P = phi_xx). Its dual has only n variables: for a
multiplier lam of z = S du, each input is a clipped closed form
du_k(lam) = clip(-(q_k + S_k' lam) / D_k), and lam maximises the concave,
piecewise-quadratic dual function, found by a Newton method on the current
free set with a backtracking line search (finite for a piecewise-quadratic
dual). This is the subproblem the UR10 task (26) of the paper poses:
1500 knots x 6 inputs, but n = 12 dual variables.

`free_set_gains` gives the feedback law of the same subproblem with the inputs
at their bounds held fixed (a Riccati recursion over the free inputs); the
forward pass of ``SolverOptions(subproblem="condensed")`` rolls out
u_k + alpha du_k + K_k (x_k - x*_k - alpha dx^lin_k) on the nonlinear map.
"""

from __future__ import annotations

import dataclasses

import numpy as np


class CondensingError(ValueError):
    """The problem does not have the structure the condensed subproblem needs."""


def check_condensable(lx, lxx, lux, luu, phi_xx) -> np.ndarray:
    """Checks the structure above; returns the diagonals of l_uu, shape (N, m)."""
    if np.any(lx) or np.any(lxx) or np.any(lux):
        raise CondensingError(
            "subproblem='condensed' needs a running cost without state terms (l_x = l_xx = l_ux = 0); "
            "use subproblem='sweep' or 'exact' for this problem")
    diagonal = np.einsum("kii->ki", luu)
    off = luu - np.einsum("ki,ij->kij", diagonal, np.eye(luu.shape[1]))
    if np.any(off):
        raise CondensingError("subproblem='condensed' needs a diagonal input weight (l_uu)")
    if np.any(diagonal <= 0):
        raise CondensingError("subproblem='condensed' needs a positive input weight (l_uu > 0), "
                              f"got a smallest diagonal of {diagonal.min()!r}")
    if np.linalg.eigvalsh(0.5 * (phi_xx + phi_xx.T)).min() <= 0:
        raise CondensingError("subproblem='condensed' needs a positive definite terminal Hessian")
    return diagonal


def terminal_sensitivities(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """S_k = d x_N / d u_k of the linearised map, shape (N, n, m)."""
    num_knots, n, _ = a.shape
    s = np.empty_like(b)
    transition = np.eye(n)
    for k in range(num_knots - 1, -1, -1):
        s[k] = transition @ b[k]
        transition = transition @ a[k]
    return s


@dataclasses.dataclass
class CondensedSolution:
    """du (N, m), the multiplier lam (n,) of z = S du, the free-input mask, z, and the
    model's predicted change of the cost."""

    du: np.ndarray
    multiplier: np.ndarray
    free: np.ndarray
    terminal_step: np.ndarray
    predicted_change: float
    newton_iterations: int


def solve_condensed_box_qp(s, d, q, lower, upper, phi_x, phi_xx, *, multiplier=None,
                           max_newton_iterations: int = 200) -> CondensedSolution:
    """Solves the condensed box QP of the module docstring exactly (to round-off).

    Args:
        s: Sensitivities (N, n, m).
        d: Positive diagonal Hessian (N, m).
        q: Linear term (N, m).
        lower, upper: Bounds of du (N, m), lower <= 0 <= upper.
        phi_x, phi_xx: Gradient and positive definite Hessian of the cost in z.
        multiplier: Warm start of lam.
    """
    num_knots, n, m = s.shape
    columns = np.transpose(s, (0, 2, 1)).reshape(num_knots * m, n)  # rows: S_k' per input
    dd, qq = d.ravel(), q.ravel()
    lo, hi = lower.ravel(), upper.ravel()
    p_inv = np.linalg.inv(0.5 * (phi_xx + phi_xx.T))
    lam = np.array(phi_x if multiplier is None else multiplier, dtype=float)

    def primal(lam_):
        linear = qq + columns @ lam_
        du_ = np.clip(-linear / dd, lo, hi)
        shifted = lam_ - phi_x
        value = float(linear @ du_ + 0.5 * dd @ du_ ** 2 - 0.5 * shifted @ p_inv @ shifted)
        return du_, value

    du, value = primal(lam)
    iterations = 0
    while iterations < max_newton_iterations:
        iterations += 1
        free = (du > lo) & (du < hi)
        gradient = columns.T @ du - p_inv @ (lam - phi_x)
        cf = columns[free]
        curvature = (cf.T / dd[free]) @ cf + p_inv
        direction = np.linalg.solve(curvature, gradient)
        slope = float(gradient @ direction)
        if slope <= 1e-15 * max(1.0, abs(value)):
            break
        alpha = 1.0
        while True:
            du_new, value_new = primal(lam + alpha * direction)
            if value_new >= value + 1e-4 * alpha * slope or alpha < 1e-10:
                break
            alpha *= 0.5
        lam = lam + alpha * direction
        same_set = np.array_equal(free, (du_new > lo) & (du_new < hi))
        du, value = du_new, value_new
        if alpha == 1.0 and same_set:
            break  # the Newton step was exact on an unchanged piece: the maximiser
    z = columns.T @ du
    change = float(qq @ du + 0.5 * dd @ du ** 2 + phi_x @ z + 0.5 * z @ phi_xx @ z)
    free = ((du > lo) & (du < hi)).reshape(num_knots, m)
    return CondensedSolution(du.reshape(num_knots, m), lam, free, z, change, iterations)


def free_set_gains(a, b, d, phi_xx, free) -> np.ndarray:
    """Feedback gains K (N, m, n) of the subproblem with the non-free inputs held fixed."""
    num_knots, n, m = b.shape
    gains = np.zeros((num_knots, m, n))
    value = 0.5 * (phi_xx + phi_xx.T)
    for k in range(num_knots - 1, -1, -1):
        bv = b[k].T @ value
        f = free[k]
        if f.any():
            quu = bv[f] @ b[k][:, f]
            quu[np.diag_indices_from(quu)] += d[k, f]
            gains[k, f] = -np.linalg.solve(quu, bv[f] @ a[k])
        closed = a[k] + b[k] @ gains[k]
        value = closed.T @ value @ closed + (gains[k].T * d[k]) @ gains[k]
        value = 0.5 * (value + value.T)
    return gains
