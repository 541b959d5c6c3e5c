"""The subproblem (5) condensed onto the inputs, for costs with no running state term.

When the running cost depends on u only (l_x = 0, l_xx = 0, l_ux = 0, diagonal
l_uu >= 0) the states enter the linear-quadratic subproblem through dx_N alone::

    dx_N = sum_k S_k du_k,    S_k = A_{N-1} ... A_{k+1} B_k

and (5) with the proximal term mu/2 |du|^2 becomes a box QP in the inputs whose
Hessian is diagonal plus rank r = rank(phi_xx)::

    min_{lo <= du <= hi}  sum_k [ q_k' du_k + 1/2 du_k' D_k du_k ] + phi_x' z + 1/2 z' P z,   z = S du

(D_k = l_uu + mu I > 0, q_k = l_u, P = phi_xx = L L' positive semi-definite). Its
dual has only r variables: for a multiplier w of y = L' z, each input is a
clipped closed form du_k(w) = clip(-(q_k + S_k' (phi_x + L w)) / D_k), and w
maximises the concave, piecewise-quadratic dual function, found by a Newton
method on the current free set with a backtracking line search (finite for a
piecewise-quadratic dual). This covers the UR10 task (26) (1500 knots x 6
inputs, r = 12) and the case study's (23), which has no running cost at all
(l_uu = 0: mu is the only input weight) and a terminal Hessian diag(kmin, 1, 0, 0)
of rank 2. With P = 0 the subproblem is a clipped closed form.

`free_set_gains` gives the feedback law of the same subproblem with the inputs
at their bounds held fixed (a Riccati recursion over the free inputs, with the
running state terms when there are any); the proximal forward pass of the solver
rolls out u_k + alpha du_k + K_k (x_k - x*_k - alpha dx^lin_k) on the nonlinear map.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.linalg.lapack import dposv as _posv

from cofc_drake.kernels.riccati import (
    condensed_dual_newton,
    free_set_recursion,
    free_set_recursion_semi_implicit,
    terminal_sensitivity_recursion,
)


class CondensingError(ValueError):
    """The problem does not have the structure the condensed subproblem needs."""


def condensable_input_weight(lx, lxx, lux, luu) -> np.ndarray | None:
    """The diagonals of l_uu (N, m) when the running cost has the structure above, else None."""
    try:
        return _input_weight(lx, lxx, lux, luu)
    except CondensingError:
        return None


def check_condensable(lx, lxx, lux, luu, phi_xx) -> np.ndarray:
    """Checks the structure above; returns the diagonals of l_uu, shape (N, m).

    Raises:
        CondensingError: naming what is wrong (state terms, a non-diagonal or
            negative input weight, an indefinite terminal Hessian).
    """
    diagonal = _input_weight(lx, lxx, lux, luu)
    psd_factor(phi_xx)
    return diagonal


def _input_weight(lx, lxx, lux, luu) -> np.ndarray:
    if np.any(lx) or np.any(lxx) or np.any(lux):
        raise CondensingError(
            "the condensed subproblem needs a running cost without state terms "
            "(l_x = l_xx = l_ux = 0); the proximal solver uses the sparse QP for this problem")
    diagonal = np.einsum("kii->ki", luu)
    off = luu - np.einsum("ki,ij->kij", diagonal, np.eye(luu.shape[1]))
    if np.any(off):
        raise CondensingError("the condensed subproblem needs a diagonal input weight (l_uu)")
    if np.any(diagonal < 0):
        raise CondensingError("the condensed subproblem needs a non-negative input weight, "
                              f"got a smallest diagonal of {float(diagonal.min())!r}")
    return diagonal.copy()


def psd_factor(phi_xx: np.ndarray, *, tolerance: float = 1e-12) -> np.ndarray:
    """L (n, r) with L L' = phi_xx, r its numerical rank.

    Raises:
        CondensingError: if phi_xx has a clearly negative eigenvalue.
    """
    values, vectors = np.linalg.eigh(0.5 * (phi_xx + phi_xx.T))
    scale = max(float(np.max(np.abs(values))), 1e-300)
    if values.min() < -1e-9 * scale:
        raise CondensingError("the terminal Hessian must be positive semi-definite, got an "
                              f"eigenvalue of {float(values.min())!r}")
    keep = values > tolerance * scale
    return vectors[:, keep] * np.sqrt(values[keep])


def terminal_sensitivities(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """S_k = d x_N / d u_k of the linearised map, shape (N, n, m), in machine code
    (`cofc_drake.kernels.riccati.terminal_sensitivity_recursion`)."""
    s = np.empty(b.shape)
    terminal_sensitivity_recursion(np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float),
                                   s)
    return s


def terminal_sensitivities_numpy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`terminal_sensitivities` from Python, one product per knot: its reference."""
    num_knots, n, _ = a.shape
    s = np.empty_like(b)
    transition = np.eye(n)
    for k in range(num_knots - 1, -1, -1):
        s[k] = transition @ b[k]
        transition = transition @ a[k]
    return s


