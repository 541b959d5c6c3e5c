"""The solver's sequential loops compiled with numba, for systems whose f compiles too.

A roll-out, the sweep's forward pass (13)-(14) with one input, and the proximal forward
pass with its gains all advance the discrete map one knot at a time; from Python each
knot costs several microseconds of interpreter overhead, which is what limits CII's
preparation in real time. For a system with a `SymbolicVectorField` (Expression
support), this module writes f's expressions and those three loops as one Python
module, compiles it with numba (``nopython``, ``nogil``: a compiled loop also leaves
the interpreter to the simulation while it runs) and keeps it in a cache directory,
so that a second process loads the machine code instead of compiling again (a few
seconds the first time per distinct system).

The arithmetic is that of the Python loops, operation for operation, on IEEE doubles
without fast-math, so the results agree to rounding (tested). Anything that fails to
compile leaves the Python loops in use, with a warning.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.util
import os
import pathlib
import stat
import sys
import warnings

import numpy as np

from cofc_drake.files import write_text_atomically

CACHE_ENV = "COFC_DRAKE_CACHE"
"""Environment variable naming the cache directory (default ~/.cache/cofc-drake)."""
PACKAGE_CACHE = pathlib.Path(__file__).parent / "__pycache__"
"""Where numba keeps the package's own kernels (`compiled_qp`, `multibody_kernels`)."""

_VERSION = "3"  # part of the module's hash: a change of the template recompiles
_DEPENDENCIES = ("compiled_qp.py", "multibody_kernels.py")  # what compiled modules call

_HEADER = '''"""Compiled by cofc_drake.compiled for one vector field; safe to delete."""
import math

import numpy as np
from numba import njit

sin, cos, tan, asin, acos = math.sin, math.cos, math.tan, math.asin, math.acos
atan, atan2, sinh, cosh, tanh = math.atan, math.atan2, math.sinh, math.cosh, math.tanh
exp, log, sqrt, ceil, floor = math.exp, math.log, math.sqrt, math.ceil, math.floor

from cofc_drake.compiled_qp import box_qp, cholesky, cholesky_solve
{preamble}


@njit(cache=True, nogil=True)
def if_then_else(condition, a, b):
    return a if condition else b


@njit(cache=True, nogil=True)
def field(X, U, T, out):
{assignments}


@njit(cache=True, nogil=True)
def step(x, u, t, h, out):
{step}


@njit(cache=True, nogil=True)
def rollout(x0, u, t0, h):
    x = np.empty((u.shape[0] + 1, x0.shape[0]))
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
    num, n, m = plan_u.shape[0], plan_x.shape[1], plan_u.shape[1]
    x = np.empty_like(plan_x)
    u = np.empty_like(plan_u)
    x[0] = plan_x[0]
    dx = np.empty(n)
    du = np.empty(m)
    linear = np.empty(m)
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
            if not box_qp(shifted[k], linear, lower[k], upper[k], du):
                return x, u, largest, False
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
    num, n = a.shape[0], a.shape[1]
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
                for l in range(n):
                    value += R[k + 1, i, l] * a[k, l, j]
                ra[i, j] = value
        for i in range(n):  # A' (R A): the upper triangle, mirrored (and l_xx's symmetric part)
            for j in range(i, n):
                value = 0.0
                for l in range(n):
                    value += a[k, l, i] * ra[l, j]
                value += 0.5 * (lxx[k, i, j] + lxx[k, j, i])
                R[k, i, j] = value
                R[k, j, i] = value
            value = 0.0
            for l in range(n):
                value += a[k, l, i] * r[k + 1, l]
            r[k, i] = lx[k, i] + value
    return R, r


@njit(cache=True, nogil=True)
def gains_rollout(plan_x, plan_u, du, gains, a, b, alpha, u_min, u_max, t0, h):
    """The proximal forward pass: u_k = clip(u*_k + alpha du_k + K_k (x_k - x*_k - dx^lin_k)),
    dx^lin_{k+1} = A_k dx^lin_k + alpha B_k du_k."""
    num, n = plan_u.shape[0], plan_x.shape[1]
    m = plan_u.shape[1]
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
            for l in range(n):
                value += a[k, i, l] * predicted[l]
            for j in range(m):
                value += alpha * (b[k, i, j] * du[k, j])
            following[i] = value
        predicted[:] = following
    return x, u
{extra}
'''

_RK4 = '''    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    point = np.empty(n)
    half = 0.5 * h
    field(x, u, t, k1)
    for i in range(n):
        point[i] = x[i] + half * k1[i]
    field(point, u, t + half, k2)
    for i in range(n):
        point[i] = x[i] + half * k2[i]
    field(point, u, t + half, k3)
    for i in range(n):
        point[i] = x[i] + h * k3[i]
    field(point, u, t + h, k4)
    sixth = h / 6.0
    for i in range(n):
        out[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])'''

