"""CII's preparation on a plan that its state bounds hold: a bounded proximal step over its window.

The paper's preparation is one sweep (11)-(14), which re-optimises the cost alone. At a plan
whose state bounds are active the cost descends by crossing them (that is what their
multipliers balance), so a sweep that accepts any decrease of the cost slides off the plan,
step after step, with nothing perturbing it. Beyond the paper, on such a plan CII's
preparation is one step of the offline solve's bounded proximal method over the window
(`proximal_window_step`): the subproblem (5) with the state bounds, exactly over the window
(PIQP), rolled out with its feedback on the free inputs, accepted on the exact penalty
cost + w |excess|_1 (w twice the largest multiplier, at least `MIN_WEIGHT`). Its multipliers
go with the new plan to the next preparation, and into the feedback's r, (12').

On the UR10's default task (velocity limits, model error, pulses) this step costs more than
the paper's sweep with the feedback's rows, and in Python it takes 5.7 ms a preparation on
a 50-knot window: `ControllerOptions.cii_bounded_preparation` chooses, and the UR10 case takes
the paper's sweep (docs/comparisons.md, with the commands).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.solvers.proximal import ProximalSubproblem, bound_excess

MIN_WEIGHT = 1.0
"""The least price of a unit of bound excess in the acceptance test [cost units per state unit]."""


def excess_weight(multipliers: np.ndarray | None) -> float:
    """w of the exact penalty: twice the largest |nu|, at least `MIN_WEIGHT`."""
    largest = 0.0 if multipliers is None else float(np.max(np.abs(multipliers), initial=0.0))
    return max(2.0 * largest, MIN_WEIGHT)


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
                             state_lower=p.x_min - plan.x, state_upper=p.x_max - plan.x, precise=True)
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
                # the QP's multipliers balance its proximal term mu du too: kept in the gradient, the
                # new plan's cQP is its KKT point (du = 0 at dx = 0) at any mu the step was taken with
                moved = (coefficients.gradient + mu * du
                         + (coefficients.feedback_gain @ (x_new[:-1] - plan.x[:-1])[:, :, None])[:, :, 0]
                         + (coefficients.hessian @ (u_new - plan.u)[:, :, None])[:, :, 0])
                new_plan = dataclasses.replace(coefficients, u=u_new, x=x_new, gradient=moved, cost=new_cost)
                step = float(np.max(np.abs(u_new - plan.u), initial=0.0))
                return new_plan, max(mu / opts.regularization_factor, opts.min_regularization), step
        mu = max(mu * opts.regularization_factor, opts.min_regularization, 1e-12)
    return None
