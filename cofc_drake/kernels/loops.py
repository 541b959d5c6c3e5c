"""The solver's sequential loops, written once, compiled for each plant with numba.

A roll-out, the forward passes (the sweep's (13)-(14) and the proximal method's), the
value recursion (11)-(12) and, for plants with compiled Jacobians, the derivatives
along a trajectory and one whole iteration of the sweep (CII's preparation) advance
the discrete map one knot at a time; from Python each knot costs microseconds of
interpreter overhead. They call the plant's ``step`` (`cofc_drake.kernels.integrators`
on its ``field``) and ``field_jacobian``, imported here from the stubs of
`cofc_drake.kernels.plant`: `cofc_drake.kernels.compiler` writes one module per plant,
its own ``field`` followed by the integrators and this file with that import left out,
and compiles it (``nopython``, ``nogil``: a loop also leaves the interpreter to the
simulation while it runs). The arithmetic is that of the numpy loops in
`cofc_drake.kernels.python`, operation for operation, without fast-math, so the two
agree to rounding (``tests/test_compiled.py``).
"""

import math

import numpy as np
from numba import carray, njit

from cofc_drake.kernels.plant import field_jacobian, inputs, states, step  # a compiled module defines them
from cofc_drake.kernels.qp import box_qp_after, cholesky
from cofc_drake.kernels.signals import (
    compare_and_swap,
    float_pointer,
    int_pointer,
    monotonic_ns,
    post,
    raise_signal,
    wait_while,
    wait_while_for,
)


@njit(cache=True, nogil=True)
def rollout(x0, u, t0, h):
    x = np.empty((u.shape[0] + 1, states(x0.shape[0])))
    x[0] = x0
    for k in range(u.shape[0]):
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
    return x


@njit(cache=True, nogil=True)
def sweep_forward_single_input(plan_x, plan_u, gain, gradient, curvature, low, high, u_low, u_high, t0, h):
    """The m = 1 forward pass of `SuccessiveApproximationSolver.forward`; returns
    (x, u, max |du|, finite)."""
    num = plan_u.shape[0]
    x = np.empty_like(plan_x)
    u = np.empty_like(plan_u)
    x[0] = plan_x[0]
    largest = 0.0
    for k in range(num):
        b = 0.0
        for i in range(x.shape[1]):
            b += gain[k, i] * (x[k, i] - plan_x[k, i])
        b += gradient[k]
        du = min(max(-b / curvature[k], low[k]), high[k])
        u[k, 0] = min(max(plan_u[k, 0] + du, u_low), u_high)
        largest = max(largest, abs(du))
        if not math.isfinite(du):
            return x, u, largest, False
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
    return x, u, largest, True


@njit(cache=True, nogil=True)
def sweep_forward(plan_x, plan_u, open_loop, closed_loop, shifted, gain, gradient, lower, upper,
                  u_min, u_max, t0, h):
    """The m > 1 forward pass of `SuccessiveApproximationSolver.forward`: du = open_loop +
    closed_loop dx unless it leaves the box, else the box QP; returns (x, u, max |du|, ok),
    ok False when a value is not finite or a QP did not pass its KKT check."""
    num, n, m = plan_u.shape[0], states(plan_x.shape[1]), inputs(plan_u.shape[1])
    x = np.empty_like(plan_x)
    u = np.empty_like(plan_u)
    x[0] = plan_x[0]
    dx = np.empty(n)
    du = np.empty(m)
    linear = np.empty(m)
    working = np.zeros(m, dtype=np.int64)  # the last QP's active set, the next one's start
    warm = False
    largest = 0.0
    for k in range(num):
        for i in range(n):
            dx[i] = x[k, i] - plan_x[k, i]
        outside = False
        for j in range(m):
            value = open_loop[k, j]
            for i in range(n):
                value += closed_loop[k, j, i] * dx[i]
            du[j] = value
            outside = outside or value < lower[k, j] or value > upper[k, j]
        if outside:
            for j in range(m):
                value = gradient[k, j]
                for i in range(n):
                    value += gain[k, j, i] * dx[i]
                linear[j] = value
            if not box_qp_after(shifted[k], linear, lower[k], upper[k], du, working, warm):
                return x, u, largest, False
            warm = True
        for j in range(m):
            u[k, j] = min(max(plan_u[k, j] + du[j], u_min[j]), u_max[j])
            largest = max(largest, abs(du[j]))
            if not math.isfinite(du[j]):
                return x, u, largest, False
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
    for i in range(n):
        if not math.isfinite(x[num, i]):
            return x, u, largest, False
    return x, u, largest, True