_SEMI_IMPLICIT = '''    n = x.shape[0]
    nq = n // 2
    xdot = np.empty(n)
    field(x, u, t, xdot)
    for i in range(nq, n):
        out[i] = x[i] + h * xdot[i]
    for i in range(nq):
        out[i] = x[i] + h * out[nq + i]'''


def cache_directory() -> pathlib.Path:
    """Where compiled modules live: $COFC_DRAKE_CACHE/compiled or ~/.cache/cofc-drake/compiled."""
    root = os.environ.get(CACHE_ENV) or pathlib.Path.home() / ".cache" / "cofc-drake"
    return pathlib.Path(root) / "compiled"


def require_private(directory: pathlib.Path) -> None:
    """PermissionError unless `directory` and what numba keeps in it (``__pycache__``) are
    owned by this user and writable by no one else.

    numba reads its cache index with pickle, and the compiled modules are Python source
    that is imported: whoever can write there can run code as the user who loads them.
    """
    for path in (directory, directory / "__pycache__"):
        try:
            status = path.lstat()
        except FileNotFoundError:
            continue
        problem = None
        if stat.S_ISLNK(status.st_mode) or not stat.S_ISDIR(status.st_mode):
            problem = "is not a plain directory"
        elif status.st_uid != os.getuid():
            problem = f"belongs to user id {status.st_uid}, not to this user ({os.getuid()})"
        elif status.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            problem = f"is writable by others (mode {stat.S_IMODE(status.st_mode):o})"
        if problem:
            raise PermissionError(
                f"refusing the compiled-kernel cache {path}: it {problem}, and a file planted there "
                f"would run as you (numba's cache is read with pickle); `chmod go-w {path}`, or set "
                f"{CACHE_ENV} to a directory of your own")


@contextlib.contextmanager
def interrupted_writes_removed(*directories: pathlib.Path):
    """Removes the temporary files numba leaves in `directories` when a compile is
    interrupted (its writer cleans up after an Exception, not after a KeyboardInterrupt);
    only files that appeared while the block ran are touched."""
    def temporaries():
        return {path for directory in directories if directory.is_dir() for path in directory.glob("*.tmp.*")}

    before = temporaries()
    try:
        yield
    except BaseException:
        for path in temporaries() - before:
            path.unlink(missing_ok=True)
        raise


@dataclasses.dataclass(frozen=True)
class FieldSource:
    """f as Python source for numba: `body` fills ``out`` (n,) from ``X`` (n,), ``U`` (m,),
    ``T`` in ``field(X, U, T, out)``; `preamble` holds what it needs at module level;
    `extra` more kernels (``field_jacobian(X, U, T, out, jac)`` enables
    ``steps_and_jacobians``, the batch derivatives of semi-implicit Euler)."""

    body: str
    num_states: int
    preamble: str = ""
    extra: str = ""

    @classmethod
    def of_expressions(cls, f_texts: list[str]) -> FieldSource:
        """f's expressions in X[i], U[j], T (`SymbolicVectorField.f_texts`)."""
        return cls("\n".join(f"    out[{i}] = {text}" for i, text in enumerate(f_texts)), len(f_texts))


