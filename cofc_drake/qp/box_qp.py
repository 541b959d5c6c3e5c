"""The small box-constrained QP of (13) and (18): min 1/2 du' H du + g' du, lo <= du <= hi."""

from __future__ import annotations

import atexit
import dataclasses
import enum
import itertools
import time
import weakref

import numpy as np
import proxsuite

from cofc_drake._validation import require_count
from cofc_drake.kernels.cache import PACKAGE_CACHE, interrupted_writes_removed
from cofc_drake.kernels.qp import box_qp_from, finite_problem, primal_active_set


class QPStatus(enum.IntEnum):
    """Outcome of a box-QP solve, as reported on the controllers' ``status`` port."""

    SOLVED = 0
    MAX_ITERATIONS = 1
    FAILED = 2
    NOT_RUN = 3


@dataclasses.dataclass
class BoxQPResult:
    """x, the status, the iterations of the last attempt and its wall time [s]; `retried`
    when the warm-started attempt failed and the solve was repeated from scratch.

    For proxsuite, `iterations` are its outer iterations (what `BoxQP`'s ``max_iterations``
    caps) and `inner_iterations` the linear solves of all of them; the active-set methods
    report their own iterations in both."""

    x: np.ndarray
    status: QPStatus
    iterations: int
    solve_time: float
    retried: bool = False
    inner_iterations: int = 0


def raise_smallest_eigenvalue(hessians: np.ndarray, min_eigenvalue: float) -> np.ndarray:
    """Returns H + tau I with tau >= 0 the least shift making lambda_min >= min_eigenvalue.

    This is the convergence control of the paper's footnote 1: the smallest
    eigenvalue of Luu is raised when Luu is not positive definite. Works on one
    (m, m) matrix or a stack (N, m, m); the matrices are symmetrised first.
    """
    h = 0.5 * (hessians + np.swapaxes(hessians, -1, -2))
    eye = np.eye(h.shape[-1])
    try:  # the common case, every lambda_min above the floor, by Cholesky: 5x cheaper
        np.linalg.cholesky(h - min_eigenvalue * eye)
        return h
    except np.linalg.LinAlgError:
        pass
    smallest = np.linalg.eigvalsh(h)[..., 0]
    shift = np.maximum(0.0, min_eigenvalue - smallest)
    return h + shift[..., None, None] * np.eye(h.shape[-1])


_LIVE_SOLVERS: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _release_proxsuite_objects():
    """Frees the proxsuite QPs still held at exit (e.g. by controllers inside a Drake
    diagram), so that nanobind does not report them as leaked when Python finalises."""
    for solver in list(_LIVE_SOLVERS):
        solver._qp = None


