"""The UR10 experiment (Fig. 3): offline plans, the composite task, the responses, the replay."""

import dataclasses
import json
import pathlib

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from cofc_drake import testing
from cofc_drake.diagrams.cli import main
from cofc_drake.diagrams.ur10_experiment import (
    SUBTASKS,
    U_MAX,
    X_A,
    X_B,
    Ur10Case,
    Ur10Scenario,
    first_limit_trip,
    state_limits,
    subtask_problem,
)
from cofc_drake.experiment import Experiment, run_diagram
from cofc_drake.plan_cache import PlanCache, StaleCacheWarning
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SuccessiveApproximationSolver

GOLDENS = pathlib.Path(__file__).parent / "goldens"


@pytest.fixture(scope="module")
def experiment(ur10_experiment):
    return ur10_experiment


def test_committed_plans_belong_to_the_current_problems_and_are_fixed_points(experiment):
    for name, problem in experiment.problems().items():
        solution = experiment.solutions[name]
        assert solution.problem_fingerprint == problem.fingerprint()
        one_iteration = dataclasses.replace(experiment.run.solver, max_iterations=1)
        once_more = SuccessiveApproximationSolver(problem, options=one_iteration).solve(solution.u)
        assert (solution.cost - once_more.cost) <= 1e-8 * solution.cost
        assert np.max(np.abs(once_more.u - solution.u)) < 1e-3  # Nm, against bounds of 5-40 Nm


def test_committed_plans_reach_their_targets_inside_the_bounds(experiment):
    for name in SUBTASKS:
        solution = experiment.solutions[name]
        target = X_B if name == "AB" else X_A
        assert np.max(np.abs(solution.x[-1, :6] - target[:6])) < 2e-3  # rad
        assert np.all(np.abs(solution.u) <= U_MAX)
        lower, upper = state_limits()  # the default task plans within the URDF's joint limits
        margin = 1e-6 * (upper - lower)
        assert np.all(solution.x[1:] <= upper + margin) and np.all(solution.x[1:] >= lower - margin)
        assert np.all(np.isfinite(solution.hessian)) and np.all(np.isfinite(solution.feedback_gain))


@pytest.fixture(scope="module")
def coarse_ab():
    """The paper's A -> B (no joint limits in the plan) on a 50 ms grid (30 knots): small
    enough for SNOPT in a test."""
    problem = subtask_problem("AB", Ur10Scenario(time_step=0.05, plan_within_limits=False))
    options = dataclasses.replace(Ur10Scenario().run.solver, coarsening=1, max_iterations=300)
    return problem, SuccessiveApproximationSolver(problem, options=options).solve()


def test_the_plan_within_the_joint_limits_against_snopt_on_the_same_discrete_problem(coarse_ab):
    """The default task keeps the URDF's limits, which the paper's optimum breaks (wrist 1 at
    2.2x its velocity limit here); SNOPT with the same bounds from u = 0 ends in a worse
    local optimum (measured 11228 against our 6102), and from our plan it stays there."""
    _, unbounded = coarse_ab
    problem = subtask_problem("AB", Ur10Scenario(time_step=0.05))
    lower, upper = state_limits()
    assert np.any(unbounded.x[1:] > upper + 0.5)
    options = dataclasses.replace(Ur10Scenario().run.solver, coarsening=1, max_iterations=300)
    ours = SuccessiveApproximationSolver(problem, options=options).solve()
    assert ours.converged and ours.diagnostics["state_bounds"]["within_tolerance"]
    margin = 1e-6 * (upper - lower)
    assert np.all(ours.x[1:] <= upper + margin) and np.all(ours.x[1:] >= lower - margin)
    assert np.max(np.abs(ours.x[-1, :6] - X_B[:6])) < 2e-3
    cold = solve_by_transcription(problem, solver="snopt")
    assert cold.success and ours.cost <= cold.cost * (1 + 5e-3)
    warm = solve_by_transcription(problem, solver="snopt", initial_inputs=ours.u)
    assert warm.cost >= ours.cost * (1 - 1e-7)
    assert ours.cost > unbounded.cost  # the limits cost something


