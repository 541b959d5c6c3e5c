"""Independent solves of our problem with Drake's NLP solvers (SNOPT, IPOPT).

`solve_by_transcription` is the correctness gate: the *same* discrete problem (our
zero-order-hold map on our knots) transcribed for SNOPT or IPOPT, so its optimum and
ours compare exactly. `solve_by_direct_collocation` solves a *nearby continuous*
problem (Hermite-Simpson collocation of the ODE, with its own input interpolation);
its plan, sampled onto our grid, is for information only (see its docstring).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.planning import DirectCollocation
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions
from pydrake.trajectories import PiecewisePolynomial

from cofc_drake.problem import OptimalControlProblem


@dataclasses.dataclass
class ReferenceSolution:
    u: np.ndarray  # (N, m) inputs at our knots, from the collocation input trajectory
    x: np.ndarray  # (N+1, n) rollout of u by the problem's discrete map
    cost: float  # the problem's cost of that rollout
    collocation_cost: float  # the transcription's own optimal value
    solver: str
    success: bool
    seconds: float
    evaluation_seconds: float = 0.0  # of `seconds`, in our Python constraint evaluations


def _solve_nlp(prog, solver: str, max_iterations: int, *, optimality: float,
               feasibility: float | None = None):
    """Solves `prog` with SNOPT or IPOPT under our tolerances."""
    options = SolverOptions()
    if solver == "snopt":
        nlp = SnoptSolver()
        options.SetOption(nlp.solver_id(), "Major iterations limit", max_iterations)
        options.SetOption(nlp.solver_id(), "Major optimality tolerance", optimality)
        if feasibility is not None:
            options.SetOption(nlp.solver_id(), "Major feasibility tolerance", feasibility)
    elif solver == "ipopt":
        nlp = IpoptSolver()
        options.SetOption(nlp.solver_id(), "max_iter", max_iterations)
        options.SetOption(nlp.solver_id(), "tol", 1e-10)
    else:
        raise ValueError(f"solver must be 'snopt' or 'ipopt', got solver={solver!r}")
    if not nlp.available():
        raise RuntimeError(f"{solver} is not available in this Drake build")
    return nlp.Solve(prog, None, options)


def solve_by_direct_collocation(problem: OptimalControlProblem, *, num_samples: int = 201,
                                solver: str = "snopt", initial_inputs=None,
                                max_iterations: int = 3000) -> ReferenceSolution:
    """Solves the continuous-time version of `problem` by direct collocation (information only).

    What it measures: the optimum of a different problem, Drake's Hermite-Simpson
    collocation of the ODE on `num_samples` knots with a first-order-hold input. Its
    input trajectory is sampled mid-step onto our knots, held, and costed by our
    discrete map; that plan is not optimal for our discrete problem. On the pendulum
    swing-up it costs 0.3 % (201 knots) to 36 % (51 knots) above the discrete optimum
    (tests/test_solver.py), so it cannot show a gap of our solver below that. Use
    `solve_by_transcription` to check our solver; this one shows how far the discrete
    problem is from a continuous one.

    Only terminal and running costs with the methods of `cofc_drake.costs` are
    supported (the costs are re-expressed symbolically).

    Args:
        problem: The problem; its system, x0, bounds and costs are used.
        num_samples: Collocation knots over [0, T] (fixed, equal time steps).
        solver: "snopt" or "ipopt".
        initial_inputs: Optional (N, m) inputs at our knots, used only to seed the
            transcription (its states come from their rollout).
        max_iterations: Major-iteration cap of the NLP solver.
    """
    start = time.perf_counter()
    p = problem
    dt = p.horizon / (num_samples - 1)
    system = p.system
    context = system.CreateDefaultContext()
    port = system.GetInputPort(p.dynamics.input_port_name)
    dircol = DirectCollocation(system, context, num_samples, dt, dt, port.get_index())
    prog = dircol.prog()
    u_vars = dircol.input()
    for i in range(p.num_inputs):
        dircol.AddConstraintToAllKnotPoints(u_vars[i] >= p.u_min[i])
        dircol.AddConstraintToAllKnotPoints(u_vars[i] <= p.u_max[i])
    prog.AddBoundingBoxConstraint(p.x0, p.x0, dircol.initial_state())
    # numpy's object loops over symbolic expressions report floating-point flags that
    # Drake's symbolic arithmetic leaves set; they say nothing about these costs
    with np.errstate(invalid="ignore"):
        if p.terminal_cost is not None:
            xf = dircol.final_state()
            e = xf - p.terminal_cost.target
            dircol.AddFinalCost(0.5 * e.dot(p.terminal_cost.weight @ e))
        if p.running_cost is not None:
            rc = p.running_cost
            ex = dircol.state() - rc.state_reference
            eu = u_vars - rc.input_reference
            dircol.AddRunningCost(0.5 * ex.dot(rc.state_weight @ ex) + 0.5 * eu.dot(rc.input_weight @ eu))
    if initial_inputs is not None:
        u0 = np.asarray(initial_inputs, dtype=float)
        x0 = p.dynamics.rollout(p.x0, u0)
        times = p.knot_times
        u_traj = PiecewisePolynomial.ZeroOrderHold(times, np.vstack([u0, u0[-1:]]).T)
        x_traj = PiecewisePolynomial.FirstOrderHold(times, x0.T)
        dircol.SetInitialTrajectory(u_traj, x_traj)
    result = _solve_nlp(prog, solver, max_iterations, optimality=1e-8)
    u_traj = dircol.ReconstructInputTrajectory(result)
    # Our plant sees u held over each step; sample the collocation input mid-step.
    mid = p.knot_times[:-1] + 0.5 * p.time_step
    u = p.clip(np.array([u_traj.value(t).ravel() for t in mid]))
    x = p.dynamics.rollout(p.x0, u)
    return ReferenceSolution(
        u=u, x=x, cost=p.trajectory_cost(x, u), collocation_cost=float(result.get_optimal_cost()),
        solver=solver, success=bool(result.is_success()), seconds=time.perf_counter() - start)


def solve_by_transcription(problem: OptimalControlProblem, *, solver: str = "snopt",
                           initial_inputs=None, max_iterations: int = 3000,
                           cost_scale: float | None = None, block_knots: int = 25) -> ReferenceSolution:
    """Solves the *discrete* problem on our knots with a general NLP solver.

    A multiple-shooting transcription: decision variables x_0..x_N and u_0..u_{N-1},
    x_0 fixed, x_{k+1} = F(x_k, u_k) as nonlinear equality constraints with the exact
    Jacobians of our map, the costs as quadratic costs, the bounds as bounding boxes
    (the input bounds on u_0..u_{N-1}, the problem's state bounds, if any, on x_1..x_N).
    The problem is then the one our solver solves, by another algorithm (SNOPT's SQP
    or IPOPT's interior point), so the costs compare exactly. This is the correctness
    gate of our solver. Quadratic costs (`cofc_drake.costs`) only.

    The defects are grouped into constraints of `block_knots` knots, each evaluated
    in one vectorised call and declared with its exact sparsity pattern, so the NLP
    solver sees the same sparse Jacobian as with one constraint per knot.

    Args:
        problem: The problem.
        solver: "snopt" or "ipopt".
        initial_inputs: (N, m) seed; its rollout seeds the states (default: u = 0 clipped).
        max_iterations: Major-iteration cap.
        cost_scale: The objective is divided by this (default: the seed's cost), which
            keeps SNOPT's optimality test meaningful when the weights are large.
        block_knots: Knots per defect constraint.

    Returns:
        The reference; ``evaluation_seconds`` is the time spent in our defect
        evaluations (Python), so ``seconds - evaluation_seconds`` is the solver's own.
    """

    start = time.perf_counter()
    p = problem
    n, m, num_knots, h = p.num_states, p.num_inputs, p.num_knots, p.time_step
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(num_knots + 1, n, "x")
    u = prog.NewContinuousVariables(num_knots, m, "u")
    seed_u = p.clip(np.zeros((num_knots, m)) if initial_inputs is None
                    else np.asarray(initial_inputs, dtype=float))
    seed_x = p.dynamics.rollout(p.x0, seed_u)
    scale = float(cost_scale) if cost_scale is not None else max(p.trajectory_cost(seed_x, seed_u), 1e-12)
    prog.AddBoundingBoxConstraint(p.x0, p.x0, x[0])
    prog.AddBoundingBoxConstraint(np.tile(p.u_min, num_knots), np.tile(p.u_max, num_knots), u.ravel())
    if p.has_state_bounds:
        prog.AddBoundingBoxConstraint(np.tile(p.x_min, num_knots), np.tile(p.x_max, num_knots), x[1:].ravel())
    spent = [0.0]
    for k0 in range(0, num_knots, max(1, int(block_knots))):
        k1 = min(k0 + int(block_knots), num_knots)
        size = k1 - k0
        times = h * np.arange(k0, k1)
        num_x = (size + 1) * n

        def defects(z, size=size, times=times, num_x=num_x):
            clock = time.perf_counter()
            values = z if z.dtype == float else ExtractValue(z)[:, 0]
            xs = values[:num_x].reshape(size + 1, n)
            us = values[num_x:].reshape(size, m)
            nxt, a, b = p.dynamics.steps_and_jacobians(xs[:-1], us, times)
            out = (xs[1:] - nxt).ravel()
            if z.dtype != float:
                jac = np.zeros((size * n, len(values)))
                for j in range(size):
                    rows = slice(j * n, (j + 1) * n)
                    jac[rows, j * n:(j + 1) * n] = -a[j]
                    jac[rows, (j + 1) * n:(j + 2) * n] = np.eye(n)
                    jac[rows, num_x + j * m:num_x + (j + 1) * m] = -b[j]
                seeds = np.ascontiguousarray(ExtractGradient(z))  # strided: slow in matmul
                if not (seeds.shape == (len(values),) * 2 and np.array_equal(seeds, np.eye(len(values)))):
                    jac = jac @ seeds
                out = InitializeAutoDiff(out, jac)[:, 0]
            spent[0] += time.perf_counter() - clock
            return out

        variables = np.concatenate([x[k0:k1 + 1].ravel(), u[k0:k1].ravel()])
        binding = prog.AddConstraint(defects, np.zeros(size * n), np.zeros(size * n), variables)
        pattern = []
        for j in range(size):
            for i in range(n):
                row = j * n + i
                pattern += [(row, j * n + c) for c in range(n)]
                pattern.append((row, (j + 1) * n + i))
                pattern += [(row, num_x + j * m + c) for c in range(m)]
        binding.evaluator().SetGradientSparsityPattern(pattern)
    if p.terminal_cost is not None:
        w, target = p.terminal_cost.weight, p.terminal_cost.target
        prog.AddQuadraticErrorCost(0.5 * w / scale, target, x[-1])  # Drake: e'Qe, ours 1/2 e'We
    if p.running_cost is not None:
        rc = p.running_cost
        for k in range(num_knots):
            if np.any(rc.state_weight):
                prog.AddQuadraticErrorCost(0.5 * h * rc.state_weight / scale, rc.state_reference, x[k])
            if np.any(rc.input_weight):
                prog.AddQuadraticErrorCost(0.5 * h * rc.input_weight / scale, rc.input_reference, u[k])
    prog.SetInitialGuess(x, seed_x)
    prog.SetInitialGuess(u, seed_u)
    result = _solve_nlp(prog, solver, max_iterations, optimality=1e-9, feasibility=1e-10)
    u_sol = p.clip(result.GetSolution(u).reshape(num_knots, m))
    x_sol = p.dynamics.rollout(p.x0, u_sol)  # its own plan, costed by our map
    return ReferenceSolution(
        u=u_sol, x=x_sol, cost=p.trajectory_cost(x_sol, u_sol),
        collocation_cost=float(result.get_optimal_cost()) * scale, solver=solver,
        success=bool(result.is_success()), seconds=time.perf_counter() - start,
        evaluation_seconds=spent[0])