@njit(cache=True, nogil=True)
def value_recursion(a, lxx, lx, R_end, r_end):
    """(11)-(12): R_k = l_xx,k + A_k' R_{k+1} A_k, r_k = l_x,k + A_k' r_{k+1}, symmetrised."""
    num, n = a.shape[0], states(a.shape[1])
    R = np.empty((num + 1, n, n))
    r = np.empty((num + 1, n))
    R[num] = R_end
    r[num] = r_end
    ra = np.empty((n, n))
    for i in range(n):  # R_end symmetrised
        for j in range(i + 1, n):
            mean = 0.5 * (R[num, i, j] + R[num, j, i])
            R[num, i, j] = mean
            R[num, j, i] = mean
    for k in range(num - 1, -1, -1):
        for i in range(n):
            for j in range(n):
                value = 0.0
                for s in range(n):
                    value += R[k + 1, i, s] * a[k, s, j]
                ra[i, j] = value
        for i in range(n):  # A' (R A): the upper triangle, mirrored (and l_xx's symmetric part)
            for j in range(i, n):
                value = 0.0
                for s in range(n):
                    value += a[k, s, i] * ra[s, j]
                value += 0.5 * (lxx[k, i, j] + lxx[k, j, i])
                R[k, i, j] = value
                R[k, j, i] = value
            value = 0.0
            for s in range(n):
                value += a[k, s, i] * r[k + 1, s]
            r[k, i] = lx[k, i] + value
    return R, r


@njit(cache=True, nogil=True)
def gains_rollout(plan_x, plan_u, du, gains, a, b, alpha, u_min, u_max, t0, h):
    """The proximal forward pass: u_k = clip(u*_k + alpha du_k + K_k (x_k - x*_k - dx^lin_k)),
    dx^lin_{k+1} = A_k dx^lin_k + alpha B_k du_k."""
    num, n = plan_u.shape[0], states(plan_x.shape[1])
    m = inputs(plan_u.shape[1])
    x = np.empty_like(plan_x)
    u = np.empty_like(plan_u)
    x[0] = plan_x[0]
    predicted = np.zeros(n)
    following = np.empty(n)
    deviation = np.empty(n)
    for k in range(num):
        for i in range(n):
            deviation[i] = x[k, i] - plan_x[k, i] - predicted[i]
        for j in range(m):
            value = 0.0
            for i in range(n):
                value += gains[k, j, i] * deviation[i]
            value = plan_u[k, j] + alpha * du[k, j] + value
            u[k, j] = min(max(value, u_min[j]), u_max[j])
        step(x[k], u[k], t0 + k * h, h, x[k + 1])
        for i in range(n):
            value = 0.0
            for s in range(n):
                value += a[k, i, s] * predicted[s]
            for j in range(m):
                value += alpha * (b[k, i, j] * du[k, j])
            following[i] = value
        predicted[:] = following
    return x, u
@njit(cache=True, nogil=True)
def steps_and_jacobians(x, u, t, h):
    """Semi-implicit Euler for K points: x_next (K, n), A (K, n, n), B (K, n, m), from
    f's Jacobian [f_x, f_u]: v+ = v + h a, q+ = q + h v+."""
    num, n, m = x.shape[0], states(x.shape[1]), inputs(u.shape[1])
    x_next = np.empty((num, n))
    a = np.empty((num, n, n))
    b = np.empty((num, n, m))
    xdot = np.empty(n)
    jac = np.empty((n, n + m))
    for k in range(num):
        field_jacobian(x[k], u[k], t[k], xdot, jac)
        _euler_step_and_jacobian(x[k], xdot, jac, h, x_next[k], a[k], b[k])
    return x_next, a, b


