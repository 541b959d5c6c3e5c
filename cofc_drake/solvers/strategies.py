"""The two ways one solver iteration computes its step, as classes behind `SuccessiveApproximationSolver`.

- `ProximalStrategy` (``subproblem="proximal"``, the default): the subproblem (5)
  solved exactly over the horizon with a trust-region weight mu (`cofc_drake.solvers.proximal`).
- `SweepStrategy` (``subproblem="sweep"``): the paper's (11)-(14), one backward
  recursion and one forward pass of small box QPs per iteration, with an optional
  extrapolation of the accepted step (the project's, not the paper's).

A strategy is made per solve (it keeps what carries from one iteration to the next,
the proximal dual multipliers or the sweep's extrapolation factor, which `state` and
`restore` hand over when a solve is resumed) and asks the
solver for the shared pieces: `linearize`, `improve` (the sweep's forward passes) and
the clock of the phases.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.solvers.proximal import ProximalSubproblem, proximal_step


@dataclasses.dataclass
class Step:
    """One accepted iteration: the new trajectory and its cost, the next mu, the largest
    input change and the cost decrease that the stopping rule tests."""

    x: np.ndarray
    u: np.ndarray
    cost: float
    regularization: float
    step: float
    decrease: float


class ProximalStrategy:
    """(5) solved exactly at every iteration (`ProximalSubproblem`), the dual multipliers of
    the condensed branch warm-starting the next iteration."""

    name = "proximal"
    regularization_in_cqp = False  # mu is the subproblem's trust-region weight, not part of (13)
    needs_coefficients = False  # the subproblem is built from the model (5) alone

    def __init__(self, solver):
        self._solver = solver
        self._multiplier = None

    def state(self):
        """What carries to the next iteration (picklable), for `restore`."""
        return self._multiplier

    def restore(self, state) -> None:
        self._multiplier = state

    def iterate(self, plan, mu: float) -> Step | None:
        """The accepted step from `plan` (the linearisation at the current inputs), or None
        when no mu up to the options' `max_regularization` lowers the cost."""
        p = self._solver.problem
        subproblem = ProximalSubproblem(plan.model, lower=p.u_min - plan.u, upper=p.u_max - plan.u,
                                        multiplier=self._multiplier)
        outcome = proximal_step(self._solver, plan, mu, subproblem)
        self._multiplier = subproblem.multiplier
        if outcome is None:
            return None
        x, u, cost, mu, step, decrease, _ = outcome
        return Step(x, u, cost, mu, step, decrease)


