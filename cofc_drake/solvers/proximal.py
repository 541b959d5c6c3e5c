"""The proximal subproblem: (5) solved exactly as a box QP with a trust-region weight mu.

Around a nominal (u*, x*) the linear-quadratic subproblem (5) is solved exactly, all
knots coupled, with a proximal term mu/2 |du|^2 added to its input weight::

    min  sum_k [ l_x' dx_k + l_u' du_k + 1/2 dx_k' l_xx dx_k + du_k' l_ux dx_k
                 + 1/2 du_k' (l_uu + mu I) du_k ] + phi_x' dx_N + 1/2 dx_N' phi_xx dx_N
    s.t. dx_{k+1} = A_k dx_k + B_k du_k,  dx_0 = 0,  u_min - u*_k <= du_k <= u_max - u*_k

Two exact solvers of the same QP, chosen by the problem's structure:

- no running state terms (l_x = l_xx = l_ux = 0, diagonal l_uu >= 0; the case study,
  whose l_uu = 0 leaves mu as the only input weight, and the UR10 task (26)): the QP
  condensed onto the inputs, with r = rank(phi_xx) dual variables
  (`cofc_drake.qp.condensed`);
- otherwise, up to `DENSE_LIMIT` inputs in all (N m): the QP condensed onto the
  inputs as a dense box QP (dx = G du with G the stacked sensitivities), solved by
  `BoxQP` (proxsuite's dense solver, polished on its active set);
- beyond that: the sparse QP in (du, dx) by proxsuite (`cofc_drake.solvers.subproblem`). On
  the pendulum swing-up with a running state cost (350 knots) the dense form was
  measured 6x faster than the sparse one (2.4 s against 15 s for the whole solve).

The step is a rollout of u* + alpha du + K (x - x* - alpha dx_lin) on the nonlinear
map, K the feedback law of the same QP on its free inputs (`free_set_gains`), with
alpha halved down to `min_step` until the cost drops. mu follows the ratio of the
actual to the predicted decrease (a trust region): lowered after a full step that
did at least half of what the model predicted, raised when the ratio is below 0.1
or no step lowers the cost. Like (11), the model neglects the co-state-weighted
second derivatives of the dynamics (Gauss-Newton), so convergence near the end is
linear, but every iteration solves (5), not one sweep of it.
"""

from __future__ import annotations

import time

import numpy as np

from cofc_drake.dynamics.linearization import Linearization, condense
from cofc_drake.qp.box_qp import BoxQP, QPStatus
from cofc_drake.qp.condensed import (
    condensable_input_weight,
    free_set_gains,
    psd_factor,
    solve_condensed_box_qp,
    terminal_sensitivities,
)
from cofc_drake.solvers.subproblem import solve_bounded_lq_subproblem, solve_lq_subproblem, solve_precisely

# mu when it must be positive (no input weight at all) and the options allow zero
_SMALLEST_MU = 1e-12

ELASTIC_WEIGHT = 1e3
"""The least price per unit of bound excess in an elastic subproblem (`solve_bounded_lq_subproblem`),
raised to the merit function's weight when that is higher (1e6 left PIQP at its iteration cap)."""

DENSE_LIMIT = 2000
"""Largest N m whose subproblem with running state terms is solved as a dense QP."""


def _model_change(model: Linearization, du, dx) -> float:
    """Value of the subproblem's objective at (du, dx), without the mu term."""
    lx, lu, lxx, lux, luu = model.lx, model.lu, model.lxx, model.lux, model.luu
    phi_x, phi_xx = model.phi_x, model.phi_xx
    x_k = dx[:-1]
    running = (np.einsum("ki,ki->", lx, x_k) + np.einsum("ki,ki->", lu, du)
               + 0.5 * np.einsum("ki,kij,kj->", x_k, lxx, x_k)
               + np.einsum("ki,kij,kj->", du, lux, x_k)
               + 0.5 * np.einsum("ki,kij,kj->", du, luu, du))
    end = dx[-1]
    return float(running + phi_x @ end + 0.5 * end @ phi_xx @ end)


