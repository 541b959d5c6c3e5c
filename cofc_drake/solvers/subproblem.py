"""The constrained linear-quadratic subproblem (5), solved exactly over the whole horizon.

Around a nominal (u*, x*), in discrete time, with dx_0 = 0::

    min  sum_k [ l_x' dx_k + l_u' du_k + 1/2 dx_k' l_xx dx_k + du_k' l_ux dx_k
                 + 1/2 du_k' (l_uu + mu I) du_k ]  +  phi_x' dx_N + 1/2 dx_N' phi_xx dx_N
    s.t. dx_{k+1} = A_k dx_k + B_k du_k,   u_min - u*_k <= du_k <= u_max - u*_k
         [x_min - x*_k <= dx_k <= x_max - x*_k,  k = 1 .. N, where state bounds are given]

is one sparse QP in z = [du_0, dx_1, du_1, ..., dx_N] with banded equality
constraints. Its solution satisfies the coupled conditions (11)-(13) *with* the du term
of (12): with R from (11), r_k = l_x + A' r_{k+1} + (l_xu + A' R_{k+1} B) du_k reproduces
the subproblem's co-state as lambda_k = R_k dx_k + r_k, and the cQP (13) with that r
returns du_k.

- `solve_lq_subproblem` (no state bounds) solves it with proxsuite's sparse ProxQP; the
  proximal subproblem (`cofc_drake.solvers.proximal`) uses it for problems with running
  state terms and more than `DENSE_LIMIT` inputs in all.
- `solve_bounded_lq_subproblem` (with state bounds, every size) solves it with PIQP, an
  interior-point method whose box constraints take both bounds as they are. On the two-link
  arm with both rates bounded (300 knots: 1800 variables) one solve took 6 ms with PIQP,
  0.77 s with proxsuite's dense QP on the condensed form and 4 s with its sparse one, to
  the same du within 1e-9.

Where the linearised state bounds admit no du inside the input box (a nominal far outside
them) the bounds are made elastic: each bounded entry gets a slack s >= 0 priced at
`elastic_weight` per unit, so the step meets them as nearly as the box allows
(`LQSolution.feasible` is False).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import piqp
import proxsuite
import scipy.sparse as sp

_PROXQP_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED


@dataclasses.dataclass
class LQSolution:
    """A solution of the subproblem.

    Attributes:
        du: Input steps (N, m), inside their box.
        dx: State steps (N+1, n), re-integrated through the linear dynamics from dx_0 = 0.
        solved: Whether the QP solver reports a solution.
        feasible: Whether the linearised state bounds could be met inside the input box.
        state_multipliers: Multipliers (N+1, n) of the state bounds (row 0 zero): positive
            where the upper bound holds dx back, negative where the lower one does; None
            without state bounds.
    """

    du: np.ndarray
    dx: np.ndarray
    solved: bool
    feasible: bool = True
    state_multipliers: np.ndarray | None = None


def _blocks(row_starts, col_starts, matrices):
    """Coordinates (rows, cols, values) of the dense blocks `matrices` (K, p, q) placed at
    (row_starts[k], col_starts[k])."""
    count, p, q = matrices.shape
    rows = np.asarray(row_starts)[:, None, None] + np.arange(p)[None, :, None]
    cols = np.asarray(col_starts)[:, None, None] + np.arange(q)[None, None, :]
    shape = (count, p, q)
    return (np.broadcast_to(rows, shape).ravel(), np.broadcast_to(cols, shape).ravel(), matrices.ravel())


def _matrix(parts, shape) -> sp.csc_matrix:
    rows = np.concatenate([part[0] for part in parts])
    cols = np.concatenate([part[1] for part in parts])
    values = np.concatenate([part[2] for part in parts])
    keep = values != 0
    return sp.csc_matrix((values[keep], (rows[keep], cols[keep])), shape=shape)


def _integrated(a, b, du) -> np.ndarray:
    """dx (N+1, n) of the linear dynamics from dx_0 = 0 under du."""
    num_knots, n, _ = b.shape
    dx = np.zeros((num_knots + 1, n))
    for k in range(num_knots):
        dx[k + 1] = a[k] @ dx[k] + b[k] @ du[k]
    return dx


def _sparse_qp(model, mu: float, slacks: int = 0):
    """(Hessian, gradient, equality matrix, du columns (N m,), dx columns (N, n) of dx_1..dx_N,
    slack columns (N, slacks)) of the subproblem in z = [du_0, dx_1, s_1, du_1, dx_2, s_2, ...]:
    each knot's variables together, `slacks` elastic variables per knot (none by default),
    so that every constraint couples neighbouring knots only (what PIQP's multistage
    factorisation needs)."""
    a, b, lx, lu, lxx, lux, luu = model.a, model.b, model.lx, model.lu, model.lxx, model.lux, model.luu
    num_knots, n, m = b.shape
    block = m + n + slacks  # [du_k, dx_{k+1}, s_{k+1}]
    size = num_knots * block
    knots = np.arange(num_knots)
    du_at = knots * block  # du_k
    dx_at = (knots - 1) * block + m  # dx_k, k >= 1 (entry 0 unused)
    later = knots[1:]
    end = int(dx_at[-1] + block)  # dx_N
    hessian = _matrix([
        _blocks(du_at, du_at, luu + mu * np.eye(m)),
        _blocks(dx_at[later], dx_at[later], lxx[1:]),
        _blocks(du_at[later], dx_at[later], lux[1:]),
        _blocks(dx_at[later], du_at[later], np.swapaxes(lux[1:], 1, 2)),
        _blocks([end], [end], np.asarray(model.phi_xx, dtype=float)[None]),
    ], (size, size))
    hessian = (0.5 * (hessian + hessian.T)).tocsc()
    input_columns = (du_at[:, None] + np.arange(m)).ravel()
    state_columns = (du_at + m)[:, None] + np.arange(n)
    slack_columns = (du_at + m + n)[:, None] + np.arange(slacks)
    gradient = np.zeros(size)
    gradient[input_columns] = lu.ravel()
    gradient[state_columns[:-1].ravel()] += lx[1:].ravel()
    gradient[state_columns[-1]] += model.phi_x
    rows = knots * n  # dx_{k+1} - A_k dx_k - B_k du_k = 0
    equality = _matrix([
        _blocks(rows, du_at + m, np.broadcast_to(np.eye(n), (num_knots, n, n))),
        _blocks(rows, du_at, -b),
        _blocks(rows[later], dx_at[later], -a[1:]),
    ], (num_knots * n, size))
    return hessian, gradient, equality, input_columns, state_columns, slack_columns


def solve_lq_subproblem(model, lower, upper, mu: float, *, eps_abs: float = 1e-10,
                        max_iterations: int = 10_000) -> LQSolution:
    """The subproblem above without state bounds, by proxsuite's sparse ProxQP.

    Args:
        model: The `Linearization` (A, B and the cost derivatives).
        lower, upper: Bounds of du (N, m).
        mu: The proximal weight added to l_uu.
    """
    hessian, gradient, equality, input_columns, _, _ = _sparse_qp(model, mu)
    size, num_rows = len(gradient), len(input_columns)
    select = sp.csc_matrix((np.ones(num_rows), (np.arange(num_rows), input_columns)), shape=(num_rows, size))
    qp = proxsuite.proxqp.sparse.QP(size, equality.shape[0], num_rows)
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = max_iterations
    qp.settings.verbose = False
    qp.init(hessian, gradient, equality, np.zeros(equality.shape[0]), select, lower.ravel(), upper.ravel())
    qp.solve()
    du = np.clip(qp.results.x[input_columns].reshape(lower.shape), lower, upper)
    return LQSolution(du=du, dx=_integrated(model.a, model.b, du),
                      solved=qp.results.info.status == _PROXQP_SOLVED)


PRECISE_TOLERANCES = ((1e-11, 1e-12), (1e-8, 1e-9))
"""PIQP's (absolute, relative) tolerances `solve_precisely` tries in turn: tight first, the
subproblem's own where PIQP does not settle at those (large terminal weights). On the bounded
pendulum swing-up (35 % of its inputs at their box) the step at a KKT point is 2e-8 N m at the
tight ones and 1e-4 at the defaults: a step that is re-solved at every knot (CII) or that
decides a plan's stationarity needs the tight ones."""