def test_offline_solution_against_snopt_on_the_same_discrete_problem(coarse_ab):
    problem, ours = coarse_ab
    assert ours.converged
    assert np.all(ours.u >= problem.u_min) and np.all(ours.u <= problem.u_max)
    assert np.max(np.abs(ours.x[-1, :6] - X_B[:6])) < 2e-3
    # SNOPT on a multiple-shooting transcription of the same map, from u = 0 ...
    cold = solve_by_transcription(problem, solver="snopt")
    assert cold.success
    # ... finds a local optimum no better than ours (measured: 11228 against our 3271);
    assert ours.cost <= cold.cost * (1 + 1e-9)
    # ... and started on our plan it cannot improve it: ours is a local optimum.
    warm = solve_by_transcription(problem, solver="snopt", initial_inputs=ours.u)
    assert warm.cost >= ours.cost * (1 - 1e-7)
    assert np.max(np.abs(warm.u - ours.u)) < 1e-4


def test_offline_solution_is_stationary_by_finite_differences(coarse_ab):
    """The cost's gradient by central differences (not our co-state) vanishes at free inputs."""
    problem, ours = coarse_ab
    rng = np.random.default_rng(3)
    free = np.argwhere(np.abs(ours.u) < U_MAX - 1e-6)
    scale = 0.0
    for k, j in free[rng.choice(len(free), 12, replace=False)]:
        step = 1e-5
        plus, minus = ours.u.copy(), ours.u.copy()
        plus[k, j] += step
        minus[k, j] -= step
        grad = (problem.cost_of_inputs(plus) - problem.cost_of_inputs(minus)) / (2 * step)
        # the cost changes by ~ h * 400 * |u| per unit u at a non-stationary point
        scale = max(scale, abs(grad))
    assert scale < 1e-2 * problem.time_step * 400 * np.max(np.abs(ours.u))


def test_cache_detects_a_stale_entry_and_an_unreadable_file(tmp_path, coarse_ab):
    problem, ours = coarse_ab
    cache = PlanCache(tmp_path)
    solver = SuccessiveApproximationSolver(problem)
    cache.store("ab", solver, ours)
    loaded = cache.load("ab", solver)
    np.testing.assert_array_equal(loaded.u, ours.u)
    assert loaded.cost == pytest.approx(ours.cost, rel=1e-12)
    other = SuccessiveApproximationSolver(subtask_problem("AB", Ur10Scenario(time_step=0.05, t_ab=1.45)))
    with pytest.warns(StaleCacheWarning, match="stale"):
        assert cache.load("ab", other) is None
    (tmp_path / "broken.npz").write_bytes(b"not a zip file")
    with pytest.warns(StaleCacheWarning, match="not a readable"):
        assert cache.load("broken", solver) is None
    with pytest.raises(ValueError, match="plain file names"):
        cache.path("../escape")


@pytest.fixture(scope="module")
def three_cycles(experiment):
    runs = {name: experiment.simulate(name) for name in ("feedforward", "ci")}
    return runs, {name: experiment.summary(run) for name, run in runs.items()}


@pytest.mark.parametrize("name", ["feedforward", "ci"])
def test_each_three_cycle_response_matches_its_golden_run(experiment, three_cycles, golden, name):
    """The two Fig. 3 runs (the perturbation and the default model error, seed 0) against
    goldens recorded with the project's defaults, every 10th of the 1 kHz samples
    (``pytest --update-goldens`` re-records them, deliberately)."""
    runs, _ = three_cycles
    golden(runs[name], GOLDENS / f"ur10_fig3_{name}.npz", every=10,
           scenario_yaml=yaml_dump_typed(experiment.scenario))