class ProximalSubproblem:
    """The exact subproblem of one linearisation, for any mu.

    Args:
        model: The linearisation (`Iterate.model`).
        lower, upper: Bounds of du (N, m).
        multiplier: Warm start of the condensed dual (`solve_condensed_box_qp`).
        state_lower, state_upper: Bounds of dx (N+1, n) (x_min - x*, x_max - x*) for a problem
            with state bounds, which is then always solved as the sparse QP with them
            (`solve_bounded_lq_subproblem`); its state multipliers and feasibility are kept as
            `state_multipliers` and `feasible` after each `solve`.
        precise: Solve the bounded QP at `PRECISE_TOLERANCES` (`solve_precisely`).
    """

    def __init__(self, model: Linearization, *, lower: np.ndarray, upper: np.ndarray,
                 multiplier=None, state_lower=None, state_upper=None, precise: bool = False):
        self.model = model
        self.precise = precise
        self.lower, self.upper = lower, upper
        self.state_lower, self.state_upper = state_lower, state_upper
        self.state_multipliers = None
        self.feasible = True
        self.elastic_weight = ELASTIC_WEIGHT  # the price of a unit of excess where the bounds cannot be met
        bounded = state_lower is not None
        psd_factor(model.phi_xx)  # a clear error for an indefinite terminal Hessian
        self.input_weight = (None if bounded else
                             condensable_input_weight(model.lx, model.lxx, model.lux, model.luu))
        self.condensed = self.input_weight is not None
        self.needs_mu = (np.any(self.input_weight <= 0) if self.condensed
                         else np.linalg.eigvalsh(model.luu).min() <= 0)
        self._sensitivities = terminal_sensitivities(model.a, model.b) if self.condensed else None
        small = model.b.shape[0] * model.b.shape[2] <= DENSE_LIMIT
        self.dense = not bounded and not self.condensed and small
        self._dense_qp = None
        self._condensed = None
        self.multiplier = multiplier  # the condensed dual's warm start, carried between solves

    def smallest_mu(self, mu: float) -> float:
        return max(mu, _SMALLEST_MU) if self.needs_mu else mu

    def solve(self, mu: float):
        """Returns (du (N, m), free mask (N, m), gains (N, m, n), model change) or None
        when the QP solver fails at this mu."""
        model = self.model
        a, b, lxx, lux, luu, phi_xx = model.a, model.b, model.lxx, model.lux, model.luu, model.phi_xx
        m = b.shape[2]
        if self.condensed:
            d = self.input_weight + mu
            sub = solve_condensed_box_qp(self._sensitivities, d, model.lu, self.lower, self.upper,
                                         model.phi_x, phi_xx, multiplier=self.multiplier)
            self.multiplier = sub.multiplier
            du, free = sub.du, sub.free
            change = sub.predicted_change - 0.5 * mu * float(np.sum(du ** 2))
            gains = free_set_gains(a, b, d, phi_xx, free, semi_implicit_step=model.semi_implicit_step)
            return du, free, gains, change
        if self.state_lower is not None:
            if self.precise:
                sub = solve_precisely(model, self.lower, self.upper, mu, state_lower=self.state_lower,
                                      state_upper=self.state_upper, elastic_weight=self.elastic_weight)
            else:
                sub = solve_bounded_lq_subproblem(
                    model, self.lower, self.upper, mu, state_lower=self.state_lower,
                    state_upper=self.state_upper, elastic_weight=self.elastic_weight)
            if not sub.solved:
                return None
            du = sub.du
            self.dx, self.state_multipliers, self.feasible = sub.dx, sub.state_multipliers, sub.feasible
            change = _model_change(model, du, sub.dx)
        elif self.dense:
            if self._dense_qp is None:  # condensed once per linearisation, for every mu
                # dx_0 = 0: the state gain is not needed
                self._condensed = condense(model)[:2]
                self._dense_qp = BoxQP(len(self._condensed[1]))
            hessian, gradient = self._condensed
            result = self._dense_qp.solve(hessian + mu * np.eye(len(gradient)), gradient,
                                          self.lower.ravel(), self.upper.ravel())
            if result.status != QPStatus.SOLVED or not np.all(np.isfinite(result.x)):
                return None
            du = np.clip(result.x.reshape(self.lower.shape), self.lower, self.upper)
            flat = du.ravel()
            change = float(gradient @ flat + 0.5 * flat @ hessian @ flat)
        else:
            sub = solve_lq_subproblem(model, self.lower, self.upper, mu)
            if not sub.solved or not np.all(np.isfinite(sub.du)):
                return None
            du = sub.du
            change = _model_change(model, du, sub.dx)
        margin = 1e-9 * (1.0 + np.abs(self.upper - self.lower))
        free = (du > self.lower + margin) & (du < self.upper - margin)
        d = luu + mu * np.eye(m)
        gains = free_set_gains(a, b, d, phi_xx, free, lxx=lxx, lux=lux)
        return du, free, gains, change


