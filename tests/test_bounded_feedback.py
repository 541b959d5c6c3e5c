"""Feedback on plans whose state bounds are active: the multipliers of the bounds in r (12'),
checked against PIQP's on random bounded LQ problems, and every law reproducing its plan
within the bounds where nothing perturbs the plant (the pendulum and a URDF arm)."""

import dataclasses
import functools
import warnings

import numpy as np
import proxsuite
import pytest
from conftest import PENDULUM_VELOCITY_LIMIT as VELOCITY_LIMIT
from conftest import pendulum_swing_up as pendulum
from pydrake.examples import PendulumPlant

from cofc_drake import (
    ConstrainedFeedbackController,
    FeedforwardController,
    RealTimeIterationController,
    RiccatiConstrainedFeedbackController,
    SaturatedLinearFeedbackController,
    Solution,
    SuccessiveApproximationSolver,
    UpdatedConstrainedFeedbackController,
    lqr_gains,
    riccati_coefficients,
    simulate_closed_loop,
)
from cofc_drake.controllers.offline import ConstrainedFeedbackPolicy
from cofc_drake.dynamics.linearization import Linearization
from cofc_drake.kernels.python import value_recursion
from cofc_drake.plants.drake_examples import make_pendulum_swing_up_problem
from cofc_drake.plants.planar_arm import make_planar_arm_plant, make_planar_arm_problem
from cofc_drake.qp.box_qp import BoxQP
from cofc_drake.qp.state_bounded import StateBoundStatus
from cofc_drake.solvers.bounded_window import proximal_window_step
from cofc_drake.solvers.multipliers import plan_multipliers, window_multipliers, with_multipliers
from cofc_drake.solvers.starts import SolveWarning

ARM = dict(effort=(20.0, 10.0, 5.0), velocity=(1.8, 0.6, 0.12), position=(3.0, 3.0, 3.0))
"""A 3-link arm whose URDF velocity limits are about 80 % of its unbounded plan's peaks."""


def random_lq(seed: int, num_knots: int = 12, n: int = 3, m: int = 2) -> Linearization:
    """A random linear-quadratic model (5) around x* = 0, u* = 0."""
    rng = np.random.default_rng(seed)
    a = np.eye(n) + 0.2 * rng.standard_normal((num_knots, n, n))
    b = rng.standard_normal((num_knots, n, m))
    lx, lu = rng.standard_normal((num_knots, n)), rng.standard_normal((num_knots, m))
    lxx = np.broadcast_to(0.1 * np.eye(n), (num_knots, n, n))
    luu = np.broadcast_to(np.eye(m), (num_knots, m, m))
    return Linearization(a, b, lx, lu, lxx, np.zeros((num_knots, m, n)), luu, np.zeros(n), 10.0 * np.eye(n))


def condensed_reference(model: Linearization, box: float, x_max: np.ndarray):
    """The same problem condensed onto dU by numpy and solved by proxsuite's dense QP, the
    state bounds as rows S_k dU <= x_max: (dU (N, m), dX (N+1, n), the rows' duals (N+1, n))."""
    num_knots, n, m = model.b.shape
    sensitivity = [np.zeros((n, num_knots * m))]
    for k in range(num_knots):
        following = model.a[k] @ sensitivity[-1]
        following[:, k * m:(k + 1) * m] += model.b[k]
        sensitivity.append(following)
    hessian = np.kron(np.eye(num_knots), np.eye(m)) + sensitivity[-1].T @ model.phi_xx @ sensitivity[-1]
    gradient = model.lu.ravel() + sensitivity[-1].T @ model.phi_x
    for k in range(1, num_knots):
        hessian += sensitivity[k].T @ model.lxx[k] @ sensitivity[k]
        gradient += sensitivity[k].T @ model.lx[k]
    rows = np.vstack(sensitivity[1:])
    upper = np.tile(x_max, num_knots)
    finite = np.isfinite(upper)
    qp = proxsuite.proxqp.dense.QP(num_knots * m, 0, int(finite.sum()), True)
    qp.settings.eps_abs, qp.settings.eps_rel, qp.settings.verbose = 1e-12, 0.0, False
    size = num_knots * m
    qp.init(hessian, gradient, None, None, rows[finite], np.full(finite.sum(), -1e20), upper[finite],
            np.full(size, -box), np.full(size, box))
    qp.solve()
    duals = np.zeros((num_knots + 1, n))
    if finite.any():
        duals[1:].reshape(-1)[finite] = qp.results.z[:finite.sum()]  # the rows' (the box's follow)
    du = qp.results.x.reshape(num_knots, m)
    return du, np.vstack([s @ qp.results.x for s in sensitivity]), duals