def test_both_responses_hold_their_invariants(experiment, three_cycles):
    """Inside the torque bounds, finite, no fallback; CI also keeps every URDF limit (its
    default keeps the plans' state bounds one step ahead, `feedback_state_bounds="auto"`)
    and ends the three cycles within 0.1 rad of A; feed-forward leaves a velocity limit."""
    runs, summary = three_cycles
    lower, upper = state_limits()
    positions_only = np.r_[np.zeros(6), np.full(6, np.inf)]
    joints_at_a = np.r_[X_A[:6], np.full(6, np.nan)]
    for name, run in runs.items():
        assert testing.check_invariants(run, u_min=-U_MAX, u_max=U_MAX, max_fallbacks=0) == [], name
    ci = runs["ci"]
    assert testing.check_invariants(ci, x_min=np.minimum(lower, -positions_only),
                                    x_max=np.maximum(upper, positions_only),
                                    terminal_target=joints_at_a, max_terminal_error=0.1) == []
    assert testing.check_invariants(ci, x_min=lower, x_max=upper) == []  # the velocity limits too
    assert testing.check_invariants(runs["feedforward"], x_min=lower, x_max=upper) != []
    assert summary["ci"]["saturated_fraction"] > 0  # the bounds matter to CI here


def test_ci_with_the_feedbacks_state_bounds_rides_the_first_pulse_out_within_the_limits(experiment,
                                                                                        three_cycles):
    """Beyond the paper: the first pulse carries CI without the one-step state bounds over
    wrist 2's velocity limit (0.642 s, with the default model error); CI as it runs by
    default, keeping the state bounds one step ahead, does not leave the URDF's limits
    through the pulse and after it."""
    lower, upper = state_limits()
    runs, _ = three_cycles
    default = runs["ci"]
    first_second = default.t <= 1.0
    assert not np.any((default.x[first_second] < lower) | (default.x[first_second] > upper))
    assert default.state_bound_steps["active"] > 0 and default.state_bound_steps["relaxed"] == 0
    options = dataclasses.replace(experiment.run.controllers, feedback_state_bounds=False)
    without = experiment.replace(controllers=options)
    diagram = without.make_diagram(controller="ci")
    robot = diagram.GetSubsystemByName("ur10")
    run = run_diagram(diagram, controller="ci", duration=1.0, simulator_config=experiment.run.simulator,
                      set_initial_state=lambda context: robot.SetPositionsAndVelocities(
                          robot.GetMyMutableContextFromRoot(context), X_A))
    assert testing.check_invariants(run, u_min=-U_MAX, u_max=U_MAX, max_fallbacks=0) == []
    assert np.any((run.x < lower) | (run.x > upper))  # a velocity limit, in the first pulse


def test_ci_keeps_the_motion_close_to_the_plan_through_three_cycles(experiment, three_cycles):
    """Fig. 3's claim: CI's joint errors at the sub-task ends stay bounded from cycle to
    cycle and an order of magnitude below feed-forward's, which drifts."""
    _, summary = three_cycles
    ci, ff = summary["ci"], summary["feedforward"]
    assert len(ci["terminal_errors"]) == 2 * experiment.scenario.cycles
    # bounded from cycle to cycle: the last cycle no worse than twice the first
    first, last = np.array(ci["terminal_errors"][:2]), np.array(ci["terminal_errors"][-2:])
    assert np.all(last < 2 * first + 0.01)
    # smaller than feed-forward's at every sub-task end, by an order of magnitude
    assert np.all(10 * np.array(ci["terminal_errors"]) < np.array(ff["terminal_errors"]))
    assert sum(ci["objective"]) < 1e-3 * sum(ff["objective"])


def test_limit_trips_are_reported_where_they_happen():
    t = np.arange(4) * 0.1
    x = np.zeros((4, 12))
    assert first_limit_trip(t, x) is None
    x[2, 6 + 3] = 3.5  # wrist 1 above pi rad/s
    x[3, 1] = 7.0  # shoulder lift beyond 2 pi
    trip = first_limit_trip(t, x)
    assert trip == {"time": 0.2, "joints": [3], "kind": "velocity", "value": 3.5}


