"""Laws around an offline `Solution`: feed-forward, CI (17)-(18), the gated law of [6] and (28).

Each law is a `Policy` (the math) and a controller system of the same name without
"Policy" (the policy in a `PolicyController`).
"""

from __future__ import annotations

import numpy as np

from cofc_drake.controllers.base import Decision, Policy, PolicyController
from cofc_drake.controllers.state_bounds import OneStepStateBounds, bounded_decision
from cofc_drake.dynamics.linearization import CQPCoefficients
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import BoxQP, QPStatus
from cofc_drake.qp.state_bounded import StateBoundedQP
from cofc_drake.solution import Solution


def checked_solution(solution) -> Solution:
    """`solution` if it is a `Solution` with finite plan and cQP coefficients."""
    if not isinstance(solution, Solution):
        raise ValueError(f"solution must be a cofc_drake Solution, got {type(solution).__name__}")
    for name in ("u", "x", "hessian", "feedback_gain", "gradient"):
        if not np.all(np.isfinite(getattr(solution, name))):
            raise ValueError(f"solution.{name} has non-finite entries")
    smallest = np.linalg.eigvalsh(0.5 * (solution.hessian + np.swapaxes(solution.hessian, 1, 2)))[:, 0]
    if np.any(smallest <= 0):
        k = int(np.argmin(smallest))
        raise ValueError(f"solution.hessian[{k}] is not positive definite "
                         f"(smallest eigenvalue {smallest[k]:.3g})")
    return solution


def check_problem_and_solution(problem: OptimalControlProblem, solution: Solution) -> Solution:
    """`solution` if it is a checked solution of `problem` (ValueError otherwise)."""
    checked_solution(solution)
    if not isinstance(problem, OptimalControlProblem):
        raise ValueError(f"problem must be an OptimalControlProblem, got {type(problem).__name__}")
    if solution.problem_fingerprint and solution.problem_fingerprint != problem.fingerprint():
        raise ValueError("solution was computed for a different problem "
                         f"({solution.problem_fingerprint} != {problem.fingerprint()})")
    if solution.num_knots != problem.num_knots:
        raise ValueError(f"solution has {solution.num_knots} knots, the problem {problem.num_knots}")
    if not np.isclose(solution.time_step, problem.time_step, rtol=1e-9, atol=0):
        raise ValueError(f"solution has time step {solution.time_step!r}, the problem {problem.time_step!r}")
    if solution.u.shape[1] != problem.num_inputs or solution.x.shape[1] != problem.num_states:
        raise ValueError(f"solution has {solution.x.shape[1]} states and {solution.u.shape[1]} inputs, "
                         f"the problem {problem.num_states} and {problem.num_inputs}")
    return solution


class SolutionPolicy(Policy):
    """Base of the laws that follow one offline solution; falls back to its u_opt(t_k)."""

    def __init__(self, solution: Solution):
        s = checked_solution(solution)
        super().__init__(num_states=s.x.shape[1], u_min=s.u_min, u_max=s.u_max, time_step=s.time_step,
                         num_knots=s.num_knots, initial_input=s.u[0])
        self.solution = s
        self.trust_plan(s.x)

    def fallback(self, k, memory):
        return self.solution.u[k].copy()


class FeedforwardPolicy(SolutionPolicy):
    """u = u_opt(t_k), whatever the state (Fig. 2 responses 1 and 6)."""

    def control(self, k, x, memory):
        return Decision(self.solution.u[k], QPStatus.SOLVED)