@njit(cache=True, nogil=True)
def rk4_steps_and_jacobians(x, u, t, h):
    """Classical Runge-Kutta 4 for K points: x_next (K, n), A (K, n, n), B (K, n, m), each
    stage's derivative d(k_s)/d(x, u) chained from f's Jacobian [f_x, f_u] at its point."""
    num, n, m = x.shape[0], states(x.shape[1]), inputs(u.shape[1])
    width = n + m
    x_next = np.empty((num, n))
    a = np.empty((num, n, n))
    b = np.empty((num, n, m))
    k = np.empty(n)
    jac = np.empty((n, width))
    point = np.empty(n)
    d_point = np.empty((n, width))  # d(point)/d(x, u) of the stage's point
    dk = np.empty((n, width))
    k_sum = np.empty(n)
    dk_sum = np.empty((n, width))
    for p in range(num):
        for i in range(n):
            point[i] = x[p, i]
            k_sum[i] = 0.0
            for j in range(width):
                d_point[i, j] = 1.0 if i == j else 0.0
                dk_sum[i, j] = 0.0
        for stage in range(4):
            weight = 1.0 if stage == 0 or stage == 3 else 2.0
            offset = 0.0 if stage == 0 else (1.0 if stage == 3 else 0.5)
            field_jacobian(point, u[p], t[p] + offset * h, k, jac)
            for i in range(n):  # dk = f_x d_point + [0, f_u]
                for j in range(width):
                    value = jac[i, j] if j >= n else 0.0
                    for c in range(n):
                        value += jac[i, c] * d_point[c, j]
                    dk[i, j] = value
                k_sum[i] += weight * k[i]
                for j in range(width):
                    dk_sum[i, j] += weight * dk[i, j]
            if stage < 3:
                scale = h if stage == 2 else 0.5 * h
                for i in range(n):
                    point[i] = x[p, i] + scale * k[i]
                    for j in range(width):
                        d_point[i, j] = (1.0 if i == j else 0.0) + scale * dk[i, j]
        sixth = h / 6.0
        for i in range(n):
            x_next[p, i] = x[p, i] + sixth * k_sum[i]
            for j in range(n):
                a[p, i, j] = (1.0 if i == j else 0.0) + sixth * dk_sum[i, j]
            for j in range(m):
                b[p, i, j] = sixth * dk_sum[i, n + j]
    return x_next, a, b


@njit(cache=True, nogil=True)
def _euler_step_and_jacobian(x, xdot, jac, h, x_next, a, b):
    """Semi-implicit Euler from x with f(x) = xdot and [f_x, f_u] = jac: x_next, A, B."""
    n, m = states(x.shape[0]), inputs(b.shape[1])
    nq = n // 2
    for i in range(nq, n):
        x_next[i] = x[i] + h * xdot[i]
        for j in range(n):
            a[i, j] = h * jac[i, j] + (1.0 if i == j else 0.0)
        for j in range(m):
            b[i, j] = h * jac[i, n + j]
    for i in range(nq):
        x_next[i] = x[i] + h * x_next[nq + i]
        for j in range(n):
            a[i, j] = h * a[nq + i, j] + (1.0 if i == j else 0.0)
        for j in range(m):
            b[i, j] = h * b[nq + i, j]


@njit(cache=True, nogil=True)
def rollout_and_jacobians(x0, u, t0, h):
    """The roll-out of semi-implicit Euler from x0 under u, x (K + 1, n), with A (K, n, n)
    and B (K, n, m) along it: `steps_and_jacobians` at the points it reaches, in one pass."""
    num, n, m = u.shape[0], states(x0.shape[0]), inputs(u.shape[1])
    x = np.empty((num + 1, n))
    a = np.empty((num, n, n))
    b = np.empty((num, n, m))
    x[0] = x0
    xdot = np.empty(n)
    jac = np.empty((n, n + m))
    for k in range(num):
        field_jacobian(x[k], u[k], t0 + k * h, xdot, jac)
        _euler_step_and_jacobian(x[k], xdot, jac, h, x[k + 1], a[k], b[k])
    return x, a, b


