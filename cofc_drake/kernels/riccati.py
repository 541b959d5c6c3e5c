"""The proximal subproblem's recursions over the knots in machine code.

`free_set_recursion` is `cofc_drake.qp.condensed.free_set_gains` (its reference in numpy)
as fixed loops over the knots: per knot V A and V B, Q_ux = l_ux + B' V A, Q_uu = B' V B
+ D on the free inputs, one Cholesky factorisation of that block (Gaussian elimination
with pivoting where it is positive definite only to round-off), K_f = -Q_uu,ff^-1 Q_ux,f
and V <- l_xx + A' V A + Q_ux,f' K_f, symmetrised. No BLAS call, so no thread pool, on
these small blocks; the interpreter is released while it runs.

`free_set_recursion_semi_implicit` is the same recursion, without running state terms, for
the map of semi-implicit Euler, whose rows of q+ follow from those of v+: it reads those
alone and does about half the products.

`terminal_sensitivity_recursion` is `cofc_drake.qp.condensed.terminal_sensitivities`, the
condensed QP's columns, in the same way, and `condensed_dual_newton` the Newton loop on
that QP's dual in `cofc_drake.qp.condensed.solve_condensed_box_qp` (its numpy form stays
there as the reference and the fallback).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from cofc_drake.kernels.qp import _gauss_solve, cholesky, cholesky_solve


@njit(cache=True, nogil=True)
def _symmetric_copy(matrix, out):
    n = matrix.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (matrix[i, j] + matrix[j, i])


@njit(cache=True, nogil=True)
def _free_set_workspace(n, m):
    """The scratch of a free-set recursion: Q_ux (m, n), the next V (n, n), Q_uu's free
    block (m, m), its factor (m, m), a column and its solution (m), the free indices (m)."""
    return (np.empty((m, n)), np.empty((n, n)), np.empty((m, m)), np.empty((m, m)), np.empty(m),
            np.empty(m), np.empty(m, dtype=np.int64))


@njit(cache=True, nogil=True)
def _free_inputs(free, index):
    """The indices of the free inputs (`free` (m,) bool) into `index`; returns how many."""
    count = 0
    for i in range(free.shape[0]):
        if free[i]:
            index[count] = i
            count += 1
    return count


@njit(cache=True, nogil=True)
def _free_block(d, rows, product, index, count, quu):
    """Q_uu's free block into quu[:count, :count]: d + rows' product on the free inputs
    (`rows` (r, m), `product` (r, m): B and V B, or B's rows of v+ and G of them)."""
    for r in range(count):
        i = index[r]
        for c in range(count):
            j = index[c]
            s = d[i, j]
            for p in range(rows.shape[0]):
                s += rows[p, i] * product[p, j]
            quu[r, c] = s


@njit(cache=True, nogil=True)
def _free_gains(k, count, index, quu, cross, gains, factor, column, solved):
    """K_f = -Q_uu,ff^-1 Q_ux,f into gains[k] (Q_uu,ff the leading count x count block of
    `quu`, Q_ux's rows in `cross`), by Cholesky, or Gaussian elimination with pivoting
    where the block is positive definite only to round-off; False when it is singular."""
    n = cross.shape[1]
    block = quu[:count, :count]
    chol = factor[:count, :count]
    positive = cholesky(block, chol)
    for c in range(n):  # column by column: Q_uu,ff^-1 Q_ux,f[:, c]
        for r in range(count):
            column[r] = cross[index[r], c]
        if positive:
            cholesky_solve(chol, column[:count], solved[:count])
        else:
            work = block.copy()
            if not _gauss_solve(work, column[:count].copy(), solved[:count]):
                return False
        for r in range(count):
            gains[k, index[r], c] = -solved[r]
    return True


@njit(cache=True, nogil=True)
def free_set_recursion(a, b, d, phi_xx, free, lxx, lux, has_lxx, has_lux, gains):
    """Fills `gains` (N, m, n) with the free-set feedback gains; `d` is (N, m, m) (the input
    Hessian l_uu + mu I), `free` (N, m) bool; `lxx` (N, n, n) and `lux` (N, m, n) are read
    only when `has_lxx` / `has_lux`. Returns False when a free block is singular."""
    num_knots, n, m = b.shape
    value = np.empty((n, n))
    _symmetric_copy(phi_xx, value)
    va = np.empty((n, n))
    vb = np.empty((n, m))
    cross, new, quu, factor, column, solved, index = _free_set_workspace(n, m)
    gains[:] = 0.0
    for k in range(num_knots - 1, -1, -1):
        for i in range(n):
            for j in range(n):
                s = 0.0
                for p in range(n):
                    s += value[i, p] * a[k, p, j]
                va[i, j] = s
            for j in range(m):
                s = 0.0
                for p in range(n):
                    s += value[i, p] * b[k, p, j]
                vb[i, j] = s
        for i in range(m):
            for j in range(n):
                s = lux[k, i, j] if has_lux else 0.0
                for p in range(n):
                    s += vb[p, i] * a[k, p, j]
                cross[i, j] = s
        for i in range(n):
            for j in range(n):
                s = 0.0
                for p in range(n):
                    s += a[k, p, i] * va[p, j]
                new[i, j] = s
        count = _free_inputs(free[k], index)
        if count:
            _free_block(d[k], b[k], vb, index, count, quu)
            if not _free_gains(k, count, index, quu, cross, gains, factor, column, solved):
                return False
            for i in range(n):  # V -= Q_ux,f' Q_uu,ff^-1 Q_ux,f
                for j in range(n):
                    s = 0.0
                    for r in range(count):
                        s += cross[index[r], i] * gains[k, index[r], j]
                    new[i, j] += s
        for i in range(n):
            for j in range(n):
                extra = lxx[k, i, j] if has_lxx else 0.0
                value[i, j] = new[i, j] + extra
        for i in range(n):
            for j in range(i + 1, n):
                mean = 0.5 * (value[i, j] + value[j, i])
                value[i, j] = mean
                value[j, i] = mean
    return True


@njit(cache=True, nogil=True)
def terminal_sensitivity_recursion(a, b, out):
    """Fills `out` (N, n, m) with S_k = A_{N-1} ... A_{k+1} B_k = d x_N / d u_k of the map
    (N, n, n), (N, n, m), from the last knot back, carrying the transition product."""
    num_knots, n, m = b.shape
    transition = np.eye(n)
    new = np.empty((n, n))
    for k in range(num_knots - 1, -1, -1):
        for i in range(n):
            for j in range(m):
                s = 0.0
                for p in range(n):
                    s += transition[i, p] * b[k, p, j]
                out[k, i, j] = s
            for j in range(n):
                s = 0.0
                for p in range(n):
                    s += transition[i, p] * a[k, p, j]
                new[i, j] = s
        transition[:, :] = new


@njit(cache=True, nogil=True)
def _condensed_primal(weighted, base, dd, lo, hi, w, linear, du):
    """du = clip(-(base + weighted w) / dd, lo, hi) into `du`; returns the dual value."""
    count, rank = weighted.shape
    value = 0.0
    for i in range(count):
        s = base[i]
        for j in range(rank):
            s += weighted[i, j] * w[j]
        linear[i] = s
        step = min(max(-s / dd[i], lo[i]), hi[i])
        du[i] = step
        value += s * step + 0.5 * dd[i] * step * step
    for j in range(rank):
        value -= 0.5 * w[j] * w[j]
    return value


@njit(cache=True, nogil=True)
def condensed_dual_newton(weighted, base, dd, lo, hi, w, max_iterations, du):
    """The condensed box QP's dual maximised by Newton's method with backtracking, as
    `cofc_drake.qp.condensed.solve_condensed_box_qp` describes: `w` (r,) is the start and
    is overwritten with the maximiser, `du` (N m,) receives the primal. Returns the number
    of Newton iterations, or -1 when a curvature matrix is not positive definite."""
    count, rank = weighted.shape
    linear = np.empty(count)
    trial_linear = np.empty(count)
    trial = np.empty(count)
    w_trial = np.empty(rank)
    gradient = np.empty(rank)
    direction = np.empty(rank)
    curvature = np.empty((rank, rank))
    factor = np.empty((rank, rank))
    value = _condensed_primal(weighted, base, dd, lo, hi, w, linear, du)
    iterations = 0
    while rank and iterations < max_iterations:
        iterations += 1
        for j in range(rank):
            gradient[j] = -w[j]
            for c in range(rank):
                curvature[j, c] = 1.0 if j == c else 0.0
        for i in range(count):
            gradient_i = du[i]
            free = du[i] > lo[i] and du[i] < hi[i]
            for j in range(rank):
                gradient[j] += weighted[i, j] * gradient_i
            if free:
                scale = 1.0 / dd[i]
                for j in range(rank):
                    wj = weighted[i, j] * scale
                    for c in range(j + 1):
                        curvature[j, c] += wj * weighted[i, c]
        for j in range(rank):
            for c in range(j + 1, rank):
                curvature[j, c] = curvature[c, j]
        if not cholesky(curvature, factor):
            return -1
        cholesky_solve(factor, gradient, direction)
        slope = 0.0
        for j in range(rank):
            slope += gradient[j] * direction[j]
        if slope <= 1e-15 * max(1.0, abs(value)):
            break
        alpha = 1.0
        while True:
            for j in range(rank):
                w_trial[j] = w[j] + alpha * direction[j]
            trial_value = _condensed_primal(weighted, base, dd, lo, hi, w_trial, trial_linear, trial)
            if trial_value >= value + 1e-4 * alpha * slope or alpha < 1e-10:
                break
            alpha *= 0.5
        same_set = True
        for i in range(count):
            if (du[i] > lo[i] and du[i] < hi[i]) != (trial[i] > lo[i] and trial[i] < hi[i]):
                same_set = False
            du[i] = trial[i]
        for j in range(rank):
            w[j] = w_trial[j]
        value = trial_value
        if alpha == 1.0 and same_set:
            break  # the Newton step was exact on an unchanged piece: the maximiser
    return iterations


@njit(cache=True, nogil=True)
def free_set_recursion_semi_implicit(a, b, h, d, phi_xx, free, gains):
    """`free_set_recursion` without running state terms for the map of semi-implicit Euler
    (N, n, n), (N, n, m), read from its rows of v+ alone: with x = [q; v], A = E + c A_low
    and B = c B_low, where A_low and B_low are those rows, c = [h I; I] and E keeps q (the
    compiled map and `DiscreteDynamics` build the rows of q+ exactly so). With
    W = V c and G = c' V c (= h W_q + W_v): B' V B = B_low' G B_low, B' V A = B_low' (W' E
    + G A_low) and A' V A = E' V E + E' W A_low + (E' W A_low)' + A_low' G A_low, about
    half the products of the dense recursion. Returns False when a free block is singular."""
    num_knots, n, m = b.shape
    nq = n // 2
    value = np.empty((n, n))
    _symmetric_copy(phi_xx, value)
    w = np.empty((n, nq))
    g = np.empty((nq, nq))
    ga = np.empty((nq, n))
    top = np.empty((nq, n))
    gb = np.empty((nq, m))
    cross, new, quu, factor, column, solved, index = _free_set_workspace(n, m)
    gains[:] = 0.0
    for k in range(num_knots - 1, -1, -1):
        for i in range(n):
            for j in range(nq):
                w[i, j] = h * value[i, j] + value[i, nq + j]
        for i in range(nq):
            for j in range(nq):
                g[i, j] = h * w[i, j] + w[nq + i, j]
        for i in range(nq):
            for j in range(n):
                s_ga = 0.0
                s_top = 0.0
                for p in range(nq):
                    s_ga += g[i, p] * a[k, nq + p, j]
                    s_top += w[i, p] * a[k, nq + p, j]
                ga[i, j] = s_ga
                top[i, j] = s_top  # (E' W A_low)'s rows of q
            for j in range(m):
                s = 0.0
                for p in range(nq):
                    s += g[i, p] * b[k, nq + p, j]
                gb[i, j] = s
        for p in range(nq):  # W' E + G A_low, into ga
            for j in range(nq):
                ga[p, j] += w[j, p]
        for i in range(m):
            for j in range(n):
                s = 0.0
                for p in range(nq):
                    s += b[k, nq + p, i] * ga[p, j]
                cross[i, j] = s
        for p in range(nq):  # back to G A_low
            for j in range(nq):
                ga[p, j] -= w[j, p]
        for i in range(n):  # the lower triangle of the symmetric A' V A, mirrored at the end
            for j in range(i + 1):
                s = 0.0
                for p in range(nq):
                    s += a[k, nq + p, i] * ga[p, j]
                if i < nq:
                    s += value[i, j] + top[i, j] + top[j, i]
                elif j < nq:
                    s += top[j, i]
                new[i, j] = s
        count = _free_inputs(free[k], index)
        if count:
            _free_block(d[k], b[k, nq:], gb, index, count, quu)  # B_low' (G B_low)
            if not _free_gains(k, count, index, quu, cross, gains, factor, column, solved):
                return False
            for i in range(n):  # the lower triangle of V -= Q_ux,f' Q_uu,ff^-1 Q_ux,f
                for j in range(i + 1):
                    s = 0.0
                    for r in range(count):
                        s += cross[index[r], i] * gains[k, index[r], j]
                    new[i, j] += s
        for i in range(n):
            for j in range(i + 1):
                value[i, j] = new[i, j]
                value[j, i] = new[i, j]
    return True
