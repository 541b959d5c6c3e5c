"""CII, eqs. (19)-(21): plan and cQP coefficients re-optimised from the measured state."""

from __future__ import annotations

import dataclasses
import time
import typing

import numpy as np

from cofc_drake._validation import require_count
from cofc_drake.controllers.base import (
    Decision,
    ImmutableMemory,
    Policy,
    PolicyController,
    Preparation,
    SchedulePolicy,
)
from cofc_drake.controllers.offline import check_problem_and_solution
from cofc_drake.controllers.state_bounds import OneStepStateBounds, bounded_decision
from cofc_drake.costs import QuadraticCostToGo
from cofc_drake.dynamics.linearization import CQPCoefficients
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import BoxQP, QPStatus
from cofc_drake.qp.state_bounded import StateBoundedQP
from cofc_drake.solution import Solution
from cofc_drake.solvers.bounded_window import proximal_window_step
from cofc_drake.solvers.multipliers import window_multipliers
from cofc_drake.solvers.solver import Iterate, SolverOptions, SuccessiveApproximationSolver


@dataclasses.dataclass(frozen=True)
class CiiMemory(ImmutableMemory):
    """CII's per-run memory: the plan on knots [plan.start_knot, N) to use from
    t_{plan.start_knot}, the solver's mu, the cQP's active set (its warm start), and how
    many preparations ago the plan's Jacobians were evaluated (Jacobian reuse)."""

    plan: Iterate
    regularization: float
    working_set: np.ndarray
    jacobian_age: int = 0