class BoxQP:
    """A reusable solver for one box QP of fixed size, built once and warm-started.

    For one variable the exact closed form clip(-g / H, lo, hi) is used. Up to
    `active_set_limit` variables, an exact active-set method started from the
    previous solve's active set: the primal-dual one (`solve_box_qp_pdas`, all
    bounds move at once, usually 1-3 solves) and, should it not pass its KKT
    check, the primal one (`solve_box_qp_primal`, one bound per iteration,
    always finishes), both in machine code; exact to round-off, whatever the
    conditioning (the UR10 cQP Hessians have condition numbers near 1e8, where
    proxsuite needed hundreds of iterations). Larger QPs,
    and any the active-set method does not finish, go to a Jacobi-scaled
    proxsuite dense QP with box constraints; proxsuite's SOLVED can leave x
    slightly inside an active bound unless the duality gap is checked, so
    ``check_duality_gap`` is on and its x is polished (the KKT system solved
    exactly on the active set it suggests).

    Args:
        num_variables: Size m of the QP.
        eps_abs: proxsuite's absolute tolerance.
        max_iterations: proxsuite's cap on its outer iterations.
        max_inner_iterations: proxsuite's cap on the inner iterations of each outer one
            (its own default, 1500, when None); an attempt's work is at most the product.
        closed_form: Use the closed form when m == 1.
        active_set_limit: Largest m solved by the active-set method (0: never).
        retry: Repeat a failed warm-started proxsuite solve once from scratch (off for a
            solve whose work must stay within one attempt, as a real-time update's).
    """

    def __init__(self, num_variables: int, *, eps_abs: float = 1e-10,
                 max_iterations: int = 1000, max_inner_iterations: int | None = None,
                 closed_form: bool = True,
                 active_set_limit: int = 12, retry: bool = True):
        require_count("num_variables", num_variables, least=1)
        require_count("max_iterations", max_iterations, least=1)
        if max_inner_iterations is not None:
            require_count("max_inner_iterations", max_inner_iterations, least=1)
        self._max_inner_iterations = max_inner_iterations
        self._retry = bool(retry)
        self.num_variables = int(num_variables)
        self._closed_form = closed_form and self.num_variables == 1
        self._active_set = self.num_variables <= active_set_limit
        self._working = np.zeros(self.num_variables, dtype=int)
        self._qp = None
        self._eps_abs, self._max_iterations = eps_abs, max_iterations
        if not self._closed_form:
            self._qp = self._new_proxsuite_qp()
            _LIVE_SOLVERS.add(self)
        if self._active_set and not self._closed_form:
            _load_compiled_active_sets()  # here, not in a controller's first (timed) update

    def _new_proxsuite_qp(self):
        qp = proxsuite.proxqp.dense.QP(self.num_variables, 0, 0, True)
        qp.settings.eps_abs = self._eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = self._max_iterations
        if self._max_inner_iterations is not None:
            qp.settings.max_iter_in = self._max_inner_iterations
        qp.settings.check_duality_gap = True
        qp.settings.eps_duality_gap_abs = self._eps_abs
        qp.settings.eps_duality_gap_rel = 0.0
        qp.settings.verbose = False
        self._initialized = False
        return qp

    @property
    def max_iterations(self) -> int:
        """The cap on proxsuite's outer iterations per attempt."""
        return self._max_iterations

    @property
    def max_inner_iterations(self) -> int | None:
        """The cap on proxsuite's inner iterations per outer one (None: proxsuite's default)."""
        return self._max_inner_iterations

    @property
    def working_set(self) -> np.ndarray:
        """The bounds active at the last solution (-1 lower, +1 upper, 0 free), the next warm start."""
        return self._working.copy()

    def solve(self, hessian: np.ndarray, gradient: np.ndarray, lower: np.ndarray,
              upper: np.ndarray, *, initial_guess: np.ndarray | None = None,
              working_set: np.ndarray | None = None) -> BoxQPResult:
        """Solves the QP; `hessian` must be symmetric positive definite.

        By default each solve is warm-started by the previous one. `initial_guess` (x)
        and `working_set` (see the property) replace that warm start, e.g. with a
        shifted one (RTI-MPC) or one a controller keeps in its Context; a working set
        given alone also sets the guess (its bounds, zero elsewhere), so that the result
        depends on the arguments only.
        """
        start = time.perf_counter()
        hessian, gradient, lower, upper = (_float_array(a) for a in (hessian, gradient, lower, upper))
        if not finite_problem(hessian if hessian.ndim == 2 else hessian.reshape(len(gradient), -1), gradient):
            # checked before any work: a non-finite gradient (an extreme state) would keep
            # the solver at its iteration cap
            return BoxQPResult(np.clip(np.zeros(len(gradient)), lower, upper), QPStatus.FAILED, 0,
                               time.perf_counter() - start)
        if working_set is not None:
            self._working = np.array(working_set, dtype=np.int64)
        if self._closed_form:
            x = np.minimum(np.maximum(-gradient / hessian.reshape(1), lower), upper)
            ok = bool(np.isfinite(x).all())
            return BoxQPResult(x, QPStatus.SOLVED if ok else QPStatus.FAILED, 0,
                               time.perf_counter() - start)
        if self._active_set:
            problem = (hessian, gradient, lower, upper, self._working)
            solved = _compiled_active_set(box_qp_from, *problem)
            if solved is None:
                solved = _compiled_active_set(primal_active_set, *problem, 5 * len(gradient) + 10)
            if solved is not None:
                x, self._working, iterations = solved
                return BoxQPResult(x, QPStatus.SOLVED, iterations, time.perf_counter() - start,
                                   inner_iterations=iterations)
        if working_set is not None and initial_guess is None:
            at_bounds = np.where(self._working < 0, lower, np.where(self._working > 0, upper, 0.0))
            initial_guess = np.clip(at_bounds, lower, upper)
        vertex = _dominated_vertex(hessian, gradient, lower, upper)
        if vertex is not None:  # exact, and in O(m^2) whatever the size of the gradient
            self._working = np.where(gradient > 0.0, -1, 1)
            return BoxQPResult(vertex, QPStatus.SOLVED, 0, time.perf_counter() - start)
        # Jacobi scaling, so that the absolute tolerance means the same thing for
        # a Hessian of unit diagonal whatever the problem's units (the UR10 cQP has
        # diagonals from 1e-1 to 1e4).
        diagonal = np.diag(hessian)
        if not np.all(diagonal > 0) or not np.all(np.isfinite(diagonal)):
            return BoxQPResult(np.clip(np.zeros_like(gradient), lower, upper), QPStatus.FAILED, 0,
                               time.perf_counter() - start)
        scale = 1.0 / np.sqrt(diagonal)
        h_s = hessian * np.outer(scale, scale)
        g_s, lo_s, hi_s = gradient * scale, lower / scale, upper / scale
        qp = self._qp
        if not self._initialized:
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            qp.init(h_s, g_s, None, None, None, None, None, lo_s, hi_s)
            self._initialized = True
        else:
            qp.update(H=h_s, g=g_s, l_box=lo_s, u_box=hi_s)
        if initial_guess is not None:
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            qp.solve(np.asarray(initial_guess, dtype=float) / scale, None, None)
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        else:
            qp.solve()
        status = _STATUS.get(qp.results.info.status, QPStatus.FAILED)
        retried = self._retry and (status != QPStatus.SOLVED or not np.all(np.isfinite(qp.results.x)))
        if retried:
            # A warm start from a very different QP can fail: retry once from scratch.
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.init(h_s, g_s, None, None, None, None, None, lo_s, hi_s)
            qp.solve()
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            status = _STATUS.get(qp.results.info.status, QPStatus.FAILED)
        y = np.clip(qp.results.x, lo_s, hi_s)
        if status != QPStatus.SOLVED:
            # a failed solve leaves proxsuite's results (the duals the next warm start
            # reads) far out: measured, the next normal RTI update after one extreme state
            # took 7 s. The next solve gets a fresh solver.
            self._qp = self._new_proxsuite_qp()
        if status == QPStatus.SOLVED:
            y = _polish(h_s, g_s, lo_s, hi_s, y)
        # unscale; variables at a scaled bound sit exactly at the original bound
        x = np.where(y <= lo_s, lower, np.where(y >= hi_s, upper, np.clip(scale * y, lower, upper)))
        self._working = np.where(y <= lo_s, -1, np.where(y >= hi_s, 1, 0))
        if not np.all(np.isfinite(x)):
            status = QPStatus.FAILED
        info = qp.results.info
        return BoxQPResult(x, status, int(info.iter_ext), time.perf_counter() - start, retried,
                           inner_iterations=int(info.iter))