def solve_precisely(model, lower, upper, mu: float, *, state_lower, state_upper,
                    elastic_weight: float = 1e3) -> LQSolution:
    """`solve_bounded_lq_subproblem` at `PRECISE_TOLERANCES`, the first that PIQP meets."""
    for eps_abs, eps_rel in PRECISE_TOLERANCES:
        sub = solve_bounded_lq_subproblem(model, lower, upper, mu, state_lower=state_lower,
                                          state_upper=state_upper, elastic_weight=elastic_weight,
                                          eps_abs=eps_abs, eps_rel=eps_rel)
        if sub.solved:
            break
    return sub


def solve_bounded_lq_subproblem(model, lower, upper, mu: float, *, state_lower, state_upper,
                                elastic_weight: float = 1e3, eps_abs: float = 1e-8, eps_rel: float = 1e-9,
                                max_iterations: int = 500) -> LQSolution:
    """The subproblem above with state bounds, by PIQP (sparse, box constraints on du and dx).

    Args:
        model: The `Linearization`.
        lower, upper: Bounds of du (N, m).
        mu: The proximal weight added to l_uu.
        state_lower, state_upper: Bounds of dx (N+1, n) (row 0 unused), -inf / +inf where free.
        elastic_weight: Price of a unit of slack when the bounds cannot be met (see above).
        eps_abs, eps_rel: PIQP's absolute and relative tolerances. Relative too: the UR10's
            terminal weights make gradients of 3e8, where 1e-10 absolute alone left PIQP
            at its iteration cap on a problem whose du = 0 is feasible.
    """
    state_low = np.asarray(state_lower, dtype=float)[1:]
    state_high = np.asarray(state_upper, dtype=float)[1:]

    def run(hessian, gradient, equality, rows, row_low, row_high, z_low, z_high):
        solver = piqp.SparseSolver()
        solver.settings.eps_abs = eps_abs
        solver.settings.eps_rel = eps_rel
        solver.settings.max_iter = max_iterations
        # its block-tridiagonal factorisation of stage-wise problems: at 1500 knots of the UR10
        # 17 iterations, 0.4 s, where the general sparse LDL' stopped at its iteration cap (7 s)
        solver.settings.kkt_solver = piqp.KKTSolver.sparse_multistage
        solver.setup(sp.triu(hessian).tocsc(), gradient, equality, np.zeros(equality.shape[0]), rows,
                     row_low, row_high, z_low, z_high)
        status = solver.solve()
        result = solver.result  # a view into the solver's memory: copied before it is freed
        return status, {name: np.array(getattr(result, name)) for name in ("x", "z_l", "z_u", "z_bl", "z_bu")}

    hessian, gradient, equality, input_columns, state_columns, _ = _sparse_qp(model, mu)
    size = len(gradient)
    z_low, z_high = np.full(size, -np.inf), np.full(size, np.inf)
    z_low[input_columns], z_high[input_columns] = lower.ravel(), upper.ravel()
    z_low[state_columns.ravel()], z_high[state_columns.ravel()] = state_low.ravel(), state_high.ravel()
    status, result = run(hessian, gradient, equality, None, None, None, z_low, z_high)
    feasible = status != piqp.PIQP_PRIMAL_INFEASIBLE
    multipliers = np.zeros((state_low.shape[0] + 1, state_low.shape[1]))
    if feasible:
        box = result["z_bu"] - result["z_bl"]  # PIQP's multipliers of the upper and lower box sides
        multipliers[1:] = box[state_columns]
    else:  # elastic: dx - s <= high, dx + s >= low (finite sides only), s >= 0, per bounded entry
        entries = np.flatnonzero(np.isfinite(state_low[0]) | np.isfinite(state_high[0]))  # same every knot
        hessian, gradient, equality, input_columns, state_columns, slack_columns = _sparse_qp(
            model, mu, slacks=len(entries))
        size = len(gradient)
        gradient[slack_columns.ravel()] = elastic_weight
        z_low, z_high = np.full(size, -np.inf), np.full(size, np.inf)
        z_low[input_columns], z_high[input_columns] = lower.ravel(), upper.ravel()
        z_low[slack_columns.ravel()] = 0.0
        bounded = state_columns[:, entries].ravel()
        slack = slack_columns.ravel()
        high, low = state_high[:, entries].ravel(), state_low[:, entries].ravel()
        up, down = np.flatnonzero(np.isfinite(high)), np.flatnonzero(np.isfinite(low))
        count = len(up) + len(down)
        order = np.arange(count)
        columns = np.r_[bounded[up], bounded[down], slack[up], slack[down]]
        rows = sp.csc_matrix((np.r_[np.ones(count), -np.ones(len(up)), np.ones(len(down))],
                              (np.r_[order, order], columns)), shape=(count, size))
        status, result = run(hessian, gradient, equality, rows, np.r_[np.full(len(up), -np.inf), low[down]],
                             np.r_[high[up], np.full(len(down), np.inf)], z_low, z_high)
        values = np.zeros(len(high))
        values[up] += result["z_u"][:len(up)]
        values[down] -= result["z_l"][len(up):]
        multipliers[1:, entries] = values.reshape(-1, len(entries))
    du = np.clip(result["x"][input_columns].reshape(lower.shape), lower, upper)
    return LQSolution(du=du, dx=_integrated(model.a, model.b, du),
                      solved=status == piqp.PIQP_SOLVED and bool(np.all(np.isfinite(du))),
                      feasible=feasible, state_multipliers=multipliers)
