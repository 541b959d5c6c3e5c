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

As real-time code (beyond the paper): a feedback never builds a window. Where it has no
window for its knot (a start late in the plan, the first knot after a fallback, a
sub-task's switch), or where the prepared window is degenerate (its prediction leaves the
states where the model holds, the problem's `state_validity`, or its Hessian is too
ill-conditioned, `CONDITION_LIMIT`), it takes the cheap path, CI's cQP (18) on the
offline plan, and the preparation that follows builds the next window from the measured
state. The QP has one attempt, capped at `QP_ITERATIONS` proxsuite outer iterations in
deterministic mode and sized to the budget in real-time mode (`size_to_budget`); a QP cut
at its cap, or failed, gives the cheap path's answer for that step too. One solver is
kept, so memory does not grow with the steps.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake._validation import require_count
from cofc_drake.controllers.base import Decision, ImmutableMemory, Policy, PolicyController, SchedulePolicy
from cofc_drake.controllers.offline import ConstrainedFeedbackPolicy, check_problem_and_solution
from cofc_drake.costs import QuadraticCostToGo
from cofc_drake.dynamics.linearization import condense, linearize, state_sensitivities
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import BoxQP, QPStatus
from cofc_drake.qp.state_bounded import StateBoundedQP
from cofc_drake.solution import Solution

CONDITION_LIMIT = 1e14
"""A condensed Hessian whose Cholesky pivots spread by more than this (their ratio is a
lower bound on its condition number) is degenerate: a QP on it is not solved. Measured
on the case studies' RTI runs (nT = 50): at most 8.6e7 on the joint and 8.4e3 on the UR10;
past the joint's singularity z = 1/eps the Hessian is not positive definite at all."""

QP_ITERATIONS = 1000
"""RTI's cap on proxsuite's outer iterations per update in deterministic mode: one attempt,
no retry from scratch. A QP that reaches it gives the cheap path's answer. Measured on the UR10's RTI
run (13,500 updates): none reaches it, while a cap of 200 is reached 85 times. In real-time
mode the cap is sized to the budget (`RealTimeIterationPolicy.size_to_budget`)."""

BUDGET_SHARE = 0.5
"""The share of a real-time update's budget RTI's QP may take (the rest: the state error,
the clamp, the bookkeeping, and the error of the timing the cap is sized from)."""

REALTIME_OUTER_ITERATIONS = 10
"""In real-time mode, the outer iterations the QP's inner-iteration allowance is spread
over (measured near the joint's singularity: at most 13 outer, but up to 815 inner
iterations in one solve)."""


def pivot_spread(hessian: np.ndarray) -> float:
    """max / min of the Cholesky pivots of a symmetric matrix (inf when it is not positive
    definite or not finite): a cheap lower bound on its condition number."""
    if not np.all(np.isfinite(hessian)):
        return np.inf
    try:
        pivots = np.diag(np.linalg.cholesky(hessian)) ** 2
    except np.linalg.LinAlgError:
        return np.inf
    smallest = pivots.min()
    return float(pivots.max() / smallest) if smallest > 0 else np.inf


@dataclasses.dataclass(frozen=True)
class WindowRows:
    """The state bounds over a window as rows in dU: x_min <= x*_j + Phi_j dx_0 + S_j dU <=
    x_max on the bounded entries of knots 1 .. T (`state_sensitivities`, knot-major)."""

    sensitivity: np.ndarray  # S (T p, m T)
    transition: np.ndarray  # Phi (T p, n)
    nominal: np.ndarray  # x*_j on the bounded entries (T p,)
    lower: np.ndarray  # x_min on them (T p,), -inf where free
    upper: np.ndarray  # x_max on them (T p,), +inf where free

    def at(self, dx0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C, cl, cu) of the rows for the measured deviation dx_0."""
        predicted = self.nominal + self.transition @ dx0
        return self.sensitivity, self.lower - predicted, self.upper - predicted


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
    spread: float = 1.0  # `pivot_spread` of the Hessian
    modelled: bool = True  # whether the model holds at every predicted state
    rows: WindowRows | None = None  # the state bounds over the window, on a problem with them

    @property
    def degenerate(self) -> bool:
        """Whether no QP is solved on this window: its prediction leaves the states where the
        model holds, or its Hessian is too ill-conditioned (`CONDITION_LIMIT`)."""
        return not (self.modelled and self.spread <= CONDITION_LIMIT)


@dataclasses.dataclass(frozen=True)
class RtiMemory(ImmutableMemory):
    """RTI's per-run memory: the window prepared for the next feedback and, after a
    feedback, that feedback's step dU and active set (what the preparation shifts)."""

    window: CondensedWindow
    step: np.ndarray | None = None  # (T, m)
    working_set: np.ndarray | None = None


