"""The iterative constrained optimal-control method of Section II, eqs. (10)-(14).

Discrete-time form (reading.md section 2). Around a nominal (u*, x*), backwards
from R_N = phi_xx, r_N = phi_x::

    R_k = l_xx + A_k' R_{k+1} A_k                      (11), a Lyapunov recursion
    r_k = l_x  + A_k' r_{k+1}                          (12) with du = 0, see below
    H_k = l_uu + B_k' R_{k+1} B_k,  G_k = l_ux + B_k' R_{k+1} A_k,  g_k = l_u + B_k' r_{k+1}

and forwards, on the nonlinear map, from x_0::

    du_k = argmin_{du in dU_k} 1/2 du' (H_k + mu I) du + du' (G_k dx_k + g_k)    (13)
    u_k <- u*_k + du_k (always inside U)                                         (14)

Treatment of the du term of (12): r is the exact discrete co-state of the
nominal trajectory (du = 0 in (12)), and the dependence of the update on dx is
closed through the forward pass, where dx_k = x_k - x*_k is measured on the
nonlinear rollout. At a fixed point du = 0, so r equals the co-state of the
Pontryagin conditions; the du term then vanishes, as reading.md requires.
The first-order effect of the step on the co-state enters where a plan is handed
to a controller mid-iteration: `improve` returns the new plan with its gradient
shifted onto it (used by CII).

Convergence control (footnote 1): H_k has its smallest eigenvalue raised to at
least `min_eigenvalue` and mu >= 0 is raised by `regularization_factor` until
the cost decreases, and lowered after every accepted step.

Convergence is linear. Each forward pass chooses du_k knowing the updated past
(through dx and R) but the old future, like one Gauss-Seidel sweep; on a 40-knot
linear-quadratic problem it needs about 3000 iterations for 1e-5 accuracy
(tests/test_solver.py), and on the bang-bang case study the cost keeps creeping
down for thousands of iterations. `min_eigenvalue` is the main tuning knob when
Luu = 0 (the case study uses 3e-5).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
from tqdm.auto import tqdm

from cofc_drake.box_qp import BoxQP, raise_smallest_eigenvalue
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Stopping rules and convergence control of `SuccessiveApproximationSolver`.

    Attributes:
        max_iterations: Iteration cap.
        relative_tolerance: Stop when an accepted step lowers the cost by less
            than this fraction of the cost (plus `absolute_tolerance`).
        absolute_tolerance: Absolute part of the cost-decrease test.
        input_tolerance: Stop when an accepted step moves no input by more than this.
        min_eigenvalue: Floor on the smallest eigenvalue of every cQP Hessian.
        initial_regularization: Starting mu.
        min_regularization: mu never drops below this.
        max_regularization: Give up ("no_descent") when mu would exceed this.
        regularization_factor: Multiplier applied to mu on a failed/accepted step.
        extrapolation: After each accepted step du of (14), also try u + omega du
            (clipped into U) and keep it when it costs less; omega grows by 1.5 on
            success and halves (not below 1.5) on failure. An acceleration of our
            own, not in the paper: the fixed points are those of (14), since
            du = 0 there. Off gives the plain method.
        max_extrapolation: Upper limit of omega.
        coarsening: The default initial guess first solves the same problem on
            a grid this many times coarser (if the horizon divides into at least
            10 such steps), from the best constant input, and holds its inputs
            over the fine steps. 1 turns this off.
        coarse_iterations: Iteration cap of that coarse solve.
        subproblem: How the du term of (12) is treated. "sweep": r is the
            nominal co-state and the forward pass closes the cQP on the rollout
            (one Gauss-Seidel-like sweep, linear convergence). "exact": the
            subproblem (5) is first solved as one sparse box QP over the horizon
            (`cofc_drake.subproblem`), r is recomputed with its du, and the same
            forward pass follows. Experimental: exact on linear-quadratic problems
            (a few iterations), but on the UR10 it stalls after a large first
            step, and on the bang-bang case study each QP is slow.
            "condensed": for running costs in u only (the UR10 task (26)), (5)
            is solved exactly as a box QP condensed onto the inputs
            (`cofc_drake.condensed`, n dual variables), and the forward pass
            rolls out u + alpha du with the subproblem's own feedback on its
            free inputs (alpha halved down to `min_step` until the cost drops; mu
            follows the ratio of actual to predicted decrease). A Gauss-Newton
            method: it neglects the co-state-weighted second derivatives of the
            dynamics, as (11) does, so it too converges linearly near the end.
        min_step: Smallest step length alpha of the condensed forward pass.
    """

    max_iterations: int = 300
    relative_tolerance: float = 1e-9
    absolute_tolerance: float = 1e-14
    input_tolerance: float = 1e-9
    min_eigenvalue: float = 1e-9
    initial_regularization: float = 1e-6
    min_regularization: float = 1e-9
    max_regularization: float = 1e12
    regularization_factor: float = 4.0
    extrapolation: bool = True
    max_extrapolation: float = 50.0
    coarsening: int = 10
    coarse_iterations: int = 300
    subproblem: str = "sweep"
    min_step: float = 1e-3

    def __post_init__(self):
        if not self.max_extrapolation >= 1:
            raise ValueError(f"max_extrapolation must be >= 1, got {self.max_extrapolation!r}")
        if self.max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {self.max_iterations!r}")
        if self.subproblem not in ("sweep", "exact", "condensed"):
            raise ValueError("subproblem must be 'sweep', 'exact' or 'condensed', "
                             f"got subproblem={self.subproblem!r}")
        if not 0 < self.min_step <= 1:
            raise ValueError(f"min_step must be in (0, 1], got {self.min_step!r}")
        if self.coarsening < 1 or self.coarse_iterations < 0:
            raise ValueError(f"coarsening must be >= 1 and coarse_iterations >= 0, got "
                             f"coarsening={self.coarsening!r}, coarse_iterations={self.coarse_iterations!r}")
        for name in ("relative_tolerance", "absolute_tolerance", "input_tolerance",
                     "min_eigenvalue", "initial_regularization", "min_regularization",
                     "max_regularization"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {name}={value!r}")
        if not self.regularization_factor > 1:
            raise ValueError(
                f"regularization_factor must be > 1, got {self.regularization_factor!r}")


@dataclasses.dataclass
class Plan:
    """A nominal trajectory on knots [start_knot, N] with its cQP coefficients.

    A plan returned by `improve` has its `gradient` moved to the new plan,
    g_k + G_k (x_k - x*_k) + (H_k + mu I)(u_k - u*_k), so that the cQP around
    the new plan returns du = 0 at dx = 0 (CII's (20) with the updated r).
    """

    start_knot: int
    u: np.ndarray
    x: np.ndarray
    hessian: np.ndarray
    feedback_gain: np.ndarray
    gradient: np.ndarray
    R: np.ndarray
    r: np.ndarray
    cost: float
    terminal_cost: object = None  # replaces the problem's phi at the plan's end when set
    model: tuple | None = None  # (A, B, lx, lu, lxx, lux, luu, phi_x, phi_xx) of the linearisation


class SuccessiveApproximationSolver:
    """Solves an `OptimalControlProblem` by the successive approximation of Section II.

    Args:
        problem: The problem.
        options: Stopping rules and convergence control.
    """

    def __init__(self, problem: OptimalControlProblem, options: SolverOptions | None = None):
        self.problem = problem
        self.options = options or SolverOptions()
        self._qp = BoxQP(problem.num_inputs)
        self.timings: dict[str, float] = {}
        """Seconds spent per phase since the last `solve` started: "derivatives" (the
        Jacobians and cost derivatives), "backward" (the recursions (11)-(12) and the
        cQP or condensed subproblem), "forward" (rollouts of the forward passes), and
        "initial_guess" (making the initial guess, e.g. the coarse-grid solve)."""

    def _clock(self, phase: str, since: float) -> float:
        now = time.perf_counter()
        self.timings[phase] = self.timings.get(phase, 0.0) + now - since
        return now

    # -- initial guesses ------------------------------------------------------------------
    def initial_inputs(self, initial_guess=None) -> np.ndarray:
        """The (N, m) inputs an initial guess stands for, clipped into U.

        Args:
            initial_guess: None (the default: the solution of the same problem on
                a grid `options.coarsening` times coarser, itself started from the
                best of the constant inputs at the lower bound, the midpoint and the
                upper bound; that best constant when the grid cannot be coarsened),
                a constant (m,), a trajectory (N, m), or a policy
                ``policy(t, x) -> u`` rolled out from x0.
        """
        p = self.problem
        num_knots, m = p.num_knots, p.num_inputs
        if initial_guess is None:
            factor = self.options.coarsening
            if factor > 1 and num_knots % factor == 0 and num_knots // factor >= 10:
                coarse_options = dataclasses.replace(
                    self.options, max_iterations=self.options.coarse_iterations, coarsening=1,
                    # the floor stands for h * Luu, so it scales with the step
                    min_eigenvalue=self.options.min_eigenvalue * factor)
                coarse = SuccessiveApproximationSolver(p.with_time_step(p.time_step * factor),
                                                       coarse_options)
                return np.repeat(coarse.solve(None).u, factor, axis=0)
            return self.best_constant_inputs()
        if callable(initial_guess):
            u = np.empty((num_knots, m))
            x = p.x0.copy()
            for k in range(num_knots):
                u[k] = p.clip(np.asarray(initial_guess(k * p.time_step, x), dtype=float).reshape(m))
                x = p.dynamics.step(x, u[k], k * p.time_step)
            return u
        guess = np.asarray(initial_guess, dtype=float)
        if guess.ndim == 0:  # one value for every input
            guess = np.full(m, float(guess))
        if guess.shape == (m,):
            guess = np.tile(guess.reshape(m), (num_knots, 1))
        if guess.shape != (num_knots, m):
            raise ValueError(f"initial_guess must have shape ({m},) or ({num_knots}, {m}), "
                             f"got shape {guess.shape}")
        if not np.all(np.isfinite(guess)):
            raise ValueError("initial_guess must be finite")
        return p.clip(guess)

    def best_constant_inputs(self) -> np.ndarray:
        """The cheapest of the constant inputs u_min, (u_min + u_max) / 2 and u_max."""
        p = self.problem
        candidates = [np.tile(c, (p.num_knots, 1)) for c in
                      (0.5 * (p.u_min + p.u_max), p.u_min, p.u_max)]
        costs = [p.cost_of_inputs(c) for c in candidates]
        return candidates[int(np.argmin(costs))]

    # -- the method -----------------------------------------------------------------------
    def solve(self, initial_guess=None, *, progress: bool = False,
              callback: Callable[[int, float], None] | None = None) -> Solution:
        """Iterates (11)-(14) from the initial guess to convergence.

        Args:
            initial_guess: See `initial_inputs`.
            progress: Show a progress bar.
            callback: Called as ``callback(iteration, cost)`` after each iteration.
        """
        start = time.perf_counter()
        p, opts = self.problem, self.options
        self.timings = {"derivatives": 0.0, "backward": 0.0, "forward": 0.0}
        u = self.initial_inputs(initial_guess)
        self.timings = {"initial_guess": time.perf_counter() - start,
                        "derivatives": 0.0, "backward": 0.0, "forward": 0.0}
        x = p.dynamics.rollout(p.x0, u)
        cost = p.trajectory_cost(x, u)
        history = [cost]
        mu = opts.initial_regularization
        omega = 2.0
        status = "max_iterations"
        iterations = 0
        bar = tqdm(total=opts.max_iterations, desc="solve", disable=not progress, leave=False)
        multiplier = None
        plan = None
        try:
            for iterations in range(1, opts.max_iterations + 1):
                if opts.subproblem == "condensed":
                    if plan is None or plan.u is not u:
                        plan = self.linearize(0, x, u)
                    outcome = self._condensed_step(plan, mu, multiplier)
                    if outcome is not None:
                        x_next, u_next, cost_next, mu, step, multiplier = outcome
                        decrease = cost - cost_next
                else:
                    plan = self.linearize(0, x, u)
                    outcome = self.improve(plan, mu)
                    if outcome is not None:
                        new_plan, mu, step = outcome
                        decrease = cost - new_plan.cost
                        x_next, u_next, cost_next = self._extrapolate(u, new_plan, omega)
                        if cost_next < new_plan.cost:
                            omega = min(1.5 * omega, opts.max_extrapolation)
                        elif opts.extrapolation:
                            omega = max(1.5, 0.5 * omega)
                if outcome is None:
                    stationary = self.stationarity(plan) <= opts.input_tolerance ** 0.5
                    status = "converged" if stationary else "no_descent"
                    break
                x, u, cost = x_next, u_next, cost_next
                history.append(cost)
                bar.update(1)
                bar.set_postfix(cost=f"{cost:.6g}", mu=f"{mu:.1e}")
                if callback is not None:
                    callback(iterations, cost)
                if (decrease <= opts.relative_tolerance * abs(cost) + opts.absolute_tolerance
                        or step <= opts.input_tolerance):
                    status = "converged"
                    break
        finally:
            bar.close()
        # the sweep's cQP carries its mu; the condensed method's mu is a trust-region
        # weight of its own subproblem, not part of the cQP (13)
        shift = mu if opts.subproblem != "condensed" else 0.0
        return self.solution_from_inputs(u, cost_history=history, iterations=iterations,
                                         status=status, regularization=shift,
                                         seconds=time.perf_counter() - start)

    def _extrapolate(self, u, new_plan, omega):
        """The accepted step of (14), or u + omega du (clipped) when that costs less."""
        if self.options.extrapolation:
            p = self.problem
            u_far = p.clip(u + omega * (new_plan.u - u))
            x_far = p.dynamics.rollout(p.x0, u_far)
            cost_far = p.trajectory_cost(x_far, u_far)
            if cost_far < new_plan.cost:
                return x_far, u_far, cost_far
        return new_plan.x, new_plan.u, new_plan.cost

    def solution_from_inputs(self, u: np.ndarray, *, cost_history=(), iterations: int = 0,
                             status: str = "max_iterations", regularization: float = 0.0,
                             seconds: float = 0.0) -> Solution:
        """The `Solution` of the plan u: its rollout, cost and cQP coefficients (13).

        Everything but u is a deterministic function of the problem and u, so a
        stored u (`cofc_drake.plan_cache`) is enough to rebuild a solution.
        """
        p = self.problem
        u = self.initial_inputs(u)
        x = p.dynamics.rollout(p.x0, u)
        final = self.linearize(0, x, u)
        return Solution(
            t=p.knot_times, u=u, x=x,
            hessian=final.hessian + regularization * np.eye(p.num_inputs),
            feedback_gain=final.feedback_gain, gradient=final.gradient, R=final.R, r=final.r,
            u_min=p.u_min.copy(), u_max=p.u_max.copy(), cost=final.cost,
            cost_history=np.asarray(cost_history, dtype=float), iterations=iterations,
            status=status, regularization=regularization, seconds=seconds,
            problem_fingerprint=p.fingerprint(),
        )

    def linearize(self, start_knot: int, x: np.ndarray, u: np.ndarray, terminal_cost=None) -> Plan:
        """Derivatives along (x, u) on knots [start_knot, start_knot + len(u)] and the
        backward pass (11)-(12); `terminal_cost` replaces phi at the end (capped horizons)."""
        p, opts = self.problem, self.options
        h = p.time_step
        num_knots, n, m = len(u), p.num_states, p.num_inputs
        t = h * (start_knot + np.arange(num_knots))
        clock = time.perf_counter()
        a, b = p.dynamics.jacobians(x, u, t0=start_knot * h)
        if p.running_cost is not None:
            d = p.running_cost.derivatives(x[:-1], u, t)
            lx, lu, lxx, lux, luu = h * d.lx, h * d.lu, h * d.lxx, h * d.lux, h * d.luu
        else:
            lx, lu = np.zeros((num_knots, n)), np.zeros((num_knots, m))
            lxx = np.zeros((num_knots, n, n))
            lux, luu = np.zeros((num_knots, m, n)), np.zeros((num_knots, m, m))
        terminal = p.terminal_cost if terminal_cost is None else terminal_cost
        if terminal is not None:
            phi_x, phi_xx = terminal.derivatives(x[-1])
        else:
            phi_x, phi_xx = np.zeros(n), np.zeros((n, n))
        clock = self._clock("derivatives", clock)
        R = np.empty((num_knots + 1, n, n))
        r = np.empty((num_knots + 1, n))
        R[-1], r[-1] = 0.5 * (phi_xx + phi_xx.T), phi_x
        a_t = np.swapaxes(a, 1, 2).copy()
        for k in range(num_knots - 1, -1, -1):  # the sequential part: (11) and (12)
            R[k] = lxx[k] + a_t[k] @ R[k + 1] @ a[k]
            r[k] = lx[k] + a_t[k] @ r[k + 1]
        R = 0.5 * (R + np.swapaxes(R, 1, 2))
        # The cQP (13) at every knot, from R_{k+1} and r_{k+1}, all knots at once.
        rb = np.einsum("kij,kjl->kil", R[1:], b)
        hess = luu + np.einsum("kji,kjl->kil", b, rb)
        gain = lux + np.einsum("kji,kjl->kil", rb, a)
        grad = lu + np.einsum("kji,kj->ki", b, r[1:])
        hess = raise_smallest_eigenvalue(hess, opts.min_eigenvalue)
        self._clock("backward", clock)
        cost = p.trajectory_cost(x, u, start_knot, terminal_cost)
        model = (a, b, lx, lu, lxx, lux, luu, phi_x, phi_xx)
        return Plan(start_knot, u, x, hess, gain, grad, R, r, cost, terminal_cost, model)

    def forward(self, plan: Plan, mu: float):
        """The forward pass (13)-(14) with shift mu; returns (x, u, cost, max |du|)."""
        p = self.problem
        m = p.num_inputs
        num_knots = len(plan.u)
        h0 = plan.start_knot * p.time_step
        clock = time.perf_counter()
        x_new = np.empty_like(plan.x)
        u_new = np.empty_like(plan.u)
        x_new[0] = plan.x[0]
        lower = p.u_min - plan.u
        upper = p.u_max - plan.u
        shift = mu * np.eye(m)
        step = 0.0
        for k in range(num_knots):
            dx = x_new[k] - plan.x[k]
            b = plan.feedback_gain[k] @ dx + plan.gradient[k]
            if m == 1:  # closed form of the one-input box QP, on floats
                du0 = min(max(-b[0] / (plan.hessian[k, 0, 0] + mu), lower[k, 0]), upper[k, 0])
                u_new[k, 0] = min(max(plan.u[k, 0] + du0, p.u_min[0]), p.u_max[0])
                step = max(step, abs(du0))
            else:
                du = self._qp.solve(plan.hessian[k] + shift, b, lower[k], upper[k]).x
                u_new[k] = p.clip(plan.u[k] + du)
                step = max(step, float(np.max(np.abs(du))))
            if not np.all(np.isfinite(u_new[k])):
                return x_new, u_new, np.inf, np.inf
            x_new[k + 1] = p.dynamics.step(x_new[k], u_new[k], h0 + k * p.time_step)
        cost = p.trajectory_cost(x_new, u_new, plan.start_knot, plan.terminal_cost)
        self._clock("forward", clock)
        return x_new, u_new, cost, step

    def _condensed_step(self, plan: Plan, mu: float, multiplier):
        """One accepted step of subproblem="condensed" from `plan`, raising mu on failure.

        Returns (x, u, cost, next mu, max |du|, multiplier) or None when no mu up to
        `max_regularization` lowers the cost."""
        from cofc_drake.condensed import (
            check_condensable,
            free_set_gains,
            solve_condensed_box_qp,
            terminal_sensitivities,
        )

        p, opts = self.problem, self.options
        clock = time.perf_counter()
        a, b, lx, lu, lxx, lux, luu, phi_x, phi_xx = plan.model
        diagonal = check_condensable(lx, lxx, lux, luu, phi_xx)
        sensitivities = terminal_sensitivities(a, b)
        lower, upper = p.u_min - plan.u, p.u_max - plan.u
        h = p.time_step
        while mu <= opts.max_regularization:
            d = diagonal + mu
            sub = solve_condensed_box_qp(sensitivities, d, lu, lower, upper, phi_x, phi_xx,
                                         multiplier=multiplier)
            gains = free_set_gains(a, b, d, phi_xx, sub.free)
            clock = self._clock("backward", clock)
            alpha = 1.0
            while True:
                x_new = np.empty_like(plan.x)
                u_new = np.empty_like(plan.u)
                x_new[0] = plan.x[0]
                predicted = np.zeros(p.num_states)
                for k in range(len(plan.u)):
                    u_new[k] = p.clip(plan.u[k] + alpha * sub.du[k]
                                      + gains[k] @ (x_new[k] - plan.x[k] - predicted))
                    x_new[k + 1] = p.dynamics.step(x_new[k], u_new[k], k * h)
                    predicted = a[k] @ predicted + alpha * (b[k] @ sub.du[k])
                cost = p.trajectory_cost(x_new, u_new)
                if (np.isfinite(cost) and cost < plan.cost) or alpha <= opts.min_step:
                    break
                alpha *= 0.5
            clock = self._clock("forward", clock)
            if np.isfinite(cost) and cost < plan.cost:
                # the Gauss-Newton model's change, without the mu term
                model_change = sub.predicted_change - 0.5 * mu * float(np.sum(sub.du ** 2))
                ratio = (cost - plan.cost) / model_change if model_change < 0 else 0.0
                if alpha == 1.0 and ratio > 0.5:
                    mu = max(mu / opts.regularization_factor, opts.min_regularization)
                elif ratio < 0.1:
                    mu = max(mu * opts.regularization_factor, opts.min_regularization)
                step = float(np.max(np.abs(u_new - plan.u)))
                return x_new, u_new, cost, mu, step, sub.multiplier
            mu = max(mu * opts.regularization_factor, opts.min_regularization)
            multiplier = sub.multiplier
        return None

    def exact_subproblem_plan(self, plan: Plan, mu: float) -> Plan | None:
        """`plan` with g_k = l_u + B' r_{k+1}, r from (12) with the du of the exact subproblem."""
        from cofc_drake.subproblem import solve_lq_subproblem

        a, b, lx, lu, lxx, lux, luu, phi_x, phi_xx = plan.model
        p = self.problem
        du, _, solved = solve_lq_subproblem(a, b, lx, lu, lxx, lux, luu, phi_x, phi_xx,
                                            p.u_min - plan.u, p.u_max - plan.u, mu)
        if not solved or not np.all(np.isfinite(du)):
            return None
        r = np.empty_like(plan.r)
        r[-1] = phi_x
        for k in range(len(du) - 1, -1, -1):  # (12) with its du term
            coupling = lux[k].T + a[k].T @ plan.R[k + 1] @ b[k]
            r[k] = lx[k] + a[k].T @ r[k + 1] + coupling @ du[k]
        gradient = lu + np.einsum("kji,kj->ki", b, r[1:])
        return dataclasses.replace(plan, r=r, gradient=gradient)

    def stationarity(self, plan: Plan) -> float:
        """max |du| of the cQP (13) at dx = 0 without regularisation: zero at a KKT point."""
        p = self.problem
        m = p.num_inputs
        worst = 0.0
        for k in range(len(plan.u)):
            lower, upper = p.u_min - plan.u[k], p.u_max - plan.u[k]
            if m == 1:
                du = np.clip(-plan.gradient[k] / plan.hessian[k, 0, 0], lower, upper)
            else:
                du = self._qp.solve(plan.hessian[k], plan.gradient[k], lower, upper).x
            worst = max(worst, float(np.max(np.abs(du))))
        return worst

    def improve(self, plan: Plan, mu: float):
        """Raises mu until the forward pass lowers the cost.

        Returns (new plan with shifted gradient, next mu, max |du|), or None when
        no mu up to `max_regularization` gives a decrease.
        """
        opts = self.options
        eye = np.eye(self.problem.num_inputs)
        while mu <= opts.max_regularization:
            trial = self.exact_subproblem_plan(plan, mu) if opts.subproblem == "exact" else plan
            if trial is None:  # the QP failed at this mu: regularise more
                mu = max(mu * opts.regularization_factor, opts.min_regularization)
                continue
            x_new, u_new, cost, step = self.forward(trial, mu)
            if np.isfinite(cost) and cost < plan.cost:
                shifted = (trial.gradient
                           + np.einsum("kij,kj->ki", plan.feedback_gain, x_new[:-1] - plan.x[:-1])
                           + np.einsum("kij,kj->ki", plan.hessian + mu * eye, u_new - plan.u))
                new_plan = dataclasses.replace(
                    plan, u=u_new, x=x_new, gradient=shifted, cost=cost,
                    hessian=plan.hessian + mu * eye)
                next_mu = max(mu / opts.regularization_factor, opts.min_regularization)
                return new_plan, next_mu, step
            mu = max(mu * opts.regularization_factor, opts.min_regularization)
        return None


def solve(problem: OptimalControlProblem, initial_guess=None, *,
          options: SolverOptions | None = None, progress: bool = False) -> Solution:
    """Convenience wrapper: `SuccessiveApproximationSolver(problem, options).solve(...)`."""
    return SuccessiveApproximationSolver(problem, options).solve(initial_guess, progress=progress)
