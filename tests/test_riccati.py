"""The Riccati-based laws (35)-(37) and (28), against Drake's LQR and the paper's own (18)."""

import numpy as np
import pytest
from pydrake.systems.controllers import (
    FiniteHorizonLinearQuadraticRegulator,
    FiniteHorizonLinearQuadraticRegulatorOptions,
)
from pydrake.systems.primitives import LinearSystem

from cofc_drake.controllers import lqr_gains, riccati_coefficients
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.qp.box_qp import BoxQP
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver

Q = np.diag([1.0, 0.1])
R = np.array([[0.5]])
QF = np.diag([100.0, 10.0])


def lq_problem(bound=1e3):
    """A double integrator, x0 = [1, 0], cost int 1/2 (x'Qx + u'Ru) dt + 1/2 x(T)' Qf x(T)."""
    system = LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                          np.eye(2), np.zeros((2, 1)))
    return OptimalControlProblem(
        system, x0=[1.0, 0.0], horizon=2.0, time_step=0.05, u_min=[-bound], u_max=[bound],
        terminal_cost=QuadraticTerminalCost(weight=QF),
        running_cost=QuadraticRunningCost(num_states=2, num_inputs=1, state_weight=Q, input_weight=R))


@pytest.fixture(scope="module")
def solved():
    """The LQ problem and its exact optimum: the policy u = K x rolled out (K from (35) at any
    plan, since the problem is linear-quadratic)."""
    problem = lq_problem()
    solver = SuccessiveApproximationSolver(problem)
    gains = lqr_gains(problem, solver.solution_from_inputs(np.zeros((problem.num_knots, 1))))
    u = np.empty((problem.num_knots, 1))
    x = np.array(problem.x0)
    for k in range(problem.num_knots):
        u[k] = gains[k] @ x
        x = problem.dynamics.step(x, u[k])
    return problem, solver, solver.solution_from_inputs(u)


def test_gains_equal_drakes_finite_horizon_lqr_on_the_same_discrete_system(solved):
    problem, solver, solution = solved
    a, b = problem.dynamics.jacobians(solution.x, solution.u)  # the (linear) map: constant
    h = problem.time_step
    discrete = LinearSystem(a[0], b[0], np.eye(2), np.zeros((2, 1)), h)
    context = discrete.CreateDefaultContext()
    discrete.get_input_port().FixValue(context, [0.0])
    options = FiniteHorizonLinearQuadraticRegulatorOptions()
    options.Qf = QF  # ours: sum h/2 (x'Qx + u'Ru) + 1/2 x'Qf x, Drake's: sum x'Qx + u'Ru + x'Qf x
    drake = FiniteHorizonLinearQuadraticRegulator(discrete, context, 0.0, problem.horizon,
                                                 h * Q, h * R, options)
    ours = lqr_gains(problem, solution)
    for k in range(problem.num_knots):
        np.testing.assert_allclose(ours[k], -drake.K.value(k * h), rtol=1e-9, atol=1e-12)


