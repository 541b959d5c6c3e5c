"""The successive-approximation solver: exact LQ answers, the solution file, and the SNOPT gate."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.primitives import LinearSystem
from scipy.optimize import lsq_linear

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.reference import solve_by_direct_collocation
from cofc_drake.solution import Solution
from cofc_drake.solver import SolverOptions, SuccessiveApproximationSolver

H = 0.05
A_C = np.array([[0.0, 1.0], [-1.0, -0.2]])
B_C = np.array([[0.0], [1.0]])
W_T = np.diag([50.0, 5.0])
W_U = 0.2
TARGET = np.array([1.0, 0.0])


def lq_problem(u_max: float, num_knots: int = 40) -> OptimalControlProblem:
    system = LinearSystem(A_C, B_C, np.eye(2), np.zeros((2, 1)))
    return OptimalControlProblem(
        system, x0=[0.0, 0.0], horizon=num_knots * H, time_step=H, u_min=[-u_max], u_max=[u_max],
        terminal_cost=QuadraticTerminalCost(weight=W_T, target=TARGET),
        running_cost=QuadraticRunningCost(num_states=2, num_inputs=1, input_weight=[W_U]))


def lq_reference(u_max: float, num_knots: int = 40):
    """Bounded least squares on the condensed problem (RK4 of a linear system is linear)."""
    ah = A_C * H
    phi = np.eye(2) + ah + ah @ ah / 2 + ah @ ah @ ah / 6 + ah @ ah @ ah @ ah / 24
    gamma = (np.eye(2) * H + ah * H / 2 + ah @ ah * H / 6 + ah @ ah @ ah * H / 24) @ B_C
    m = np.hstack([np.linalg.matrix_power(phi, num_knots - 1 - k) @ gamma for k in range(num_knots)])
    sqrt_w = np.sqrt(W_T)
    a = np.vstack([sqrt_w @ m, np.sqrt(H * W_U) * np.eye(num_knots)])
    b = np.concatenate([sqrt_w @ TARGET, np.zeros(num_knots)])
    fit = lsq_linear(a, b, bounds=(-u_max, u_max), tol=1e-14, lsmr_tol="auto", method="bvls")
    return fit.x, fit.cost  # cost = 1/2 |a u - b|^2 = our objective


@pytest.mark.parametrize("extrapolation", [True, False])
@pytest.mark.parametrize("u_max", [100.0, 1.0, 0.4])
def test_linear_quadratic_solution_matches_bounded_least_squares(u_max, extrapolation):
    problem = lq_problem(u_max)
    # The method converges linearly (a Gauss-Seidel-like sweep, see solver.py), so the
    # test asks for tight stopping rules rather than few iterations.
    options = SolverOptions(max_iterations=20000, relative_tolerance=1e-14, input_tolerance=1e-10,
                            extrapolation=extrapolation)
    solution = SuccessiveApproximationSolver(problem, options).solve(0.0)
    u_ref, cost_ref = lq_reference(u_max)
    assert solution.converged, solution.status
    np.testing.assert_allclose(solution.u[:, 0], u_ref, atol=2e-5)
    assert solution.cost == pytest.approx(cost_ref, rel=1e-9)
    active = np.isclose(np.abs(u_ref), u_max).sum()
    assert (active == 0) == (u_max == 100.0)  # the bounded cases really have active bounds


@pytest.mark.parametrize("u_max", [100.0, 1.0, 0.4])
def test_exact_subproblem_solves_linear_quadratic_problems_in_a_few_iterations(u_max):
    """With the subproblem (5) solved exactly, r carries the du term of (12) and the
    method is exact on an LQ problem: a few iterations instead of thousands."""
    options = SolverOptions(subproblem="exact", max_iterations=10, extrapolation=False,
                            relative_tolerance=1e-14, input_tolerance=1e-10, coarsening=1)
    solution = SuccessiveApproximationSolver(lq_problem(u_max), options).solve(0.0)
    u_ref, cost_ref = lq_reference(u_max)
    assert solution.converged and solution.iterations <= 4
    np.testing.assert_allclose(solution.u[:, 0], u_ref, atol=1e-6)
    assert solution.cost == pytest.approx(cost_ref, rel=1e-10)


def test_solution_invariants(vsa_solved):
    problem, solution = vsa_solved
    assert np.all(solution.u >= problem.u_min) and np.all(solution.u <= problem.u_max)
    assert np.all(np.diff(solution.cost_history) <= 0)
    assert solution.cost == pytest.approx(problem.cost_of_inputs(solution.u), rel=1e-12)
    np.testing.assert_allclose(solution.x, problem.dynamics.rollout(problem.x0, solution.u))
    np.testing.assert_allclose(solution.R, np.swapaxes(solution.R, 1, 2))
    phi_x, phi_xx = problem.terminal_cost.derivatives(solution.x[-1])
    np.testing.assert_allclose(solution.r[-1], phi_x)
    np.testing.assert_allclose(solution.R[-1], phi_xx)
    assert np.all(np.linalg.eigvalsh(solution.hessian) > 0)
    np.testing.assert_allclose(solution.u_trajectory().value(solution.t[3] + 1e-4).ravel(), solution.u[3])
    np.testing.assert_allclose(solution.x_trajectory().value(solution.t[7]).ravel(), solution.x[7])


def test_correctness_gate_against_direct_collocation_and_snopt(vsa_solved):
    """Our plan costs no more than 1 % above DirectCollocation + SNOPT on the same problem.

    The reference starts where our default's coarse solve does: the cheapest
    constant input, which for the case study is u = 0 (asserted). Both plans are
    costed by rolling out their inputs, held over our 10 ms steps, through the
    same map.
    """
    problem, solution = vsa_solved
    start = SuccessiveApproximationSolver(problem).best_constant_inputs()
    np.testing.assert_array_equal(start, np.zeros_like(solution.u))
    reference = solve_by_direct_collocation(problem, num_samples=201, initial_inputs=start)
    assert reference.success
    assert solution.cost <= 1.01 * reference.cost, (solution.cost, reference.cost)


def test_initial_guesses(vsa_config):
    _, problem = dataclasses.replace(vsa_config, horizon=0.5).make_problem()
    solver = SuccessiveApproximationSolver(problem)
    np.testing.assert_array_equal(solver.initial_inputs(0.3), np.full((50, 1), 0.3))
    np.testing.assert_array_equal(solver.initial_inputs(5.0), np.ones((50, 1)))  # clipped into U
    ramp = np.linspace(0, 1, 50)[:, None]
    np.testing.assert_array_equal(solver.initial_inputs(ramp), ramp)
    policy = solver.initial_inputs(lambda t, x: [1.0 if x[0] * x[1] > 0 else 0.0])
    assert set(np.unique(policy)) <= {0.0, 1.0}
    expected = r"initial_guess must have shape \(1,\) or \(50, 1\), got shape \(3,\)"
    with pytest.raises(ValueError, match=expected):
        solver.initial_inputs([0.1, 0.2, 0.3])


def test_solution_file_round_trip_and_errors(tmp_path, vsa_solved):
    problem, solution = vsa_solved
    path = solution.save(tmp_path / "plan.npz")
    loaded = Solution.load(path, expected_fingerprint=problem.fingerprint())
    for field in ("u", "x", "hessian", "feedback_gain", "gradient", "R", "r", "cost_history"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(solution, field))
    assert (loaded.cost, loaded.status, loaded.iterations) == (solution.cost, solution.status,
                                                               solution.iterations)
    with pytest.raises(ValueError, match="not the current problem 'abc'"):
        Solution.load(path, expected_fingerprint="abc")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="not a readable cofc-drake solution file"):
        Solution.load(corrupt)
    other = dataclasses.replace(solution)
    other_path = other.save(tmp_path / "v0.npz")
    import cofc_drake.solution as module

    original = module.FORMAT_VERSION
    module.FORMAT_VERSION = original + 1
    try:
        with pytest.raises(ValueError, match=f"format_version={original}"):
            Solution.load(other_path)
    finally:
        module.FORMAT_VERSION = original


def test_extrapolation_reaches_a_lower_cost_in_the_same_iterations(vsa_config):
    _, problem = vsa_config.make_problem()
    costs = {}
    for extrapolation in (False, True):
        options = SolverOptions(max_iterations=150, min_eigenvalue=3e-5, extrapolation=extrapolation,
                                coarsening=1)
        costs[extrapolation] = SuccessiveApproximationSolver(problem, options).solve().cost
    assert costs[True] < costs[False]


def test_default_start_is_the_coarse_grid_solution(vsa_config):
    _, problem = vsa_config.make_problem()
    options = SolverOptions(min_eigenvalue=3e-5, coarse_iterations=50)
    start = SuccessiveApproximationSolver(problem, options).initial_inputs(None)
    coarse_problem = problem.with_time_step(0.1)
    coarse = SuccessiveApproximationSolver(coarse_problem, SolverOptions(
        max_iterations=50, min_eigenvalue=3e-4, coarsening=1)).solve(None)
    np.testing.assert_allclose(start, np.repeat(coarse.u, 10, axis=0), atol=1e-9)
    best_constant = SuccessiveApproximationSolver(problem, options).best_constant_inputs()
    assert problem.cost_of_inputs(start) < 0.01 * problem.cost_of_inputs(best_constant)
    # A horizon of fewer than 10 coarse steps falls back to the best constant.
    short = problem.with_time_step(0.01)
    short_problem = type(problem)(short.system, x0=short.x0, horizon=0.5, time_step=0.01,
                                  u_min=short.u_min, u_max=short.u_max,
                                  terminal_cost=short.terminal_cost, input_port="actuator_position")
    solver = SuccessiveApproximationSolver(short_problem, options)
    np.testing.assert_array_equal(solver.initial_inputs(None), solver.best_constant_inputs())


def test_bad_solver_options_are_named():
    with pytest.raises(ValueError, match="regularization_factor"):
        SolverOptions(regularization_factor=1.0)
    with pytest.raises(ValueError, match="min_eigenvalue"):
        SolverOptions(min_eigenvalue=float("nan"))
    with pytest.raises(ValueError, match="subproblem='newton'"):
        SolverOptions(subproblem="newton")