def moved(model: Linearization, du, dx) -> Linearization:
    """The same LQ model expanded around (dx, du): its gradients at that point."""
    lx = (model.lx + (model.lxx @ dx[:-1, :, None])[:, :, 0]
          + (np.swapaxes(model.lux, 1, 2) @ du[:, :, None])[:, :, 0])
    lu = model.lu + (model.luu @ du[:, :, None])[:, :, 0] + (model.lux @ dx[:-1, :, None])[:, :, 0]
    return dataclasses.replace(model, lx=lx, lu=lu, phi_x=model.phi_x + model.phi_xx @ dx[-1])


@pytest.mark.parametrize("seed", range(6))
def test_multipliers_at_a_random_bounded_optimum_are_a_dense_qps_and_zero_the_cqp_step(seed):
    model = random_lq(seed)
    n, box = 3, 1.5
    _, free_dx, _ = condensed_reference(model, box, np.full(n, np.inf))
    x_max = np.full(n, np.inf)
    x_max[0] = 0.5 * (free_dx[1:, 0].min() + free_dx[1:, 0].max())  # mid-range: the bound is crossed
    du, dx, duals = condensed_reference(model, box, x_max)
    assert np.any(duals[:, 0] > 1e-6)  # the bound holds the optimum
    at = moved(model, du, dx)  # the plan (dx, du) with its model
    found = plan_multipliers(at, dx, du, u_min=np.full(2, -box), u_max=np.full(2, box),
                             x_min=np.full(n, -np.inf), x_max=x_max, mu=0.0)
    np.testing.assert_allclose(found.values, duals, atol=1e-6 * max(1.0, np.abs(duals).max()))
    assert found.residual < 1e-6
    # the cQP (13) at dx = 0 with and without nu in r
    hessian = at.luu + np.swapaxes(at.b, 1, 2) @ value_recursion(
        at.a, at.lxx, at.lx, at.phi_x, at.phi_xx)[0][1:] @ at.b
    for multipliers, expected in ((found.values, 1e-6), (None, 1e-3)):
        lx, phi_x = with_multipliers(at, multipliers)
        _, r = value_recursion(at.a, at.lxx, lx, phi_x, at.phi_xx)
        g = at.lu + (np.swapaxes(at.b, 1, 2) @ r[1:, :, None])[:, :, 0]
        qp = BoxQP(2)
        largest = max(float(np.max(np.abs(qp.solve(hessian[k], g[k], -box - du[k], box - du[k]).x)))
                      for k in range(len(g)))
        assert (largest < expected) if multipliers is not None else (largest > expected), largest


def test_a_capped_window_leaves_its_last_multiplier_to_the_cost_to_go():
    nu = np.zeros((11, 2))
    nu[4, 1], nu[10, 0] = 2.0, -1.0
    assert window_multipliers(nu, 5, 9) is None  # none active inside knots 6..9
    capped = window_multipliers(nu, 2, 4)
    np.testing.assert_array_equal(capped, np.zeros((3, 2)))  # knot 4 is the cap's end: r_4 holds it
    np.testing.assert_array_equal(window_multipliers(nu, 3, 10)[[1, -1]], [[0.0, 2.0], [-1.0, 0.0]])


@functools.cache
def bounded_pendulum() -> tuple:
    problem = pendulum(x_min=[np.nan, -VELOCITY_LIMIT], x_max=[np.nan, VELOCITY_LIMIT])
    with warnings.catch_warnings():  # the bound keeps it short of upright: said, and expected here
        warnings.simplefilter("ignore", SolveWarning)
        return problem, SuccessiveApproximationSolver(problem).solve()