class UpdatedConstrainedFeedbackPolicy(Policy):
    """CII: at every t_k, feedback from the plan prepared during the previous step.

    Feedback at t_k (knot k), with the plan P prepared at t_{k-1} for knots k..N-1::

        u_k = u_P(t_k) + argmin_{du in dU} 1/2 du' H du + du' (G dx + g),
        dx = x_measured(t_k) - x_P(t_k)                                    (19)-(21)

    Preparation (P) at t_k, after the feedback: from x_measured(t_k) and u_k, predict
    x(t_{k+1}) with the model and run `iterations` iterations of (14) on knots
    k+1..N-1, warm-started by P; the result is the plan used at t_{k+1}. So the
    preparation made from the state measured at t_k is used one step later (the
    paper's one-step latency). The horizon shrinks to T; with `max_horizon_knots` it
    is capped at that many knots and the cap's end is costed by the quadratic
    cost-to-go that (10) implies around the offline plan, r' dx + 1/2 dx' R dx
    (`QuadraticCostToGo`). Past T the last knot's plan is held. Where the prepared plan
    does not reach (a capped window outrun by missed preparations in real time), the
    feedback is CI's, on the offline plan, until a preparation catches up.

    Jacobian reuse (``jacobian_reuse=k > 1``; beyond the paper, a multi-level update in
    the sense of Bock's multi-level real-time iterations): the Jacobians A_j, B_j of the
    map are evaluated at every k-th preparation only; in between, the previous plan's
    are used, shifted to the new window (knots a capped window gains are evaluated).
    Everything else (the roll-out from the measured state, the costs' derivatives, the
    backward pass, the cQPs) is exact at every step. k = 1, the default, is CII.

    On a model whose Jacobians are compiled (the UR10's, `cofc_drake.kernels.multibody`)
    with quadratic costs, a preparation of one iteration without Jacobian reuse runs as
    one compiled call (`SuccessiveApproximationSolver.compiled_iteration`, the same steps,
    equal to rounding), which leaves the interpreter to the simulation while it runs. In
    real time a worker thread runs it as a job (`preparation`) whose result the next
    feedback takes as soon as the compiled code signals it, without waiting for the
    worker to get the interpreter back from the simulation.

    State bounds (``state_bounds=True``; beyond the paper, off by default): the feedback's
    cQP also keeps the next state the model predicts along the plan it follows,
    x_P(t_{k+1}) + A dx + B du (A, B the Jacobians the preparation evaluated), inside the
    problem's state bounds where the input box allows, as CI's option does
    (`ConstrainedFeedbackPolicy`). On a plan whose solve kept state bounds (one with
    nonzero `state_multipliers`) the preparation keeps them whatever this option says: it is
    one step of the bounded proximal method over the window
    (`cofc_drake.solvers.bounded_window`), whose multipliers go into r, (12'), and to the next
    preparation; in Python (the compiled iteration takes no state bounds: 5.7 ms per
    preparation on the UR10's 50-knot window against the compiled sweep's 0.3-0.5 ms).
    ``bounded_preparation=False`` gives the paper's preparation there too (compiled where it
    can be), whose plan leaves the bounds its solve kept.

    Args:
        problem: The problem the plan is re-optimised for (its system is the model).
        solution: The offline solution, the plan at t_0.
        iterations: Solver iterations per step (default 1).
        options: Solver options (default: those of a fresh solver); mu starts at the
            offline solution's final value.
        max_horizon_knots: Cap on the re-optimised horizon [knots] (default: none, to T).
        jacobian_reuse: Evaluate the map's Jacobians at every this many preparations (1: all).
        state_bounds: Keep the problem's state bounds one step ahead in the feedback.
        bounded_preparation: On a plan its state bounds hold, prepare within them (the
            default); False: the paper's sweep.
    """

    prepares = True

    def __init__(self, problem: OptimalControlProblem, *, solution: Solution, iterations: int = 1,
                 options: SolverOptions | None = None, max_horizon_knots: int | None = None,
                 jacobian_reuse: int = 1, state_bounds: bool = False, bounded_preparation: bool = True):
        if not isinstance(state_bounds, (bool, np.bool_)):
            raise ValueError(f"state_bounds must be True or False, got state_bounds={state_bounds!r}")
        if not isinstance(bounded_preparation, (bool, np.bool_)):
            raise ValueError("bounded_preparation must be True or False, "
                             f"got bounded_preparation={bounded_preparation!r}")
        if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
            raise ValueError(f"iterations must be an integer >= 1, got iterations={iterations!r}")
        if (isinstance(jacobian_reuse, bool) or not isinstance(jacobian_reuse, (int, np.integer))
                or jacobian_reuse < 1):
            raise ValueError(f"jacobian_reuse must be an integer >= 1, got jacobian_reuse={jacobian_reuse!r}")
        if max_horizon_knots is not None:
            require_count("max_horizon_knots", max_horizon_knots, least=1)  # 2.5 is not truncated
        check_problem_and_solution(problem, solution)
        super().__init__(num_states=problem.num_states, u_min=problem.u_min, u_max=problem.u_max,
                         time_step=problem.time_step, num_knots=problem.num_knots,
                         initial_input=solution.u[0])
        self.problem = problem
        self.solution = solution
        self.iterations = int(iterations)
        self.max_horizon_knots = None if max_horizon_knots is None else int(max_horizon_knots)
        self.jacobian_reuse = int(jacobian_reuse)
        self._solver = SuccessiveApproximationSolver(problem, options=options)
        self._qp = BoxQP(problem.num_inputs)
        problem.dynamics.compile()  # now, not in the first real-time step
        # on a plan that its state bounds hold, the preparation keeps them too (unless told not to)
        held = solution.state_multipliers is not None and bool(np.any(solution.state_multipliers))
        self._bounded = bool(bounded_preparation and problem.has_state_bounds and held)
        self.state_bounds = None
        if state_bounds:
            self.state_bounds = OneStepStateBounds.along(problem, solution.x, solution.u)
            self._bounded_qp = StateBoundedQP(problem.num_inputs, self.state_bounds.num_rows)
        self._offline_cqp = CQPCoefficients(solution.hessian, solution.feedback_gain, solution.gradient)
        if self.max_horizon_knots is not None:  # the caps' costs-to-go, checked once for all knots
            stack = 0.5 * (solution.R + np.swapaxes(solution.R, 1, 2))
            smallest = np.linalg.eigvalsh(stack)[:, 0]
            scale = np.maximum(1.0, np.abs(stack).max(axis=(1, 2)))
            bad = np.flatnonzero(~(smallest >= -1e-10 * scale))
            if bad.size:
                raise ValueError(f"the solution's R is not positive semidefinite at knot {int(bad[0])} "
                                 f"(smallest eigenvalue {smallest[bad[0]]:g}); CII's capped horizon "
                                 "needs it as a cost-to-go")
        self.trust_plan(solution.x, valid=problem.valid_state if problem.state_validity else None)
        self._costs_to_go: dict[int, QuadraticCostToGo] = {}

    def _cost_to_go(self, knot: int) -> QuadraticCostToGo:
        """The cost-to-go (10) around the offline plan at `knot` (R checked in __init__), made
        once per knot (a capped window asks for the next knot's at every step)."""
        cost = self._costs_to_go.get(knot)
        if cost is None:
            s = self.solution
            cost = QuadraticCostToGo.trusted(R=s.R[knot], r=s.r[knot], x_bar=s.x[knot])
            self._costs_to_go[knot] = cost
        return cost

    def initial_memory(self) -> CiiMemory:
        """The plan at t_0: the offline solution."""
        s = self.solution
        return CiiMemory(Iterate(hessian=s.hessian, feedback_gain=s.feedback_gain, gradient=s.gradient,
                                 start_knot=0, u=s.u, x=s.x, R=s.R, r=s.r, cost=s.cost,
                                 state_multipliers=s.state_multipliers),
                         s.regularization, np.zeros(self.num_inputs, dtype=int))

    def _source(self, memory: CiiMemory, k: int):
        """(u, x, cQP, index, Jacobians) CII follows at knot k: the prepared plan where it
        covers k, else (a capped window outrun by missed preparations in real time) the
        offline solution, whose cQP is CI's; past T the last knot. The Jacobians are the
        prepared plan's (A, B) at the index, or None for the offline plan's."""
        plan, s = memory.plan, self.solution
        k = min(max(k, 0), len(s.u) - 1)
        i = k - plan.start_knot
        if 0 <= i < len(plan.u):
            model = plan.model
            return plan.u, plan.x, plan.cqp, i, (None if model is None else (model.a[i], model.b[i]))
        return s.u, s.x, self._offline_cqp, k, None

    def _carried_multipliers(self, plan: Iterate, start: int, end: int) -> np.ndarray | None:
        """The state multipliers of the window start..end: the last prepared plan's where it
        covers the window (each preparation's QP updates them), the offline plan's beyond
        (`window_multipliers`: None where no bound is active)."""
        offline = self.solution.state_multipliers
        if offline is None:
            return None
        nu = offline.copy()
        if plan.state_multipliers is not None:
            last = plan.start_knot + len(plan.state_multipliers) - 1  # the plan's end knot
            # a capped end's nu is in the plan's cost-to-go there (zero in its own): the offline one
            stop = last if last < len(nu) - 1 else last + 1
            nu[plan.start_knot + 1:stop] = plan.state_multipliers[1:stop - plan.start_knot]
        return window_multipliers(nu, start, end)

    def fallback(self, k, memory):
        u, _, _, i, _ = self._source(memory, k)
        return u[i].copy()

    def control(self, k, x, memory):
        u_plan, x_plan, cqp, i, jacobians = self._source(memory, k)
        if self.state_bounds is not None:
            dx = x - x_plan[i]
            knot = min(max(k, 0), self.num_knots - 1)
            a, b = (None, None) if jacobians is None else jacobians
            rows = self.state_bounds.rows_at(knot, dx, a, b, None if jacobians is None else x_plan[i + 1])
            decision = bounded_decision(
                self._bounded_qp, cqp.hessian[i], cqp.linear_term(i, dx), self.u_min - u_plan[i],
                self.u_max - u_plan[i], rows, u_plan[i], working=memory.working_set,
                memory_of=lambda w: dataclasses.replace(memory, working_set=w))
            if decision.status != QPStatus.SOLVED:
                return decision._replace(memory=memory)
            return decision._replace(u=np.clip(decision.u, self.u_min, self.u_max))
        result = self._qp.solve(cqp.hessian[i], cqp.linear_term(i, x - x_plan[i]), self.u_min - u_plan[i],
                                self.u_max - u_plan[i], working_set=memory.working_set)
        if result.status != QPStatus.SOLVED:
            return Decision(None, result.status, memory)
        return Decision(np.clip(u_plan[i] + result.x, self.u_min, self.u_max), result.status,
                        dataclasses.replace(memory, working_set=self._qp.working_set))

    def _window(self, k, memory):
        """The `_Window` of the preparation at knot k, or None when there is nothing to
        prepare (see `prepare`)."""
        p, plan = self.problem, memory.plan
        if k + 1 >= p.num_knots or k < plan.start_knot - 1:
            return None
        start = k + 1
        cap = self.max_horizon_knots
        end = p.num_knots if cap is None else min(p.num_knots, start + cap)
        u_plan = plan.u[start - plan.start_knot:][:end - start]
        if len(u_plan) < end - start:  # the capped window moved on: extend it by the offline plan
            u_plan = np.vstack([u_plan, self.solution.u[start + len(u_plan):end]])
        terminal = self._cost_to_go(end) if end < p.num_knots else None
        age = memory.jacobian_age + 1
        if age >= self.jacobian_reuse or plan.model is None or start < plan.start_knot:
            age = 0
        # the paper's preparation takes none: the same r as its compiled form
        multipliers = self._carried_multipliers(plan, start, end) if self._bounded else None
        return _Window(start, u_plan, terminal, age, multipliers)

    def prepare(self, k, x, u, memory):
        """Step (P): the plan for knots k+1..N-1 from the state x measured at t_k and the input u
        applied there (nothing to do at the last knot). Where the plan does not reach
        (outrun after missed preparations), the offline plan's inputs fill the window."""
        window = self._window(k, memory)
        if window is None:
            return memory
        start, u_plan, terminal, age, multipliers = window
        if self.iterations == 1 and age == 0 and not self._bounded:  # as one compiled call
            fused = self._solver.compiled_iteration(start, x, u, u_plan, terminal, memory.regularization)
            if fused is not None:
                return CiiMemory(fused[0], fused[1], memory.working_set, 0)
        return self._iterate(k, x, u, memory, window)

    def preparation(self, k, x, u, memory):
        """`prepare` as a `Preparation` when it is one compiled call (one iteration, no
        Jacobian reuse, a compiled model with quadratic costs): the feedback takes its plan
        as soon as the compiled code signals it. None otherwise, or with nothing to prepare."""
        window = self._window(k, memory)
        if window is None or self.iterations != 1 or window.age != 0 or self._bounded:
            return None
        start, u_plan, terminal, _, _ = window
        job = self._solver.iteration_job(start, x, u, u_plan, terminal, memory.regularization)
        if job is None:
            return None
        return _CiiPreparation(job, memory, lambda: self._iterate(k, x, u, memory, window))

    def preparation_loops(self) -> tuple:
        loops = self._solver.iteration_loops() if self.iterations == 1 else None
        return () if loops is None else (loops,)

    def _iterate(self, k, x, u, memory, window):
        """`prepare` step by step in Python: `iterations` iterations of `linearize` and `improve`."""
        p, solver, plan = self.problem, self._solver, memory.plan
        start, u_plan, terminal, age, multipliers = window
        x_next = p.dynamics.step(x, u, k * p.time_step)
        x_plan = p.dynamics.rollout(x_next, u_plan, t0=start * p.time_step)
        mu = memory.regularization
        new_plan = None
        for _ in range(self.iterations):
            jacobians = None
            if age:  # the previous plan's A, B from knot `start` on
                shift = start - plan.start_knot
                jacobians = (plan.model.a[shift:], plan.model.b[shift:])
            linear = solver.linearize(start, x_plan, u_plan, terminal, jacobians=jacobians,
                                      state_multipliers=multipliers)
            outcome = (solver.improve(linear, mu) if not self._bounded
                       else proximal_window_step(solver, linear, mu))
            if outcome is None:
                new_plan = linear  # no descent: keep the re-linearised plan as it is
                break
            new_plan, mu, _ = outcome
            x_plan, u_plan = new_plan.x, new_plan.u
            plan = new_plan
        return CiiMemory(new_plan, mu, memory.working_set, age)


