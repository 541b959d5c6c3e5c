"""Whether the coarse grid of a multi-start solve is one the integrator can take.

The default solve screens its starts on a grid `SolverOptions.coarsening` times coarser than
the problem's (`cofc_drake.solvers.starts`). On stiff dynamics the coarse step can lie outside
the integrator's stability region where the fine one does not: a fast stable mode then grows
at every coarse step, the coarse roll-outs run away and the starts' plans say nothing about
the problem (a jacketed reactor with a 60 /s heat exchange: every start's coarse roll-out
overflows while the fine one stays at its steady state).

The test is on the linearised step. Along the roll-outs of the constant starts, at a few
knots early in the horizon, the continuous Jacobian J = df/dx gives each mode's gain over one
coarse step of H: for RK4 R(H lambda), R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, against the
flow's exp(H lambda), for every mode the flow damps or keeps (Re lambda <= 0); for
semi-implicit Euler the spectral radius of its step matrix against the flow's largest growth
(`step_growth_excess`). A coarse step that lets a mode through by more than
`STABILITY_EXCESS` beyond the flow misrepresents the problem there, and the coarsening is
halved until none does (down to the problem's own grid). Chaotic but smooth plants pass: the
acrobot's 10x coarser step lets 0.0025 more through, its 5x 1e-4; the reactor's 5x lets 32
more through and its 2x 0.49, so it runs on its own grid (`python -c` on
`faithful_coarse_problem(make_jacketed_reactor_problem(), 5)` gives its record).
"""

from __future__ import annotations

import numpy as np

from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solvers.starts import coarse_problem, constant_starts, inputs_for

STABILITY_EXCESS = 0.1
"""The most a coarse step may let a mode through beyond the flow (`step_growth_excess`)."""

SAMPLES = 4
"""Knots sampled along each start's roll-out."""

EARLY = 0.2
"""The part of the horizon sampled: where the plan starts, before a constant input's roll-out
of an unstable plant has left every state the plan visits (the acrobot spinning up)."""

WILD = 1e6
"""A roll-out is sampled only up to where a state first exceeds this many times its scale
(an open-loop unstable plant's roll-out from a constant input leaves every envelope)."""


def step_growth_excess(jacobian: np.ndarray, step: float, integrator: str) -> float:
    """How much more a step of H = `step` lets a decaying or neutral mode of J (the continuous
    state Jacobian (n, n)) through than the flow does; inf where the step overflows.

    RK4 scales the mode of eigenvalue lambda by R(H lambda), R(z) = 1 + z + z^2/2 + z^3/6 +
    z^4/24, the flow by exp(H lambda): the excess is the largest |R| - |exp| over the modes
    with Re lambda <= 0 (0.47 for H lambda = -2.4, where RK4 is stable but keeps 56 % of a
    mode the flow keeps 9 % of). Semi-implicit Euler has no such scalar form: its excess is
    the log of the linearised step matrix's spectral radius over the flow's (1 for a decaying
    flow), which is > 0 only where the step is unstable."""
    n = len(jacobian)
    with np.errstate(all="ignore"):
        eigenvalues = np.linalg.eigvals(jacobian)
        if integrator == "rk4":
            z = step * eigenvalues[eigenvalues.real <= 0.0]
            if z.size == 0:
                return -np.inf
            gain = np.abs(1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4))))
            excess = float(np.max(gain - np.abs(np.exp(z))))
            return excess if np.isfinite(excess) else np.inf
        h = n // 2  # semi-implicit Euler on x = [q, v]: v+ = v + H a(q, v), q+ = q + H v+
        velocity = np.hstack([step * jacobian[h:, :h], np.eye(h) + step * jacobian[h:, h:]])
        position = np.hstack([np.eye(h), np.zeros((h, h))]) + step * velocity
        matrix = np.vstack([position, velocity])
    if not np.all(np.isfinite(matrix)):
        return np.inf
    radius = float(np.max(np.abs(np.linalg.eigvals(matrix))))
    if radius == 0.0:
        return -np.inf
    return float(np.log(radius) - max(0.0, step * float(np.max(eigenvalues.real))))


def sampled_points(problem: OptimalControlProblem, guesses) -> list[tuple]:
    """(x, u, t) at `SAMPLES` knots of each guess's roll-out on the problem's grid, where it is
    finite and not wild (see `WILD`)."""
    points = []
    scale = np.maximum(np.abs(problem.x0), 1.0)
    for guess in guesses:
        with np.errstate(all="ignore"):
            u = inputs_for(problem, guess)
            x = problem.dynamics.rollout(problem.x0, u)
        early = x[:max(1, int(EARLY * problem.num_knots))]
        sane = np.isfinite(early).all(axis=1) & (np.abs(early) <= WILD * scale).all(axis=1)
        last = int(np.argmin(sane)) if not sane.all() else len(sane)
        if last == 0:
            continue
        for k in np.unique(np.linspace(0, last - 1, SAMPLES).astype(int)):
            points.append((x[k], u[k], k * problem.time_step))
    return points


def coarse_step_excess(problem: OptimalControlProblem, step: float, points) -> float:
    """The largest `step_growth_excess` of a step of `step` over the sampled `points`."""
    worst = -np.inf
    n = problem.num_states
    for x, u, t in points:
        _, jacobian = problem.dynamics.f_and_jacobian(x, u, t)
        state_jacobian = np.asarray(jacobian)[:, :n]
        if not np.all(np.isfinite(state_jacobian)):
            continue
        worst = max(worst, step_growth_excess(state_jacobian, step, problem.dynamics.integrator))
    return worst


def faithful_coarse_problem(problem: OptimalControlProblem, factor: int):
    """(the coarse problem of the largest factor up to `factor`, halving, whose step passes
    along the roll-outs of the constant starts (`constant_starts`: random starts of an unstable
    plant visit states no plan does), or None for the problem's own grid; a record of it): the
    record's ``"factor"`` is the one used (1: none), ``"asked"`` the options' and
    ``"rejected"`` maps each factor turned down to its excess."""
    record = {"asked": int(factor), "factor": 1, "rejected": {}}
    points = None
    while factor > 1:
        coarse = coarse_problem(problem, factor)
        if coarse is None:
            break
        if points is None:
            points = sampled_points(problem, list(constant_starts(problem).values()))
        excess = coarse_step_excess(problem, coarse.time_step, points)
        if excess <= STABILITY_EXCESS:
            record["factor"] = int(factor)
            return coarse, record
        record["rejected"][int(factor)] = float(excess)
        factor //= 2
    return None, record
