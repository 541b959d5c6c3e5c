"""The discrete map: RK4 against an independent integrator, exact Jacobians, port checks."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LinearSystem
from scipy.integrate import solve_ivp

from cofc_drake.dynamics.discrete import DiscreteDynamics
from cofc_drake.plants.variable_stiffness_joint import VariableStiffnessJoint


@pytest.fixture(params=["autodiff", "symbolic"])
def dut(request):
    return DiscreteDynamics(VariableStiffnessJoint(), time_step=0.01,
                            input_port="actuator_position", derivatives=request.param)


def test_backend_is_the_one_requested(dut):
    assert dut.derivatives in ("autodiff", "symbolic")
    assert (dut.num_states, dut.num_inputs) == (4, 1)


def test_step_matches_scipy_with_fifth_order_local_error(dut):
    x0, u = np.array([0.6, 0.1, 0.3, -0.2]), np.array([0.7])
    errors = []
    for h in (0.01, 0.005):
        coarse = DiscreteDynamics(VariableStiffnessJoint(), time_step=h,
                                  input_port="actuator_position", derivatives=dut.derivatives)
        exact = solve_ivp(lambda t, x: dut.f(x, u), (0, h), x0, rtol=1e-13, atol=1e-15).y[:, -1]
        errors.append(np.abs(coarse.step(x0, u) - exact).max())
    # The actuator's double pole at -alpha dominates: (alpha h)^5 / 5! * alpha^2 |u - z| ~ 3e-8.
    assert errors[0] < 1e-7
    assert 20 < errors[0] / errors[1] < 40  # halving h divides a local O(h^5) error by 32


def test_step_jacobian_matches_central_differences(dut, rng):
    for _ in range(5):
        x = rng.uniform([-1, -1, 0, -1], [1, 1, 1, 1])
        u = rng.uniform(0, 1, 1)
        _, a, b = dut.step_jacobian(x, u)
        eps = 1e-6
        a_fd = np.column_stack([(dut.step(x + eps * e, u) - dut.step(x - eps * e, u)) / (2 * eps)
                                for e in np.eye(4)])
        b_fd = (dut.step(x, u + eps) - dut.step(x, u - eps)) / (2 * eps)
        np.testing.assert_allclose(a, a_fd, atol=1e-8)
        np.testing.assert_allclose(b[:, 0], b_fd, atol=1e-8)


def test_vectorized_and_pointwise_jacobians_agree(rng):
    autodiff, symbolic = (DiscreteDynamics(VariableStiffnessJoint(), time_step=0.01,
                                           input_port="actuator_position", derivatives=d)
                          for d in ("autodiff", "symbolic"))
    u = rng.uniform(0, 1, (50, 1))
    x = autodiff.rollout(np.array([0.6, 0, 0, 0]), u)
    np.testing.assert_allclose(symbolic.rollout(x[0], u), x, atol=1e-13)
    for left, right in zip(autodiff.jacobians(x, u), symbolic.jacobians(x, u), strict=True):
        np.testing.assert_allclose(left, right, atol=1e-12)


def test_linear_system_discretisation_is_the_rk4_polynomial_of_the_matrix():
    a = np.array([[0.0, 1.0], [-4.0, -0.3]])
    b = np.array([[0.0], [1.0]])
    dut = DiscreteDynamics(LinearSystem(a, b, np.eye(2), np.zeros((2, 1))), time_step=0.05)
    h = 0.05
    ah = a * h
    phi = np.eye(2) + ah + ah @ ah / 2 + ah @ ah @ ah / 6 + ah @ ah @ ah @ ah / 24
    gamma = (np.eye(2) * h + ah * h / 2 + ah @ ah * h / 6 + ah @ ah @ ah * h / 24) @ b
    _, a_d, b_d = dut.step_jacobian(np.array([0.2, -0.1]), np.array([0.5]))
    np.testing.assert_allclose(a_d, phi, atol=1e-14)
    np.testing.assert_allclose(b_d, gamma, atol=1e-14)


def test_control_port_must_be_named_when_ambiguous():
    class TwoInputs(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareContinuousState(1)
            self.DeclareVectorInputPort("a", 1)
            self.DeclareVectorInputPort("b", 1)

    with pytest.raises(ValueError, match="name the control input"):
        DiscreteDynamics(TwoInputs(), time_step=0.1)
    with pytest.raises(ValueError, match="'c'"):
        DiscreteDynamics(TwoInputs(), time_step=0.1, input_port="c")


def test_discrete_state_is_rejected():
    class Discrete(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareContinuousState(1)
            self.DeclareDiscreteState(1)
            self.DeclareVectorInputPort("u", 1)

    with pytest.raises(ValueError, match="discrete or abstract state"):
        DiscreteDynamics(Discrete(), time_step=0.1)


def test_bad_time_step_is_named():
    with pytest.raises(ValueError, match="time_step"):
        DiscreteDynamics(VariableStiffnessJoint(), time_step=0.0, input_port="actuator_position")


def test_diagram_without_autodiff_support_is_reported():
    class PythonOnly(LeafSystem):  # no TemplateSystem: no scalar conversion
        def __init__(self):
            super().__init__()
            self.DeclareContinuousState(1)
            self.DeclareVectorInputPort("u", 1)

    builder = DiagramBuilder()
    builder.AddSystem(PythonOnly())
    with pytest.raises(ValueError, match="AutoDiffXd"):
        DiscreteDynamics(PythonOnly(), time_step=0.1)


def test_semi_implicit_euler_of_a_linear_second_order_system():
    """x = [q, v], vdot = -k q - c v + u: v+ = v + h vdot, q+ = q + h v+ (closed form)."""
    k, c, h = 4.0, 0.3, 0.01
    a = np.array([[0.0, 1.0], [-k, -c]])
    b = np.array([[0.0], [1.0]])
    dut = DiscreteDynamics(LinearSystem(a, b, np.eye(2), np.zeros((2, 1))), time_step=h,
                           integrator="semi_implicit_euler")
    x, u = np.array([0.2, -0.1]), np.array([0.5])
    v_next = x[1] + h * (-k * x[0] - c * x[1] + u[0])
    np.testing.assert_allclose(dut.step(x, u), [x[0] + h * v_next, v_next], atol=1e-15)
    _, a_d, b_d = dut.step_jacobian(x, u)
    np.testing.assert_allclose(a_d, [[1 - h * h * k, h * (1 - h * c)], [-h * k, 1 - h * c]], atol=1e-15)
    np.testing.assert_allclose(b_d, [[h * h], [h]], atol=1e-15)
    a_all, b_all = dut.jacobians(np.vstack([x, x]), np.vstack([u]))
    np.testing.assert_allclose(a_all[0], a_d)
    np.testing.assert_allclose(b_all[0], b_d)


def test_semi_implicit_euler_needs_q_v_state():
    with pytest.raises(ValueError, match="qdot = v"):
        DiscreteDynamics(VariableStiffnessJoint(), time_step=0.01, input_port="actuator_position",
                         integrator="semi_implicit_euler")
    with pytest.raises(ValueError, match="integrator='midpoint'"):
        DiscreteDynamics(VariableStiffnessJoint(), time_step=0.01, input_port="actuator_position",
                         integrator="midpoint")