def bound_excess(x: np.ndarray, x_min: np.ndarray, x_max: np.ndarray) -> np.ndarray:
    """How far states x (K+1, n) lie outside [x_min, x_max] entry by entry (0 inside; row 0,
    the given initial state, is never counted)."""
    excess = np.maximum(np.maximum(x_min - x, x - x_max), 0.0)
    excess[0] = 0.0
    return excess


def proximal_step(solver, plan, mu: float, subproblem: ProximalSubproblem, weight: float = 0.0):
    """One accepted step from `plan`, raising mu until the cost drops.

    With state bounds (a `subproblem` made with them) the subproblem keeps the linearised
    bounds, and a step is accepted when it lowers the exact penalty (merit) function
    cost + weight * sum of the bound excesses (l1), `weight` raised above twice the largest
    multiplier (or to the elastic price where the bounds could not be met); without, the
    merit is the cost.

    Returns (x, u, cost, next mu, max |du|, merit decrease, weight) or None when no mu up
    to the options' `max_regularization` lowers the merit.
    """
    p, opts = solver.problem, solver.options
    a, b = plan.model.a, plan.model.b
    h = p.time_step
    bounded = subproblem.state_lower is not None
    clock = time.perf_counter()
    mu = subproblem.smallest_mu(mu)
    subproblem.elastic_weight = max(ELASTIC_WEIGHT, weight)
    excess = float(np.sum(bound_excess(plan.x, p.x_min, p.x_max))) if bounded else 0.0
    while mu <= opts.max_regularization:
        outcome = subproblem.solve(mu)
        clock = solver.record_time("backward", clock)
        if outcome is None:
            mu = _raised(mu, opts)
            continue
        du, _, gains, model_change = outcome
        predicted = model_change
        if bounded:
            if subproblem.feasible:  # the exact penalty needs a weight above every multiplier
                weight = max(weight, 2.0 * float(np.max(np.abs(subproblem.state_multipliers), initial=0.0)))
            else:  # the elastic subproblem's price: its step is a descent direction of this merit
                weight = max(weight, subproblem.elastic_weight)
            predicted += weight * (float(np.sum(bound_excess(plan.x + subproblem.dx, p.x_min, p.x_max)))
                                   - excess)
        merit = plan.cost + weight * excess
        alpha = 1.0
        while True:
            x_new, u_new = p.dynamics.loops.gains_rollout(plan.x, plan.u, du, gains, a, b, alpha,
                                                          p.u_min, p.u_max, 0.0, h)
            cost = p.trajectory_cost(x_new, u_new)
            new_merit = cost + (weight * float(np.sum(bound_excess(x_new, p.x_min, p.x_max)))
                                if bounded else 0.0)
            if (np.isfinite(new_merit) and new_merit < merit) or alpha <= opts.min_step:
                break
            alpha *= 0.5
        clock = solver.record_time("forward", clock)
        if np.isfinite(new_merit) and new_merit < merit:
            ratio = (new_merit - merit) / predicted if predicted < 0 else 0.0
            if alpha == 1.0 and ratio > 0.5:
                mu = max(mu / opts.regularization_factor, opts.min_regularization)
            elif ratio < 0.1:
                mu = max(mu * opts.regularization_factor, opts.min_regularization)
            step = float(np.max(np.abs(u_new - plan.u)))
            return x_new, u_new, cost, mu, step, merit - new_merit, weight
        mu = _raised(mu, opts)
    return None


def _raised(mu: float, opts) -> float:
    return max(mu * opts.regularization_factor, opts.min_regularization, _SMALLEST_MU)