class ConstrainedFeedbackPolicy(SolutionPolicy):
    """CI, eqs. (16)-(18): u = u_opt(t_k) + du, with dx = x - x_opt(t_k) and

        du = argmin_{u_min - u_k <= du <= u_max - u_k} 1/2 du' H_k du + du' (G_k dx + g_k).

    The memory is the QP's active set, the next solve's warm start.

    With `state_bounds` (beyond the paper; off by default) the cQP also keeps the next
    state the model predicts inside the problem's state bounds, x_min <= x*_{k+1} +
    A_k dx + B_k du <= x_max, where the input box allows; where it does not, the box wins
    and the least violation is kept (``status``'s ``state_bounds`` says which,
    `StateBoundStatus`). Where the box QP's input already meets the bounds (most steps)
    the law is CI exactly.

    Args:
        solution: The offline plan.
        coefficients: The cQP per knot (default: the solution's own, (18); the Riccati
            law (37) passes `RiccatiCoefficients.cqp`).
        state_bounds: The bounds to keep along the plan (`OneStepStateBounds.along`), or None.
    """

    def __init__(self, solution: Solution, *, coefficients: CQPCoefficients | None = None,
                 state_bounds: OneStepStateBounds | None = None):
        super().__init__(solution)
        cqp = self.solution.cqp if coefficients is None else coefficients
        if cqp.num_knots != self.num_knots or not all(
                np.all(np.isfinite(a)) for a in (cqp.hessian, cqp.feedback_gain, cqp.gradient)):
            raise ValueError(f"coefficients must be finite and have {self.num_knots} knots")
        self.cqp = cqp
        self._qp = BoxQP(self.num_inputs)
        s = self.solution
        self._lower = s.u_min - s.u
        self._upper = s.u_max - s.u
        if state_bounds is not None:
            if not isinstance(state_bounds, OneStepStateBounds):
                raise ValueError("state_bounds must be OneStepStateBounds (OneStepStateBounds.along), "
                                 f"got {type(state_bounds).__name__}")
            if state_bounds.num_knots != self.num_knots or state_bounds.b.shape[1:] != (
                    self.num_states, self.num_inputs):
                raise ValueError(f"state_bounds must have {self.num_knots} knots, {self.num_states} states "
                                 f"and {self.num_inputs} inputs, got shape {state_bounds.b.shape} for B")
            self._bounded_qp = StateBoundedQP(self.num_inputs, max(state_bounds.num_rows, 1))
        self.state_bounds = state_bounds

    @property
    def num_qp_variables(self) -> int:
        """Size of the online QP: m, whatever the horizon (Table I's O(1))."""
        return self._qp.num_variables

    def initial_memory(self):
        # one input: the closed form needs no warm start, so there is nothing to keep
        return None if self.num_inputs == 1 else np.zeros(self.num_inputs, dtype=int)

    def control(self, k, x, working):
        s = self.solution
        if self.state_bounds is not None:
            dx = x - s.x[k]
            return bounded_decision(self._bounded_qp, self.cqp.hessian[k], self.cqp.linear_term(k, dx),
                                    self._lower[k], self._upper[k], self.state_bounds.rows_at(k, dx), s.u[k],
                                    working=working, memory_of=lambda w: w)
        result = self._qp.solve(self.cqp.hessian[k], self.cqp.linear_term(k, x - s.x[k]), self._lower[k],
                                self._upper[k], working_set=working)
        if working is None or result.status != QPStatus.SOLVED:
            return Decision(s.u[k] + result.x, result.status, working)
        return Decision(s.u[k] + result.x, result.status, self._qp.working_set)


class GatedLinearFeedbackPolicy(SolutionPolicy):
    """The offline feedback of [6] (Fig. 2 response 2): where u_opt(t_k) lies inside the bounds
    by more than `tolerance`, du = -H_k^-1 (G_k dx + g_k), the unconstrained minimiser of
    (18); where it sits at a bound, du = 0. The output is clamped into the bounds."""

    def __init__(self, solution: Solution, *, tolerance: float = 1e-6):
        super().__init__(solution)
        if not (np.isfinite(tolerance) and tolerance >= 0):
            raise ValueError(f"tolerance must be finite and >= 0, got tolerance={tolerance!r}")
        s = self.solution
        self.interior = np.all((s.u > s.u_min + tolerance) & (s.u < s.u_max - tolerance), axis=1)
        self._inverse_hessian = np.linalg.inv(s.hessian)

    def control(self, k, x, memory):
        s = self.solution
        if not self.interior[k]:
            return Decision(s.u[k], QPStatus.SOLVED)
        du = -self._inverse_hessian[k] @ (s.feedback_gain[k] @ (x - s.x[k]) + s.gradient[k])
        return Decision(s.u[k] + du, QPStatus.SOLVED)