def _dominated_vertex(hessian, gradient, lower, upper):
    """The solution when the gradient dominates: the vertex x_i = lower_i where g_i > 0 and
    upper_i where g_i < 0, if the KKT conditions hold there (the objective's gradient
    H x + g keeps g's signs, so every bound is active with a multiplier of the right
    sign); else None. proxsuite needs its whole iteration cap on such QPs (measured: 205 s
    for 50 variables and |g| ~ 1e30), which an extreme measured state gives."""
    if not np.all(gradient != 0.0):
        return None
    x = np.where(gradient > 0.0, lower, upper)
    grad = hessian @ x + gradient
    if np.all(np.where(gradient > 0.0, grad > 0.0, grad < 0.0)) and np.all(np.isfinite(x)):
        return x
    return None


_ACTIVE_SETS_LOADED = False


def _load_compiled_active_sets() -> None:
    """Loads the compiled active-set methods once per process (a few ms each from
    numba's cache: too long for a 1 ms update)."""
    global _ACTIVE_SETS_LOADED
    if not _ACTIVE_SETS_LOADED:
        with interrupted_writes_removed(PACKAGE_CACHE):
            solve_box_qp_pdas(np.eye(2), np.ones(2), -np.ones(2), np.ones(2))
            solve_box_qp_primal(np.eye(2), np.ones(2), -np.ones(2), np.ones(2))
            finite_problem(np.eye(2), np.ones(2))
        _ACTIVE_SETS_LOADED = True