def test_unconstrained_37_and_28_coincide_and_18_differs(solved):
    """At an unconstrained optimum r_hat is the co-state, so (37) gives K dx like (28);
    (18) uses the Lyapunov R of (11), whose correction is not K dx. Measured: see the print."""
    problem, solver, solution = solved
    riccati = riccati_coefficients(problem, solution)
    # the plan is the optimum: Q_u = l_u + B' r_hat = 0 and r_hat equals the co-state r of (12)
    np.testing.assert_allclose(riccati.gradient, 0.0, atol=1e-10)
    np.testing.assert_allclose(riccati.r_hat, solution.r, atol=1e-9)
    qp = BoxQP(1)
    rng = np.random.default_rng(0)
    worst_37_28, worst_18 = 0.0, 0.0
    for k in (0, problem.num_knots // 2, problem.num_knots - 5):
        dx = 1e-2 * rng.normal(size=2)
        lower, upper = problem.u_min - solution.u[k], problem.u_max - solution.u[k]
        du_37 = qp.solve(riccati.hessian[k], riccati.feedback_gain[k] @ dx + riccati.gradient[k],
                         lower, upper).x
        du_28 = riccati.gains[k] @ dx
        du_18 = qp.solve(solution.hessian[k], solution.feedback_gain[k] @ dx + solution.gradient[k],
                         lower, upper).x
        worst_37_28 = max(worst_37_28, float(np.max(np.abs(du_37 - du_28))))
        worst_18 = max(worst_18, float(np.max(np.abs(du_18 - du_28)) / np.max(np.abs(du_28))))
    print(f"(37) vs (28): {worst_37_28:.2e}; (18) vs (28), relative: {worst_18:.3f}")
    assert worst_37_28 < 1e-6
    assert worst_18 > 1e-3  # a real difference, reported rather than assumed away


def test_riccati_coefficients_are_finite_when_luu_is_zero():
    """The case study has l_uu = 0; the floor of footnote 1 keeps Q_uu invertible."""
    from cofc_drake.plants.variable_stiffness_joint import make_variable_stiffness_problem

    _, problem = make_variable_stiffness_problem(horizon=1.0)
    solver = SuccessiveApproximationSolver(problem, options=SolverOptions(min_eigenvalue=3e-5))
    solution = solver.solution_from_inputs(np.full((problem.num_knots, 1), 0.5))
    riccati = riccati_coefficients(problem, solution, min_eigenvalue=3e-5)
    for name in ("R_hat", "r_hat", "hessian", "feedback_gain", "gradient", "gains"):
        assert np.all(np.isfinite(getattr(riccati, name))), name
    assert np.all(np.linalg.eigvalsh(riccati.hessian) >= 3e-5 * (1 - 1e-9))


def run_rti_loop(problem, solution, x_start, *, horizon_knots=None):
    """RTI around the double integrator from x_start over [0, T); logs of x, u and status."""
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from cofc_drake.controllers import RealTimeIterationController
    from cofc_drake.dynamics.discrete import simulator_config_for

    builder = DiagramBuilder()
    plant = builder.AddSystem(LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                                           np.eye(2), np.zeros((2, 1))))
    rti = builder.AddSystem(RealTimeIterationController(problem, solution=solution,
                                                        horizon_knots=horizon_knots))
    builder.Connect(plant.get_output_port(), rti.get_estimated_state_input_port())
    builder.Connect(rti.get_actuation_output_port(), plant.get_input_port())
    logs = [LogVectorOutput(port, builder, problem.time_step) for port in
            (plant.get_output_port(), rti.get_actuation_output_port(), rti.get_status_output_port())]
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config_for(problem.time_step, accuracy=1e-12), simulator)
    context = simulator.get_mutable_context()
    diagram.GetMutableSubsystemContext(plant, context).SetContinuousState(x_start)
    simulator.AdvanceTo(problem.horizon - 0.5 * problem.time_step)
    return [log.FindLog(context).data().T for log in logs]


def test_rti_on_an_unconstrained_lq_problem_is_the_lqr_policy(solved):
    """One SQP iteration is exact on a linear-quadratic problem: from any measured state the
    RTI input is Drake's finite-horizon LQR law, at every step of a closed loop."""
    problem, solver, solution = solved
    gains = lqr_gains(problem, solution)
    xs, us, _ = run_rti_loop(problem, solution, np.array([1.3, -0.4]))  # not the plan's x0
    # sample k of the input log holds u_{k-1} (logged before the update at t_k)
    for k in range(problem.num_knots - 1):
        np.testing.assert_allclose(us[k + 1], gains[k] @ xs[k], rtol=1e-6, atol=1e-7)


def test_rti_respects_the_bounds_at_every_step():
    problem = lq_problem(bound=0.8)  # the unconstrained optimum needs more than 0.8 early on
    solution = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=300)).solve(0.0)
    assert np.any(np.isclose(np.abs(solution.u), 0.8))
    _, us, status = run_rti_loop(problem, solution, np.array([2.0, 1.0]), horizon_knots=15)
    assert np.all(np.abs(us) <= 0.8) and np.any(np.isclose(np.abs(us), 0.8))
    assert np.all(status[1:, 1] == 0)  # no fallback


def test_rti_warm_start_is_the_previous_solution_shifted_by_one_knot():
    from cofc_drake.controllers import RealTimeIterationController

    problem = lq_problem(bound=0.8)
    solution = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=300)).solve(0.0)
    policy = RealTimeIterationController(problem, solution=solution, horizon_knots=15).policy
    x0 = np.array([2.0, 1.0])  # far off: bounds become active
    u, _, memory, _ = policy.control(0, x0, policy.enter(0, x0))
    previous = memory.working_set
    assert np.any(previous != 0)
    following = policy.prepare(0, x0, u, memory).window
    np.testing.assert_array_equal(following.working_set[:14], previous[1:])
    # and the warm-started solve agrees with a cold one on the next QP
    x_next = problem.dynamics.step(np.array([2.0, 1.0]), u)
    linear = following.gradient + following.state_gain @ (x_next - following.x[0])
    lower, upper = (problem.u_min - following.u).ravel(), (problem.u_max - following.u).ravel()
    warm = policy.qp(15).solve(following.hessian, linear, lower, upper, initial_guess=np.zeros(15),
                             working_set=following.working_set).x
    cold = BoxQP(15).solve(following.hessian, linear, lower, upper).x
    np.testing.assert_allclose(warm, cold, atol=1e-7)
