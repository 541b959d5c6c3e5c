"""The cQP of (18) with one-step-ahead state bounds: a box QP plus a few general rows.

CI and CII may keep the state the model predicts for the next knot within the
problem's state bounds (beyond the paper)::

    du = argmin 1/2 du' H du + du' q   s.t.  lo <= du <= hi,  cl <= C du <= cu,

with C = B_k and [cl, cu] the bounds minus x*_{k+1} + A_k dx (the linearised map around
the plan). The input box always holds; when no du in it meets the rows, the rows are
relaxed by the least amount the box allows (least squares), and the cQP is solved
within them: the input box wins, and the status says so (`StateBoundStatus.RELAXED`).
"""

from __future__ import annotations

import dataclasses
import enum
import time

import numpy as np
import piqp

from cofc_drake._validation import require_count
from cofc_drake.kernels.cache import PACKAGE_CACHE, interrupted_writes_removed
from cofc_drake.kernels.qp import kkt_point_near
from cofc_drake.qp.box_qp import BoxQP, QPStatus


class StateBoundStatus(enum.IntEnum):
    """What the state bounds did in the last feedback (``status`` port's ``state_bounds``)."""

    OFF = 0
    """The law keeps no state bounds (or none applied at this knot)."""
    INACTIVE = 1
    """The box QP's input already keeps the predicted next state within the bounds."""
    ACTIVE = 2
    """Some bound shaped the input; the predicted next state is within the bounds."""
    RELAXED = 3
    """No input in the box meets them: the predicted violation is the least the box allows."""


@dataclasses.dataclass
class StateBoundedQPResult:
    """x, the QP status, what the rows did, the largest row violation left (in the rows'
    units: the state's), the box QP's iterations or PIQP's of all phases, and the wall
    time [s]."""

    x: np.ndarray
    status: QPStatus
    state_status: StateBoundStatus
    violation: float
    iterations: int
    solve_time: float


