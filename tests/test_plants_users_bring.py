"""Plants users bring: Drake's pendulum, acrobot and cart-pole, sizes inferred and checked,
and a perturbation input added to a plant that has none."""

import numpy as np
import pytest
from pydrake.examples import PendulumPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.perturbations import PerturbedActuation_, add_perturbation_input
from cofc_drake.plants.drake_examples import (
    make_acrobot_swing_up_problem,
    make_cart_pole_swing_up_problem,
    make_pendulum_swing_up_problem,
)
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SuccessiveApproximationSolver
from cofc_drake.solvers.starts import inputs_for


def gate(problem, starts=None):
    """Our default solve and SNOPT on the same discrete problem from each default start."""
    solver = SuccessiveApproximationSolver(problem)
    ours = solver.solve()
    starts = solver.default_starts() if starts is None else starts(solver.default_starts())
    references = [solve_by_transcription(problem, initial_inputs=inputs_for(problem, s.guess))
                  for s in starts]
    return ours, references


def test_pendulum_default_solve_matches_the_best_snopt_optimum():
    problem = make_pendulum_swing_up_problem()
    assert problem.dynamics.input_port_name == "tau"
    ours, references = gate(problem)
    best = min(r.cost for r in references if r.success)
    assert ours.cost <= 1.005 * best, (ours.cost, [r.cost for r in references])
    assert ours.cost >= 0.999 * best  # SNOPT really is at the same optimum, not above it
    assert np.all(np.abs(ours.u) <= 1.5)
    assert np.mean(np.isclose(np.abs(ours.u), 1.5)) > 0.3  # the torque bound shapes the plan
    np.testing.assert_allclose(ours.x[-1], [np.pi, 0.0], atol=0.05)


@pytest.mark.slow
def test_acrobot_default_solve_is_within_half_a_percent_of_the_best_snopt_optimum():
    """Slow: SNOPT needs 400 to 600 s per start here (measured), so this runs with
    ``pytest -m slow`` and in benchmarks/bench_solver.py, not in CI. Measured: ours
    0.254076 in 44 s, SNOPT 0.25417 from "random 0" and 0.25905 from "zero" (both at
    its iteration limit)."""
    problem = make_acrobot_swing_up_problem()
    assert problem.dynamics.input_port_name == "elbow_torque"
    ours, references = gate(problem, starts=lambda s: [x for x in s if x.name in ("zero", "random 0")])
    best = min(r.cost for r in references)  # SNOPT stops at its iteration limit here
    assert ours.cost <= 1.005 * best, (ours.cost, [r.cost for r in references])
    np.testing.assert_allclose(ours.x[-1, :2], [np.pi, 0.0], atol=0.1)


def test_acrobot_default_solve_reaches_the_swing_up_optimum():
    """The CI-sized check of the acrobot: the default solve ends upright at the cost the
    slow SNOPT test above measured (0.2542 at best), where one start on the 10x coarser
    grid of the previous default ended at 0.486."""
    problem = make_acrobot_swing_up_problem()
    ours = SuccessiveApproximationSolver(problem).solve()
    assert ours.cost < 0.2555
    np.testing.assert_allclose(ours.x[-1, :2], [np.pi, 0.0], atol=0.1)


