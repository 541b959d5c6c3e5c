"""The solver's inner loops in numpy, for plants whose f does not compile.

A Drake system with AutoDiffXd support only (no symbolic form, no pinocchio model), or a
machine without numba, has no compiled kernels; `PythonLoops` runs the same loops for
it, with the same interface as `cofc_drake.kernels.compiler.CompiledLoops` (which
also falls back to it for what it cannot do). Whole-array numpy where the knots are
independent, one knot at a time where they are not; equal to the compiled loops to
rounding (``tests/test_compiled.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def value_recursion(a: np.ndarray, lxx: np.ndarray, lx: np.ndarray, phi_x: np.ndarray,
                    phi_xx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(11) and (12) with du = 0: R_k = l_xx,k + A_k' R_{k+1} A_k and r_k = l_x,k + A_k' r_{k+1}
    from R_K = phi_xx, r_K = phi_x; returns R (K+1, n, n), symmetrised, and r (K+1, n)."""
    num_knots, n = len(a), a.shape[1]
    R = np.empty((num_knots + 1, n, n))
    r = np.empty((num_knots + 1, n))
    R[-1], r[-1] = 0.5 * (phi_xx + phi_xx.T), phi_x
    a_t = np.swapaxes(a, 1, 2).copy()
    if np.any(lxx) or np.any(lx):
        for k in range(num_knots - 1, -1, -1):
            R[k] = lxx[k] + a_t[k] @ R[k + 1] @ a[k]
            r[k] = lx[k] + a_t[k] @ r[k + 1]
    else:  # no running state terms (both case studies): the same recursion, fewer calls
        for k in range(num_knots - 1, -1, -1):
            R[k] = a_t[k] @ R[k + 1] @ a[k]
            r[k] = a_t[k] @ r[k + 1]
    return 0.5 * (R + np.swapaxes(R, 1, 2)), r


class PythonLoops:
    """The loops on a plant's discrete map given as Python callables.

    Args:
        step: ``step(x, u, t, h) -> x_next``, the map.
        rollout: ``rollout(x0, u, t0, h) -> x (N + 1, n)``.
        steps_and_jacobians: ``(x (K, n), u (K, m), t (K,), h) -> (x_next, A, B)``.
    """

    compiled = False
    has_jacobians = False
    has_iteration = False
    """Whether `sweep_iteration` runs: only in machine code."""

    def __init__(self, *, step: Callable, rollout: Callable, steps_and_jacobians: Callable):
        self._step = step
        self._rollout = rollout
        self._steps_and_jacobians = steps_and_jacobians

    def step(self, x, u, t: float, h: float) -> np.ndarray:
        return self._step(x, u, t, h)

    def rollout(self, x0, u, t0: float, h: float) -> np.ndarray:
        return self._rollout(x0, u, t0, h)

    def steps_and_jacobians(self, x, u, t, h: float, *, integrator: str):
        return self._steps_and_jacobians(x, u, t, h)

    def sweep_iteration(self, *args, **kwargs):
        raise NotImplementedError("sweep_iteration runs compiled only (see has_iteration)")

    def sweep_iteration_into(self, *args, **kwargs):
        raise NotImplementedError("sweep_iteration_into runs compiled only (see has_iteration)")

    def value_recursion(self, a, lxx, lx, R_end, r_end):
        """(11)-(12) from R_N = `R_end`, r_N = `r_end` (`value_recursion`)."""
        return value_recursion(a, lxx, lx, r_end, R_end)

    def gains_rollout(self, plan_x, plan_u, du, gains, a, b, alpha: float, u_min, u_max,
                      t0: float, h: float):
        """The proximal forward pass: u_k = clip(u*_k + alpha du_k + K_k (x_k - x*_k - dx^lin_k)),
        dx^lin_{k+1} = A_k dx^lin_k + alpha B_k du_k; returns (x, u)."""
        x_new = np.empty_like(plan_x)
        u_new = np.empty_like(plan_u)
        x_new[0] = plan_x[0]
        predicted = np.zeros(plan_x.shape[1])
        for k in range(len(plan_u)):  # minimum(maximum()): np.clip's bits, 3x faster here
            u_new[k] = np.minimum(np.maximum(plan_u[k] + alpha * du[k]
                                             + gains[k] @ (x_new[k] - plan_x[k] - predicted), u_min), u_max)
            x_new[k + 1] = self._step(x_new[k], u_new[k], t0 + k * h, h)
            predicted = a[k] @ predicted + alpha * (b[k] @ du[k])
        return x_new, u_new

    def sweep_forward_single_input(self, plan_x, plan_u, gain, gradient, curvature, low, high,
                                   u_low: float, u_high: float, t0: float, h: float):
        """The m = 1 forward pass of (13)-(14): the box QP in closed form, on floats;
        returns (x, u, max |du|, finite)."""
        x_new = np.empty_like(plan_x)
        u_new = np.empty_like(plan_u)
        x_new[0] = plan_x[0]
        gradient, curvature = np.asarray(gradient).tolist(), np.asarray(curvature).tolist()
        low, high, nominal = np.asarray(low).tolist(), np.asarray(high).tolist(), plan_u[:, 0].tolist()
        u_low, u_high, largest = float(u_low), float(u_high), 0.0
        for k in range(len(plan_u)):
            b = float(gain[k] @ (x_new[k] - plan_x[k])) + gradient[k]
            du0 = min(max(-b / curvature[k], low[k]), high[k])
            u_new[k, 0] = min(max(nominal[k] + du0, u_low), u_high)
            largest = max(largest, abs(du0))
            if not math.isfinite(du0):
                return x_new, u_new, largest, False
            x_new[k + 1] = self._step(x_new[k], u_new[k], t0 + k * h, h)
        return x_new, u_new, largest, True

    def sweep_forward(self, plan_x, plan_u, open_loop, closed_loop, shifted, gain, gradient, lower, upper,
                      u_min, u_max, t0: float, h: float, *, qp):
        """The m > 1 forward pass of (13)-(14): du = open_loop + closed_loop dx unless it
        leaves the box, else `qp` (a `cofc_drake.qp.box_qp.BoxQP`) on (H + mu I, G dx + g);
        returns (x, u, max |du|, finite)."""
        num_knots = len(plan_u)
        x_new = np.empty_like(plan_x)
        u_new = np.empty_like(plan_u)
        x_new[0] = plan_x[0]
        du_all = np.empty_like(plan_u)
        for k in range(num_knots):  # a NaN passes through to the check after the loop
            dx = x_new[k] - plan_x[k]
            du = open_loop[k] + closed_loop[k] @ dx
            if (du < lower[k]).any() or (du > upper[k]).any():
                du = qp.solve(shifted[k], gain[k] @ dx + gradient[k], lower[k], upper[k]).x
            du_all[k] = du
            u_new[k] = np.minimum(np.maximum(plan_u[k] + du, u_min), u_max)
            x_new[k + 1] = self._step(x_new[k], u_new[k], t0 + k * h, h)
        if not (np.isfinite(u_new).all() and np.isfinite(x_new).all()):
            return x_new, u_new, np.inf, False
        return x_new, u_new, (float(np.abs(du_all).max()) if num_knots else 0.0), True