class StateBoundedQP:
    """A reusable solver of the box QP with `num_rows` general two-sided rows.

    First the box QP alone (`BoxQP`, exact, warm-started): where its x meets the rows,
    that is the solution (the rows are inactive). Otherwise the Jacobi-scaled QP with the
    box and the unit-scaled rows by PIQP's dense interior point, polished to the exact KKT
    point on the active set its multipliers name (`polish_rows`: an active row holds to
    round-off). Where that QP has no solution meeting the rows (to `tolerance`), a first
    phase finds the least-squares row violation (in the rows' units) with the box held,
    and the QP is solved with each row widened to that point. (proxsuite's dense QP declares
    some feasible scaled problems of this kind primal infeasible.)

    Args:
        num_variables: m.
        num_rows: Number of general rows (entries of C's first axis); rows with both
            sides infinite are allowed and ignored.
        eps_abs: PIQP's absolute tolerance (on the scaled problem).
        max_iterations: PIQP's cap on its iterations per phase.
        tolerance: How far a row may be violated and still count as met [row units],
            relative to 1 + |bound|.
    """

    def __init__(self, num_variables: int, num_rows: int, *, eps_abs: float = 1e-9,
                 max_iterations: int = 200, tolerance: float = 1e-9):
        require_count("num_variables", num_variables, least=1)
        require_count("num_rows", num_rows, least=1)
        require_count("max_iterations", max_iterations, least=1)
        if not (np.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be finite and > 0, got tolerance={tolerance!r}")
        self.num_variables, self.num_rows = int(num_variables), int(num_rows)
        self.tolerance = float(tolerance)
        self._eps_abs, self._max_iterations = float(eps_abs), int(max_iterations)
        self._box = BoxQP(self.num_variables)
        _load_compiled_polish()  # here, not in a controller's first (timed) update

    @property
    def working_set(self) -> np.ndarray:
        """The box QP's active set (the next solve's warm start; see `BoxQP.working_set`)."""
        return self._box.working_set

    def solve(self, hessian, gradient, lower, upper, rows, row_lower, row_upper, *,
              working_set=None) -> StateBoundedQPResult:
        """Solves the QP (`hessian` symmetric positive definite; `rows` (num_rows, m), free
        sides of `row_lower` / `row_upper` as -inf / +inf)."""
        start = time.perf_counter()
        box = self._box.solve(hessian, gradient, lower, upper, working_set=working_set)
        if box.status != QPStatus.SOLVED:
            return StateBoundedQPResult(box.x, box.status, StateBoundStatus.OFF, np.nan, box.iterations,
                                        time.perf_counter() - start)
        with np.errstate(invalid="ignore", over="ignore"):  # bad rows are caught below
            reached = rows @ box.x
        slack = self.tolerance * (1.0 + np.abs(reached))
        if np.all(reached >= row_lower - slack) and np.all(reached <= row_upper + slack):
            # (the common case, checked first: a NaN anywhere fails it and is caught below)
            return StateBoundedQPResult(box.x, QPStatus.SOLVED, StateBoundStatus.INACTIVE, 0.0,
                                        box.iterations, time.perf_counter() - start)
        finite = np.isfinite(row_lower) | np.isfinite(row_upper)
        if not (np.all(np.isfinite(rows[finite])) and not np.any(np.isnan(row_lower))
                and not np.any(np.isnan(row_upper))):
            return StateBoundedQPResult(box.x, QPStatus.FAILED, StateBoundStatus.OFF, np.nan, 0,
                                        time.perf_counter() - start)
        c, cl, cu = rows[finite], row_lower[finite], row_upper[finite]
        tol = self.tolerance * (1.0 + np.where(np.isfinite(cl), np.abs(cl), 0.0)
                                + np.where(np.isfinite(cu), np.abs(cu), 0.0))
        # Jacobi scaling of the variables, unit rows: the tolerances mean the same for any units
        scale = 1.0 / np.sqrt(np.diag(hessian))
        c_s = c * scale
        norms = np.linalg.norm(c_s, axis=1)
        norms = np.where(norms > 0.0, norms, 1.0)
        c_s, cl_s, cu_s, tol_s = c_s / norms[:, None], cl / norms, cu / norms, tol / norms
        h_s = hessian * np.outer(scale, scale)
        g_s, lo_s, hi_s = gradient * scale, lower / scale, upper / scale
        y, status, iterations = self._solve_rows(h_s, g_s, lo_s, hi_s, c_s, cl_s, cu_s)
        state_status = StateBoundStatus.ACTIVE
        if status != QPStatus.SOLVED or _largest_excess(c_s @ y, cl_s, cu_s, tol_s) > 0.0:
            phase1, more = self._least_violation(h_s, lo_s, hi_s, c_s, cl_s, cu_s, norms)
            iterations += more
            if phase1 is None:  # no least-violation point: the box QP's x, the rows as they fall
                y = box.x / scale
                state_status = StateBoundStatus.RELAXED
            else:
                y1, cl_w, cu_w = phase1
                if np.any((cl_w < cl_s - tol_s) | (cu_w > cu_s + tol_s)):
                    state_status = StateBoundStatus.RELAXED
                y, status, more = self._solve_rows(h_s, g_s, lo_s, hi_s, c_s, cl_w - tol_s, cu_w + tol_s)
                iterations += more
                if status != QPStatus.SOLVED:
                    y = y1
            status = QPStatus.SOLVED
        x = np.clip(scale * y, lower, upper)
        violation = max(0.0, _largest_excess(c @ x, cl, cu, 0.0))
        return StateBoundedQPResult(x, status, state_status, violation, iterations,
                                    time.perf_counter() - start)

    def _new_solver(self, h, g, rows, row_lower, row_upper, lower, upper):
        solver = piqp.DenseSolver()
        solver.settings.eps_abs = self._eps_abs
        solver.settings.eps_rel = 1e-12
        solver.settings.max_iter = self._max_iterations
        solver.setup(np.asfortranarray(h), g, None, None, np.asfortranarray(rows), row_lower, row_upper,
                     lower, upper)
        return solver

    def _solve_rows(self, h, g, lo, hi, c, cl, cu):
        """The scaled QP with box and rows by PIQP, then polished: (y, status, iterations)."""
        solver = self._new_solver(h, g, c, cl, cu, lo, hi)
        status = _PIQP_STATUS.get(solver.solve(), QPStatus.FAILED)
        result = solver.result
        y = np.clip(np.array(result.x), lo, hi)
        iterations = int(result.info.iter)
        if status != QPStatus.SOLVED or not np.all(np.isfinite(y)):
            return y, (QPStatus.FAILED if status == QPStatus.SOLVED else status), iterations
        z_rows = np.array(result.z_u) - np.array(result.z_l)
        z_box = np.array(result.z_bu) - np.array(result.z_bl)
        polished = polish_rows(h, g, lo, hi, c, cl, cu, y, z_rows, z_box)
        return (y if polished is None else polished), status, iterations

    def _least_violation(self, h, lo, hi, c, cl, cu, norms):
        """Phase one: min 1/2 ||norms * s||^2 (the violation in the rows' own units) over
        (y in the box, s) with cl <= c y + s <= cu (the unit rows); returns
        ((y*, the rows widened to c y*), iterations), or (None, iterations) when it fails."""
        m, p = self.num_variables, len(c)
        big = np.zeros((m + p, m + p))
        big[:m, :m] = 1e-10 * h  # keeps y unique; the rows' violation is what is minimised
        big[m:, m:] = np.diag(norms**2)
        free = np.full(p, np.inf)
        solver = self._new_solver(big, np.zeros(m + p), np.hstack([c, np.eye(p)]), cl, cu,
                                  np.concatenate([lo, -free]), np.concatenate([hi, free]))
        status = _PIQP_STATUS.get(solver.solve(), QPStatus.FAILED)
        iterations = int(solver.result.info.iter)
        y = np.clip(np.array(solver.result.x[:m]), lo, hi)
        if status != QPStatus.SOLVED or not np.all(np.isfinite(y)):
            return None, iterations
        reached = c @ y
        return (y, np.minimum(cl, reached), np.maximum(cu, reached)), iterations


_PIQP_STATUS = {piqp.PIQP_SOLVED: QPStatus.SOLVED, piqp.PIQP_MAX_ITER_REACHED: QPStatus.MAX_ITERATIONS}


_POLISH_LOADED = False


def _load_compiled_polish() -> None:
    """Loads the compiled KKT polish once per process (from numba's cache)."""
    global _POLISH_LOADED
    if not _POLISH_LOADED:
        with interrupted_writes_removed(PACKAGE_CACHE):
            polish_rows(np.eye(2), np.ones(2), -np.ones(2), np.ones(2), np.ones((1, 2)), np.array([-1.0]),
                        np.array([1.0]), np.zeros(2), np.zeros(1), np.zeros(2))
        _POLISH_LOADED = True


def _largest_excess(values, lower, upper, tolerance) -> float:
    """The largest amount by which `values` leave [lower - tolerance, upper + tolerance]
    (negative or zero when they do not)."""
    if len(values) == 0:
        return 0.0
    return float(np.max(np.maximum(lower - tolerance - values, values - upper - tolerance)))


def polish_rows(h, g, lo, hi, c, cl, cu, y, z_rows, z_box, *, dual_tolerance: float = 1e-9,
                max_changes: int | None = None):
    """The exact KKT point near an interior-point solution `y`: the active set its
    multipliers name (rows and box entries with a multiplier above `dual_tolerance` of the
    largest, at the side of its sign), corrected one constraint at a time (the most
    violated one added, the one with the most wrong-signed multiplier dropped) until its
    KKT point is feasible with multipliers of the right signs; where more are active than
    there are variables, or their rows are dependent (a degenerate vertex), the one with
    the smallest multiplier is dropped. None when no such point is found within
    `max_changes` corrections (default: twice the number of constraints); the caller
    keeps `y`. In machine code (`cofc_drake.kernels.qp.kkt_point_near`)."""
    z = np.concatenate([z_rows, z_box])
    threshold = dual_tolerance * (1.0 + np.abs(z).max(initial=0.0))
    high, low = np.concatenate([cu, hi]), np.concatenate([cl, lo])
    side = np.where((z > threshold) & np.isfinite(high), 1,
                    np.where((z < -threshold) & np.isfinite(low), -1, 0))
    x = np.empty(len(g))
    changes = 2 * len(z) if max_changes is None else int(max_changes)
    arrays = (np.ascontiguousarray(a, dtype=float) for a in (h, g, lo, hi, c, cl, cu, z))
    found = kkt_point_near(*arrays, side.astype(np.int64), changes, x)
    return x if found else None