def solve_box_qp_pdas(hessian, gradient, lower, upper, working=None):
    """The primal-dual active-set method (a semismooth Newton method) for a box QP, in
    machine code (`cofc_drake.kernels.qp.box_qp_from`).

    Every iteration solves the free variables' system with the others at the bound
    the working set names, then moves every bound at once. It usually ends in two or
    three iterations; it can cycle when H is far from diagonally dominant, so the
    result is returned only when it passes the KKT test (feasible, multipliers of the
    right sign), and None otherwise (the caller then uses the primal active-set method,
    which always finishes). Returns (x, working, iterations) like
    `solve_box_qp_active_set`.
    """
    return _compiled_active_set(box_qp_from, hessian, gradient, lower, upper, working)


def solve_box_qp_primal(hessian, gradient, lower, upper, working=None):
    """`solve_box_qp_active_set` in machine code (`cofc_drake.kernels.qp.primal_active_set`),
    with its cap of 5 m + 10 iterations: (x, working, iterations), or None."""
    return _compiled_active_set(primal_active_set, hessian, gradient, lower, upper, working,
                                5 * len(gradient) + 10)


def _compiled_active_set(method, hessian, gradient, lower, upper, working, *extra):
    """Runs a compiled active-set `method` (H, g, lo, hi, state, x, *extra) -> iterations from
    the working set `working` (default: all free): (x, working, iterations), or None."""
    m = len(gradient)
    state = np.zeros(m, dtype=np.int64) if working is None else np.array(working, dtype=np.int64)
    x = np.empty(m)
    iterations = method(*(_float_array(a) for a in (hessian, gradient, lower, upper)), state, x, *extra)
    return (x, state, int(iterations)) if iterations else None


def _float_array(values) -> np.ndarray:
    """`values` as a C-contiguous float64 array (itself when it is one)."""
    if type(values) is np.ndarray and values.dtype == np.float64 and values.flags.c_contiguous:
        return values
    return np.ascontiguousarray(values, dtype=np.float64)


def solve_box_qp_active_set(hessian, gradient, lower, upper, working=None, *,
                            max_iterations: int | None = None):
    """A primal active-set method for a strictly convex box QP.

    `working` marks the bounds assumed active (-1 lower, +1 upper, 0 free),
    typically the previous solve's. Each iteration solves the equality-constrained
    QP on the free variables; if its minimiser is feasible and every fixed
    variable's multiplier has the right sign it is the solution, otherwise the
    most violated multiplier's bound is released or the step stops at the first
    bound it meets, which joins the working set. Returns (x, working, iterations),
    or None if it does not finish within `max_iterations` (default 5 m + 10) or
    meets a singular reduced Hessian.
    """
    m = len(gradient)
    cap = 5 * m + 10 if max_iterations is None else max_iterations
    state = np.zeros(m, dtype=int) if working is None else np.array(working, dtype=int)
    state[lower >= upper] = -1  # a fixed variable
    x = np.where(state == -1, lower, np.where(state == 1, upper, 0.0))
    x = np.clip(x, lower, upper)
    first = True
    for iteration in range(1, cap + 1):
        free = state == 0
        target = np.where(state == -1, lower, np.where(state == 1, upper, x))
        if not solve_free_entries(hessian, gradient, target, free):
            return None
        if not np.all(np.isfinite(target)):
            return None
        if first:  # from a guessed working set, start at the clipped point (feasible)
            first = False
            x = np.clip(target, lower, upper)
            state = np.where(target < lower, -1, np.where(target > upper, 1, state))
            state[(state == -1) & (x > lower)] = 0
            state[(state == 1) & (x < upper)] = 0
            if np.array_equal(x, target):
                pass  # feasible already: check the multipliers below
            else:
                continue
        step = target - x
        outside_low = target < lower
        outside_high = target > upper
        if outside_low.any() or outside_high.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                ratios = np.where(outside_low, (lower - x) / step,
                                  np.where(outside_high, (upper - x) / step, np.inf))
            j = int(np.argmin(ratios))
            x = x + max(0.0, min(1.0, ratios[j])) * step
            x[j] = lower[j] if outside_low[j] else upper[j]
            state[j] = -1 if outside_low[j] else 1
            x = np.clip(x, lower, upper)
            continue
        x = target
        grad = hessian @ x + gradient
        # multipliers: at a lower bound grad >= 0, at an upper bound grad <= 0
        violation = np.where(state == -1, -grad, np.where(state == 1, grad, 0.0))
        violation[lower >= upper] = 0.0
        tolerance = 1e-12 * (1.0 + np.abs(grad).max())
        j = int(np.argmax(violation))
        if violation[j] <= tolerance:
            return x, state, iteration
        state[j] = 0
    return None