class _Window(typing.NamedTuple):
    """What one CII preparation works on: its first knot, the inputs it starts from, the
    cost-to-go at a capped end (None: the problem's phi), the Jacobians' age, and the
    offline plan's state multipliers on its knots (None without active state bounds)."""

    start: int
    u_plan: np.ndarray
    terminal: QuadraticCostToGo | None
    age: int
    multipliers: np.ndarray | None


class _CiiPreparation(Preparation):
    """CII's preparation as one compiled call (`CompiledIteration`); the step-by-step Python
    path (`python`, run on the worker too) where the compiled one declines."""

    def __init__(self, job, memory: CiiMemory, python):
        self._job, self._working_set, self._python = job, memory.working_set, python
        self._declined = None  # (memory, seconds) of the Python path
        self._built = None  # the memory, when the worker has built it from the job's arrays

    def run(self) -> None:
        if self._job.run() < 0:
            start = time.perf_counter()
            prepared = self._python()
            self._declined = (prepared, time.perf_counter() - start)
        elif self._built is None:  # while the feedback waits (or the simulation runs), not in the feedback
            self._built = self._from_job()

    def _from_job(self) -> CiiMemory:
        plan, mu = self._job.result()
        return CiiMemory(plan, mu, self._working_set, 0)

    def compiled(self):
        return self._job

    def done(self) -> bool:
        return self._declined is not None or self._job.done()

    def memory(self):
        if self._declined is not None:
            return self._declined[0]
        if self._built is None:  # signalled before the worker got back to the interpreter
            self._built = self._from_job()
        return self._built

    @property
    def seconds(self) -> float:
        return self._declined[1] if self._declined is not None else self._job.seconds