STEPS_AND_JACOBIANS = '''

@njit(cache=True, nogil=True)
def steps_and_jacobians(x, u, t, h):
    """Semi-implicit Euler for K points: x_next (K, n), A (K, n, n), B (K, n, m), from
    f's Jacobian [f_x, f_u]: v+ = v + h a, q+ = q + h v+."""
    num, n, m = x.shape[0], x.shape[1], u.shape[1]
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
def _euler_step_and_jacobian(x, xdot, jac, h, x_next, a, b):
    """Semi-implicit Euler from x with f(x) = xdot and [f_x, f_u] = jac: x_next, A, B."""
    n, m = x.shape[0], b.shape[1]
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
    num, n, m = u.shape[0], x0.shape[0], u.shape[1]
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
    m = hess.shape[0]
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
    n, m = x.shape[1], u.shape[1]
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
def _cqp_coefficients(a, b, R, r, hw, lu, floor, hess, gain, grad):
    """The cQP (13) of every knot: H = floor(h W + B' R+ B), G = B' R+ A, g = l_u + B' r+."""
    num, n, m = a.shape[0], a.shape[1], b.shape[2]
    rb = np.empty((n, m))
    raw = np.empty((m, m))
    scratch = np.empty((2, m, m))
    for k in range(num):
        following = R[k + 1]
        for i in range(n):
            for j in range(m):
                value = 0.0
                for l in range(n):
                    value += following[i, l] * b[k, l, j]
                rb[i, j] = value
        for i in range(m):
            for j in range(m):
                value = hw[i, j]
                for l in range(n):
                    value += b[k, l, i] * rb[l, j]
                raw[i, j] = value
            for j in range(n):
                value = 0.0
                for l in range(n):
                    value += rb[l, i] * a[k, l, j]
                gain[k, i, j] = value
            value = lu[k, i]
            for l in range(n):
                value += b[k, l, i] * r[k + 1, l]
            grad[k, i] = value
        _floored(raw, floor, hess[k], scratch)


@njit(cache=True, nogil=True)
def _feedforward_and_feedback(hess, gain, grad, mu, shifted, open_loop, closed_loop):
    """Per knot (H + mu I), and the unconstrained step's parts -(H + mu I)^-1 g and
    -(H + mu I)^-1 G (one Cholesky factor, all n + 1 right-hand sides in one sweep); False
    if a shifted H is not positive definite."""
    num, m, n = gain.shape[0], gain.shape[1], gain.shape[2]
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
                for l in range(i):
                    value -= factor[i, l] * rhs[l, c]
                rhs[i, c] = value / pivot
        for i in range(m - 1, -1, -1):  # L' z = y
            pivot = factor[i, i]
            for c in range(n + 1):
                value = rhs[i, c]
                for l in range(i + 1, m):
                    value -= factor[l, i] * rhs[l, c]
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
    num, m = u_plan.shape[0], u_plan.shape[1]
    n = x_measured.shape[0]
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
    R, r = value_recursion(a, lxx, lx, phi_xx, phi_x)
    hess = np.empty((num, m, m))
    gain = np.empty((num, m, n))
    grad = np.empty((num, m))
    _cqp_coefficients(a, b, R, r, hw, lu, floor, hess, gain, grad)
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
'''
"""Appended to a `FieldSource.extra` that defines ``field_jacobian``."""


def module_source(field: FieldSource | list[str], integrator: str) -> str:
    """The module for f (a `FieldSource`, or f's expressions in X[i], U[j], T) and
    `integrator` ("rk4" or "semi_implicit_euler")."""
    if not isinstance(field, FieldSource):
        field = FieldSource.of_expressions(field)
    step = {"rk4": _RK4, "semi_implicit_euler": _SEMI_IMPLICIT}[integrator]
    return (_HEADER.replace("{preamble}", field.preamble).replace("{assignments}", field.body)
            .replace("{step}", step).replace("{extra}", field.extra))


_LOADED: dict[str, object] = {}


def _array(values) -> np.ndarray:
    """A C-contiguous, writable float64 array: the one layout the loops are compiled for
    (another would make numba compile again, mid-run)."""
    if isinstance(values, np.ndarray) and values.dtype == np.float64 and values.flags.c_contiguous \
            and values.flags.writeable:
        return values
    return np.require(values, dtype=np.float64, requirements=["C", "W"])


class CompiledLoops:
    """The compiled module's loops, taking any float arrays (each passed to the machine
    code as a C-contiguous float64 array)."""

    def __init__(self, module):
        self._module = module

    def step(self, x, u, t: float, h: float) -> np.ndarray:
        out = np.empty(len(x))
        self._module.step(_array(x), _array(u), float(t), float(h), out)
        return out

    def rollout(self, x0, u, t0: float, h: float) -> np.ndarray:
        return self._module.rollout(_array(x0), _array(u), float(t0), float(h))

    def sweep_forward_single_input(self, plan_x, plan_u, gain, gradient, curvature, low, high,
                                   u_low: float, u_high: float, t0: float, h: float):
        return self._module.sweep_forward_single_input(
            _array(plan_x), _array(plan_u), _array(gain), _array(gradient), _array(curvature),
            _array(low), _array(high), float(u_low), float(u_high), float(t0), float(h))

    def sweep_forward(self, plan_x, plan_u, open_loop, closed_loop, shifted, gain, gradient, lower, upper,
                      u_min, u_max, t0: float, h: float):
        return self._module.sweep_forward(
            _array(plan_x), _array(plan_u), _array(open_loop), _array(closed_loop), _array(shifted),
            _array(gain), _array(gradient), _array(lower), _array(upper), _array(u_min), _array(u_max),
            float(t0), float(h))

    @property
    def has_jacobians(self) -> bool:
        """Whether `steps_and_jacobians` is compiled (a field with its own Jacobian)."""
        return hasattr(self._module, "steps_and_jacobians")

    def steps_and_jacobians(self, x, u, t, h: float):
        return self._module.steps_and_jacobians(_array(x), _array(u), _array(t), float(h))

    def sweep_iteration(self, x_measured, u_measured, u_plan, t0: float, h: float, q, x_ref, w, u_ref,
                        big_r, small_r, x_bar, floor: float, mu: float, factor: float, mu_min: float,
                        mu_max: float, rounding: float, u_min, u_max):
        arrays = [_array(v) for v in (x_measured, u_measured, u_plan)]
        costs = [_array(v) for v in (q, x_ref, w, u_ref, big_r, small_r, x_bar)]
        return self._module.sweep_iteration(*arrays, float(t0), float(h), *costs, float(floor), float(mu),
                                            float(factor), float(mu_min), float(mu_max), float(rounding),
                                            _array(u_min), _array(u_max))

    def value_recursion(self, a, lxx, lx, R_end, r_end):
        return self._module.value_recursion(_array(a), _array(lxx), _array(lx), _array(R_end), _array(r_end))

    def gains_rollout(self, plan_x, plan_u, du, gains, a, b, alpha: float, u_min, u_max,
                      t0: float, h: float):
        return self._module.gains_rollout(
            _array(plan_x), _array(plan_u), _array(du), _array(gains), _array(a), _array(b),
            float(alpha), _array(u_min), _array(u_max), float(t0), float(h))


