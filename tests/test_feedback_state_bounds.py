"""One-step-ahead state bounds in CI's and CII's cQP (beyond the paper, opt-in): the small
QP against independent answers (every active set enumerated; Drake's Clarabel for the
relaxed case), the closed loop of a pendulum kept within a velocity bound that the
paper's feedback exceeds, the status column, and bad input."""

import itertools

import numpy as np
import pytest
from conftest import PENDULUM_VELOCITY_LIMIT as VELOCITY_LIMIT
from conftest import pendulum_swing_up as pendulum
from pydrake.examples import PendulumPlant
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from cofc_drake import (
    ConstrainedFeedbackController,
    ControllerOptions,
    SuccessiveApproximationSolver,
    UpdatedConstrainedFeedbackController,
    status_columns,
)
from cofc_drake.controllers.offline import ConstrainedFeedbackPolicy
from cofc_drake.controllers.registry import make_controller, make_plan
from cofc_drake.controllers.state_bounds import OneStepStateBounds
from cofc_drake.controllers.updated import UpdatedConstrainedFeedbackPolicy
from cofc_drake.qp.state_bounded import StateBoundedQP, StateBoundStatus
from cofc_drake.solvers.solver import SolverOptions
from cofc_drake.solvers.starts import SolveWarning


@pytest.fixture(scope="module")
def bounded_swing_up():
    problem = pendulum(x_min=[np.nan, -VELOCITY_LIMIT], x_max=[np.nan, VELOCITY_LIMIT])
    with pytest.warns(SolveWarning, match="the terminal cost is 100% of the plan's cost"):
        solution = SuccessiveApproximationSolver(problem).solve()  # the bound keeps it from the top
    assert np.abs(solution.x[:, 1]).max() <= VELOCITY_LIMIT * (1 + 1e-9)
    return problem, solution


def enumerated_qp(h, g, lo, hi, c, cl, cu):
    """The KKT point of the QP with box and rows, by trying every active set (or None)."""
    m = len(g)
    a_all = np.vstack([np.eye(m), c])
    low, high = np.concatenate([lo, cl]), np.concatenate([hi, cu])
    best, best_value = None, np.inf
    for pattern in itertools.product((0, -1, 1), repeat=len(low)):
        pattern = np.array(pattern)
        active = np.flatnonzero(pattern)
        if len(active) > m:
            continue
        b = np.where(pattern[active] > 0, high[active], low[active])
        kkt = np.block([[h, a_all[active].T], [a_all[active], np.zeros((len(active), len(active)))]])
        try:
            solution = np.linalg.solve(kkt, np.concatenate([-g, b]))
        except np.linalg.LinAlgError:
            continue
        x, multipliers = solution[:m], solution[m:]
        values = a_all @ x
        feasible = np.all(values >= low - 1e-9) and np.all(values <= high + 1e-9)
        if not feasible or np.any(multipliers * pattern[active] < -1e-9):
            continue
        value = 0.5 * x @ h @ x + g @ x
        if value < best_value:
            best, best_value = x, value
    return best


def random_qp(rng, m=3, rows=2, width=0.3):
    factor = rng.normal(size=(m, m))
    h = factor @ factor.T + 0.1 * np.eye(m)
    centre = rng.normal(size=rows)
    return (h, 3 * rng.normal(size=m), -np.ones(m), np.ones(m), rng.normal(size=(rows, m)), centre - width,
            centre + width)


def test_the_qp_is_the_enumerated_kkt_point_or_says_it_relaxed_the_rows(rng):
    qp = StateBoundedQP(3, 2)
    seen = set()
    for _ in range(120):
        h, g, lo, hi, c, cl, cu = random_qp(rng)
        result = qp.solve(h, g, lo, hi, c, cl, cu)
        assert np.all(result.x >= lo) and np.all(result.x <= hi)
        reference = enumerated_qp(h, g, lo, hi, c, cl, cu)
        seen.add(result.state_status)
        if reference is None:
            assert result.state_status == StateBoundStatus.RELAXED and result.violation > 0
            continue
        np.testing.assert_allclose(result.x, reference, atol=1e-8)
        if np.allclose(reference, enumerated_qp(h, g, lo, hi, np.zeros((0, 3)), [], [])):
            assert result.state_status == StateBoundStatus.INACTIVE
        else:
            assert result.state_status == StateBoundStatus.ACTIVE and result.violation <= qp.tolerance
    assert seen == {StateBoundStatus.INACTIVE, StateBoundStatus.ACTIVE, StateBoundStatus.RELAXED}