class UpdatedConstrainedFeedbackController(PolicyController):
    """CII (`UpdatedConstrainedFeedbackPolicy`): the feedback at t_k on the plan prepared at
    t_{k-1}; the preparation is the ``preparation`` event after each feedback.

    Modes: "deterministic" (default) runs the preparation inline, as if it always finished
    within the step, so runs are repeatable. "realtime" runs it on the controller's worker
    thread; the next feedback waits for it until `deadline` seconds (wall clock) after it
    started, and on a miss keeps the previous plan (its next knot), adds one to
    ``deadline_misses`` and lets the late preparation finish (see `PolicyController`).
    Preparation times leave through ``status`` (preparation_time). This controller holds a
    solver and a QP and is float-only.

    Args:
        problem: The problem the plan is re-optimised for.
        solution: The offline solution, the plan at t_0.
        iterations: Solver iterations per step.
        options: Solver options of the re-optimisation.
        max_horizon_knots: Cap on the re-optimised horizon [knots] (default: to T).
        jacobian_reuse: Evaluate the Jacobians at every this many preparations (see
            `UpdatedConstrainedFeedbackPolicy`; 1, the default, is the paper's CII).
        state_bounds: Keep the problem's state bounds one step ahead in the feedback
            (default False, the paper's CII; see `UpdatedConstrainedFeedbackPolicy`).
        bounded_preparation: On a plan its state bounds hold, prepare within them (default
            True; see `UpdatedConstrainedFeedbackPolicy`).
        mode: "deterministic" or "realtime".
        deadline: Wall-clock budget of one preparation in real-time mode [s] (default: one
            control period).
        budget: Wall-clock budget of one update in real-time mode [s] (default: one control
            period).
        worker: Where a real-time preparation runs ("thread" or "process"; see
            `PolicyController`).

    .. pydrake_system::

        name: UpdatedConstrainedFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, problem: OptimalControlProblem, *, solution: Solution, iterations: int = 1,
                 options: SolverOptions | None = None, max_horizon_knots: int | None = None,
                 jacobian_reuse: int = 1, state_bounds: bool = False, bounded_preparation: bool = True,
                 mode: str = "deterministic", deadline: float | None = None, budget: float | None = None,
                 worker: str = "thread"):
        super().__init__(UpdatedConstrainedFeedbackPolicy(
            problem, solution=solution, iterations=iterations, options=options,
            max_horizon_knots=max_horizon_knots, jacobian_reuse=jacobian_reuse, state_bounds=state_bounds,
            bounded_preparation=bounded_preparation),
            mode=mode, deadline=deadline, budget=budget, worker=worker)

    @property
    def max_horizon_knots(self) -> int | None:
        return self.policy.max_horizon_knots


class ScheduledUpdatedController(PolicyController):
    """CII over a composite task: one sub-problem after another, as the schedule (27) of the UR10.

    Within a segment the law is `UpdatedConstrainedFeedbackPolicy` on that segment's problem
    (its preparation, its one-step latency, its horizon cap); at a boundary it drops the
    finished segment's plan and starts from the next segment's offline solution (`SchedulePolicy`).

    Args:
        segments: (problem, solution) per sub-task, in the order they run.
        iterations, options, max_horizon_knots, jacobian_reuse, state_bounds, bounded_preparation, mode,
            deadline, budget, worker: As for `UpdatedConstrainedFeedbackController`.

    .. pydrake_system::

        name: ScheduledUpdatedController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, segments, *, iterations: int = 1, options: SolverOptions | None = None,
                 max_horizon_knots: int | None = None, jacobian_reuse: int = 1, state_bounds: bool = False,
                 bounded_preparation: bool = True, mode: str = "deterministic", deadline: float | None = None,
                 budget: float | None = None, worker: str = "thread"):
        def make_policy(problem, solution):
            return UpdatedConstrainedFeedbackPolicy(problem, solution=solution, iterations=iterations,
                                                    options=options, max_horizon_knots=max_horizon_knots,
                                                    jacobian_reuse=jacobian_reuse, state_bounds=state_bounds,
                                                    bounded_preparation=bounded_preparation)

        super().__init__(SchedulePolicy(segments, make_policy=make_policy), mode=mode, deadline=deadline,
                         budget=budget, worker=worker)
