"""Problem definitions: bad input gets a ValueError that names the bad value."""

import numpy as np
import pytest

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.plants.variable_stiffness_joint import VariableStiffnessJoint
from cofc_drake.problem import OptimalControlProblem


def make(**overrides):
    kwargs = dict(x0=[0.6, 0, 0, 0], horizon=1.0, time_step=0.01, u_min=[0.0], u_max=[1.0],
                  terminal_cost=QuadraticTerminalCost(weight=np.diag([1.0, 1.0, 0, 0])),
                  input_port="actuator_position")
    kwargs.update(overrides)
    return OptimalControlProblem(VariableStiffnessJoint(), **kwargs)


def test_a_good_problem():
    dut = make()
    assert (dut.num_knots, dut.num_states, dut.num_inputs) == (100, 4, 1)
    np.testing.assert_allclose(dut.knot_times[[0, -1]], [0.0, 1.0])
    assert len(dut.fingerprint()) == 16
    assert dut.fingerprint() == make().fingerprint()
    assert dut.fingerprint() != make(x0=[0.5, 0, 0, 0]).fingerprint()


@pytest.mark.parametrize("overrides, pattern", [
    (dict(u_min=[1.0], u_max=[0.0]), r"u_min must not exceed u_max.*index \[0\]"),
    (dict(x0=[0.6, 0, 0]), r"x0 must have shape \(4,\)"),
    (dict(x0=[np.nan, 0, 0, 0]), r"x0 must be finite.*nan"),
    (dict(x0=[np.inf, 0, 0, 0]), r"x0 must be finite.*inf"),
    (dict(horizon=0.0), r"horizon must be a positive finite number, got horizon=0.0"),
    (dict(horizon=-1.0), r"horizon=-1.0"),
    (dict(horizon=1.005), r"whole number of time steps, got horizon=1.005"),
    (dict(time_step=float("nan")), r"time_step"),
    (dict(u_max=[1.0, 2.0]), r"u_max must have shape \(1,\)"),
    (dict(u_min=[[0.0]]), r"u_min must be a vector"),
    (dict(terminal_cost=None), r"needs a terminal_cost"),
])
def test_bad_problem_definitions_name_the_bad_value(overrides, pattern):
    with pytest.raises(ValueError, match=pattern):
        make(**overrides)


@pytest.mark.parametrize("weight, pattern", [
    (np.diag([1.0, np.nan, 0, 0]), r"weight must be finite.*nan"),
    (np.array([[1.0, 2.0], [0.0, 1.0]]), r"weight must be symmetric"),
    (np.diag([1.0, -1.0]), r"positive semidefinite \(smallest eigenvalue -1"),
])
def test_bad_terminal_weights_are_named(weight, pattern):
    with pytest.raises(ValueError, match=pattern):
        QuadraticTerminalCost(weight=weight)


def test_terminal_weight_of_wrong_size_is_named():
    with pytest.raises(ValueError, match=r"terminal_cost weight must be \(4, 4\)"):
        make(terminal_cost=QuadraticTerminalCost(weight=np.eye(2)))


def test_bad_running_weights_are_named():
    with pytest.raises(ValueError, match=r"input_weight must be finite"):
        QuadraticRunningCost(num_states=4, num_inputs=1, input_weight=[np.inf])
    with pytest.raises(ValueError, match=r"state_weight must have shape \(4,\)"):
        QuadraticRunningCost(num_states=4, num_inputs=1, state_weight=[1.0, 2.0])


def test_quadratic_cost_derivatives_match_differences(rng):
    cost = QuadraticRunningCost(num_states=2, num_inputs=1, state_weight=[[2.0, 0.5], [0.5, 1.0]],
                                input_weight=[3.0], state_reference=[0.1, -0.2], input_reference=[0.4])
    x, u, t = rng.normal(size=(3, 2)), rng.normal(size=(3, 1)), np.zeros(3)
    d = cost.derivatives(x, u, t)
    eps = 1e-6
    for i in range(2):
        e = np.zeros(2)
        e[i] = eps
        fd = (cost.value(x + e, u, t) - cost.value(x - e, u, t)) / (2 * eps)
        np.testing.assert_allclose(d.lx[:, i], fd, rtol=1e-7)
    fd_u = (cost.value(x, u + eps, t) - cost.value(x, u - eps, t)) / (2 * eps)
    np.testing.assert_allclose(d.lu[:, 0], fd_u, rtol=1e-7)
    np.testing.assert_allclose(d.luu[0], [[3.0]])
    terminal = QuadraticTerminalCost(weight=[[2.0, 0.5], [0.5, 1.0]], target=[1.0, 0.0])
    gx, gxx = terminal.derivatives(np.array([0.0, 1.0]))
    np.testing.assert_allclose(gx, [-2.0 + 0.5, -0.5 + 1.0])
    assert terminal.value(np.array([0.0, 1.0])) == pytest.approx(0.5 * (2 - 1 + 1))


def test_cost_to_go_is_the_quadratic_of_the_co_state_ansatz():
    from cofc_drake.costs import QuadraticCostToGo

    R = np.array([[2.0, 0.3], [0.3, 1.0]])
    r = np.array([0.5, -1.0])
    x_bar = np.array([0.1, 0.2])
    dut = QuadraticCostToGo(R=R, r=r, x_bar=x_bar)
    x = np.array([0.3, -0.1])
    e = x - x_bar
    assert dut.value(x) == pytest.approx(r @ e + 0.5 * e @ R @ e)
    grad, hess = dut.derivatives(x)
    np.testing.assert_allclose(grad, r + R @ e)  # = lambda of (10)
    np.testing.assert_allclose(hess, R)