def test_a_relaxed_qp_keeps_the_box_and_the_least_violation_then_the_least_cost(rng):
    """Infeasible rows: the violation is the least-squares one the box allows, and among the
    inputs reaching it the cQP's cost is least (both by Drake's Clarabel on the same QP)."""
    qp = StateBoundedQP(3, 2)
    checked = 0
    while checked < 8:
        h, g, lo, hi, c, cl, cu = random_qp(rng, width=0.05)
        cl, cu = cl + 3.0, cu + 3.0  # mostly out of reach of the box
        result = qp.solve(h, g, lo, hi, c, cl, cu)
        if result.state_status != StateBoundStatus.RELAXED:
            continue
        checked += 1
        first = MathematicalProgram()
        du, s = first.NewContinuousVariables(3, "du"), first.NewContinuousVariables(2, "s")
        first.AddBoundingBoxConstraint(lo, hi, du)
        first.AddLinearConstraint(np.hstack([c, np.eye(2)]), cl, cu, np.concatenate([du, s]))
        first.AddQuadraticCost(np.eye(2), np.zeros(2), s)
        least = ClarabelSolver().Solve(first)
        assert least.is_success()
        reached = c @ least.GetSolution(du)
        second = MathematicalProgram()
        du2 = second.NewContinuousVariables(3, "du")
        second.AddBoundingBoxConstraint(lo, hi, du2)
        second.AddLinearConstraint(c, np.minimum(cl, reached) - 1e-7, np.maximum(cu, reached) + 1e-7, du2)
        second.AddQuadraticCost(h, g, du2)
        best = ClarabelSolver().Solve(second)
        assert best.is_success()
        assert np.all(result.x >= lo) and np.all(result.x <= hi)
        excess = np.maximum(cl - c @ result.x, c @ result.x - cu)
        reference_excess = np.maximum(cl - reached, reached - cu)
        np.testing.assert_allclose(np.maximum(excess, 0), np.maximum(reference_excess, 0), atol=1e-5)
        np.testing.assert_allclose(result.x, best.GetSolution(du2), atol=1e-4)


def test_bad_numbers_in_the_qp_give_a_failed_status_not_an_exception():
    qp = StateBoundedQP(2, 1)
    h, lo, hi = np.eye(2), -np.ones(2), np.ones(2)
    failed = qp.solve(h, np.array([np.nan, 0.0]), lo, hi, np.ones((1, 2)), [-0.1], [0.1])
    assert failed.status != 0 and np.all(np.isfinite(failed.x))
    bad_rows = qp.solve(h, np.zeros(2), lo, hi, np.array([[np.inf, 1.0]]), np.array([-0.1]), np.array([0.1]))
    assert bad_rows.status != 0
    fine = qp.solve(h, np.array([-3.0, 0.0]), lo, hi, np.ones((1, 2)), np.array([-0.1]), np.array([0.1]))
    assert fine.status == 0 and fine.state_status == StateBoundStatus.ACTIVE  # nothing left over
    np.testing.assert_allclose(fine.x, [1.0, -0.9], atol=1e-10)  # x0 at its bound, x0 + x1 at 0.1