def test_cli_writes_results_plot_and_replay(tmp_path):
    out = tmp_path / "out"
    assert main(["ur10", "--out", str(out), "--cycles", "1", "--cache", str(tmp_path / "cache"),
                 "--controller", "ci", "feedforward", "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["responses"]) == {"ci", "feedforward"}
    for entry in results["responses"].values():
        assert len(entry["terminal_errors"]) == 2 and len(entry["objective"]) == 2
        assert all(isinstance(v, float) for v in entry["terminal_errors"] + entry["objective"])
        assert isinstance(entry["saturated_fraction"], float)
        assert entry["limit_trip"] is None or isinstance(entry["limit_trip"]["time"], float)
        assert 0 <= entry["max_abs_u_over_bound"] <= 1
    for name in SUBTASKS:
        solver = results["solver"][name]
        assert isinstance(solver["iterations"], int) and solver["cost"] > 0 and solver["from_cache"]
    assert (out / "fig3.png").stat().st_size > 50_000
    assert (out / "replay.html").stat().st_size > 100_000


def _first(experiment, name, duration):
    diagram = experiment.make_diagram(controller=name)
    robot = diagram.GetSubsystemByName("ur10")
    return run_diagram(diagram, controller=name, duration=duration,
                       simulator_config=experiment.run.simulator,
                       set_initial_state=lambda context: robot.SetPositionsAndVelocities(
                           robot.GetMyMutableContextFromRoot(context), X_A))


def test_cii_runs_alike_whether_its_preparation_is_compiled_or_python(monkeypatch, tmp_path):
    """CII's closed loop does not hang on the last bits of the arithmetic: its first
    preparation starts on the plan, where a forward pass changes the cost by 1e-16 to
    2e-15 of it. With the strict decrease test the compiled and the Python preparation
    (the same steps, other rounding) took other mu there and parted by 0.15 Nm (measured);
    with `SolverOptions.rounding_tolerance` they agree to rounding. On the paper's task
    without the joint limits (a plan the bounds hold is prepared in Python only), 10 ms knots."""
    unbounded = Experiment(Ur10Case(), Ur10Scenario(time_step=0.01, plan_within_limits=False))
    unbounded.solve(check=False, cache=PlanCache(tmp_path))  # not the user's cache: other plans
    calls = []
    compiled_iteration = SuccessiveApproximationSolver.compiled_iteration
    monkeypatch.setattr(SuccessiveApproximationSolver, "compiled_iteration",
                        lambda self, *args: calls.append(1) or compiled_iteration(self, *args))
    compiled = _first(unbounded, "cii", 0.5)
    assert len(calls) >= 40  # the compiled path ran
    monkeypatch.setattr(SuccessiveApproximationSolver, "compiled_iteration", lambda self, *args: None)
    python = _first(unbounded, "cii", 0.5)
    assert len(compiled.u) == len(python.u) > 40
    np.testing.assert_allclose(compiled.u, python.u, rtol=0, atol=1e-8)
    np.testing.assert_allclose(compiled.x, python.x, rtol=0, atol=1e-10)


def test_cii_and_rti_run_on_the_composite_task_inside_their_bounds(experiment, golden):
    """CII and RTI are slower than CI here; 0.2 s of the first sub-task, against CI.

    Measured on the whole three cycles (README): CII's objective (26) about 5 % below CI's.
    """

    def first_200_ms(name):
        diagram = experiment.make_diagram(controller=name)
        robot = diagram.GetSubsystemByName("ur10")
        return run_diagram(diagram, controller=name, duration=0.2,
                           simulator_config=experiment.run.simulator,
                           set_initial_state=lambda context: robot.SetPositionsAndVelocities(
                               robot.GetMyMutableContextFromRoot(context), X_A))

    runs = {name: first_200_ms(name) for name in ("cii", "rti", "ci")}
    plan = experiment.plan.solution.x[:len(runs["ci"].x)]
    for name, run in runs.items():
        assert testing.check_invariants(run, u_min=-U_MAX, u_max=U_MAX, max_fallbacks=0) == [], name
    deviation = {name: np.max(np.abs(run.x[:, :6] - plan[:, :6])) for name, run in runs.items()}
    assert deviation["cii"] < 2 * deviation["ci"] + 1e-3
    # RTI's correction is the small, re-optimised one (see docs/comparisons.md): with the model
    # error it lets the state drift from the plan mid-task (0.071 rad after 0.2 s against
    # CI's 0.005; 0.003 for both with a perfect model). The goldens hold both runs.
    for name in ("cii", "rti"):
        golden(runs[name], GOLDENS / f"ur10_first_200ms_{name}.npz")