def test_running_cost_sizes_are_inferred_and_checked_against_the_system():
    problem = make_pendulum_swing_up_problem()
    assert problem.running_cost.state_weight.shape == (2, 2)  # built without sizes
    assert problem.running_cost.input_weight.shape == (1, 1)
    terminal = QuadraticTerminalCost(weight=[1.0, 1.0], target=[np.pi, 0.0])
    wrong = QuadraticRunningCost(num_states=2, num_inputs=2, input_weight=[0.1, 0.1])
    with pytest.raises(ValueError, match=r"running_cost input_weight must have shape \(1, 1\) for "
                                         r"this system's 2 states and 1 inputs, got shape \(2, 2\)"):
        OptimalControlProblem(PendulumPlant(), x0=[0, 0], horizon=1.0, time_step=0.1, u_min=[-1],
                              u_max=[1], terminal_cost=terminal, running_cost=wrong)
    wrong_state = QuadraticRunningCost(state_weight=np.eye(3))
    with pytest.raises(ValueError, match=r"state_weight must have shape \(2, 2\).*got shape \(3, 3\)"):
        OptimalControlProblem(PendulumPlant(), x0=[0, 0], horizon=1.0, time_step=0.1, u_min=[-1],
                              u_max=[1], terminal_cost=terminal, running_cost=wrong_state)
    with pytest.raises(ValueError, match="num_inputs must be >= 1, got num_inputs=0"):
        QuadraticRunningCost(num_states=2, num_inputs=0)


def test_a_perturbation_input_in_front_of_the_actuation():
    dut = add_perturbation_input(PendulumPlant())
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == [
        "actuation", "perturbation"]
    assert dut.GetOutputPort("state").size() == 2
    for scalar in ("ToAutoDiffXd", "ToSymbolic"):
        getattr(dut, scalar)()
    PerturbedActuation_[float](3)  # any size

    def qddot(u, w):
        builder = DiagramBuilder()
        sys = builder.AddSystem(add_perturbation_input(PendulumPlant()))
        builder.Connect(builder.AddSystem(ConstantVectorSource([u])).get_output_port(),
                        sys.GetInputPort("actuation"))
        if w is not None:
            builder.Connect(builder.AddSystem(ConstantVectorSource([w])).get_output_port(),
                            sys.GetInputPort("perturbation"))
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        return diagram.EvalTimeDerivatives(context).CopyToVector()[1]

    plain = PendulumPlant()
    context = plain.CreateDefaultContext()
    plain.get_input_port().FixValue(context, [0.7])
    expected = plain.EvalTimeDerivatives(context).CopyToVector()[1]
    assert qddot(0.5, 0.2) == pytest.approx(expected, rel=1e-12)  # u + w enters as u
    assert qddot(0.7, None) == pytest.approx(expected, rel=1e-12)  # unconnected reads as zero
    # usable as a problem's system, the actuation named
    problem = OptimalControlProblem(
        dut, x0=[0.0, 0.0], horizon=0.5, time_step=0.05, u_min=[-1.0], u_max=[1.0],
        input_port="actuation", terminal_cost=QuadraticTerminalCost(weight=[1.0, 1.0]))
    x = problem.dynamics.rollout(problem.x0, np.full((10, 1), 0.3))
    reference = OptimalControlProblem(
        PendulumPlant(), x0=[0.0, 0.0], horizon=0.5, time_step=0.05, u_min=[-1.0], u_max=[1.0],
        terminal_cost=QuadraticTerminalCost(weight=[1.0, 1.0]))
    np.testing.assert_allclose(x, reference.dynamics.rollout(reference.x0, np.full((10, 1), 0.3)),
                               rtol=1e-12)
    with pytest.raises(ValueError, match="input_port='torque' is not an input"):
        add_perturbation_input(PendulumPlant(), input_port="torque")
    Simulator(dut)  # builds


def test_cart_pole_default_solve_matches_the_best_snopt_optimum():
    """Drake's cart-pole SDF as a MultibodyPlant (derivatives through pinocchio), 3 s on a
    20 ms grid: the default against SNOPT from three of the same starts."""
    problem = make_cart_pole_swing_up_problem(horizon=3.0, time_step=0.02)
    assert problem.dynamics.input_port_name == "actuation"
    ours, references = gate(problem, starts=lambda s: [x for x in s if x.name in ("zero", "upper bound",
                                                                                  "random 0")])
    best = min(r.cost for r in references)
    assert ours.cost <= 1.005 * best, (ours.cost, [r.cost for r in references])
    assert np.all(np.abs(ours.u) <= 40.0)
    np.testing.assert_allclose(ours.x[-1, :2], [0.0, np.pi], atol=0.05)