class SaturatedLinearFeedbackPolicy(SolutionPolicy):
    """The saturated linear feedback (28): u = clamp(u_opt(t_k) + K_k dx, u_min, u_max), with
    gains K_k (N, m, n) from an unconstrained Riccati recursion (e.g. `lqr_gains`)."""

    def __init__(self, solution: Solution, *, gains):
        super().__init__(solution)
        gains = np.asarray(gains, dtype=float)
        expected = (solution.num_knots, solution.u.shape[1], solution.x.shape[1])
        if gains.shape != expected:
            raise ValueError(f"gains must have shape {expected}, got {gains.shape}")
        if not np.all(np.isfinite(gains)):
            raise ValueError("gains has non-finite entries")
        self.gains = gains

    def control(self, k, x, memory):
        s = self.solution
        return Decision(s.u[k] + self.gains[k] @ (x - s.x[k]), QPStatus.SOLVED)


class FeedforwardController(PolicyController):
    """Plays u_opt(t) of a `Solution`, ignoring the measured state (`FeedforwardPolicy`); it
    reads ``estimated_state`` only to report a non-finite one.

    Args:
        solution: The offline plan (its knots, bounds and period [s]).
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: FeedforwardController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, *, mode: str = "deterministic", budget: float | None = None):
        super().__init__(FeedforwardPolicy(solution), mode=mode, budget=budget)


class ConstrainedFeedbackController(PolicyController):
    """CI: offline optimal feed-forward plus the online box cQP (18) (`ConstrainedFeedbackPolicy`).

    The QP is built once and warm-started from the active set kept in the Context; its
    online cost does not depend on the horizon. Past T the last knot's feed-forward and
    coefficients are held.

    Args:
        solution: The offline plan with its cQP coefficients H, G, g per knot.
        state_bounds: One-step-ahead state bounds to keep along the plan
            (`OneStepStateBounds.along(problem, solution.x, solution.u)`; default none, the
            paper's CI); see `ConstrainedFeedbackPolicy`.
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: ConstrainedFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, *, state_bounds: OneStepStateBounds | None = None,
                 mode: str = "deterministic", budget: float | None = None):
        super().__init__(ConstrainedFeedbackPolicy(solution, state_bounds=state_bounds), mode=mode,
                         budget=budget)


class GatedLinearFeedbackController(PolicyController):
    """The gated offline feedback of [6] (`GatedLinearFeedbackPolicy`).

    Args:
        solution: The offline plan with its cQP coefficients.
        tolerance: How far inside a bound u_opt must be for the gate to open [input units].
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: GatedLinearFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, *, tolerance: float = 1e-6, mode: str = "deterministic",
                 budget: float | None = None):
        super().__init__(GatedLinearFeedbackPolicy(solution, tolerance=tolerance), mode=mode, budget=budget)

    @property
    def interior_fraction(self) -> float:
        """Fraction of knots where the gate lets feedback through."""
        return float(np.mean(self.policy.interior))


class SaturatedLinearFeedbackController(PolicyController):
    """The saturated linear feedback (28) (`SaturatedLinearFeedbackPolicy`).

    Args:
        solution: The offline plan.
        gains: K_k (N, m, n) [input units per state unit], e.g. from `lqr_gains`.
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: SaturatedLinearFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, *, gains, mode: str = "deterministic",
                 budget: float | None = None):
        super().__init__(SaturatedLinearFeedbackPolicy(solution, gains=gains), mode=mode, budget=budget)
