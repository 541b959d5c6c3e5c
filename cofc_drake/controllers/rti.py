"""RTI-MPC (29): one SQP iteration per step on the condensed QP of the remaining horizon.

At knot k the controller holds a nominal (u*, x*) on the window k .. k + nT (the
offline plan at first, then its own shifted iterate) and, prepared during the
previous step, the condensed quadratic model of the problem's cost in
dU = [du_k .. du_{k+nT-1}] (m nT variables)::

    dx_j = Phi_j dx_0 + G_j dU                               (the linearised map)
    J(dU) = 1/2 dU' H dU + (g0 + F dx_0)' dU + const         (its Gauss-Newton model)
    lower <= dU <= upper,  u* + dU inside the bounds         (29)

Feedback phase (at t_k, with the measured state): dx_0 = x_m - x*_k, solve the
box QP (dense proxsuite above 12 variables, the exact active-set method below),
warm-started by the previous solution shifted by one knot: since the nominal is
that shifted solution, the guess is dU = 0 with the previous active bounds moved
one knot on; apply u_k = u*_k + du_k. Preparation phase (same update, for t_{k+1}): the new
nominal is u* + dU shifted by one knot (the offline plan appended at the far
end), rolled out from the model's prediction of x_{k+1}; the window is
re-linearised and H, g0, F are condensed. The cost is O(nT^2) for the condensing
and O((m nT)^3) for the QP, against CI's O(m^3) (Table I). A window shorter than
the remaining horizon (`horizon_knots`) ends with the cost-to-go (10) of the
offline plan, as CII's cap does.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue

from cofc_drake.box_qp import BoxQP, QPStatus
from cofc_drake.controllers.base import SampledController, SegmentTable
from cofc_drake.costs import QuadraticCostToGo
from cofc_drake.linearization import condense
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution
from cofc_drake.solver import SuccessiveApproximationSolver


@dataclasses.dataclass(frozen=True)
class CondensedWindow:
    """The prepared QP of one step: nominal on knots start .. start + T, and H, g0, F."""

    start: int
    u: np.ndarray  # (T, m)
    x: np.ndarray  # (T + 1, n)
    hessian: np.ndarray  # (m T, m T)
    gradient: np.ndarray  # g0 (m T,)
    state_gain: np.ndarray  # F (m T, n)
    working_set: np.ndarray | None = None  # the last QP's active bounds, shifted by one knot


class RealTimeIterationController(SampledController):
    """RTI-MPC (29) as a Drake system (same ports and status as CI and CII).

    Args:
        problem: The problem (its system is the model).
        solution: The offline solution, the first nominal.
        horizon_knots: Window length nT (default: the remaining horizon, shrinking to T).
        regularization: Added to the condensed Hessian's diagonal (default: the solver's
            `min_eigenvalue`, footnote 1), keeping it positive definite when l_uu = 0.

    .. pydrake_system::

        name: RealTimeIterationController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, problem: OptimalControlProblem, solution: Solution, *,
                 horizon_knots: int | None = None, regularization: float | None = None):
        if solution.problem_fingerprint and solution.problem_fingerprint != problem.fingerprint():
            raise ValueError("solution was computed for a different problem "
                             f"({solution.problem_fingerprint} != {problem.fingerprint()})")
        if horizon_knots is not None and int(horizon_knots) < 1:
            raise ValueError(f"horizon_knots must be >= 1, got horizon_knots={horizon_knots!r}")
        super().__init__(num_states=problem.num_states, u_min=problem.u_min, u_max=problem.u_max,
                         time_step=problem.time_step, initial_input=solution.u[0])
        self._problem = problem
        self._solution = solution
        self._solver = SuccessiveApproximationSolver(problem)
        self._cap = None if horizon_knots is None else int(horizon_knots)
        self._floor = (self._solver.options.min_eigenvalue if regularization is None
                       else float(regularization))
        self._qps: dict[int, BoxQP] = {}
        first = self.prepare(0, solution.u[:self._window_length(0)], solution.x[0])
        self._window_index = self.DeclareAbstractState(AbstractValue.Make(first))

    @property
    def horizon_knots(self) -> int | None:
        return self._cap

    def _window_length(self, start: int) -> int:
        remaining = self._problem.num_knots - start
        return remaining if self._cap is None else min(self._cap, remaining)

    def prepare(self, start: int, u_nominal: np.ndarray, x_start: np.ndarray) -> CondensedWindow:
        """Preparation phase: roll out, linearise and condense the window starting at `start`."""
        p = self._problem
        length = self._window_length(start)
        u = p.clip(np.asarray(u_nominal)[:length])
        if len(u) < length:  # extend by the offline plan
            u = np.vstack([u, self._solution.u[start + len(u):start + length]])
        end = start + length
        terminal = None
        if end < p.num_knots:
            s = self._solution
            terminal = QuadraticCostToGo(R=s.R[end], r=s.r[end], x_bar=s.x[end])
        x = p.dynamics.rollout(x_start, u, t0=start * p.time_step)
        plan = self._solver.linearize(start, x, u, terminal)
        hessian, gradient, state_gain = condense(plan.model, floor=self._floor)
        return CondensedWindow(start, u, x, hessian, gradient, state_gain)

    def _qp(self, size: int) -> BoxQP:
        if size not in self._qps:
            self._qps[size] = BoxQP(size)
        return self._qps[size]

    def _fallback(self, context, state, t):
        """The current window's nominal input at t, or the offline plan's outside the window."""
        window = context.get_abstract_state(self._window_index).get_value()
        k = self.knot_index(t, self._problem.num_knots)
        if 0 <= k - window.start < len(window.u):
            return window.u[k - window.start].copy()
        return self._solution.u[k].copy()

    def feedback_and_prepare(self, window: CondensedWindow, k: int, x: np.ndarray):
        """Feedback phase at knot k, then the preparation for k + 1.

        Returns (u, qp_status, next window or None)."""
        p = self._problem
        m = p.num_inputs
        lower = (p.u_min - window.u).ravel()
        upper = (p.u_max - window.u).ravel()
        linear = window.gradient + window.state_gain @ (x - window.x[0])
        qp = self._qp(len(linear))
        guess = working = None
        if window.working_set is not None and len(window.working_set) == len(linear):
            guess, working = np.zeros(len(linear)), window.working_set
        result = qp.solve(window.hessian, linear, lower, upper, initial_guess=guess, working_set=working)
        if result.status != QPStatus.SOLVED:
            return None, result.status, None
        d_u = result.x.reshape(-1, m)
        u = p.clip(window.u[0] + d_u[0])
        if k + 1 >= p.num_knots:
            return u, result.status, None
        x_next = p.dynamics.step(x, u, k * p.time_step)
        next_window = self.prepare(k + 1, p.clip(window.u + d_u)[1:], x_next)
        active = qp.working_set.reshape(-1, m)[1:]  # the shifted solution's bounds, one knot on
        shifted = np.concatenate([active, np.zeros((len(next_window.u) - len(active), m), int)])
        return u, result.status, dataclasses.replace(next_window, working_set=shifted.ravel())

    def _control(self, context, state, t, x):
        window = context.get_abstract_state(self._window_index).get_value()
        k = self.knot_index(t, self._problem.num_knots)
        if k != window.start:  # not the knot the window was prepared for (e.g. past T): plan input
            return self._fallback(context, state, t), QPStatus.SOLVED
        u, status, next_window = self.feedback_and_prepare(window, k, x)
        if next_window is not None:
            state.get_mutable_abstract_state(self._window_index).set_value(next_window)
        return u, status