class RealTimeIterationPolicy(Policy):
    """RTI-MPC (29): the feedback phase on the prepared window, then its preparation.

    Args:
        problem: The problem (its system is the model).
        solution: The offline solution, the first nominal.
        horizon_knots: Window length nT (default: the remaining horizon, shrinking to T).
        regularization: Added to the condensed Hessian's diagonal (footnote 1), keeping it
            positive definite when l_uu = 0.
    """

    prepares = True

    def __init__(self, problem: OptimalControlProblem, *, solution: Solution,
                 horizon_knots: int | None = None, regularization: float = 1e-9):
        check_problem_and_solution(problem, solution)
        if horizon_knots is not None:
            require_count("horizon_knots", horizon_knots, least=1)  # 2.5 is not truncated
        if not (np.isfinite(regularization) and regularization >= 0):
            raise ValueError(f"regularization must be finite and >= 0, got regularization={regularization!r}")
        super().__init__(num_states=problem.num_states, u_min=problem.u_min, u_max=problem.u_max,
                         time_step=problem.time_step, num_knots=problem.num_knots,
                         initial_input=solution.u[0])
        self.problem = problem
        problem.dynamics.compile()  # now, not in the first real-time step
        self.solution = solution
        self.horizon_knots = None if horizon_knots is None else int(horizon_knots)
        self.regularization = float(regularization)
        self._qp: BoxQP | None = None
        self.qp_iterations, self.qp_inner_iterations = QP_ITERATIONS, None
        self._offline = ConstrainedFeedbackPolicy(solution)  # the cheap path
        bounded = np.isfinite(problem.x_min) | np.isfinite(problem.x_max)
        self._entries = np.flatnonzero(bounded) if np.any(bounded) else None
        self._bounded_qp: StateBoundedQP | None = None
        self.trust_plan(solution.x, valid=problem.valid_state if problem.state_validity else None)
        self._first = self.window(0, solution.u, solution.x[0])

    def _window_length(self, start: int) -> int:
        remaining = self.problem.num_knots - start
        return remaining if self.horizon_knots is None else min(self.horizon_knots, remaining)

    def window(self, start: int, u_nominal: np.ndarray, x_start: np.ndarray) -> CondensedWindow:
        """Preparation phase: roll out, linearise and condense the window starting at `start`."""
        p = self.problem
        length = self._window_length(start)
        u = p.clip(np.asarray(u_nominal)[:length])
        if len(u) < length:  # extend by the offline plan
            u = np.vstack([u, self.solution.u[start + len(u):start + length]])
        end = start + length
        terminal = None
        if end < p.num_knots:
            s = self.solution
            terminal = QuadraticCostToGo(R=s.R[end], r=s.r[end], x_bar=s.x[end])
        x = p.dynamics.rollout(x_start, u, t0=start * p.time_step)
        modelled = p.state_validity is None or all(p.valid_state(state) for state in x)
        if not (modelled and np.all(np.isfinite(x))):  # nothing to linearise: the cheap path
            n, size = p.num_states, length * p.num_inputs
            return CondensedWindow(start, u, x, np.eye(size), np.zeros(size), np.zeros((size, n)),
                                   spread=np.inf, modelled=modelled)
        model = linearize(p, x, u, start_knot=start, terminal_cost=terminal)
        hessian, gradient, state_gain = condense(model, floor=self.regularization)
        rows = None
        if self._entries is not None:  # the state bounds over the window, rows in dU (29')
            sensitivity, transition = state_sensitivities(model, self._entries)
            bounds = p.x_min[self._entries], p.x_max[self._entries]
            rows = WindowRows(sensitivity, transition, x[1:, self._entries].ravel(),
                              np.tile(bounds[0], length), np.tile(bounds[1], length))
        return CondensedWindow(start, u, x, hessian, gradient, state_gain, spread=pivot_spread(hessian),
                               rows=rows)

    def qp(self, size: int) -> BoxQP:
        """The QP solver of `size` variables and `qp_iterations`: the one kept while windows
        keep that size and the cap stays, a new one (replacing it) otherwise."""
        qp = self._qp
        caps = (self.qp_iterations, self.qp_inner_iterations)
        if qp is None or qp.num_variables != size or (qp.max_iterations, qp.max_inner_iterations) != caps:
            self._qp = BoxQP(size, max_iterations=caps[0], max_inner_iterations=caps[1], retry=False)
        return self._qp

    def bounded_qp(self, size: int, num_rows: int) -> StateBoundedQP:
        """The QP solver of a window with state rows (`size` variables, `num_rows` rows): the one
        kept while windows keep those sizes, a new one otherwise. PIQP's iterations are capped
        at `QP_ITERATIONS` per phase; real-time mode does not size it to the budget (on the
        UR10 at 1 ms no QP is attempted there anyway, see `size_to_budget`)."""
        qp = self._bounded_qp
        if qp is None or qp.num_variables != size or qp.num_rows != num_rows:
            qp = self._bounded_qp = StateBoundedQP(size, num_rows, max_iterations=QP_ITERATIONS)
        return qp

    def size_to_budget(self, budget):
        """Real-time mode: sizes the QP to `BUDGET_SHARE` of `budget` on this machine.

        Timed on cold solves of the first window's QP: the time of a solve cut after one
        iteration (the set-up, which every solve of a new Hessian pays) and the time per
        inner iteration. What remains of the allowance after the set-up, in inner
        iterations, is spread over `REALTIME_OUTER_ITERATIONS` outer ones; when the set-up
        alone exceeds the allowance no QP is attempted (``qp_iterations = 0``), and every
        feedback takes the cheap path. None restores the deterministic caps. A window of at
        most 12 variables is solved by the exact active-set method, which is not capped.
        """
        if budget is None:
            self.qp_iterations, self.qp_inner_iterations = QP_ITERATIONS, None
            return
        window = self._first
        size = window.gradient.size
        if window.degenerate or size <= 12:
            return
        lower = (self.problem.u_min - window.u).ravel()
        upper = (self.problem.u_max - window.u).ravel()

        def timed(**caps):
            probe = BoxQP(size, retry=False, **caps)
            zero, free = np.zeros(size), np.zeros(size, dtype=int)
            results = [probe.solve(window.hessian, window.gradient, lower, upper, initial_guess=zero,
                                   working_set=free) for _ in range(3)]
            return (float(np.median([r.solve_time for r in results])),
                    float(np.median([r.solve_time / max(r.inner_iterations, 1) for r in results])))

        set_up, _ = timed(max_iterations=1, max_inner_iterations=1)
        _, per_inner = timed(max_iterations=QP_ITERATIONS)
        allowance = BUDGET_SHARE * budget
        if set_up > allowance:
            self.qp_iterations, self.qp_inner_iterations = 0, 1
            return
        inner = max(1, int((allowance - set_up) / per_inner))
        outer = min(REALTIME_OUTER_ITERATIONS, inner)
        self.qp_iterations, self.qp_inner_iterations = outer, max(1, inner // outer)

    def initial_memory(self):
        return RtiMemory(self._first)

    def enter(self, k, x):
        """At a sub-task's switch: the window prepared offline for its first knot (k = 0),
        else none (the cheap path, then a window prepared from the measured state)."""
        return RtiMemory(self._first)

    def _cheap_path(self, k, x, memory) -> Decision:
        """CI's cQP on the offline plan; with no step in the memory, the preparation that
        follows builds a window for k + 1 from the measured state."""
        decision = self._offline.control(k, x, self._offline.initial_memory())
        return Decision(decision.u, decision.status, RtiMemory(memory.window))

    def fallback(self, k, memory):
        """The current window's nominal input at knot k, or the offline plan's outside it."""
        window = memory.window
        if 0 <= k - window.start < len(window.u):
            return window.u[k - window.start].copy()
        return self.solution.u[k].copy()

    def control(self, k, x, memory):
        window = memory.window
        if k != window.start or window.degenerate or self.qp_iterations == 0:
            return self._cheap_path(k, x, memory)
        p = self.problem
        m = p.num_inputs
        lower = (p.u_min - window.u).ravel()
        upper = (p.u_max - window.u).ravel()
        linear = window.gradient + window.state_gain @ (x - window.x[0])
        size = len(linear)
        working = window.working_set if window.working_set is not None else np.zeros(size, dtype=int)
        if window.rows is not None:
            return self._bounded_control(k, x, memory, linear, lower, upper, working)
        qp = self.qp(size)
        result = qp.solve(window.hessian, linear, lower, upper, initial_guess=np.zeros(size),
                          working_set=working)
        if result.status != QPStatus.SOLVED:  # cut at its cap, or failed: CI's answer for this step
            return self._cheap_path(k, x, memory)
        d_u = result.x.reshape(-1, m)
        return Decision(p.clip(window.u[0] + d_u[0]), result.status,
                        RtiMemory(window, d_u, qp.working_set))

    def _bounded_control(self, k, x, memory, linear, lower, upper, working) -> Decision:
        """The window's QP with its state rows (`WindowRows`): where the input box cannot meet
        them, the least violation it allows (``state_bounds`` RELAXED on the status port)."""
        window = memory.window
        c, cl, cu = window.rows.at(x - window.x[0])
        qp = self.bounded_qp(len(linear), len(cl))
        result = qp.solve(window.hessian, linear, lower, upper, c, cl, cu, working_set=working)
        if result.status != QPStatus.SOLVED:
            return self._cheap_path(k, x, memory)
        d_u = result.x.reshape(-1, self.problem.num_inputs)
        return Decision(self.problem.clip(window.u[0] + d_u[0]), result.status,
                        RtiMemory(window, d_u, qp.working_set), result.state_status)

    def prepare(self, k, x, u, memory):
        """The window for k + 1: the shifted solution u* + dU (the offline plan appended at the
        far end) rolled out from the model's prediction of x_{k+1}, warm-started by the
        shifted active set; after the cheap path, the offline plan from that prediction."""
        p = self.problem
        if k + 1 >= p.num_knots or self.qp_iterations == 0:  # no window to build, or none to solve on
            return memory
        x_next = p.dynamics.step(x, u, k * p.time_step)
        if memory.step is None or memory.window.start != k:
            return RtiMemory(self.window(k + 1, self.solution.u[k + 1:], x_next))
        window = self.window(k + 1, p.clip(memory.window.u + memory.step)[1:], x_next)
        m = p.num_inputs
        active = memory.working_set.reshape(-1, m)[1:]  # the shifted solution's bounds, one knot on
        shifted = np.concatenate([active, np.zeros((len(window.u) - len(active), m), int)])
        return RtiMemory(dataclasses.replace(window, working_set=shifted.ravel()))


class RealTimeIterationController(PolicyController):
    """RTI-MPC (29) as a Drake system (`RealTimeIterationPolicy`; same ports and status as CI).

    Its preparation (the next window) is the ``preparation`` event after each feedback.

    Args:
        problem: The problem (its system is the model).
        solution: The offline solution, the first nominal.
        horizon_knots: Window length nT [knots] (default: the remaining horizon).
        regularization: Added to the condensed Hessian's diagonal [cost units per input unit
            squared] (footnote 1).
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: RealTimeIterationController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, problem: OptimalControlProblem, *, solution: Solution,
                 horizon_knots: int | None = None, regularization: float = 1e-9,
                 mode: str = "deterministic", budget: float | None = None):
        super().__init__(RealTimeIterationPolicy(problem, solution=solution, horizon_knots=horizon_knots,
                                                 regularization=regularization), mode=mode, budget=budget)

    @property
    def horizon_knots(self) -> int | None:
        return self.policy.horizon_knots


class ScheduledRealTimeIterationController(PolicyController):
    """RTI-MPC (29) over a composite task, one sub-problem after another (`SchedulePolicy`).

    Within segment i it is `RealTimeIterationPolicy` on that segment's problem; at a
    boundary it starts from the next segment's offline plan, prepared from the measured state.

    Args:
        segments: (problem, solution) per sub-task, in the order they run.
        horizon_knots: Window length nT [knots].
        regularization: As for `RealTimeIterationController`.
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: ScheduledRealTimeIterationController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, segments, *, horizon_knots: int | None = None, regularization: float = 1e-9,
                 mode: str = "deterministic", budget: float | None = None):
        def make_policy(problem, solution):
            return RealTimeIterationPolicy(problem, solution=solution, horizon_knots=horizon_knots,
                                           regularization=regularization)

        super().__init__(SchedulePolicy(segments, make_policy=make_policy), mode=mode, budget=budget)
