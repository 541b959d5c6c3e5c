"""A small box QP in machine code: min 1/2 x' H x + g' x over lo <= x <= hi, H SPD.

The primal-dual active-set method (a semismooth Newton method: solve for the free
variables with the others at the bound the working set names, then move every bound
at once) written for numba (``nopython``, ``nogil``), from a given working set
(`box_qp_from`, `BoxQP`'s warm start) or from the bounds the unconstrained minimiser
violates (`box_qp`, the compiled forward pass). Its result is returned only when it
passes the KKT test (feasible, multipliers of the right sign). PDAS can cycle when H is
far from diagonally dominant (on random 6-variable QPs of condition up to 1e8, measured:
37 % of them); then the primal active-set method takes over (`primal_active_set`, one
bound in or out per iteration from a feasible point, which finishes on a strictly convex
QP), in machine code too, so that neither the compiled forward pass nor `BoxQP` has to
fall back to Python (`cofc_drake.qp.box_qp.solve_box_qp_active_set` is that method's
reference in Python).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MAX_ITERATIONS = 20


@njit(cache=True, nogil=True)
def finite_problem(H, g):
    """Whether every entry of H and g is finite."""
    for i in range(g.shape[0]):
        if not math.isfinite(g[i]):
            return False
        for j in range(H.shape[1]):
            if not math.isfinite(H[i, j]):
                return False
    return True


@njit(cache=True, nogil=True)
def cholesky(M, L):
    """L L' = M (L lower triangular, its upper part zeroed); False if M is not positive
    definite (a pivot that is not > 0, NaN included)."""
    n = M.shape[0]
    for i in range(n):
        for j in range(i + 1):
            value = M[i, j]
            for k in range(j):
                value -= L[i, k] * L[j, k]
            if i == j:
                if not value > 0.0:
                    return False
                L[i, i] = math.sqrt(value)
            else:
                L[i, j] = value / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@njit(cache=True, nogil=True)
def cholesky_solve(L, b, out):
    """out = M^-1 b from M's Cholesky factor L (`cholesky`)."""
    n = L.shape[0]
    for i in range(n):
        value = b[i]
        for k in range(i):
            value -= L[i, k] * out[k]
        out[i] = value / L[i, i]
    for i in range(n - 1, -1, -1):
        value = out[i]
        for k in range(i + 1, n):
            value -= L[k, i] * out[k]
        out[i] = value / L[i, i]