@dataclasses.dataclass
class CondensedSolution:
    """du (N, m), the dual multiplier w (r,), the free-input mask, z = dx_N, and the
    model's predicted change of the cost (the proximal term included)."""

    du: np.ndarray
    multiplier: np.ndarray
    free: np.ndarray
    terminal_step: np.ndarray
    predicted_change: float
    newton_iterations: int


def solve_condensed_box_qp(s, d, q, lower, upper, phi_x, phi_xx, *, multiplier=None,
                           max_newton_iterations: int = 200,
                           compiled: bool = True) -> CondensedSolution:
    """Solves the condensed box QP of the module docstring exactly (to round-off).

    Args:
        s: Sensitivities (N, n, m).
        d: Positive diagonal Hessian (N, m).
        q: Linear term (N, m).
        lower, upper: Bounds of du (N, m), lower <= 0 <= upper.
        phi_x, phi_xx: Gradient and positive semi-definite Hessian of the cost in z.
        multiplier: Warm start of w (ignored when its size is not the rank of phi_xx).
        compiled: The Newton loop in machine code
            (`cofc_drake.kernels.riccati.condensed_dual_newton`); False runs the same loop
            in numpy, its reference, which also takes over should the compiled one fail.
    """
    num_knots, n, m = s.shape
    if np.any(d <= 0):
        raise CondensingError("the diagonal Hessian D must be positive, "
                              f"got a smallest entry {float(d.min())!r}")
    columns = np.transpose(s, (0, 2, 1)).reshape(num_knots * m, n)  # rows: S_k' per input
    factor = psd_factor(phi_xx)
    rank = factor.shape[1]
    dd, qq = d.ravel(), q.ravel()
    lo, hi = lower.ravel(), upper.ravel()
    base = qq + columns @ phi_x
    weighted = columns @ factor  # (N m, r)
    w = np.zeros(rank)
    if multiplier is not None and np.shape(multiplier) == (rank,):
        w = np.array(multiplier, dtype=float)

    du = np.empty(num_knots * m)
    iterations = -1
    if compiled:
        w_compiled = w.copy()
        iterations = condensed_dual_newton(np.ascontiguousarray(weighted), base, dd.astype(float),
                                           lo.astype(float), hi.astype(float), w_compiled,
                                           max_newton_iterations, du)
        w = w_compiled if iterations >= 0 else w
    if iterations < 0:
        iterations, du, w = _dual_newton_numpy(weighted, base, dd, lo, hi, w, max_newton_iterations)
    z = columns.T @ du
    change = float(qq @ du + 0.5 * dd @ du ** 2 + phi_x @ z + 0.5 * z @ phi_xx @ z)
    free = ((du > lo) & (du < hi)).reshape(num_knots, m)
    return CondensedSolution(du.reshape(num_knots, m), w, free, z, change, iterations)


def _dual_newton_numpy(weighted, base, dd, lo, hi, w, max_newton_iterations):
    """The Newton loop of `solve_condensed_box_qp` on its dual, in numpy: (iterations, du, w)."""
    rank = weighted.shape[1]

    def primal(w_):
        linear = base + weighted @ w_
        du_ = np.clip(-linear / dd, lo, hi)
        return du_, float(linear @ du_ + 0.5 * dd @ du_ ** 2 - 0.5 * w_ @ w_)

    du, value = primal(w)
    iterations = 0
    while rank and iterations < max_newton_iterations:
        iterations += 1
        free = (du > lo) & (du < hi)
        gradient = weighted.T @ du - w
        wf = weighted[free]
        curvature = (wf.T / dd[free]) @ wf + np.eye(rank)
        direction = np.linalg.solve(curvature, gradient)
        slope = float(gradient @ direction)
        if slope <= 1e-15 * max(1.0, abs(value)):
            break
        alpha = 1.0
        while True:
            du_new, value_new = primal(w + alpha * direction)
            if value_new >= value + 1e-4 * alpha * slope or alpha < 1e-10:
                break
            alpha *= 0.5
        w = w + alpha * direction
        same_set = np.array_equal(free, (du_new > lo) & (du_new < hi))
        du, value = du_new, value_new
        if alpha == 1.0 and same_set:
            break  # the Newton step was exact on an unchanged piece: the maximiser
    return iterations, du, w