@njit(cache=True, nogil=True)
def _floored(hess, floor, out, scratch):
    """out = H symmetrised, + tau I with the least tau >= 0 that makes lambda_min >= floor
    (`scratch` (2, m, m))."""
    m = inputs(hess.shape[0])
    for i in range(m):
        for j in range(m):
            out[i, j] = 0.5 * (hess[i, j] + hess[j, i])
            scratch[0, i, j] = out[i, j] - (floor if i == j else 0.0)
    if cholesky(scratch[0], scratch[1]):  # the common case: no eigenvalues needed
        return
    smallest = np.linalg.eigvalsh(out)[0]
    for i in range(m):
        out[i, i] += max(0.0, floor - smallest)


@njit(cache=True, nogil=True)
def _quadratic(weight, e):
    """e' W e."""
    total = 0.0
    for i in range(e.shape[0]):
        row = 0.0
        for j in range(e.shape[0]):
            row += weight[i, j] * e[j]
        total += e[i] * row
    return total


@njit(cache=True, nogil=True)
def _cost(x, u, h, q, x_ref, w, u_ref, big_r, small_r, x_bar):
    """h sum 1/2 (|x_k - x_ref|_Q^2 + |u_k - u_ref|_W^2) + r'(x_N - x_bar) + 1/2 |x_N - x_bar|_R^2."""
    n, m = states(x.shape[1]), inputs(u.shape[1])
    ex, eu = np.empty(n), np.empty(m)
    total = 0.0
    for k in range(u.shape[0]):
        for i in range(n):
            ex[i] = x[k, i] - x_ref[i]
        for j in range(m):
            eu[j] = u[k, j] - u_ref[j]
        total += h * 0.5 * (_quadratic(q, ex) + _quadratic(w, eu))
    linear = 0.0
    for i in range(n):
        ex[i] = x[x.shape[0] - 1, i] - x_bar[i]
        linear += small_r[i] * ex[i]
    return total + linear + 0.5 * _quadratic(big_r, ex)


