"""The sweep (13)-(14) that keeps state bounds: CII's preparation on a bounded plan.

The paper's sweep re-optimises the cost alone. At a plan whose state bounds are active the
cost descends by crossing them (that is what their multipliers balance), so a sweep that
accepts any decrease of the cost slides off the plan, step after step, with nothing
perturbing it. Beyond the paper, on a problem with state bounds CII's preparation is this
sweep instead:

- r carries the plan's multipliers, (12') of `cofc_drake.solvers.multipliers`, so that the
  cQP at dx = 0 returns du = 0 at the bounded optimum;
- each knot's cQP of the forward pass also keeps the state the model predicts for the next
  knot inside the bounds, x_min <= x*_{k+1} + A_k dx_k + B_k du <= x_max, with dx_k
  measured on the roll-out (the feedback's one-step rows, `StateBoundedQP`; where the input
  box cannot meet them, the least violation it allows);
- a pass is accepted when it lowers the exact penalty cost + w sum_k |excess_k|_1 (as the
  proximal method's bounded steps are, `cofc_drake.solvers.proximal.proximal_step`), w
  twice the largest multiplier (at least `MIN_WEIGHT`), and mu is raised until one does.

The multipliers are the offline plan's, carried by knot from one preparation to the next.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.qp.box_qp import QPStatus
from cofc_drake.qp.state_bounded import StateBoundedQP
from cofc_drake.solvers.proximal import ProximalSubproblem, bound_excess

MIN_WEIGHT = 1.0
"""The least price of a unit of bound excess in the acceptance test [cost units per state unit]."""


def excess_weight(multipliers: np.ndarray | None) -> float:
    """w of the exact penalty: twice the largest |nu|, at least `MIN_WEIGHT`."""
    largest = 0.0 if multipliers is None else float(np.max(np.abs(multipliers), initial=0.0))
    return max(2.0 * largest, MIN_WEIGHT)


class BoundedSweep:
    """The forward passes of the bounded sweep for one problem (its QP built once).

    Args:
        problem: The problem, with state bounds.
    """

    def __init__(self, problem):
        if not problem.has_state_bounds:
            raise ValueError("BoundedSweep needs a problem with state bounds")
        self.problem = problem
        self._rows = np.flatnonzero(np.isfinite(problem.x_min) | np.isfinite(problem.x_max))
        self._qp = StateBoundedQP(problem.num_inputs, len(self._rows))

    def merit(self, x: np.ndarray, u: np.ndarray, plan, weight: float) -> float:
        """cost + weight * sum of the bound excesses of (x, u) on `plan`'s knots."""
        p = self.problem
        cost = p.trajectory_cost(x, u, plan.start_knot, plan.terminal_cost)
        return cost + weight * float(np.sum(bound_excess(x, p.x_min, p.x_max)))

    def forward(self, plan, mu: float):
        """The forward pass (13)-(14) with the one-step rows and shift mu; returns (x, u,
        max |du|), or None when a QP fails or the roll-out leaves the finite numbers."""
        p, rows = self.problem, self._rows
        a, b = plan.model.a, plan.model.b
        eye = np.eye(p.num_inputs)
        x_new = np.empty_like(plan.x)
        u_new = np.empty_like(plan.u)
        x_new[0] = plan.x[0]
        step = 0.0
        low, high = p.x_min[rows], p.x_max[rows]
        for k in range(len(plan.u)):
            dx = x_new[k] - plan.x[k]
            predicted = plan.x[k + 1][rows] + a[k][rows] @ dx
            result = self._qp.solve(plan.hessian[k] + mu * eye, plan.feedback_gain[k] @ dx + plan.gradient[k],
                                    p.u_min - plan.u[k], p.u_max - plan.u[k], b[k][rows], low - predicted,
                                    high - predicted)
            if result.status != QPStatus.SOLVED:
                return None
            u_new[k] = np.clip(plan.u[k] + result.x, p.u_min, p.u_max)
            step = max(step, float(np.max(np.abs(u_new[k] - plan.u[k]))))
            x_new[k + 1] = p.dynamics.step(x_new[k], u_new[k], (plan.start_knot + k) * p.time_step)
            if not np.all(np.isfinite(x_new[k + 1])):
                return None
        return x_new, u_new, step

    def improve(self, plan, mu: float, options):
        """Raises mu until a forward pass lowers the merit (to within the options'
        `rounding_tolerance` of it); returns (new plan with shifted gradient, next mu, max
        |du|) as `SuccessiveApproximationSolver.improve` does, or None without a descent."""
        weight = excess_weight(plan.state_multipliers)
        merit = self.merit(plan.x, plan.u, plan, weight)
        bound = merit + options.rounding_tolerance * abs(merit)
        eye = np.eye(self.problem.num_inputs)
        while mu <= options.max_regularization:
            outcome = self.forward(plan, mu)
            if outcome is not None:
                x_new, u_new, step = outcome
                new_merit = self.merit(x_new, u_new, plan, weight)
                if np.isfinite(new_merit) and new_merit < bound:
                    shifted = (plan.gradient
                               + (plan.feedback_gain @ (x_new[:-1] - plan.x[:-1])[:, :, None])[:, :, 0]
                               + ((plan.hessian + mu * eye) @ (u_new - plan.u)[:, :, None])[:, :, 0])
                    cost = self.problem.trajectory_cost(x_new, u_new, plan.start_knot, plan.terminal_cost)
                    new_plan = dataclasses.replace(plan, u=u_new, x=x_new, gradient=shifted, cost=cost,
                                                   hessian=plan.hessian + mu * eye)
                    return new_plan, max(mu / options.regularization_factor, options.min_regularization), step
            mu = max(mu * options.regularization_factor, options.min_regularization)
        return None


