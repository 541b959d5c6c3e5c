"""CII, eqs. (19)-(21): plan and cQP coefficients re-optimised from the measured state."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue

from cofc_drake.box_qp import BoxQP, QPStatus
from cofc_drake.controllers.base import SampledController, SegmentTable
from cofc_drake.costs import QuadraticCostToGo
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution
from cofc_drake.solver import Plan, SolverOptions, SuccessiveApproximationSolver


@dataclasses.dataclass(frozen=True)
class _Prepared:
    """The plan on knots [start_knot, N) to use at t_{start_knot}, and the solver's mu."""

    plan: Plan
    regularization: float


class _Pending:
    """A preparation running on the worker thread, with its wall-clock deadline.

    Contexts are copied by deepcopy; a copy shares the running preparation.
    """

    def __init__(self, future: concurrent.futures.Future, deadline: float):
        self.future = future
        self.deadline = deadline

    def __deepcopy__(self, memo):
        return self


@dataclasses.dataclass(frozen=True)
class _CiiState:
    prepared: _Prepared
    pending: _Pending | None = None


class UpdatedConstrainedFeedbackController(SampledController):
    """CII: at every t_k, feedback from the plan prepared during the previous step.

    Update at t_k (knot k), with the plan P prepared at t_{k-1} for knots k..N-1::

        (FF), (FB)  u_k = u_P(t_k) + argmin_{du in dU} 1/2 du' H du + du' (G dx + g),
                    dx = x_measured(t_k) - x_P(t_k)                          (19)-(21)
        (P)         from x_measured(t_k) and u_k, predict x(t_{k+1}) with the model and
                    run `iterations` iterations of (14) on knots k+1..N-1, warm-started
                    by P; the result is the plan used at t_{k+1}.

    So the preparation made from the state measured at t_k is used one step later
    (the paper's one-step latency). The horizon shrinks to T; with
    `max_horizon_knots` it is capped at that many knots and the cap's end is
    costed by the quadratic cost-to-go that (10) implies around the offline plan,
    r' dx + 1/2 dx' R dx (`QuadraticCostToGo`). Past T the last knot's plan is held.

    Modes: "deterministic" (default) runs (P) inside the update, as if it always
    finished within the step, so runs are repeatable. "realtime" runs (P) on a
    worker thread; the next update waits for it until `deadline` seconds (wall
    clock) after it started, and on a miss keeps using the previous plan (its
    next knot), adds one to ``deadline_misses`` on the status port, and lets the
    late preparation finish (no new one starts meanwhile; the first update after it
    finishes uses it, one knot further on). Pair it with a Simulator paced at real
    time.

    This controller holds a solver and a QP and is float-only.

    Args:
        problem: The problem the plan is re-optimised for (its system is the
            controller's model).
        solution: The offline solution, the plan at t_0.
        iterations: Solver iterations per step (default 1).
        options: Solver options (default: those of a fresh solver, with mu
            starting at the offline solution's final value).
        max_horizon_knots: Cap on the re-optimised horizon (default: none, to T).
        mode: "deterministic" or "realtime".
        deadline: Wall-clock budget of one preparation in real-time mode [s]
            (default: one control period).

    .. pydrake_system::

        name: UpdatedConstrainedFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, problem: OptimalControlProblem, solution: Solution, *, iterations: int = 1,
                 options: SolverOptions | None = None, max_horizon_knots: int | None = None,
                 mode: str = "deterministic", deadline: float | None = None):
        if int(iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got iterations={iterations!r}")
        if max_horizon_knots is not None and int(max_horizon_knots) < 1:
            raise ValueError(f"max_horizon_knots must be >= 1, got max_horizon_knots={max_horizon_knots!r}")
        if mode not in ("deterministic", "realtime"):
            raise ValueError(f"mode must be 'deterministic' or 'realtime', got mode={mode!r}")
        if deadline is not None and not (np.isfinite(deadline) and deadline > 0):
            raise ValueError(f"deadline must be a positive number of seconds, got deadline={deadline!r}")
        if solution.problem_fingerprint and solution.problem_fingerprint != problem.fingerprint():
            raise ValueError("solution was computed for a different problem "
                             f"({solution.problem_fingerprint} != {problem.fingerprint()})")
        super().__init__(num_states=problem.num_states, u_min=problem.u_min, u_max=problem.u_max,
                         time_step=problem.time_step, initial_input=solution.u[0])
        self._problem = problem
        self._solver = SuccessiveApproximationSolver(problem, options)
        self._iterations = int(iterations)
        self._cap = None if max_horizon_knots is None else int(max_horizon_knots)
        self._solution = solution
        self._qp = BoxQP(problem.num_inputs)
        self._num_knots = problem.num_knots
        self._plan_index = self.DeclareAbstractState(
            AbstractValue.Make(_CiiState(self._initial_prepared())))
        self._mode = mode
        self._deadline = float(deadline) if deadline is not None else problem.time_step
        self._executor = (concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="cii")
                          if mode == "realtime" else None)
        self.preparation_seconds: list[float] = []
        """Wall time of every preparation (P) so far [s], in the order they finished."""

    @property
    def mode(self) -> str:
        return self._mode

    def _initial_prepared(self) -> _Prepared:
        """The plan at t_0: the offline solution."""
        s = self._solution
        return _Prepared(Plan(0, s.u, s.x, s.hessian, s.feedback_gain, s.gradient, s.R, s.r, s.cost),
                         s.regularization)

    @property
    def iterations(self) -> int:
        return self._iterations

    def _current(self, context) -> _Prepared:
        return context.get_abstract_state(self._plan_index).get_value().prepared

    def _local(self, prepared: _Prepared, k: int) -> int:
        return min(max(k - prepared.plan.start_knot, 0), len(prepared.plan.u) - 1)

    def _fallback(self, context, state, t):
        prepared = self._current(context)
        return prepared.plan.u[self._local(prepared, self.knot_index(t, self._num_knots))].copy()

    def _control(self, context, state, t, x):
        current = context.get_abstract_state(self._plan_index).get_value()
        u, status, misses, next_state = self.step(current, self.knot_index(t, self._num_knots), x)
        state.get_mutable_abstract_state(self._plan_index).set_value(next_state)
        return u, status, misses

    def step(self, current: _CiiState, k: int, x: np.ndarray):
        """One update at knot k from the state `current`: (u, qp_status, misses, next state).

        Collects a pending real-time preparation (or counts a miss), solves the cQP on
        the plan for knot k, and starts (P) for k + 1."""
        prepared, misses, still_running = current.prepared, 0, None
        if current.pending is not None:
            try:
                remaining = current.pending.deadline - time.perf_counter()
                prepared = current.pending.future.result(timeout=max(remaining, 0.0))
            except concurrent.futures.TimeoutError:
                # keep the previous plan, one knot further on, and let the late preparation
                # finish (it is used by the first update after it does); start no other
                misses, still_running = 1, current.pending
        plan = prepared.plan
        i = self._local(prepared, k)
        b = plan.feedback_gain[i] @ (x - plan.x[i]) + plan.gradient[i]
        result = self._qp.solve(plan.hessian[i], b, self._problem.u_min - plan.u[i],
                                self._problem.u_max - plan.u[i])
        u = np.clip(plan.u[i] + result.x, self._problem.u_min, self._problem.u_max)
        next_state = _CiiState(prepared)
        if still_running is not None:
            still_running.deadline = time.perf_counter() + self._deadline
            next_state = _CiiState(prepared, still_running)
        elif result.status == QPStatus.SOLVED and k + 1 < self._num_knots and i == k - plan.start_knot:
            if self._executor is None:
                next_state = _CiiState(self.prepare(prepared, k, x, u))
            else:
                future = self._executor.submit(self.prepare, prepared, k, x.copy(), u.copy())
                next_state = _CiiState(prepared, _Pending(future, time.perf_counter() + self._deadline))
        return u, result.status, misses, next_state

    def prepare(self, prepared: _Prepared, k: int, x_measured: np.ndarray, u_applied: np.ndarray):
        """Step (P): the plan for knots k+1..N-1 from the state measured at t_k.

        Its wall time is appended to `preparation_seconds`."""
        start_clock = time.perf_counter()
        try:
            return self._prepare(prepared, k, x_measured, u_applied)
        finally:
            self.preparation_seconds.append(time.perf_counter() - start_clock)

    def _prepare(self, prepared: _Prepared, k: int, x_measured: np.ndarray, u_applied: np.ndarray):
        p, solver = self._problem, self._solver
        plan = prepared.plan
        x_next = p.dynamics.step(x_measured, u_applied, k * p.time_step)
        start = k + 1
        end = p.num_knots if self._cap is None else min(p.num_knots, start + self._cap)
        u = plan.u[start - plan.start_knot:][:end - start]
        if len(u) < end - start:  # the capped window moved on: extend it by the offline plan
            u = np.vstack([u, self._solution.u[start + len(u):end]])
        terminal = None
        if end < p.num_knots:
            s = self._solution
            terminal = QuadraticCostToGo(R=s.R[end], r=s.r[end], x_bar=s.x[end])
        x = p.dynamics.rollout(x_next, u, t0=start * p.time_step)
        mu = prepared.regularization
        new_plan = None
        for _ in range(self._iterations):
            linear = solver.linearize(start, x, u, terminal)
            outcome = solver.improve(linear, mu)
            if outcome is None:
                new_plan = linear  # no descent: keep the re-linearised plan as it is
                break
            new_plan, mu, _ = outcome
            x, u = new_plan.x, new_plan.u
        return _Prepared(new_plan, mu)


class ScheduledUpdatedController(SampledController):
    """CII over a composite task: one sub-problem after another, as the schedule (27) of the UR10.

    `segments` lists (problem, solution) in the order they run; segment i starts
    at the knot where segment i-1 ends. Within a segment the controller is
    `UpdatedConstrainedFeedbackController` on that segment's problem (its
    preparation, its one-step latency, its horizon cap); at a boundary it drops the
    finished segment's plan and starts from the next segment's offline solution,
    re-optimised from the measured state. Deterministic mode only.

    .. pydrake_system::

        name: ScheduledUpdatedController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, segments, *, iterations: int = 1, options: SolverOptions | None = None,
                 max_horizon_knots: int | None = None, mode: str = "deterministic",
                 deadline: float | None = None):
        # one CII per distinct problem, used as a helper (its own ports stay unconnected)
        table = SegmentTable(segments, lambda problem, solution: UpdatedConstrainedFeedbackController(
            problem, solution, iterations=iterations, options=options,
            max_horizon_knots=max_horizon_knots, mode=mode, deadline=deadline))
        first = table.first_problem
        super().__init__(num_states=first.num_states, u_min=first.u_min, u_max=first.u_max,
                         time_step=first.time_step, initial_input=table.first_solution.u[0])
        self._segments = table.entries
        self._total_knots = table.total_knots
        self._segment = table.index
        self._helpers = list({id(h): h for _, h in table.entries}.values())
        initial = (0, _CiiState(self._segments[0][1]._initial_prepared()))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))

    @property
    def preparation_seconds(self) -> list[float]:
        """Wall time of every preparation so far, over all segments [s]."""
        return [t for helper in self._helpers for t in helper.preparation_seconds]

    def _fallback(self, context, state, t):
        k = self.knot_index(t, self._total_knots)
        index, cii_state = context.get_abstract_state(self._state_index).get_value()
        offset, helper = self._segments[index]
        prepared = cii_state.prepared if index == self._segment(k) else helper._initial_prepared()
        return prepared.plan.u[helper._local(prepared, k - offset)].copy()

    def _control(self, context, state, t, x):
        k = self.knot_index(t, self._total_knots)
        segment = self._segment(k)
        index, cii_state = context.get_abstract_state(self._state_index).get_value()
        offset, helper = self._segments[segment]
        if index != segment:  # a new sub-task: start from its offline plan (drop any pending work)
            cii_state = _CiiState(helper._initial_prepared())
        u, status, misses, next_state = helper.step(cii_state, k - offset, x)
        state.get_mutable_abstract_state(self._state_index).set_value((segment, next_state))
        return u, status, misses
