"""Controllers around an offline `Solution`: feed-forward, CI (17)-(18), and the gated law of [6]."""

from __future__ import annotations

import numpy as np

from cofc_drake.box_qp import BoxQP, QPStatus
from cofc_drake.controllers.base import SampledController
from cofc_drake.solution import Solution


class _SolutionController(SampledController):
    def __init__(self, solution: Solution):
        if not isinstance(solution, Solution):
            raise ValueError(f"solution must be a cofc_drake Solution, got {type(solution).__name__}")
        for name in ("u", "x", "hessian", "feedback_gain", "gradient"):
            if not np.all(np.isfinite(getattr(solution, name))):
                raise ValueError(f"solution.{name} has non-finite entries")
        super().__init__(num_states=solution.x.shape[1], u_min=solution.u_min,
                         u_max=solution.u_max, time_step=solution.time_step,
                         initial_input=solution.u[0])
        self._solution = solution
        self._num_knots = solution.num_knots

    @property
    def solution(self) -> Solution:
        return self._solution

    def _fallback(self, context, state, t):
        return self._solution.u[self.knot_index(t, self._num_knots)].copy()


class FeedforwardController(_SolutionController):
    """Plays u_opt(t) of a `Solution`, ignoring the measured state (Fig. 2 responses 1, 6).

    .. pydrake_system::

        name: FeedforwardController
        input_ports:
        - estimated_state (read only to detect non-finite input)
        output_ports:
        - actuation
        - status
    """

    def _control(self, context, state, t, x):
        return self._solution.u[self.knot_index(t, self._num_knots)], QPStatus.SOLVED


class ConstrainedFeedbackController(_SolutionController):
    """CI, eqs. (16)-(18): u = u_opt(t) + du, du the box cQP along the offline optimum.

    At knot k, with dx = x_measured - x_opt(t_k)::

        du = argmin_{u_min - u_k <= du <= u_max - u_k} 1/2 du' H_k du + du' (G_k dx + g_k)

    The QP is built once and warm-started; its online cost does not depend on the
    horizon. Past T the last knot's feed-forward and coefficients are held.

    .. pydrake_system::

        name: ConstrainedFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution):
        super().__init__(solution)
        self._qp = BoxQP(self._num_inputs)
        s = solution
        self._lower = s.u_min - s.u
        self._upper = s.u_max - s.u

    def _control(self, context, state, t, x):
        s = self._solution
        k = self.knot_index(t, self._num_knots)
        b = s.feedback_gain[k] @ (x - s.x[k]) + s.gradient[k]
        result = self._qp.solve(s.hessian[k], b, self._lower[k], self._upper[k])
        return s.u[k] + result.x, result.status


class GatedLinearFeedbackController(_SolutionController):
    """The offline feedback of [6] (Fig. 2 response 2).

    Where u_opt(t_k) lies strictly inside the bounds (by more than `tolerance`),
    du is the unconstrained minimiser of (18), -H_k^-1 (G_k dx + g_k); where
    u_opt(t_k) sits at a bound, du = 0. The sum is clamped into the bounds.

    .. pydrake_system::

        name: GatedLinearFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, *, tolerance: float = 1e-6):
        super().__init__(solution)
        s = solution
        interior = np.all((s.u > s.u_min + tolerance) & (s.u < s.u_max - tolerance), axis=1)
        self._interior = interior
        self._inverse_hessian = np.linalg.inv(s.hessian)

    @property
    def interior_fraction(self) -> float:
        """Fraction of knots where the gate lets feedback through."""
        return float(np.mean(self._interior))

    def _control(self, context, state, t, x):
        s = self._solution
        k = self.knot_index(t, self._num_knots)
        if not self._interior[k]:
            return s.u[k], QPStatus.SOLVED
        du = -self._inverse_hessian[k] @ (s.feedback_gain[k] @ (x - s.x[k]) + s.gradient[k])
        return s.u[k] + du, QPStatus.SOLVED


class SaturatedLinearFeedbackController(_SolutionController):
    """The saturated linear feedback (28): u = clamp(u_opt(t_k) + K_k dx, u_min, u_max).

    The cDDP-style law the paper compares with: the gains K_k (N, m, n) come from
    an unconstrained Riccati recursion (e.g. `lqr_gains`), the bounds only clip.

    .. pydrake_system::

        name: SaturatedLinearFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, gains):
        super().__init__(solution)
        gains = np.asarray(gains, dtype=float)
        expected = (solution.num_knots, solution.u.shape[1], solution.x.shape[1])
        if gains.shape != expected:
            raise ValueError(f"gains must have shape {expected}, got {gains.shape}")
        if not np.all(np.isfinite(gains)):
            raise ValueError("gains has non-finite entries")
        self._gains = gains

    def _control(self, context, state, t, x):
        s = self._solution
        k = self.knot_index(t, self._num_knots)
        return s.u[k] + self._gains[k] @ (x - s.x[k]), QPStatus.SOLVED