def proximal_window_step(solver, plan, mu: float):
    """One step of the bounded proximal method over a window (CII's preparation on a bounded
    plan): the subproblem (5) of `plan`'s model with the state bounds, solved exactly over the
    window by PIQP (`ProximalSubproblem`), rolled out on the nonlinear map with the QP's
    feedback on its free inputs, and accepted when it lowers cost + w |excess|_1 (w twice the
    largest multiplier, at least `MIN_WEIGHT`); mu is raised until one does, as the offline
    solve's `proximal_step` does. The new plan's multipliers are the QP's, carried to the next
    window; its cQP is its linearisation's with them in r, (12'), the gradient moved to the
    new plan as `SuccessiveApproximationSolver.improve` moves it.

    Returns (new plan, next mu, max |du|) or None when no mu up to the options'
    `max_regularization` lowers the merit.
    """
    p, opts = solver.problem, solver.options
    model = plan.model
    h, t0 = p.time_step, plan.start_knot * p.time_step
    sub = ProximalSubproblem(model, lower=p.u_min - plan.u, upper=p.u_max - plan.u,
                             state_lower=p.x_min - plan.x, state_upper=p.x_max - plan.x)
    mu = sub.smallest_mu(mu)
    weight_floor = excess_weight(plan.state_multipliers)
    excess = float(np.sum(bound_excess(plan.x, p.x_min, p.x_max)))
    cost = p.trajectory_cost(plan.x, plan.u, plan.start_knot, plan.terminal_cost)
    while mu <= opts.max_regularization:
        outcome = sub.solve(mu)
        if outcome is not None:
            du, _, gains, _ = outcome
            weight = max(weight_floor, excess_weight(sub.state_multipliers))
            merit = cost + weight * excess
            x_new, u_new = p.dynamics.loops.gains_rollout(plan.x, plan.u, du, gains, model.a, model.b, 1.0,
                                                          p.u_min, p.u_max, t0, h)
            new_cost = p.trajectory_cost(x_new, u_new, plan.start_knot, plan.terminal_cost)
            new_merit = new_cost + weight * float(np.sum(bound_excess(x_new, p.x_min, p.x_max)))
            if np.isfinite(new_merit) and new_merit < merit + opts.rounding_tolerance * abs(merit):
                multipliers = sub.state_multipliers.copy()
                multipliers[0] = 0.0
                coefficients = solver.with_coefficients(dataclasses.replace(
                    plan, hessian=None, feedback_gain=None, gradient=None, state_multipliers=multipliers))
                moved = (coefficients.gradient
                         + (coefficients.feedback_gain @ (x_new[:-1] - plan.x[:-1])[:, :, None])[:, :, 0]
                         + (coefficients.hessian @ (u_new - plan.u)[:, :, None])[:, :, 0])
                new_plan = dataclasses.replace(coefficients, u=u_new, x=x_new, gradient=moved, cost=new_cost)
                step = float(np.max(np.abs(u_new - plan.u), initial=0.0))
                return new_plan, max(mu / opts.regularization_factor, opts.min_regularization), step
        mu = max(mu * opts.regularization_factor, opts.min_regularization, 1e-12)
    return None