@functools.cache
def bounded_arm(**limits) -> tuple:
    urdf = {**ARM, **limits}
    problem = make_planar_arm_problem(horizon=1.5, time_step=0.02, **urdf)
    plant = functools.partial(make_planar_arm_plant, **urdf)
    return problem, SuccessiveApproximationSolver(problem).solve(), plant


def test_the_bounded_plan_carries_its_multipliers_through_save_and_load(tmp_path):
    problem, solution = bounded_pendulum()
    report = solution.diagnostics["state_bounds"]
    assert report["within_tolerance"] and report["largest_multiplier"] > 0
    assert report["stationarity"] < 1e-3  # [N m]: the bounded subproblem's step at the plan
    held = np.argwhere(solution.state_multipliers)
    assert [[k, i] for k, i, _ in report["multipliers"]] == held.tolist()
    assert np.all(np.isclose(np.abs(solution.x[held[:, 0], held[:, 1]]), VELOCITY_LIMIT, rtol=1e-6))
    loaded = Solution.load(solution.save(tmp_path / "plan.npz"))
    np.testing.assert_array_equal(loaded.state_multipliers, solution.state_multipliers)
    np.testing.assert_array_equal(loaded.gradient, solution.gradient)
    unbounded = SuccessiveApproximationSolver(pendulum()).solution_from_inputs(solution.u)
    assert unbounded.state_multipliers is None  # nothing to hold: r is (12) as before


def cqp_steps_at_the_plan(solution, coefficients=None) -> np.ndarray:
    """|du| of CI's cQP (or the one given) at the plan's own states, one update per knot."""
    dut = ConstrainedFeedbackPolicy(solution, coefficients=coefficients)
    return np.array([np.abs(dut.control(k, solution.x[k], dut.initial_memory()).u - solution.u[k]).max()
                     for k in range(solution.num_knots)])


def test_ci_at_dx_zero_keeps_the_bounded_plan_where_the_cost_alone_would_not():
    problem, solution = bounded_pendulum()
    assert cqp_steps_at_the_plan(solution).max() < 1e-3 * (problem.u_max - problem.u_min)[0]
    # the same plan's cQP built from the cost alone (r of (12) without nu): it moves off the plan
    alone = SuccessiveApproximationSolver(problem.with_state_bounds()).solution_from_inputs(solution.u)
    assert cqp_steps_at_the_plan(alone).max() > 0.1


def closed_loop_errors(plant, problem, solution, controllers) -> dict:
    """Per controller (largest |x - plan| over the run, largest excess over a state bound,
    the run's cost at the knots)."""
    results = {}
    for name, make in controllers.items():
        log = simulate_closed_loop(plant(), make(), x0=problem.x0, duration=problem.horizon)
        count = min(len(log.x), len(solution.x))
        excess = np.maximum(np.maximum(log.x - problem.x_max, problem.x_min - log.x), 0.0)
        cost = problem.trajectory_cost(log.x[:problem.num_knots + 1], log.u[:problem.num_knots])
        results[name] = (float(np.abs(log.x[:count] - solution.x[:count]).max()), float(excess.max()), cost)
    return results


def laws(problem, solution, *, riccati: bool = True) -> dict:
    made = {"feedforward": lambda: FeedforwardController(solution),
            "ci": lambda: ConstrainedFeedbackController(solution),
            "cii": lambda: UpdatedConstrainedFeedbackController(problem, solution=solution),
            "saturated_lqr": lambda: SaturatedLinearFeedbackController(
                solution, gains=lqr_gains(problem, solution)),
            "rti": lambda: RealTimeIterationController(problem, solution=solution, horizon_knots=20)}
    if riccati:
        made["riccati_cqp"] = lambda: RiccatiConstrainedFeedbackController(
            solution, coefficients=riccati_coefficients(problem, solution))
    return made


def test_every_law_reproduces_the_bounded_pendulum_plan_within_its_bound():
    """No perturbation, the exact model: each law stays within 10x feed-forward's distance
    from the plan (which the plant's RK5 against the plan's RK4 map sets), and within the
    bound to the same. (36)'s r_hat leaves out the pendulum's saturated inputs'
    co-state (the Appendix's point), so the Riccati cQP does not keep this plan, bounded or not:
    it is checked on the arm below, whose inputs are free."""
    problem, solution = bounded_pendulum()
    errors = closed_loop_errors(PendulumPlant, problem, solution, laws(problem, solution, riccati=False))
    reference = errors.pop("feedforward")[0]
    for name, (distance, excess, _) in errors.items():
        limit = 10 * reference
        assert distance < limit, (name, distance, reference)
        assert excess < 1e-6 * VELOCITY_LIMIT + limit, (name, excess)