@njit(cache=True, nogil=True)
def semi_implicit_backward(a, b, lxx, lx, phi_xx, phi_x, hw, lu, h, floor):
    """(11)-(13) of a semi-implicit Euler map, read from the rows of v+ alone: R, r of
    `value_recursion` and the cQPs H = floor(h W + B' R+ B) (`_floored`), G = B' R+ A,
    g = l_u + B' r+ of every knot.

    With x = [q; v], A = E + c L and B = c B_v, where L, B_v are the rows of v+ in A, B,
    E = diag(1, 0) and c = [h 1; 1] (q+ = q + h v+). With P = R+ c and S = c' R+ c:
    A' R+ A = E' R+ E + T + T' + L' S L, T = E' P L (the rows of q only);
    A' r+ = E' r+ + L' c' r+; H = floor(h W + B_v' S B_v); G = B_v' (S L + P' E);
    g = l_u + B_v' c' r+. About half the products of the dense forms."""
    num, n, m = a.shape[0], states(a.shape[1]), inputs(b.shape[2])
    nq = n // 2
    R = np.empty((num + 1, n, n))
    r = np.empty((num + 1, n))
    hess = np.empty((num, m, m))
    gain = np.empty((num, m, n))
    grad = np.empty((num, m))
    for i in range(n):
        r[num, i] = phi_x[i]
        for j in range(n):
            R[num, i, j] = 0.5 * (phi_xx[i, j] + phi_xx[j, i])
    low = np.empty((nq, n))  # L
    low_b = np.empty((nq, m))  # B_v
    rc = np.empty((n, nq))  # P = R+ c
    s = np.empty((nq, nq))  # S = c' R+ c
    cr = np.empty(nq)  # c' r+
    sl = np.empty((nq, n))  # S L
    t = np.empty((nq, n))  # P_q L, the rows of q of E' P L
    sb = np.empty((nq, m))  # S B_v
    raw = np.empty((m, m))
    scratch = np.empty((2, m, m))
    for k in range(num - 1, -1, -1):
        following, r_next, out = R[k + 1], r[k + 1], R[k]
        for q in range(nq):
            for j in range(n):
                low[q, j] = a[k, nq + q, j]
            for j in range(m):
                low_b[q, j] = b[k, nq + q, j]
        for i in range(n):
            for j in range(nq):
                rc[i, j] = h * following[i, j] + following[i, nq + j]
        for i in range(nq):
            cr[i] = h * r_next[i] + r_next[nq + i]
            for j in range(nq):
                s[i, j] = h * rc[i, j] + rc[nq + i, j]
        for i in range(nq):
            for j in range(n):
                sl[i, j] = 0.0
                t[i, j] = 0.0
            for q in range(nq):
                s_iq, p_iq = s[i, q], rc[i, q]
                for j in range(n):
                    sl[i, j] += s_iq * low[q, j]
                    t[i, j] += p_iq * low[q, j]
        for i in range(n):  # the upper triangle of L' S L, then the rest, mirrored
            for j in range(i, n):
                out[i, j] = 0.0
        for q in range(nq):
            for i in range(n):
                l_qi = low[q, i]
                for j in range(i, n):
                    out[i, j] += l_qi * sl[q, j]
        for i in range(n):
            for j in range(i, n):
                value = out[i, j] + 0.5 * (lxx[k, i, j] + lxx[k, j, i])
                if i < nq:
                    value += t[i, j]
                    if j < nq:
                        value += following[i, j]
                if j < nq:
                    value += t[j, i]
                out[i, j] = value
                out[j, i] = value
            value = lx[k, i] + (r_next[i] if i < nq else 0.0)
            for q in range(nq):
                value += low[q, i] * cr[q]
            r[k, i] = value
        for i in range(nq):
            for j in range(m):
                value = 0.0
                for q in range(nq):
                    value += s[i, q] * low_b[q, j]
                sb[i, j] = value
        for i in range(m):
            for j in range(m):
                value = hw[i, j]
                for q in range(nq):
                    value += low_b[q, i] * sb[q, j]
                raw[i, j] = value
            gk = gain[k, i]
            for j in range(n):
                gk[j] = 0.0
            for q in range(nq):
                b_qi = low_b[q, i]
                for j in range(n):
                    gk[j] += b_qi * sl[q, j]
                for j in range(nq):
                    gk[j] += b_qi * rc[j, q]
            value = lu[k, i]
            for q in range(nq):
                value += low_b[q, i] * cr[q]
            grad[k, i] = value
        _floored(raw, floor, hess[k], scratch)
    return R, r, hess, gain, grad


@njit(cache=True, nogil=True)
def _feedforward_and_feedback(hess, gain, grad, mu, shifted, open_loop, closed_loop):
    """Per knot (H + mu I), and the unconstrained step's parts -(H + mu I)^-1 g and
    -(H + mu I)^-1 G (one Cholesky factor, all n + 1 right-hand sides in one sweep); False
    if a shifted H is not positive definite."""
    num, m, n = gain.shape[0], inputs(gain.shape[1]), states(gain.shape[2])
    factor = np.empty((m, m))
    rhs = np.empty((m, n + 1))
    for k in range(num):
        for i in range(m):
            for j in range(m):
                shifted[k, i, j] = hess[k, i, j] + (mu if i == j else 0.0)
        if not cholesky(shifted[k], factor):
            return False
        for i in range(m):
            for j in range(n):
                rhs[i, j] = gain[k, i, j]
            rhs[i, n] = grad[k, i]
        for i in range(m):  # L y = rhs
            pivot = factor[i, i]
            for c in range(n + 1):
                value = rhs[i, c]
                for s in range(i):
                    value -= factor[i, s] * rhs[s, c]
                rhs[i, c] = value / pivot
        for i in range(m - 1, -1, -1):  # L' z = y
            pivot = factor[i, i]
            for c in range(n + 1):
                value = rhs[i, c]
                for s in range(i + 1, m):
                    value -= factor[s, i] * rhs[s, c]
                rhs[i, c] = value / pivot
        for i in range(m):
            for j in range(n):
                closed_loop[k, i, j] = -rhs[i, j]
            open_loop[k, i] = -rhs[i, n]
    return True


