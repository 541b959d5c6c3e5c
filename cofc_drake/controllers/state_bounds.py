"""One-step-ahead state bounds for the feedback laws (beyond the paper).

At knot k a law that follows a plan (x*, u*) predicts the next state with the model
linearised along the plan, x_{k+1} ~ x*_{k+1} + A_k dx_k + B_k du_k, and keeps that
prediction inside the problem's state bounds where the input box allows
(`cofc_drake.qp.state_bounded.StateBoundedQP`). The prediction is the model's: with model
error, or a perturbation acting during the step, the measured next state can still leave
the bounds, and a bound the inputs reach only over several steps (a joint position
approached at speed) is not seen coming.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.controllers.base import Decision
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import QPStatus
from cofc_drake.qp.state_bounded import StateBoundedQP


@dataclasses.dataclass(frozen=True)
class OneStepStateBounds:
    """x_min_k <= x*_{k+1} + A_k dx + B_k du <= x_max_k along a plan of K knots.

    Attributes:
        a: A_k (K, n, n), the map's Jacobians along the plan.
        b: B_k (K, n, m).
        x_next: x*_{k+1} (K, n), the plan's next state (within its own segment).
        lower, upper: The bounds on the next state (K, n), -inf / +inf where free.
    """

    a: np.ndarray
    b: np.ndarray
    x_next: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        num_knots, n, m = self.b.shape
        for name, shape in (("a", (num_knots, n, n)), ("x_next", (num_knots, n)), ("lower", (num_knots, n)),
                            ("upper", (num_knots, n))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must have shape {shape}, got shape {np.shape(getattr(self, name))}")
        for name in ("a", "b", "x_next"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} has non-finite entries")
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)) or np.any(self.lower > self.upper):
            raise ValueError("lower and upper must be numbers (-inf / +inf where free) with lower <= upper")
        bounded = np.isfinite(self.lower) | np.isfinite(self.upper)
        object.__setattr__(self, "rows", np.flatnonzero(bounded.any(axis=0)))

    @property
    def num_knots(self) -> int:
        return self.b.shape[0]

    @property
    def num_rows(self) -> int:
        """The states bounded at some knot (the QP's rows)."""
        return len(self.rows)

    @classmethod
    def along(cls, problem: OptimalControlProblem, x: np.ndarray, u: np.ndarray) -> OneStepStateBounds:
        """The bounds of `problem` along its plan (x (K+1, n), u (K, m))."""
        if not isinstance(problem, OptimalControlProblem):
            raise ValueError(f"problem must be an OptimalControlProblem, got {type(problem).__name__}")
        if not problem.has_state_bounds:
            raise ValueError("the problem has no state bounds to keep (give it x_min / x_max, "
                             "e.g. with OptimalControlProblem.with_state_bounds)")
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        a, b = problem.dynamics.jacobians(x, u, t0=0.0)
        shape = (len(u), problem.num_states)
        return cls(a=a, b=b, x_next=x[1:].copy(), lower=np.broadcast_to(problem.x_min, shape),
                   upper=np.broadcast_to(problem.x_max, shape))

    @classmethod
    def of_segments(cls, segments) -> OneStepStateBounds:
        """The bounds along a composite plan: (problem, solution) per segment, joined in
        order (as `concatenate_solutions` joins the plans)."""
        parts = [cls.along(problem, solution.x, solution.u) for problem, solution in segments]
        if not parts:
            raise ValueError("segments must list at least one (problem, solution)")
        return cls(**{field.name: np.concatenate([getattr(p, field.name) for p in parts])
                      for field in dataclasses.fields(cls)})

    def rows_at(self, k: int, dx: np.ndarray, a=None, b=None, x_next=None):
        """(C, cl, cu) of knot k for the deviation dx from the plan: B_k and the bounds
        minus x*_{k+1} + A_k dx, on the bounded states; `a`, `b`, `x_next` replace the
        plan's (CII's re-optimised plan)."""
        a = self.a[k] if a is None else a
        b = self.b[k] if b is None else b
        x_next = self.x_next[k] if x_next is None else x_next
        rows = self.rows
        predicted = x_next[rows] + a[rows] @ dx
        return b[rows], self.lower[k, rows] - predicted, self.upper[k, rows] - predicted


def bounded_decision(qp: StateBoundedQP, hessian, linear, lower, upper, rows, u_plan, *, working,
                     memory_of) -> Decision:
    """The input u_plan + du of the cQP with the rows (C, cl, cu) and the box [lower, upper]
    of du; `memory_of(working_set)` is the law's next memory (None: keep none)."""
    c, cl, cu = rows
    result = qp.solve(hessian, linear, lower, upper, c, cl, cu, working_set=working)
    if result.status != QPStatus.SOLVED:
        return Decision(None, result.status, None if working is None else memory_of(working),
                        result.state_status)
    memory = None if working is None else memory_of(qp.working_set)
    return Decision(u_plan + result.x, result.status, memory, result.state_status)
