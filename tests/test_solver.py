"""The successive-approximation solver: exact LQ answers, the solution file, and the SNOPT gate."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.primitives import LinearSystem
from scipy.optimize import lsq_linear

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.diagrams.vsa_case_study import VsaCase
from cofc_drake.experiment import Experiment
from cofc_drake.plants.drake_examples import make_pendulum_swing_up_problem
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution
from cofc_drake.solvers.reference import solve_by_direct_collocation, solve_by_transcription
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver
from cofc_drake.solvers.starts import Start, inputs_for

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
    options = SolverOptions(subproblem="sweep", max_iterations=20000, relative_tolerance=1e-14,
                            input_tolerance=1e-10, extrapolation=extrapolation)
    solution = SuccessiveApproximationSolver(problem, options=options).solve(0.0)
    u_ref, cost_ref = lq_reference(u_max)
    assert solution.converged, solution.status
    np.testing.assert_allclose(solution.u[:, 0], u_ref, atol=2e-5)
    assert solution.cost == pytest.approx(cost_ref, rel=1e-9)
    active = np.isclose(np.abs(u_ref), u_max).sum()
    assert (active == 0) == (u_max == 100.0)  # the bounded cases really have active bounds


@pytest.mark.parametrize("u_max", [100.0, 1.0, 0.4])
def test_proximal_subproblem_solves_linear_quadratic_problems_in_a_few_iterations(u_max):
    """The default subproblem solves (5) exactly, so on an LQ problem the method is exact
    after a few iterations (the trust region only delays it), where the paper's sweep
    above needs thousands."""
    options = SolverOptions(max_iterations=10, relative_tolerance=1e-14, input_tolerance=1e-10,
                            coarsening=1)
    solution = SuccessiveApproximationSolver(lq_problem(u_max), options=options).solve(0.0)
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


def test_correctness_gate_against_snopt_on_the_same_discrete_problem(vsa_scenario):
    """The gate: the default solve is no worse than the best SNOPT optimum of the
    same discrete problem (multiple-shooting transcription of our map) started from each
    of the default starts, plus 0.5 %. A 3 s horizon keeps SNOPT's seven solves short;
    `benchmarks/bench_solver.py` runs the 10 s case study."""
    problem = Experiment(VsaCase(), dataclasses.replace(vsa_scenario, horizon=3.0)).problem
    solver = SuccessiveApproximationSolver(problem)
    ours = solver.solve()
    references = [solve_by_transcription(problem, initial_inputs=inputs_for(problem, start.guess))
                  for start in solver.default_starts()]
    best = min(r.cost for r in references if r.success)
    assert ours.cost <= 1.005 * best, (ours.cost, sorted(r.cost for r in references))
    # the starts differ: SNOPT alone does not find the best optimum from every one
    assert max(r.cost for r in references) > 1.05 * best


def test_direct_collocation_solves_a_nearby_problem_not_ours():
    """DirectCollocation (information only) optimises the continuous problem; its plan on
    our grid costs more than the discrete optimum that the transcription and our solver
    agree on (measured: +0.3 % with 201 knots, +36 % with 51), so it is no gate."""
    problem = make_pendulum_swing_up_problem()
    ours = SuccessiveApproximationSolver(problem).solve()
    exact = solve_by_transcription(problem, initial_inputs=ours.u)
    nearby = solve_by_direct_collocation(problem, initial_inputs=ours.u)
    assert abs(exact.cost - ours.cost) <= 1e-6 * ours.cost  # SNOPT finds nothing better
    assert nearby.cost > (1 + 1e-3) * ours.cost, (nearby.cost, ours.cost)
    coarse = solve_by_direct_collocation(problem, num_samples=51, initial_inputs=ours.u)
    assert coarse.cost > 1.1 * ours.cost


def test_initial_guesses(vsa_scenario):
    problem = Experiment(VsaCase(), dataclasses.replace(vsa_scenario, horizon=0.5)).problem
    solver = SuccessiveApproximationSolver(problem)
    np.testing.assert_array_equal(solver.initial_inputs(0.3), np.full((50, 1), 0.3))
    np.testing.assert_array_equal(solver.initial_inputs(5.0), np.ones((50, 1)))  # clipped into U
    ramp = np.linspace(0, 1, 50)[:, None]
    np.testing.assert_array_equal(solver.initial_inputs(ramp), ramp)
    # a sequence on another grid is resampled: 25 pieces onto 50 knots, 100 onto 50
    coarse = np.linspace(0, 1, 25)[:, None]
    np.testing.assert_array_equal(solver.initial_inputs(coarse), np.repeat(coarse, 2, axis=0))
    np.testing.assert_array_equal(solver.initial_inputs(np.repeat(ramp, 2, axis=0)), ramp)
    policy = solver.initial_inputs(lambda t, x: [1.0 if x[0] * x[1] > 0 else 0.0])
    assert set(np.unique(policy)) <= {0.0, 1.0}
    expected = (r"initial_guess must have shape \(1,\) or \(K, 1\) for K pieces of the horizon, "
                r"got shape \(3,\)")
    with pytest.raises(ValueError, match=expected):
        solver.initial_inputs(np.array([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match=r"policy returned \[nan\] at knot 0"):
        solver.initial_inputs(lambda t, x: [float("nan")])
    with pytest.raises(ValueError, match="empty list"):
        solver.solve([])
    with pytest.raises(ValueError, match="initial_guess must be numeric or a policy"):
        solver.solve([0.0, "fast"])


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


def test_extrapolation_reaches_a_lower_cost_in_the_same_iterations(vsa_scenario):
    problem = Experiment(VsaCase(), vsa_scenario).problem
    costs = {}
    for extrapolation in (False, True):
        options = SolverOptions(subproblem="sweep", max_iterations=150, min_eigenvalue=3e-5,
                                extrapolation=extrapolation)
        costs[extrapolation] = SuccessiveApproximationSolver(problem, options=options).solve(0.0).cost
    assert costs[True] < costs[False]


def test_multi_start_refines_the_cheapest_coarse_start_and_reports_every_start(vsa_solved):
    problem, solution = vsa_solved
    records = solution.diagnostics["starts"]
    names = [s["name"] for s in records]
    # zero is the lower bound here and is solved once; the analytic law (24) is the problem's
    # policy; the coinciding start is recorded after the others, with the start it equals
    assert names == ["zero", "midpoint", "upper bound", "random 0", "random 1", "random 2",
                     "problem policy", "lower bound"]
    skipped = records[-1]
    assert skipped["same_as"] == "zero" and "not solved" in skipped["dropped"] and "cost" not in skipped
    assert np.array_equal(problem.u_min, np.zeros(1))  # why: the lower bound of this problem is zero
    starts = records[:-1]
    cheapest = min(starts, key=lambda s: s["cost"])
    assert solution.diagnostics["refined"] == cheapest["name"]
    assert solution.diagnostics["grid_knots"] == problem.num_knots // 5
    assert solution.cost <= cheapest["cost"]  # the refinement only descends
    assert max(s["cost"] for s in starts) > 10 * cheapest["cost"]  # the starts matter here


def test_multi_start_does_not_need_a_horizon_divisible_by_the_coarsening():
    """At T = 3.49 s the old default fell back to the best constant input
    (an initial cost 1e4 times that at T = 3.5 s). Now any N is resampled."""
    costs = {}
    for horizon in (3.5, 3.49):
        problem = make_pendulum_swing_up_problem(horizon=horizon)
        solution = SuccessiveApproximationSolver(problem).solve()
        assert solution.diagnostics["grid_knots"] == 70
        costs[horizon] = solution.cost
    assert costs[3.49] == pytest.approx(costs[3.5], rel=0.05)


# 2 s are too short to swing up: the solve says so
@pytest.mark.filterwarnings("ignore::cofc_drake.solvers.starts.SolveWarning")
def test_starts_in_a_process_pool_give_the_serial_result():
    """start_workers=2 forks two workers that inherit the problem (Drake systems do not
    pickle); every start's record and the refined plan equal a serial run's."""
    problem = make_pendulum_swing_up_problem(horizon=2.0)
    serial = SuccessiveApproximationSolver(problem, options=SolverOptions(start_workers=1)).solve()
    pooled = SuccessiveApproximationSolver(problem, options=SolverOptions(start_workers=2)).solve()
    strip = [{k: v for k, v in r.items() if k != "seconds"} for r in serial.diagnostics["starts"]]
    assert strip == [{k: v for k, v in r.items() if k != "seconds"}
                     for r in pooled.diagnostics["starts"]]
    np.testing.assert_array_equal(pooled.u, serial.u)
    with pytest.raises(ValueError, match="start_workers must be an integer >= 0, got start_workers=-1"):
        SolverOptions(start_workers=-1)


def test_a_list_of_guesses_is_a_multi_start(vsa_scenario):
    problem = Experiment(VsaCase(), dataclasses.replace(vsa_scenario, horizon=2.0)).problem
    solver = SuccessiveApproximationSolver(problem)
    several = solver.solve([0.0, 1.0, Start("law", problem.initial_policy)])
    assert [s["name"] for s in several.diagnostics["starts"]] == ["guess 0", "guess 1", "law"]
    alone = {s["name"]: s["cost"] for s in several.diagnostics["starts"]}
    assert several.cost <= min(alone.values())


def test_bad_solver_options_are_named():
    with pytest.raises(ValueError, match="regularization_factor"):
        SolverOptions(regularization_factor=1.0)
    with pytest.raises(ValueError, match="min_eigenvalue"):
        SolverOptions(min_eigenvalue=float("nan"))
    with pytest.raises(ValueError, match="subproblem='newton'"):
        SolverOptions(subproblem="newton")
    with pytest.raises(ValueError, match=r"starts=\('best guess',\)"):
        SolverOptions(starts=("best guess",))