class BoundedProximalStrategy(ProximalStrategy):
    """The proximal method on a problem with state bounds: each subproblem keeps the bounds
    linearised about its nominal (a sequential QP), and steps are accepted on the l1 merit
    function (`proximal_step`). Its weight, raised to twice the largest state multiplier when
    needed, carries from one iteration to the next; so do the last subproblem's multipliers
    and feasibility, which the solver reports."""

    def __init__(self, solver):
        super().__init__(solver)
        self._weight = 0.0
        self.state_multipliers = None
        self.feasible = True
        self.stationarity = np.inf  # max |du| of the last subproblem when no step lowered the merit

    def state(self):
        return self._weight

    def restore(self, state) -> None:
        self._weight = state

    def iterate(self, plan, mu: float) -> Step | None:
        p = self._solver.problem
        subproblem = ProximalSubproblem(plan.model, lower=p.u_min - plan.u, upper=p.u_max - plan.u,
                                        state_lower=p.x_min - plan.x, state_upper=p.x_max - plan.x)
        outcome = proximal_step(self._solver, plan, mu, subproblem, self._weight)
        if subproblem.state_multipliers is not None:
            self.state_multipliers, self.feasible = subproblem.state_multipliers, subproblem.feasible
        if outcome is None:
            smallest = subproblem.solve(subproblem.smallest_mu(self._solver.options.min_regularization))
            self.stationarity = float(np.max(np.abs(smallest[0]))) if smallest is not None else np.inf
            return None
        x, u, cost, mu, step, decrease, self._weight = outcome
        return Step(x, u, cost, mu, step, decrease)

    def polish(self, x: np.ndarray, u: np.ndarray, cost: float):
        """Full steps of the bounded subproblem at its least mu, solved precisely, from where the
        merit stopped the solve (x, u, cost); returns the last one kept as (x, u, cost, steps).

        Near a bounded optimum a full step leaves the linearised bounds' states a little
        outside the nonlinear ones (second order in the step), and the exact penalty prices
        that excess above the cost the step saves: the solve stops with the subproblem still
        stepping (1e-3 N m at the bounded pendulum's, against 2e-8 after 7 full steps). A plan
        that CII re-optimises at every knot, and whose multipliers the feedback takes, needs
        its KKT point. A step is kept while the steps shrink, the states stay within the
        options' `state_tolerance` and the cost rises by no more than its `relative_tolerance`.
        """
        solver, p, opts = self._solver, self._solver.problem, self._solver.options
        last, steps = np.inf, 0
        for _ in range(POLISH_STEPS):
            plan = solver.linearize(0, x, u, coefficients=False)
            sub = ProximalSubproblem(plan.model, lower=p.u_min - u, upper=p.u_max - u,
                                     state_lower=p.x_min - x, state_upper=p.x_max - x, precise=True)
            outcome = sub.solve(sub.smallest_mu(opts.min_regularization))
            if outcome is None:
                break
            du, _, gains, _ = outcome
            size = float(np.max(np.abs(du), initial=0.0))
            if size <= opts.input_tolerance or size >= last:
                break
            x_new, u_new = p.dynamics.loops.gains_rollout(x, u, du, gains, plan.model.a, plan.model.b, 1.0,
                                                          p.u_min, p.u_max, 0.0, p.time_step)
            new_cost = p.trajectory_cost(x_new, u_new)
            if (not np.isfinite(new_cost) or new_cost > cost + opts.relative_tolerance * abs(cost)
                    or solver._outside_state_bounds(x_new)):
                break
            x, u, cost, last, steps = x_new, u_new, new_cost, size, steps + 1
        return x, u, cost, steps


POLISH_STEPS = 10
"""The most full steps `BoundedProximalStrategy.polish` takes (the bounded pendulum's KKT point
takes 7 to 2e-8 N m)."""


class SweepStrategy:
    """The paper's sweep (11)-(14): mu raised until the forward pass lowers the cost, then
    (with ``extrapolation``) u + omega du tried, omega adapted between 1.5 and
    ``max_extrapolation``."""

    name = "sweep"
    regularization_in_cqp = True  # the final mu stays in the cQP Hessian of (13)
    needs_coefficients = True  # the forward pass (13)-(14) is the cQP's

    def __init__(self, solver):
        self._solver = solver
        self._omega = 2.0

    def state(self):
        """What carries to the next iteration (picklable), for `restore`."""
        return self._omega

    def restore(self, state) -> None:
        self._omega = state

    def iterate(self, plan, mu: float) -> Step | None:
        solver, opts = self._solver, self._solver.options
        outcome = solver.improve(plan, mu)
        if outcome is None:
            return None
        new_plan, mu, step = outcome
        x, u, cost = self._extrapolate(plan.u, new_plan)
        if cost < new_plan.cost:
            self._omega = min(1.5 * self._omega, opts.max_extrapolation)
        elif opts.extrapolation:
            self._omega = max(1.5, 0.5 * self._omega)
        return Step(x, u, cost, mu, step, plan.cost - new_plan.cost)

    def _extrapolate(self, u, new_plan):
        """The accepted step of (14), or u + omega du (clipped) when that costs less."""
        if self._solver.options.extrapolation:
            p = self._solver.problem
            u_far = p.clip(u + self._omega * (new_plan.u - u))
            x_far = p.dynamics.rollout(p.x0, u_far)
            cost_far = p.trajectory_cost(x_far, u_far)
            if cost_far < new_plan.cost:
                return x_far, u_far, cost_far
        return new_plan.x, new_plan.u, new_plan.cost


STRATEGIES = {"proximal": ProximalStrategy, "condensed": ProximalStrategy, "sweep": SweepStrategy}
"""The strategy of each ``SolverOptions.subproblem`` name ("condensed" is the proximal
method's former name)."""
