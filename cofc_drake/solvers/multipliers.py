"""The state bounds' multipliers at a bounded plan: the co-state of (12) from the Lagrangian.

With state bounds x_min <= x_k <= x_max (k = 1 .. N) the discrete problem's Lagrangian is::

    L = phi(x_N) + sum_k [ l_k(x_k, u_k) + lambda_{k+1}' (F_k(x_k, u_k) - x_{k+1}) ]
        + sum_{k >= 1} nu_k' x_k  (+ constants),

nu_k,i >= 0 where x_max holds x_k,i back, <= 0 where x_min does, 0 where neither is active.
Its stationarity in x_k is the co-state recursion (12) with the multipliers added::

    lambda_N = phi_x + nu_N,     lambda_k = l_x,k + A_k' lambda_{k+1} + nu_k          (12')

and in u_k it is l_u,k + B_k' lambda_{k+1} in -N_U(u_k) (the input box's normal cone), which
is exactly the condition under which the cQP (13), (18) or (37) returns du = 0 at dx = 0.
The bounds are linear in x, so they add nothing to the Lagrangian's second derivatives: R of
(11) and the Riccati R_hat of (35) are unchanged, and only r (and r_hat) take nu. Without
nu, the cost's gradient, which the multipliers balance at a bounded optimum, reaches every
earlier knot through r, and every law's cQP moves the plant off a plan it should keep.

`plan_multipliers` finds nu at a plan as the solve has them at convergence: the multipliers
of the state bounds in the bounded subproblem (5) at the plan itself (one PIQP solve,
`cofc_drake.solvers.subproblem.solve_bounded_lq_subproblem`), whose step du is zero at a KKT
point; its largest |du| is returned as the plan's stationarity. Being a function of the plan
alone, a plan rebuilt from its inputs (the plan cache) gets the same multipliers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.solvers.subproblem import solve_precisely

INACTIVE = 1e-8
"""A multiplier at most this fraction of the largest is an inactive bound's (set to zero)."""


@dataclasses.dataclass(frozen=True)
class PlanMultipliers:
    """nu (N+1, n) of (12') at a plan (row 0 zero; > 0 where an upper bound holds, < 0 a
    lower one; the elastic subproblem's prices where the input box cannot meet the bounds), and
    the largest |du| of the bounded subproblem at the plan (the plan's stationarity: 0 at a KKT
    point, in the inputs' units)."""

    values: np.ndarray
    residual: float


def plan_multipliers(model, x: np.ndarray, u: np.ndarray, *, u_min, u_max, x_min, x_max,
                     mu: float) -> PlanMultipliers:
    """The multipliers of the state bounds at the plan (x, u) (see above).

    Args:
        model: The `Linearization` along the plan (the model (5)).
        x, u: The plan, (N+1, n) and (N, m).
        u_min, u_max: The input box (m,).
        x_min, x_max: The state bounds (n,), -inf / +inf where free.
        mu: The proximal weight of the subproblem (> 0 where l_uu is singular; it does not
            change the multipliers at a KKT point, where du = 0).
    """
    lower, upper = u_min - u, u_max - u
    state_lower, state_upper = x_min - x, x_max - x
    sub = solve_precisely(model, lower, upper, mu, state_lower=state_lower, state_upper=state_upper)
    values = np.where(np.isfinite(sub.state_multipliers), sub.state_multipliers, 0.0)
    # an interior point leaves inactive bounds tiny multipliers: below INACTIVE of the largest, none
    values[np.abs(values) <= INACTIVE * np.max(np.abs(values), initial=0.0)] = 0.0
    return PlanMultipliers(values, float(np.max(np.abs(sub.du), initial=0.0)))


def with_multipliers(model, multipliers: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(l_x + nu_k (K, n), phi_x + nu_K (n,)): the linear terms whose recursion (11)-(12) is
    (12'); the model's own when `multipliers` (K+1, n) is None."""
    if multipliers is None:
        return model.lx, model.phi_x
    return model.lx + multipliers[:-1], model.phi_x + multipliers[-1]


def window_multipliers(multipliers: np.ndarray | None, start: int, end: int) -> np.ndarray | None:
    """The plan's multipliers (N+1, n) on a window's knots start..end (CII's and RTI's), or
    None where none of them is active there: a window that ends before N has its last row
    zero, since the cost-to-go (10) it ends with, r_end' dx + ..., holds nu_end and every
    later one already."""
    if multipliers is None or not np.any(multipliers[start + 1:end + 1]):
        return None
    window = multipliers[start:end + 1].copy()
    if end < len(multipliers) - 1:
        window[-1] = 0.0
    return window