def _polish(hessian, gradient, lower, upper, x, active_tolerance: float = 1e-5):
    """Solves the KKT system exactly on the active set that `x` suggests.

    proxsuite's tolerances bound residuals and the complementarity product, which
    lets x sit up to about sqrt(tolerance) inside an active bound. Bounds within
    `active_tolerance` of x whose gradient pushes outwards are taken as active,
    the free variables are solved for, and the result is kept only if it is
    feasible and the multipliers have the right signs; otherwise x is returned.
    """
    grad = hessian @ x + gradient
    scale = active_tolerance * (1.0 + np.abs(x))
    at_lower = (x - lower <= scale) & (grad >= 0.0)
    at_upper = (upper - x <= scale) & (grad <= 0.0) & ~at_lower
    free = ~(at_lower | at_upper)
    polished = np.where(at_lower, lower, np.where(at_upper, upper, x))
    if not solve_free_entries(hessian, gradient, polished, free):
        return x
    grad = hessian @ polished + gradient
    tol = 1e-12 * (1.0 + np.abs(polished))
    g_tol = 1e-9 * (1.0 + np.abs(grad).max())
    feasible = np.all(polished >= lower - tol) and np.all(polished <= upper + tol)
    signs = np.all(grad[at_lower] >= -g_tol) and np.all(grad[at_upper] <= g_tol)
    return np.clip(polished, lower, upper) if feasible and signs else x


_STATUS = {
    proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED: QPStatus.SOLVED,
    proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: QPStatus.MAX_ITERATIONS,
    proxsuite.proxqp.QPSolverOutput.PROXQP_NOT_RUN: QPStatus.NOT_RUN,
}


def solve_box_qp_by_enumeration(hessian, gradient, lower, upper) -> np.ndarray:
    """Exact reference solution by enumerating every active set (3^m of them).

    For tests only (m up to about 8). Returns the KKT point of the strictly
    convex QP: free variables solve their reduced system, bounded variables
    sit at a bound with a multiplier of the right sign.
    """
    h = np.asarray(hessian, dtype=float)
    g = np.asarray(gradient, dtype=float)
    m = len(g)
    best, best_value = None, np.inf
    for pattern in itertools.product((0, -1, 1), repeat=m):
        pattern = np.array(pattern)
        x = np.where(pattern == -1, lower, np.where(pattern == 1, upper, 0.0)).astype(float)
        free = pattern == 0
        if free.any():
            rhs = -(g[free] + h[np.ix_(free, ~free)] @ x[~free])
            x[free] = np.linalg.solve(h[np.ix_(free, free)], rhs)
        tol = 1e-12 * (1 + np.abs(x).max())
        if np.any(x < lower - tol) or np.any(x > upper + tol):
            continue
        grad = h @ x + g
        scale = 1e-9 * (1 + np.abs(grad).max())
        if np.any(grad[pattern == -1] < -scale) or np.any(grad[pattern == 1] > scale):
            continue
        value = 0.5 * x @ h @ x + g @ x
        if value < best_value:
            best, best_value = x, value
    if best is None:
        raise RuntimeError("no KKT point found; is the Hessian positive definite?")
    return best


def solve_free_entries(hessian: np.ndarray, gradient: np.ndarray, values: np.ndarray,
                       free: np.ndarray) -> bool:
    """Sets, in place, the `free` entries of `values` to the minimiser of
    1/2 v' H v + g' v with the other entries held; False (values untouched) when the free
    block of H is singular."""
    if not free.any():
        return True
    rhs = -(gradient[free] + hessian[np.ix_(free, ~free)] @ values[~free])
    try:
        values[free] = np.linalg.solve(hessian[np.ix_(free, free)], rhs)
    except np.linalg.LinAlgError:
        return False
    return True