def closed_loop(problem, controller, x_start, *, knots=None):
    """States at the knots of `controller` driving a continuous PendulumPlant from x_start,
    and the status at the last knot's feedback."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(PendulumPlant())
    builder.AddSystem(controller)
    builder.Connect(plant.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), plant.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetMutableSubsystemContext(plant, context).SetContinuousState(x_start)
    simulator.get_mutable_integrator().set_target_accuracy(1e-9)
    states, statuses = [], []
    controller_context = diagram.GetSubsystemContext(controller, context)
    plant_context = diagram.GetSubsystemContext(plant, context)
    for k in range(problem.num_knots if knots is None else knots):
        simulator.AdvanceTo(k * problem.time_step + 1e-9)
        states.append(plant_context.get_continuous_state_vector().CopyToVector())
        statuses.append(controller.get_status_output_port().Eval(controller_context).copy())
    return np.array(states), status_columns(np.array(statuses))


@pytest.mark.parametrize("law", ["ci", "cii"])
def test_the_bounded_feedback_keeps_a_push_within_the_bound_cis_cqp_alone_exceeds(bounded_swing_up, law):
    problem, solution = bounded_swing_up
    x_start = solution.x[0] + np.array([0.3, 0.0])  # starts off the plan: the feedback reacts

    def make(bounded):
        if law == "ci":
            bounds = OneStepStateBounds.along(problem, solution.x, solution.u) if bounded else None
            return ConstrainedFeedbackController(solution, state_bounds=bounds)
        return UpdatedConstrainedFeedbackController(problem, solution=solution, state_bounds=bounded)

    paper, _ = closed_loop(problem, make(False), x_start)
    past = np.abs(paper[:, 1]).max() - VELOCITY_LIMIT
    if law == "ci":  # without the rows CI runs past the bound by 5e-4: its r holds the bound's
        assert past > 3e-4, past  # multipliers, (12'), so it no longer pushes across, but nothing holds it
    else:  # CII's preparation keeps the bounds over its whole window: it stays within them itself
        assert past <= 3e-5, past
    bounded, status = closed_loop(problem, make(True), x_start)
    assert np.abs(bounded[:, 1]).max() <= VELOCITY_LIMIT + 3e-5  # the model's prediction error only
    assert set(status.state_bounds) <= {StateBoundStatus.INACTIVE, StateBoundStatus.ACTIVE}
    assert law == "cii" or StateBoundStatus.ACTIVE in set(status.state_bounds)
    assert np.all(status.fallback == 0)


def test_where_the_box_cannot_hold_the_bound_the_box_wins_and_the_status_says_so(bounded_swing_up):
    """A state moving too fast for the torque limit: the output stays in the input box, the
    status says RELAXED, and the input is the one pushing hardest against the speed."""
    problem, solution = bounded_swing_up
    policy = ConstrainedFeedbackPolicy(solution,
                                       state_bounds=OneStepStateBounds.along(problem, solution.x, solution.u))
    k = int(np.argmax(np.abs(solution.x[:-1, 1])))
    direction = np.sign(solution.x[k, 1])
    decision = policy.control(k, solution.x[k] + np.array([0.0, 2.0 * direction]), policy.initial_memory())
    assert decision.state_bounds == StateBoundStatus.RELAXED
    assert decision.u[0] == (problem.u_min[0] if direction > 0 else problem.u_max[0])
    paper = ConstrainedFeedbackPolicy(solution).control(k, solution.x[k], None)
    on_plan = policy.control(k, solution.x[k], None)
    np.testing.assert_allclose(on_plan.u, paper.u, atol=1e-9)  # on the plan the law is CI


def test_on_by_default_where_the_bounds_hold_the_plan_and_the_registry_option_decides(bounded_swing_up):
    problem, solution = bounded_swing_up
    plan = make_plan([(problem, solution)], solver=SolverOptions())
    assert ControllerOptions().feedback_state_bounds == "auto"
    free = pendulum()
    free_solution = SuccessiveApproximationSolver(free).solve(solution.u)
    free_plan = make_plan([(free, free_solution)], solver=SolverOptions())
    for name in ("ci", "cii"):
        auto = make_controller(name, plan, options=ControllerOptions())
        assert isinstance(auto.policy.state_bounds, OneStepStateBounds)  # the bound holds this plan
        assert auto.policy.state_bounds.rows.tolist() == [1]  # the velocity, the only bounded state
        assert make_controller(name, free_plan, options=ControllerOptions()).policy.state_bounds is None
        off = make_controller(name, plan, options=ControllerOptions(feedback_state_bounds=False))
        assert off.policy.state_bounds is None


def test_bad_state_bound_options_are_refused_naming_the_value(bounded_swing_up):
    problem, solution = bounded_swing_up
    free = pendulum()
    free_solution = SuccessiveApproximationSolver(free).solve(solution.u)
    with pytest.raises(ValueError, match="the problem has no state bounds to keep"):
        OneStepStateBounds.along(free, free_solution.x, free_solution.u)
    with pytest.raises(ValueError, match="the problem has no state bounds to keep"):
        UpdatedConstrainedFeedbackPolicy(free, solution=free_solution, state_bounds=True)
    with pytest.raises(ValueError, match="state_bounds must be True or False, got state_bounds='yes'"):
        UpdatedConstrainedFeedbackPolicy(problem, solution=solution, state_bounds="yes")
    with pytest.raises(ValueError, match="state_bounds must be OneStepStateBounds"):
        ConstrainedFeedbackPolicy(solution, state_bounds=(problem.x_min, problem.x_max))
    bounds = OneStepStateBounds.along(problem, solution.x, solution.u)
    with pytest.raises(ValueError, match="state_bounds must have 70 knots"):
        ConstrainedFeedbackPolicy(solution, state_bounds=OneStepStateBounds(
            a=bounds.a[1:], b=bounds.b[1:], x_next=bounds.x_next[1:], lower=bounds.lower[1:],
            upper=bounds.upper[1:]))
    with pytest.raises(ValueError, match="x_next has non-finite entries"):
        OneStepStateBounds(a=bounds.a, b=bounds.b, x_next=np.full_like(bounds.x_next, np.nan),
                           lower=bounds.lower, upper=bounds.upper)
    with pytest.raises(ValueError, match="feedback_state_bounds must be True, False or 'auto', "
                                         "got feedback_state_bounds='yes'"):
        ControllerOptions(feedback_state_bounds="yes")
    with pytest.raises(ValueError, match="cii_bounded_preparation must be True or False, "
                                         "got cii_bounded_preparation='no'"):
        ControllerOptions(cii_bounded_preparation="no")
    with pytest.raises(ValueError, match="bounded_preparation must be True or False, "
                                         "got bounded_preparation=1"):
        UpdatedConstrainedFeedbackPolicy(problem, solution=solution, bounded_preparation=1)
