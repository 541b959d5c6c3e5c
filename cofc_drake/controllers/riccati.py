"""The Riccati-based comparison laws of the paper's Appendix: (35)-(37) and the gains of (28).

Under the two assumptions A1 (lambda = R_hat dx + r_hat) and A2 (du = K dx + k)
the conditions of optimality give the Riccati equations (35)-(36). In discrete
time, backwards from R_hat_N = phi_xx, r_hat_N = phi_x, along a plan::

    Q_xx = l_xx + A' R_hat A,   Q_ux = l_ux + B' R_hat A,   Q_uu = l_uu + B' R_hat B
    Q_x  = l_x  + A' r_hat,     Q_u  = l_u  + B' r_hat                    (R_hat, r_hat at k+1)
    R_hat_k = Q_xx - Q_ux' Q_uu^-1 Q_ux                                  (35)
    r_hat_k = Q_x  - Q_ux' Q_uu^-1 Q_u                                   (36)

The cQP (37) is (18) with these coefficients, H = Q_uu, G = Q_ux, g = Q_u, and
the linear law of (28) has K = -Q_uu^-1 Q_ux. Compared with the paper's own
(11)-(12), the difference is the A2 term: where the plan's inputs are free and
Q_u = 0 the two co-states agree; where an input sits at a bound, Q_u != 0 and
r_hat is not the optimal co-state (the Appendix's point, measured in docs/comparisons.md).
Q_uu has its smallest eigenvalue raised to `min_eigenvalue`
(footnote 1), as for the cQP Hessians, so that l_uu = 0 stays solvable.

On a plan whose solve kept state bounds, (36) takes their multipliers as (12') does,
r_hat_k = Q_x - Q_ux' Q_uu^-1 Q_u + nu_k and r_hat_N = phi_x + nu_N
(`cofc_drake.solvers.multipliers`); R_hat is unchanged (the bounds are linear in x).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.controllers.base import PolicyController
from cofc_drake.controllers.offline import ConstrainedFeedbackPolicy
from cofc_drake.dynamics.linearization import CQPCoefficients, linearize
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import raise_smallest_eigenvalue
from cofc_drake.solution import Solution
from cofc_drake.solvers.multipliers import with_multipliers


@dataclasses.dataclass
class RiccatiCoefficients(CQPCoefficients):
    """The cQP (37) per knot (H = Q_uu (N, m, m), G = Q_ux (N, m, n), g = Q_u (N, m)), with
    R_hat (N+1, n, n), r_hat (N+1, n) and the gain of (28)."""

    R_hat: np.ndarray
    r_hat: np.ndarray
    gains: np.ndarray  # K = -Q_uu^-1 Q_ux (N, m, n)

    @property
    def cqp(self) -> CQPCoefficients:
        """The cQP (37): H = Q_uu, G = Q_ux, g = Q_u."""
        return CQPCoefficients(self.hessian, self.feedback_gain, self.gradient)


def riccati_coefficients(problem: OptimalControlProblem, solution: Solution, *,
                         min_eigenvalue: float = 1e-9) -> RiccatiCoefficients:
    """(35)-(37) along `solution`, from the linearisation of `problem` around it.

    Args:
        problem: The problem the solution belongs to (its map and costs).
        solution: The plan, e.g. from `Solution.load`.
        min_eigenvalue: Floor on the smallest eigenvalue of Q_uu (footnote 1); use the
            solver's `SolverOptions.min_eigenvalue` (the case study: 3e-5).
    """
    lin = linearize(problem, solution.x, solution.u)
    a, b, lu, lxx, lux, luu = lin.a, lin.b, lin.lu, lin.lxx, lin.lux, lin.luu
    phi_xx = lin.phi_xx
    lx, phi_x = with_multipliers(lin, solution.state_multipliers)  # r_hat of the Lagrangian, (36')
    num_knots, n, m = b.shape
    r_big = np.empty((num_knots + 1, n, n))
    r_small = np.empty((num_knots + 1, n))
    r_big[-1], r_small[-1] = 0.5 * (phi_xx + phi_xx.T), phi_x
    hessian = np.empty((num_knots, m, m))
    coupling = np.empty((num_knots, m, n))
    gradient = np.empty((num_knots, m))
    gains = np.empty((num_knots, m, n))
    floor = min_eigenvalue
    for k in range(num_knots - 1, -1, -1):
        rb = r_big[k + 1] @ b[k]
        quu = raise_smallest_eigenvalue(luu[k] + b[k].T @ rb, floor)
        qux = lux[k] + rb.T @ a[k]
        qu = lu[k] + b[k].T @ r_small[k + 1]
        solve = np.linalg.solve(quu, np.column_stack([qux, qu]))
        gains[k] = -solve[:, :n]
        r_big[k] = lxx[k] + a[k].T @ r_big[k + 1] @ a[k] - qux.T @ solve[:, :n]
        r_big[k] = 0.5 * (r_big[k] + r_big[k].T)
        r_small[k] = lx[k] + a[k].T @ r_small[k + 1] - qux.T @ solve[:, n]
        hessian[k], coupling[k], gradient[k] = quu, qux, qu
    return RiccatiCoefficients(hessian=hessian, feedback_gain=coupling, gradient=gradient, R_hat=r_big,
                               r_hat=r_small, gains=gains)


class RiccatiConstrainedFeedbackController(PolicyController):
    """The cQP (37): CI's law with the Riccati coefficients (35)-(36) in place of (11)-(12),

        du = argmin_{du in dU} 1/2 du' Q_uu du + du' (Q_ux dx + Q_u),  u = u_opt + du.

    Args:
        solution: The offline plan.
        coefficients: `riccati_coefficients` along it.
        mode: "deterministic" (the default: no wall clock changes the output) or "realtime"
            (with a wall-clock `budget`); see `PolicyController`.
        budget: Wall-clock budget of one update in real-time mode [s] (default: one
            control period).

    .. pydrake_system::

        name: RiccatiConstrainedFeedbackController
        input_ports:
        - estimated_state
        output_ports:
        - actuation
        - status
    """

    def __init__(self, solution: Solution, *, coefficients: RiccatiCoefficients,
                 mode: str = "deterministic", budget: float | None = None):
        if coefficients.hessian.shape[:2] != solution.u.shape:
            raise ValueError(f"coefficients are for {coefficients.hessian.shape[:2]} (knots, inputs), "
                             f"the solution has {solution.u.shape}")
        super().__init__(ConstrainedFeedbackPolicy(solution, coefficients=coefficients.cqp), mode=mode,
                         budget=budget)


def lqr_gains(problem: OptimalControlProblem, solution: Solution, *,
              min_eigenvalue: float = 1e-9) -> np.ndarray:
    """Time-varying LQR gains K_k (N, m, n) along `solution` for (28).

    The Riccati recursion (35) of the problem's linear-quadratic model around the
    plan (l_uu, l_ux, l_xx of the running cost, phi_xx at the end, the linearised map),
    with the bounds ignored: K = -Q_uu^-1 Q_ux (`riccati_coefficients`).
    Q_uu has its smallest eigenvalue raised to `min_eigenvalue`, as the cQP Hessians
    are (footnote 1), so that l_uu = 0 (the case study) stays solvable.
    """
    return riccati_coefficients(problem, solution, min_eigenvalue=min_eigenvalue).gains