class ScheduledRealTimeIterationController(SampledController):
    """RTI-MPC (29) over a composite task, one sub-problem after another (as CII's schedule).

    Within segment i it is `RealTimeIterationController` on that segment's problem; at a
    boundary it starts from the next segment's offline plan, prepared from the measured state.

    .. pydrake_system::

        name: ScheduledRealTimeIterationController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, segments, *, horizon_knots: int | None = None, regularization: float | None = None):
        table = SegmentTable(segments, lambda problem, solution: RealTimeIterationController(
            problem, solution, horizon_knots=horizon_knots, regularization=regularization))
        first, first_solution = table.first_problem, table.first_solution
        super().__init__(num_states=first.num_states, u_min=first.u_min, u_max=first.u_max,
                         time_step=first.time_step, initial_input=first_solution.u[0])
        self._segments = table.entries
        self._total_knots = table.total_knots
        self._segment = table.index
        helper = self._segments[0][1]
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make((0, helper.prepare(0, first_solution.u, first_solution.x[0]))))

    def _fallback(self, context, state, t):
        k = self.knot_index(t, self._total_knots)
        offset, helper = self._segments[self._segment(k)]
        return helper._solution.u[min(k - offset, helper._problem.num_knots - 1)].copy()

    def _control(self, context, state, t, x):
        k = self.knot_index(t, self._total_knots)
        segment = self._segment(k)
        offset, helper = self._segments[segment]
        index, window = context.get_abstract_state(self._state_index).get_value()
        local = k - offset
        if index != segment or window.start != local:  # a new segment: prepare from x now
            window = helper.prepare(local, helper._solution.u[local:], x)
        u, status, next_window = helper.feedback_and_prepare(window, local, x)
        state.get_mutable_abstract_state(self._state_index).set_value(
            (segment, next_window if next_window is not None else window))
        return u, status