def free_set_gains(a, b, d, phi_xx, free, *, lxx=None, lux=None, semi_implicit_step=None) -> np.ndarray:
    """Feedback gains K (N, m, n) of the subproblem with the non-free inputs held fixed.

    The Riccati recursion of the free inputs f: with Q_ux = l_ux + B' V A and
    Q_uu = B' V B + D, K_f = -Q_uu,ff^-1 Q_ux,f, K = 0 on the other inputs, and
    V <- l_xx + A' V A + Q_ux,f' K_f, in machine code
    (`cofc_drake.kernels.riccati.free_set_recursion`); `free_set_gains_numpy` is the same
    recursion from Python, its reference, and takes over should a free block be singular.

    Args:
        a, b: The linearised map (N, n, n), (N, n, m).
        d: The input Hessian l_uu + mu I: its diagonals (N, m) or matrices (N, m, m).
        phi_xx: Terminal Hessian (n, n).
        free: Mask (N, m) of the inputs off their bounds.
        lxx, lux: Running state terms (N, n, n), (N, m, n), zero when omitted.
        semi_implicit_step: h when (a, b) are semi-implicit Euler's on x = [q; v]
            (`Linearization.semi_implicit_step`): without running state terms the recursion
            then reads their rows of v+ alone
            (`cofc_drake.kernels.riccati.free_set_recursion_semi_implicit`).
    """
    num_knots, n, m = b.shape
    d = np.asarray(d, dtype=float)
    if d.ndim == 2:
        full = np.zeros((num_knots, m, m))
        full[:, np.arange(m), np.arange(m)] = d
        d = full
    gains = np.empty((num_knots, m, n))
    if semi_implicit_step is not None and lxx is None and lux is None and n % 2 == 0:
        if free_set_recursion_semi_implicit(
                np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float),
                float(semi_implicit_step), np.ascontiguousarray(d), np.ascontiguousarray(phi_xx, dtype=float),
                np.ascontiguousarray(free, dtype=np.bool_), gains):
            return gains
    no_lxx, no_lux = np.zeros((1, n, n)), np.zeros((1, m, n))
    done = free_set_recursion(
        np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float), np.ascontiguousarray(d),
        np.ascontiguousarray(phi_xx, dtype=float), np.ascontiguousarray(free, dtype=np.bool_),
        no_lxx if lxx is None else np.ascontiguousarray(lxx, dtype=float),
        no_lux if lux is None else np.ascontiguousarray(lux, dtype=float), lxx is not None, lux is not None,
        gains)
    return gains if done else free_set_gains_numpy(a, b, d, phi_xx, free, lxx=lxx, lux=lux)


def free_set_gains_numpy(a, b, d, phi_xx, free, *, lxx=None, lux=None) -> np.ndarray:
    """`free_set_gains` from Python, with the same arguments: each knot a handful of small
    matrix products and one Cholesky solve through scipy's LAPACK wrapper
    (numpy.linalg.solve's per-call checks cost more than the solve here)."""
    num_knots, n, m = b.shape
    d = np.asarray(d, dtype=float)
    diagonal = d.ndim == 2
    free = np.asarray(free, dtype=bool)
    all_free, any_free = free.all(axis=1), free.any(axis=1)
    gains = np.zeros((num_knots, m, n))
    value = 0.5 * (phi_xx + phi_xx.T)
    for k in range(num_knots - 1, -1, -1):
        ak, bk = a[k], b[k]
        va, vb = value @ ak, value @ bk
        cross = vb.T @ ak  # B' V A (V symmetric)
        if lux is not None:
            cross = cross + lux[k]
        value = ak.T @ va
        if any_free[k]:
            if all_free[k]:
                quu = bk.T @ vb
                if diagonal:
                    quu.flat[:: m + 1] += d[k]
                else:
                    quu += d[k]
                gain = _spd_solve(quu, cross)
                gains[k] = -gain
                value -= cross.T @ gain
            else:
                f = free[k]
                quu = (bk.T @ vb)[np.ix_(f, f)]
                if diagonal:
                    quu.flat[:: quu.shape[0] + 1] += d[k, f]
                else:
                    quu += d[k][np.ix_(f, f)]
                gain = _spd_solve(quu, cross[f])
                gains[k, f] = -gain
                value -= cross[f].T @ gain
        if lxx is not None:
            value += lxx[k]
        value = 0.5 * (value + value.T)
    return gains


def _spd_solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """matrix^-1 rhs for a symmetric positive definite matrix (LAPACK posv); a general
    solve when the Cholesky factorisation fails (a matrix positive definite only to
    round-off)."""
    _, solution, info = _posv(matrix, rhs, lower=False, overwrite_a=False, overwrite_b=False)
    if info == 0:
        return solution
    return np.linalg.solve(matrix, rhs)