@njit(cache=True, nogil=True)
def sweep_iteration(x_measured, u_measured, u_plan, t0, h, q, x_ref, w, u_ref, big_r, small_r, x_bar,
                    floor, mu, factor, mu_min, mu_max, rounding, u_min, u_max):
    """One iteration of the sweep (11)-(14), CII's preparation, for quadratic costs: the
    step from the measured state, the roll-out under u_plan with the model (5) along it,
    the backward pass, the cQPs (13) with the Hessian floor, and forward passes with mu
    raised until the cost drops (below cost + rounding |cost|). Returns (status, x_lin,
    x, u, H, G, g, R, r, cost, mu, A, B, l_x, l_u, phi_x), x_lin the roll-out the model
    is taken along: status 1 a descent (the plan moved, its g shifted, H + mu I, mu
    lowered), 0 none (the linearised plan), -1 a value that is not finite or a cQP that
    is not positive definite (the Python path decides instead)."""
    num, m = u_plan.shape[0], inputs(u_plan.shape[1])
    n = states(x_measured.shape[0])
    x_next = np.empty(n)
    step(x_measured, u_measured, t0 - h, h, x_next)
    x, a, b = rollout_and_jacobians(x_next, u_plan, t0, h)
    hq, hw = h * q, h * w
    lx = np.empty((num, n))
    lu = np.empty((num, m))
    lxx = np.empty((num, n, n))
    for k in range(num):
        for i in range(n):
            value = 0.0
            for j in range(n):
                value += hq[i, j] * (x[k, j] - x_ref[j])
            lx[k, i] = value
        for i in range(m):
            value = 0.0
            for j in range(m):
                value += hw[i, j] * (u_plan[k, j] - u_ref[j])
            lu[k, i] = value
        lxx[k] = hq
    phi_xx = 0.5 * (big_r + big_r.T)
    phi_x = small_r + big_r @ (x[num] - x_bar)
    R, r, hess, gain, grad = semi_implicit_backward(a, b, lxx, lx, phi_xx, phi_x, hw, lu, h, floor)
    cost = _cost(x, u_plan, h, q, x_ref, w, u_ref, big_r, small_r, x_bar)
    lower = np.empty((num, m))
    upper = np.empty((num, m))
    for k in range(num):
        for j in range(m):
            lower[k, j] = u_min[j] - u_plan[k, j]
            upper[k, j] = u_max[j] - u_plan[k, j]
    open_loop = np.empty((num, m))
    closed_loop = np.empty((num, m, n))
    shifted = np.empty((num, m, m))
    bound = cost + rounding * abs(cost)
    while mu <= mu_max:
        if not _feedforward_and_feedback(hess, gain, grad, mu, shifted, open_loop, closed_loop):
            return -1, x, x, u_plan, hess, gain, grad, R, r, cost, mu, a, b, lx, lu, phi_x
        x_new, u_new, _, ok = sweep_forward(x, u_plan, open_loop, closed_loop, shifted, gain, grad, lower,
                                            upper, u_min, u_max, t0, h)
        if not ok:
            return -1, x, x, u_plan, hess, gain, grad, R, r, cost, mu, a, b, lx, lu, phi_x
        new_cost = _cost(x_new, u_new, h, q, x_ref, w, u_ref, big_r, small_r, x_bar)
        if math.isfinite(new_cost) and new_cost < bound:
            moved = np.empty((num, m))
            for k in range(num):
                for i in range(m):
                    value = grad[k, i]
                    for j in range(n):
                        value += gain[k, i, j] * (x_new[k, j] - x[k, j])
                    for j in range(m):
                        value += shifted[k, i, j] * (u_new[k, j] - u_plan[k, j])
                    moved[k, i] = value
            return (1, x, x_new, u_new, shifted, gain, moved, R, r, new_cost, max(mu / factor, mu_min), a, b,
                    lx, lu, phi_x)
        mu = max(mu * factor, mu_min)
    return 0, x, x, u_plan, hess, gain, grad, R, r, cost, mu, a, b, lx, lu, phi_x


