"""What every controller of cofc-drake shares: ports, the periodic update, and its safety net."""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from cofc_drake._validation import as_vector, require_positive
from cofc_drake.box_qp import QPStatus

STATUS_FIELDS = ("qp_status", "fallback", "solve_time", "deadline_misses")
"""Entries of every controller's ``status`` output, in order.

qp_status is a `QPStatus` code of the last update (SOLVED when no QP was
needed), fallback is 1 when the last output is the clamped feed-forward because
the input or the QP was unusable, solve_time [s] is the wall time of the last
update, and deadline_misses counts missed preparations (CII in real-time mode).
"""

Status = namedview("Status", STATUS_FIELDS)
"""Named access to a ``status`` vector: ``Status(vector).fallback``."""


def status_columns(log) -> Status:
    """The fields of a logged ``status`` signal (K, 4), each a (K,) column:
    ``status_columns(log).solve_time[1:]``."""
    return Status(np.asarray(log, dtype=float).T)


class SampledController(LeafSystem):
    """Base of the controllers: a periodic update at the control period, ZOH output.

    At every t_k = k h the update reads ``estimated_state`` and stores u_k, which
    ``actuation`` holds over [t_k, t_{k+1}). Subclasses implement `_control`;
    whatever it returns is checked, and a non-finite value or exception becomes
    the clamped feed-forward with fallback = 1. The output is always inside
    [u_min, u_max]. Past the horizon the controllers hold their last knot.

    .. pydrake_system::

        name: SampledController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, *, num_states: int, u_min, u_max, time_step: float, initial_input=None):
        super().__init__()
        self._u_min = as_vector("u_min", u_min)
        self._u_max = as_vector("u_max", u_max, len(self._u_min))
        if np.any(self._u_min > self._u_max):
            raise ValueError(f"u_min={self._u_min.tolist()} exceeds u_max={self._u_max.tolist()}")
        self._time_step = require_positive("time_step", time_step)
        m = len(self._u_min)
        self._num_inputs = m
        initial = self._u_min if initial_input is None else np.clip(initial_input, self._u_min, self._u_max)
        self._estimated_state = self.DeclareVectorInputPort("estimated_state", int(num_states))
        self._actuation_index = self.DeclareDiscreteState(BasicVector(np.asarray(initial, float)))
        status0 = np.array([float(QPStatus.NOT_RUN), 0.0, 0.0, 0.0])
        self._status_index = self.DeclareDiscreteState(BasicVector(status0))
        self._actuation = self.DeclareStateOutputPort("actuation", self._actuation_index)
        self._status = self.DeclareStateOutputPort("status", self._status_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._time_step, 0.0, self._update)

    def get_estimated_state_input_port(self):
        return self._estimated_state

    def get_actuation_output_port(self):
        return self._actuation

    def get_status_output_port(self):
        return self._status

    @property
    def time_step(self) -> float:
        return self._time_step

    def knot_index(self, t: float, num_knots: int) -> int:
        """The knot k with t_k <= t < t_{k+1}, held at N-1 past the horizon."""
        k = int(np.floor(t / self._time_step + 1e-6))
        return min(max(k, 0), num_knots - 1)

    def _control(self, context, state, t: float, x: np.ndarray):
        """Returns (u, qp_status) or (u, qp_status, deadline_misses_to_add); override it."""
        raise NotImplementedError

    def _fallback(self, context, state, t: float) -> np.ndarray:
        """The input used when `_control` cannot be trusted; override if needed."""
        return self._u_min.copy()

    def _update(self, context, state):
        start = time.perf_counter()
        t = context.get_time()
        x = self._estimated_state.Eval(context)
        fallback = 0.0
        status = QPStatus.SOLVED
        u = None
        new_misses = 0
        if np.all(np.isfinite(x)):
            try:
                u, status, *extra = self._control(context, state, t, x)
                new_misses = extra[0] if extra else 0
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                u = None
        if u is None or not np.all(np.isfinite(u)) or status not in (QPStatus.SOLVED,):
            u = self._fallback(context, state, t)
            fallback = 1.0
            if status == QPStatus.SOLVED:
                status = QPStatus.FAILED
        u = np.clip(u, self._u_min, self._u_max)
        misses = context.get_discrete_state(self._status_index).get_value()[3] + new_misses
        state.get_mutable_discrete_state().get_mutable_vector(self._actuation_index).set_value(u)
        state.get_mutable_discrete_state().get_mutable_vector(self._status_index).set_value(
            np.array([float(status), fallback, time.perf_counter() - start, misses]))
        return EventStatus.Succeeded()


class SegmentTable:
    """The sub-problems of a composite task, one after another, with one helper each.

    `segments` lists (problem, solution) in the order they run; segment i starts at
    the knot where segment i-1 ends. `make_helper(problem, solution)` builds the
    per-problem controller logic once per distinct problem (by fingerprint).
    Checks that every segment has the first one's time step and bounds.
    """

    def __init__(self, segments, make_helper):
        segments = list(segments)
        if not segments:
            raise ValueError("segments must list at least one (problem, solution)")
        first = segments[0][0]
        for i, (problem, _solution) in enumerate(segments):
            if not np.isclose(problem.time_step, first.time_step, rtol=1e-12, atol=0):
                raise ValueError(f"segment {i} has time step {problem.time_step}, "
                                 f"segment 0 has {first.time_step}")
            if not (np.array_equal(problem.u_min, first.u_min)
                    and np.array_equal(problem.u_max, first.u_max)):
                raise ValueError(f"segment {i} has other input bounds than segment 0")
        helpers = {}
        self.entries = []  # (first knot, helper) per segment
        offset = 0
        for problem, solution in segments:
            key = problem.fingerprint()
            if key not in helpers:
                helpers[key] = make_helper(problem, solution)
            self.entries.append((offset, helpers[key]))
            offset += problem.num_knots
        self.total_knots = offset
        self.first_problem, self.first_solution = segments[0]

    def index(self, k: int) -> int:
        """The segment that knot k (of the whole task) belongs to."""
        for i in range(len(self.entries) - 1, -1, -1):
            if k >= self.entries[i][0]:
                return i
        return 0