@functools.cache
def issues_pendulum() -> tuple:
    """The pendulum of the issue: Drake's swing-up on 10 ms knots, |v| <= 0.9 of the unbounded
    plan's largest speed, a bound that holds the plan at knots 290-291."""
    limit = 0.9 * 7.668
    problem = make_pendulum_swing_up_problem(horizon=3.5).with_state_bounds([np.nan, -limit], [np.nan, limit])
    with warnings.catch_warnings():  # short of upright, as bounded_pendulum's
        warnings.simplefilter("ignore", SolveWarning)
        return problem, SuccessiveApproximationSolver(problem).solve()


def test_the_bounded_solve_ends_at_the_kkt_point_where_the_merit_stops_it():
    """The exact penalty turns down the last steps to the bounded optimum (their second-order
    excess costs more than they save); the full steps after it reach the KKT point, within the
    bound and at no higher cost than the merit's last iterate."""
    problem, solution = issues_pendulum()
    report = solution.diagnostics["state_bounds"]
    assert solution.status == "converged" and report["within_tolerance"]
    assert report["polish_steps"] >= 1
    assert report["stationarity"] < 1e-6  # [N m] of 1.5; the merit's last iterate stepped 1e-3
    unpolished = float(solution.cost_history[-2])
    assert solution.cost <= unpolished + 1e-9 * abs(unpolished)


def test_every_law_reproduces_the_issues_bounded_pendulum_plan():
    """On 10 ms knots the plan is flat along some inputs (a step of 1e-3 N m changes its cost by
    1e-11): the laws that re-optimise, CII and RTI, reproduce it only from its KKT point."""
    problem, solution = issues_pendulum()
    errors = closed_loop_errors(PendulumPlant, problem, solution, laws(problem, solution, riccati=False))
    reference = errors.pop("feedforward")[0]
    for name, (distance, excess, _) in errors.items():
        assert distance < 10 * reference, (name, distance, reference)
        assert excess < 10 * reference, (name, excess)


def test_every_law_reproduces_a_urdf_arms_plan_that_rides_its_velocity_limits():
    """As on the pendulum: every law, CII's re-optimisation from each measured state included."""
    problem, solution, plant = bounded_arm()
    assert solution.status == "converged" and np.count_nonzero(solution.state_multipliers) >= 10
    assert np.all(np.isfinite(problem.x_max[3:])) and solution.diagnostics["state_bounds"]["within_tolerance"]
    assert cqp_steps_at_the_plan(solution).max() < 1e-5  # [N m], of efforts of 5 to 20
    # (37)'s Q_uu is 30x smaller here: the plan's KKT residual makes a larger step
    assert cqp_steps_at_the_plan(solution, riccati_coefficients(problem, solution).cqp).max() < 1e-4
    errors = closed_loop_errors(plant, problem, solution, laws(problem, solution))
    reference, reference_excess, _ = errors.pop("feedforward")
    for name, (distance, excess, _) in errors.items():
        assert excess < 10 * max(reference_excess, 1e-9 * problem.x_max[3:].max()), (name, excess)
        assert distance < 10 * reference, (name, distance, reference)


def test_a_bounded_window_step_taken_at_a_large_mu_leaves_a_cqp_that_keeps_its_plan():
    """Where the merit turns steps down, CII's bounded preparation takes one at a large mu; that
    QP's multipliers then balance its proximal term mu du as well as the cost. The new plan's
    cQP must still give du = 0 at dx = 0 (the arm's plan at its end, where a velocity bound
    holds it, once left its plan 5e-3 rad this way with nothing perturbing it)."""
    problem, solution, _ = bounded_arm()
    solver = SuccessiveApproximationSolver(problem)
    start = problem.num_knots - 6  # the last window holding the active bound at knot 73
    assert np.any(solution.state_multipliers[start + 1:])
    linear = solver.linearize(start, solution.x[start:], solution.u[start:],
                              state_multipliers=window_multipliers(solution.state_multipliers, start,
                                                                   problem.num_knots))
    for mu in (1e-9, 1e8):
        new_plan, _, step = proximal_window_step(solver, linear, mu)
        assert step < 1e-4
        dut = BoxQP(problem.num_inputs)
        for i in range(len(new_plan.u)):
            result = dut.solve(new_plan.hessian[i], new_plan.gradient[i], problem.u_min - new_plan.u[i],
                               problem.u_max - new_plan.u[i])
            assert np.abs(result.x).max() < 1e-6, (mu, i, result.x)