@njit(cache=True, nogil=True)
def sweep_iteration_into(x_measured, u_measured, u_plan, t0, h, q, x_ref, w, u_ref, big_r, small_r, x_bar,
                         floor, mu, factor, mu_min, mu_max, rounding, u_min, u_max, x_lin, x, u, hess, gain,
                         grad, R, r, scalars, a, b, lx, lu, phi_x, signal):
    """`sweep_iteration` with its results written into the arrays given, in the order and
    shapes it returns them (`scalars` takes [status, cost, mu]), then `signal` raised
    (`cofc_drake.kernels.signals`): the thread that gave the arrays sees the result
    without waiting for this call to return to the interpreter. Returns the status; on
    -1 nothing is written and the signal stays down."""
    start = monotonic_ns()
    result = sweep_iteration(x_measured, u_measured, u_plan, t0, h, q, x_ref, w, u_ref, big_r, small_r,
                             x_bar, floor, mu, factor, mu_min, mu_max, rounding, u_min, u_max)
    status = result[0]
    if status < 0:
        return status
    x_lin[:] = result[1]
    x[:] = result[2]
    u[:] = result[3]
    hess[:] = result[4]
    gain[:] = result[5]
    grad[:] = result[6]
    R[:] = result[7]
    r[:] = result[8]
    scalars[0] = status
    scalars[1] = result[9]
    scalars[2] = result[10]
    a[:] = result[11]
    b[:] = result[12]
    lx[:] = result[13]
    lu[:] = result[14]
    phi_x[:] = result[15]
    raise_signal(signal, start)
    return status


@njit(cache=True, nogil=True)
def _view(address, shape):
    return carray(float_pointer(address), shape)


@njit(cache=True, nogil=True)
def serve_iterations(request, claimed, delay_ns, addresses, values, sizes, done, status, seen):
    """A worker thread's loop that never needs the interpreter: waits (asleep) until the
    int32 request[0] changes, claims that job by moving the int32 claimed[0] from the
    job's sequence number less one to it (`compare_and_swap`: of the threads serving one
    mailbox exactly one claims each job; a thread with `delay_ns` > 0 first leaves the
    job that long to the others), runs `sweep_iteration_into` on the arrays whose
    addresses `addresses` holds (the job's inputs and outputs, in its argument order, then
    its signal), with the scalars of `values` [t0, h, floor, mu, factor, mu_min, mu_max,
    rounding] and `sizes` [num, n, m], writes the status into status[0] and posts
    request[0]'s value to done[0]; returns when request[0] goes negative. It starts by
    waiting for a value other than `seen`. The caller keeps every addressed array alive
    until done[0] says so."""
    while True:
        current = wait_while(request, seen)
        if current < 0:
            return
        seen = current
        if delay_ns > 0:
            wait_while_for(claimed, current - 1, delay_ns)  # at once when it is claimed already
        if not compare_and_swap(claimed, current - 1, current):
            continue  # another thread has it (or a later job is posted: it is claimed next)
        num, n, m = sizes[0], sizes[1], sizes[2]
        ad = addresses
        result = sweep_iteration_into(
            _view(ad[0], (n,)), _view(ad[1], (m,)), _view(ad[2], (num, m)), values[0], values[1],
            _view(ad[3], (n, n)), _view(ad[4], (n,)), _view(ad[5], (m, m)), _view(ad[6], (m,)),
            _view(ad[7], (n, n)), _view(ad[8], (n,)), _view(ad[9], (n,)), values[2], values[3], values[4],
            values[5], values[6], values[7], _view(ad[10], (m,)), _view(ad[11], (m,)),
            _view(ad[12], (num + 1, n)), _view(ad[13], (num + 1, n)), _view(ad[14], (num, m)),
            _view(ad[15], (num, m, m)), _view(ad[16], (num, m, n)), _view(ad[17], (num, m)),
            _view(ad[18], (num + 1, n, n)), _view(ad[19], (num + 1, n)), _view(ad[20], (3,)),
            _view(ad[21], (num, n, n)), _view(ad[22], (num, n, m)), _view(ad[23], (num, n)),
            _view(ad[24], (num, m)), _view(ad[25], (n,)), carray(int_pointer(ad[26]), (3,)))
        status[0] = result
        post(done, current)