@njit(cache=True, nogil=True)
def cholesky_inverse(L, out):
    """out = M^-1 = L^-T L^-1 from M's Cholesky factor L (`cholesky`): the triangular
    inverse once, then one product (cheaper than n solves)."""
    n = L.shape[0]
    inverse = np.zeros((n, n))  # L^-1, lower triangular
    for j in range(n):
        inverse[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            value = 0.0
            for k in range(j, i):
                value -= L[i, k] * inverse[k, j]
            inverse[i, j] = value / L[i, i]
    for i in range(n):
        for j in range(i, n):
            value = 0.0
            for k in range(j, n):
                value += inverse[k, i] * inverse[k, j]
            out[i, j] = value
            out[j, i] = value


@njit(cache=True, nogil=True)
def _free_solve(H, g, x, free):
    """x[free] = the minimiser over the free variables with the others fixed at x; False
    if H on the free set is not positive definite."""
    m = g.shape[0]
    index = np.empty(m, dtype=np.int64)
    count = 0
    for i in range(m):
        if free[i]:
            index[count] = i
            count += 1
    sub = np.empty((count, count))
    rhs = np.empty(count)
    for a in range(count):
        i = index[a]
        value = -g[i]
        for j in range(m):
            if not free[j]:
                value -= H[i, j] * x[j]
        rhs[a] = value
        for b in range(count):
            sub[a, b] = H[i, index[b]]
    L = np.empty((count, count))
    if not cholesky(sub, L):
        return False
    solution = np.empty(count)
    cholesky_solve(L, rhs, solution)
    for a in range(count):
        x[index[a]] = solution[a]
    return True


@njit(cache=True, nogil=True)
def box_qp(H, g, lo, hi, x):
    """Solves the box QP into x, which holds the unconstrained minimiser on entry (its
    bound violations start the working set); True when the KKT test passes."""
    m = g.shape[0]
    state = np.zeros(m, dtype=np.int64)
    for i in range(m):
        state[i] = -1 if (x[i] < lo[i] or lo[i] >= hi[i]) else (1 if x[i] > hi[i] else 0)
    if box_qp_from(H, g, lo, hi, state, x) > 0:
        return True
    return primal_active_set(H, g, lo, hi, state, x, 5 * m + 10) > 0


@njit(cache=True, nogil=True)
def box_qp_after(H, g, lo, hi, x, state, warm):
    """`box_qp` started from the working set `state` when `warm` (a neighbouring QP's, e.g.
    the previous knot's of a forward pass: its active set is usually this one's too, so
    the primal-dual method ends in one iteration); else, or should that fail, from the
    bound violations of the unconstrained minimiser x holds on entry. `state` leaves with
    the solution's working set; True when the KKT test passes."""
    m = g.shape[0]
    if warm:
        unconstrained = x.copy()
        if box_qp_from(H, g, lo, hi, state, x) > 0:
            return True
        x[:] = unconstrained
    for i in range(m):
        state[i] = -1 if (x[i] < lo[i] or lo[i] >= hi[i]) else (1 if x[i] > hi[i] else 0)
    if box_qp_from(H, g, lo, hi, state, x) > 0:
        return True
    return primal_active_set(H, g, lo, hi, state, x, 5 * m + 10) > 0


@njit(cache=True, nogil=True)
def box_qp_from(H, g, lo, hi, state, x):
    """The box QP from the working set `state` (-1 lower, +1 upper, 0 free; updated to the
    solution's); x gets the solution. Returns the iterations, or 0 when the KKT test fails."""
    m = g.shape[0]
    new_state = np.zeros(m, dtype=np.int64)
    free = np.zeros(m, dtype=np.bool_)
    grad = np.empty(m)
    for iteration in range(MAX_ITERATIONS):
        for i in range(m):
            fixed = lo[i] >= hi[i]
            free[i] = state[i] == 0 and not fixed
            x[i] = lo[i] if (state[i] < 0 or fixed) else (hi[i] if state[i] > 0 else 0.0)
        if not _free_solve(H, g, x, free):
            return 0
        same = True
        for i in range(m):
            value = g[i]
            for j in range(m):
                value += H[i, j] * x[j]
            grad[i] = value
            trial = x[i] - value / H[i, i]
            new_state[i] = -1 if (trial < lo[i] or lo[i] >= hi[i]) else (1 if trial > hi[i] else 0)
            same = same and new_state[i] == state[i]
        if same or iteration == MAX_ITERATIONS - 1:
            largest = 0.0
            for i in range(m):
                largest = max(largest, abs(grad[i]))
            tol_g = 1e-12 * (1.0 + largest)
            for i in range(m):
                tol_x = 1e-12 * (1.0 + abs(x[i]))
                if not (math.isfinite(x[i]) and lo[i] - tol_x <= x[i] <= hi[i] + tol_x):
                    return 0
                if state[i] < 0 and lo[i] < hi[i] and grad[i] < -tol_g:
                    return 0
                if state[i] > 0 and grad[i] > tol_g:
                    return 0
                x[i] = min(max(x[i], lo[i]), hi[i])
            return iteration + 1
        for i in range(m):
            state[i] = new_state[i]
    return 0


@njit(cache=True, nogil=True)
def primal_active_set(H, g, lo, hi, state, x, max_iterations):
    """The primal active-set method from the working set `state` (updated to the
    solution's): from the feasible point the working set implies, each iteration
    minimises over the free variables; a minimiser outside the box is walked towards
    until the first bound, which joins the working set, and at a minimiser inside it
    the bound whose multiplier has the wrong sign by most leaves. x gets the solution.
    Returns the iterations, or 0 when it does not finish within `max_iterations` or
    meets a reduced Hessian that is not positive definite."""
    m = g.shape[0]
    free = np.zeros(m, dtype=np.bool_)
    target = np.empty(m)
    for i in range(m):
        if lo[i] >= hi[i]:
            state[i] = -1
        x[i] = lo[i] if state[i] < 0 else (hi[i] if state[i] > 0 else min(max(0.0, lo[i]), hi[i]))
    for iteration in range(1, max_iterations + 1):
        for i in range(m):
            free[i] = state[i] == 0
            target[i] = x[i]
        if not _free_solve(H, g, target, free):
            return 0
        if iteration == 1:  # start from the working set's minimiser, clipped (feasible)
            for i in range(m):
                if not math.isfinite(target[i]):
                    return 0
                if target[i] <= lo[i]:
                    x[i], state[i] = lo[i], -1
                elif target[i] >= hi[i]:
                    x[i], state[i] = hi[i], 1
                else:
                    x[i], state[i] = target[i], 0
            continue
        # the longest step towards the minimiser that stays in the box
        alpha, blocking = 1.0, -1
        for i in range(m):
            if not free[i]:
                continue
            if not math.isfinite(target[i]):
                return 0
            step = target[i] - x[i]
            if target[i] < lo[i] and step < 0.0:
                ratio = (lo[i] - x[i]) / step
            elif target[i] > hi[i] and step > 0.0:
                ratio = (hi[i] - x[i]) / step
            else:
                continue
            if ratio < alpha:
                alpha, blocking = ratio, i
        if blocking >= 0:
            alpha = max(alpha, 0.0)
            for i in range(m):
                if free[i]:
                    x[i] = min(max(x[i] + alpha * (target[i] - x[i]), lo[i]), hi[i])
            below = target[blocking] < lo[blocking]
            x[blocking] = lo[blocking] if below else hi[blocking]
            state[blocking] = -1 if below else 1
            continue
        for i in range(m):
            x[i] = target[i]
        # multipliers: grad >= 0 at a lower bound, <= 0 at an upper one
        largest, worst, violation = 0.0, -1, 0.0
        for i in range(m):
            value = g[i]
            for j in range(m):
                value += H[i, j] * x[j]
            largest = max(largest, abs(value))
            wrong = 0.0
            if state[i] < 0 and lo[i] < hi[i]:
                wrong = -value
            elif state[i] > 0:
                wrong = value
            if wrong > violation:
                violation, worst = wrong, i
        if worst < 0 or violation <= 1e-12 * (1.0 + largest):
            return iteration
        state[worst] = 0
    return 0


@njit(cache=True, nogil=True)
def _gauss_solve(A, b, out):
    """out = A^-1 b by Gaussian elimination with partial pivoting (A and b are overwritten);
    False when a pivot is below 1e-13 of A's largest entry (singular to working precision)."""
    n = A.shape[0]
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale = max(scale, abs(A[i, j]))
    if not scale > 0.0:
        return n == 0
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(A[row, col]) > abs(A[pivot, col]):
                pivot = row
        if not abs(A[pivot, col]) > 1e-13 * scale:
            return False
        if pivot != col:
            for j in range(n):
                A[col, j], A[pivot, j] = A[pivot, j], A[col, j]
            b[col], b[pivot] = b[pivot], b[col]
        for row in range(col + 1, n):
            factor = A[row, col] / A[col, col]
            if factor != 0.0:
                for j in range(col, n):
                    A[row, j] -= factor * A[col, j]
                b[row] -= factor * b[col]
    for i in range(n - 1, -1, -1):
        value = b[i]
        for j in range(i + 1, n):
            value -= A[i, j] * out[j]
        out[i] = value / A[i, i]
    return True


@njit(cache=True, nogil=True)
def kkt_point_near(H, g, lo, hi, C, cl, cu, z, side, max_changes, x):
    """The exact KKT point of min 1/2 x'Hx + g'x, lo <= x <= hi, cl <= C x <= cu near an
    interior-point solution (`cofc_drake.qp.state_bounded.polish_rows` describes the method).

    Constraint i < p is row i of C, i >= p the box entry i - p; `z` (p + m) are their
    multipliers (+ upper, - lower) and `side` (p + m, int) the active set they name, which
    is corrected in place. Returns True with x set, or False."""
    m = g.shape[0]
    p = C.shape[0]
    total = p + m
    weight = np.abs(z)
    values = np.empty(total)
    for _ in range(max_changes + 1):
        k = 0
        for i in range(total):
            if side[i] != 0:
                k += 1
        if k > m:  # more active than variables: drop the weakest
            weakest, smallest = -1, np.inf
            for i in range(total):
                if side[i] != 0 and weight[i] < smallest:
                    weakest, smallest = i, weight[i]
            side[weakest] = 0
            continue
        active = np.empty(k, dtype=np.int64)
        j = 0
        for i in range(total):
            if side[i] != 0:
                active[j] = i
                j += 1
        size = m + k
        kkt = np.zeros((size, size))
        rhs = np.empty(size)
        for r in range(m):
            for s in range(m):
                kkt[r, s] = H[r, s]
            rhs[r] = -g[r]
        for j in range(k):
            i = active[j]
            if i < p:
                for s in range(m):
                    kkt[m + j, s] = C[i, s]
                    kkt[s, m + j] = C[i, s]
                rhs[m + j] = cu[i] if side[i] > 0 else cl[i]
            else:
                kkt[m + j, i - p] = 1.0
                kkt[i - p, m + j] = 1.0
                rhs[m + j] = hi[i - p] if side[i] > 0 else lo[i - p]
        solution = np.empty(size)
        if not _gauss_solve(kkt, rhs, solution):  # dependent active rows: drop the weakest
            weakest, smallest = -1, np.inf
            for j in range(k):
                if weight[active[j]] < smallest:
                    weakest, smallest = active[j], weight[active[j]]
            side[weakest] = 0
            continue
        worst, worst_excess = -1, 0.0
        for i in range(total):
            if i < p:
                value = 0.0
                for s in range(m):
                    value += C[i, s] * solution[s]
                low, high = cl[i], cu[i]
            else:
                value = solution[i - p]
                low, high = lo[i - p], hi[i - p]
            values[i] = value
            if side[i] != 0:
                continue
            tolerance = 1e-10 * (1.0 + abs(value))
            excess = max(low - tolerance - value, value - high - tolerance)
            if excess > worst_excess:
                worst, worst_excess = i, excess
        if worst >= 0:
            side[worst] = 1 if values[worst] > (cu[worst] if worst < p else hi[worst - p]) else -1
            weight[worst] = np.inf  # the one just found violated is kept over the guesses
            continue
        largest, wrong, most_wrong = 0.0, -1, 0.0
        for j in range(k):
            largest = max(largest, abs(solution[m + j]))
        for j in range(k):
            signed = solution[m + j] * side[active[j]]
            if signed < -1e-9 * (1.0 + largest) and signed < most_wrong:
                wrong, most_wrong = active[j], signed
        if wrong >= 0:
            side[wrong] = 0
            continue
        for s in range(m):
            x[s] = min(max(solution[s], lo[s]), hi[s])
        return True
    return False
