"""The linear-quadratic model (5) of a problem along a trajectory, as a named type.

`linearize` evaluates, on knots [start_knot, start_knot + K], the Jacobians of the
discrete map and the derivatives of the costs, the running ones multiplied by the step
h (the rectangle rule of the problem's cost). Every method of the project that needs
the subproblem (5) reads it from a `Linearization`: the paper's sweep (11)-(14), the
proximal subproblem, the Riccati laws (35)-(37) and RTI-MPC (29).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cofc_drake.kernels.python import value_recursion
from cofc_drake.problem import OptimalControlProblem


@dataclasses.dataclass(frozen=True)
class Linearization:
    """dx_{k+1} = A_k dx_k + B_k du_k, and the cost's expansion (h-weighted running terms).

    Attributes:
        a: A_k (K, n, n).
        b: B_k (K, n, m).
        lx, lu: Running cost gradients (K, n), (K, m).
        lxx, lux, luu: Running cost Hessians (K, n, n), (K, m, n), (K, m, m).
        phi_x, phi_xx: Terminal cost gradient (n,) and Hessian (n, n).
        semi_implicit_step: The time step h when A and B are semi-implicit Euler's on
            x = [q; v] (their rows of q+ are h times those of v+, plus q itself), else None;
            `cofc_drake.qp.condensed.free_set_gains` then reads the rows of v+ alone.
    """

    a: np.ndarray
    b: np.ndarray
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    lux: np.ndarray
    luu: np.ndarray
    phi_x: np.ndarray
    phi_xx: np.ndarray
    semi_implicit_step: float | None = None

    @property
    def num_knots(self) -> int:
        return self.b.shape[0]


@dataclasses.dataclass
class CQPCoefficients:
    """The per-knot box cQP of (13) and (18), (37) with the Riccati coefficients::

        du_k = argmin_{lo_k <= du <= hi_k} 1/2 du' H_k du + du' (G_k dx_k + g_k)

    Every record that carries one is one: a `Trajectory` (the offline plan's cQP (18), the
    solver iterate's (13)) and the Riccati coefficients
    (`cofc_drake.controllers.RiccatiCoefficients`, (37)).

    Attributes:
        hessian: H_k (K, m, m), positive definite.
        feedback_gain: G_k (K, m, n).
        gradient: g_k (K, m).
    """

    hessian: np.ndarray
    feedback_gain: np.ndarray
    gradient: np.ndarray

    def __post_init__(self):
        num_knots, m = self.gradient.shape
        if self.hessian.shape != (num_knots, m, m) or self.feedback_gain.shape[:2] != (num_knots, m):
            raise ValueError(f"cQP coefficients of inconsistent shapes: hessian {self.hessian.shape}, "
                             f"feedback_gain {self.feedback_gain.shape}, gradient {self.gradient.shape}")

    @property
    def num_knots(self) -> int:
        return self.gradient.shape[0]

    def linear_term(self, k: int, dx: np.ndarray) -> np.ndarray:
        """G_k dx + g_k."""
        return self.feedback_gain[k] @ dx + self.gradient[k]


@dataclasses.dataclass
class Trajectory(CQPCoefficients):
    """A nominal trajectory with what the feedback laws need along it: its cQP (the base
    class), the Lyapunov-type R_k (11) and co-state r_k (12), and its cost. The offline
    plan (`cofc_drake.solution.Solution`) and the solver's iterate
    (`cofc_drake.solvers.solver.Iterate`) are trajectories.

    Attributes:
        u: Inputs (K, m), each held over its knot.
        x: States (K + 1, n).
        R: R_k (K + 1, n, n).
        r: r_k (K + 1, n).
        cost: The cost of (x, u).
    """

    u: np.ndarray
    x: np.ndarray
    R: np.ndarray
    r: np.ndarray
    cost: float


def linearize(problem: OptimalControlProblem, x: np.ndarray, u: np.ndarray, *, start_knot: int = 0,
              terminal_cost=None, jacobians=None) -> Linearization:
    """The model (5) along states x (K+1, n) and inputs u (K, m) from knot `start_knot`.

    Args:
        problem: The problem (its map and costs).
        x, u: The trajectory.
        start_knot: Knot of x[0] (the costs and the map may depend on time).
        terminal_cost: Replaces the problem's phi at x[-1] (a capped horizon's cost-to-go).
        jacobians: (A (J, n, n), B (J, n, m)) to use for the first J <= K knots instead of
            the map's own along (x, u) (CII's Jacobian reuse); the rest are evaluated.
    """
    p = problem
    h = p.time_step
    num_knots, n, m = len(u), p.num_states, p.num_inputs
    t = h * (start_knot + np.arange(num_knots))
    if jacobians is None:
        a, b = p.dynamics.jacobians(x, u, t0=start_knot * h)
    else:
        reused = min(len(jacobians[0]), num_knots)
        a, b = np.empty((num_knots, n, n)), np.empty((num_knots, n, m))
        a[:reused], b[:reused] = jacobians[0][:reused], jacobians[1][:reused]
        if reused < num_knots:
            a[reused:], b[reused:] = p.dynamics.jacobians(x[reused:], u[reused:],
                                                          t0=(start_knot + reused) * h)
    if p.running_cost is not None:
        d = p.running_cost.derivatives(x[:-1], u, t)
        lx, lu, lxx, lux, luu = h * d.lx, h * d.lu, h * d.lxx, h * d.lux, h * d.luu
    else:
        lx, lu = np.zeros((num_knots, n)), np.zeros((num_knots, m))
        lxx = np.zeros((num_knots, n, n))
        lux, luu = np.zeros((num_knots, m, n)), np.zeros((num_knots, m, m))
    terminal = p.terminal_cost if terminal_cost is None else terminal_cost
    if terminal is not None:
        phi_x, phi_xx = terminal.derivatives(x[-1])
    else:
        phi_x, phi_xx = np.zeros(n), np.zeros((n, n))
    semi_implicit = getattr(p.dynamics, "integrator", None) == "semi_implicit_euler" and n % 2 == 0
    return Linearization(a, b, lx, lu, lxx, lux, luu, phi_x, phi_xx,
                         semi_implicit_step=h if semi_implicit else None)


def condense(model: Linearization, *, floor: float = 0.0, value=None):
    """The subproblem (5) condensed onto dU = [du_0, ..., du_{K-1}], with dx_0 free.

    Returns (H, g0, F) of J(dU) = 1/2 dU' H dU + (g0 + F dx_0)' dU + const, the dense
    QP of RTI-MPC (29) and of the proximal subproblem with running state terms. `floor`
    is added to H's diagonal; `value` is (R, r) of `value_recursion` along the same
    model when the caller has it already (`Iterate.R`, `Iterate.r`).

    With S_{j,i} = d dx_j / d du_i (zero for j <= i) and R, r of (11)-(12), the block of
    H in the rows of du_i and the columns of du_j, i <= j, is S_{j+1,i}' R_{j+1} B_j
    (the state cost from j + 1 on), plus S_{j,i}' l_ux,j' for i < j and l_uu,j for
    i = j; g0_j = l_u,j + B_j' r_{j+1}. So H takes one product per knot, O(K^2 m^2 n),
    and the sensitivities are carried one knot at a time, never stored for all knots.
    """
    a, b, lu, lux, luu = model.a, model.b, model.lu, model.lux, model.luu
    num, n, m = b.shape
    size = m * num
    R, r = value if value is not None else value_recursion(a, model.lxx, model.lx, model.phi_x, model.phi_xx)
    rb = R[1:] @ b  # R_{j+1} B_j
    b_t = np.swapaxes(b, 1, 2)
    gradient = (lu + (b_t @ r[1:, :, None])[:, :, 0]).ravel()
    cross_terms = bool(np.any(lux))
    hessian = np.zeros((size, size))
    state_gain = np.empty((num, m, n))
    sensitivity = np.zeros((n, 0))  # S_{j,i} for i < j, side by side
    transition = np.eye(n)  # d dx_j / d dx_0
    for j in range(num):
        first, end = j * m, (j + 1) * m
        following = np.empty((n, end))  # S_{j+1,i} for i <= j
        following[:, :first] = a[j] @ sensitivity
        following[:, first:] = b[j]
        column = following.T @ rb[j]
        if cross_terms and first:
            column[:first] += sensitivity.T @ lux[j].T
        diagonal = column[first:] + luu[j]
        column[first:] = 0.5 * (diagonal + diagonal.T)
        hessian[:end, first:end] = column
        hessian[first:end, :first] = column[:first].T
        state_gain[j] = lux[j] @ transition + rb[j].T @ (a[j] @ transition)
        transition = a[j] @ transition
        sensitivity = following
    if floor > 0:
        hessian[np.diag_indices_from(hessian)] += floor
    return hessian, gradient, state_gain.reshape(size, n)


def state_sensitivities(model: Linearization, entries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of dx_j = Phi_j dx_0 + S_j dU, j = 1 .. K, for the state `entries` (p,): (S
    (K p, K m), Phi (K p, n)), knot-major (the rows of knot j are j p - p .. j p - 1). What a
    condensed QP needs to keep state bounds over its window (RTI-MPC's rows)."""
    a, b = model.a, model.b
    num, n, m = b.shape
    entries = np.asarray(entries, dtype=int)
    count = len(entries)
    sensitivity = np.zeros((num * count, num * m))
    transition = np.empty((num * count, n))
    s = np.zeros((n, num * m))  # d dx_j / d dU
    phi = np.eye(n)  # d dx_j / d dx_0
    for j in range(num):
        s = a[j] @ s
        s[:, j * m:(j + 1) * m] = b[j]
        phi = a[j] @ phi
        sensitivity[j * count:(j + 1) * count] = s[entries]
        transition[j * count:(j + 1) * count] = phi[entries]
    return sensitivity, transition