def test_every_law_reproduces_a_urdf_arms_plan_held_by_a_position_limit():
    problem, solution, plant = bounded_arm(position=(1.1, 3.0, 3.0))
    held = np.argwhere(solution.state_multipliers)
    assert 0 in held[:, 1]  # the first joint's position limit holds the plan at its end
    errors = closed_loop_errors(plant, problem, solution, laws(problem, solution))
    reference, reference_excess, _ = errors.pop("feedforward")
    for name, (distance, excess, _) in errors.items():
        assert distance < 10 * reference, (name, distance, reference)
        assert excess < 10 * reference_excess, (name, excess, reference_excess)


def test_rtis_window_keeps_the_bounds_as_rows_and_says_when_the_box_cannot():
    """RTI's condensed QP holds the state bounds over its window (29'): at the plan's own
    state it returns the plan's input; pushed towards the bound (a few knots before the plan
    reaches it) it holds the predicted states within it (ACTIVE); pushed beyond what the torque
    can stop it keeps the input in its box, takes the least violation and reports RELAXED."""
    problem, solution = bounded_pendulum()
    dut = RealTimeIterationController(problem, solution=solution, horizon_knots=20).policy
    peak = int(np.argmax(np.abs(solution.x[:-1, 1])))  # where the plan rides its bound
    direction = np.sign(solution.x[peak, 1])
    seen = set()
    for k in range(peak - 6, peak + 1):
        window = dut.window(k, solution.u[k:], solution.x[k])
        memory = dataclasses.replace(dut.initial_memory(), window=window)
        np.testing.assert_allclose(dut.control(k, solution.x[k], memory).u, solution.u[k], atol=1e-6)
        for push in (0.1, 0.3, 1.0, 3.0):
            x = solution.x[k] + np.array([0.0, push * direction])
            decision = dut.control(k, x, memory)
            seen.add(decision.state_bounds)
            assert np.all(np.isfinite(decision.u)) and problem.u_min[0] <= decision.u[0] <= problem.u_max[0]
            c, cl, cu = window.rows.at(x - window.x[0])
            reached = c @ decision.memory.step.ravel()
            if decision.state_bounds == StateBoundStatus.ACTIVE:  # the predicted states inside the bound
                assert np.all(reached <= cu + 1e-6) and np.all(reached >= cl - 1e-6)
            elif decision.state_bounds == StateBoundStatus.RELAXED:  # pushing as hard as the box allows
                assert np.any((reached > cu + 1e-6) | (reached < cl - 1e-6))
                hardest = problem.u_min[0] if direction > 0 else problem.u_max[0]
                assert abs(decision.u[0] - hardest) < 1e-6, (k, push, decision.u)  # PIQP to its tolerance
    assert {StateBoundStatus.ACTIVE, StateBoundStatus.RELAXED} <= seen, seen


def test_ciis_preparation_on_a_bounded_plan_is_the_bounded_step_unless_told_otherwise():
    """The bounded preparation keeps the pendulum on its plan (the test above); the paper's
    sweep, chosen with ``bounded_preparation=False``, re-optimises the cost alone and leaves
    the plan and its bound with nothing perturbing it (issue #41's 5.9 rad at 10 ms knots)."""
    problem, solution = bounded_pendulum()
    made = {flag: functools.partial(UpdatedConstrainedFeedbackController, problem, solution=solution,
                                    bounded_preparation=flag) for flag in (False, True)}
    errors = closed_loop_errors(PendulumPlant, problem, solution, made)
    paper, bounded = errors[False], errors[True]
    assert bounded[0] < 1e-2 and paper[0] > 100 * bounded[0], (paper, bounded)