def _warm_up(module, n: int, m: int) -> None:
    """Compiles (or loads) every kernel for float64 arrays by calling it on zeros."""
    x, u = np.zeros((3, n)), np.zeros((2, m))
    module.step(x[0], u[0], 0.0, 0.01)  # on its own too, as Python calls it (not only inlined)
    module.rollout(x[0], u, 0.0, 0.01)
    if m == 1:
        module.sweep_forward_single_input(x, u, np.zeros((2, n)), np.zeros(2), np.ones(2), -np.ones(2),
                                          np.ones(2), -1.0, 1.0, 0.0, 0.01)
    module.gains_rollout(x, u, u, np.zeros((2, m, n)), np.zeros((2, n, n)), np.zeros((2, n, m)), 1.0,
                         -np.ones(m), np.ones(m), 0.0, 0.01)
    module.value_recursion(np.zeros((2, n, n)), np.zeros((2, n, n)), np.zeros((2, n)), np.eye(n), np.zeros(n))
    if m > 1:
        eye = np.broadcast_to(np.eye(m), (2, m, m)).copy()
        module.sweep_forward(x, u, np.full((2, m), 2.0), np.zeros((2, m, n)), eye, np.zeros((2, m, n)),
                             -2.0 * np.ones((2, m)), -np.ones((2, m)), np.ones((2, m)), -np.ones(m),
                             np.ones(m),
                             0.0, 0.01)
    if module.has_jacobians:
        module.steps_and_jacobians(x[:2] + 0.1, u, np.zeros(2), 0.01)
        zero_n, zero_m = np.zeros(n), np.zeros(m)
        module.sweep_iteration(zero_n, zero_m, u, 0.01, 0.01, np.eye(n), zero_n, np.eye(m), zero_m, np.eye(n),
                               zero_n, zero_n, 1e-6, 1e-6, 4.0, 1e-9, 1e6, 1e-12, -np.ones(m), np.ones(m))


def load_kernels(field: FieldSource | list[str], integrator: str, num_inputs: int) -> CompiledLoops | None:
    """The loops of `module_source`, compiled (or loaded from the cache) and run once on
    zeros here, or None, with a warning, when numba cannot compile them."""
    if not isinstance(field, FieldSource):
        field = FieldSource.of_expressions(field)
    source = module_source(field, integrator)
    # numba's cache does not see a change in the functions a module calls: the kernels'
    # own sources are part of the name, so that a new version compiles afresh
    here = pathlib.Path(__file__).parent
    dependencies = "".join((here / name).read_text() for name in _DEPENDENCIES)
    digest = hashlib.sha256((_VERSION + source + dependencies).encode()).hexdigest()[:20]
    if digest in _LOADED:
        return _LOADED[digest]
    name = f"cofc_drake_compiled_{digest}"
    directory = cache_directory()
    try:
        require_private(directory)
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        path = directory / f"{name}.py"
        if not path.exists() or path.read_text() != source:
            write_text_atomically(path, source)
        with interrupted_writes_removed(directory / "__pycache__", PACKAGE_CACHE):
            spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module  # numba's cache locates functions through their module
            spec.loader.exec_module(module)
            module = CompiledLoops(module)
            _warm_up(module, field.num_states, num_inputs)
    except Exception as error:  # no numba, an unwritable cache, an expression numba rejects
        warnings.warn(f"the compiled loops are not available ({type(error).__name__}: {error}); "
                      "using the Python loops", RuntimeWarning, stacklevel=2)
        module = None
    _LOADED[digest] = module
    return module
