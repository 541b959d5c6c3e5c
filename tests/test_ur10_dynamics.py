"""The UR10's controller model (25), its compensation, and the model error."""

import numpy as np
import pytest
from pydrake.multibody.tree import MultibodyForces
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from cofc_drake.dynamics.discrete import DiscreteDynamics
from cofc_drake.plants.ur10 import (
    JOINT_NAMES,
    ComputedTorqueCompensation,
    ComputedTorqueModel,
    ComputedTorqueModel_,
    JointFriction,
    JointFrictionForce,
    ModelError,
    make_ur10_plant,
)


def random_state(rng):
    return np.concatenate([rng.uniform(-np.pi, np.pi, 6), rng.uniform(-1, 1, 6)])


def test_model_ports_and_scalar_types():
    dut = ComputedTorqueModel()
    assert dut.get_input_port(0).get_name() == "control" and dut.get_input_port(0).size() == 6
    assert dut.get_output_port(0).get_name() == "state" and dut.get_output_port(0).size() == 12
    assert isinstance(dut.ToAutoDiffXd(), ComputedTorqueModel_[ComputedTorqueModel_.param_list[1][0]])
    with pytest.raises(RuntimeError):
        dut.ToSymbolic()  # M^-1 u has no symbolic form here; the solver uses AutoDiffXd
    assert DiscreteDynamics(dut, time_step=0.001).derivatives == "system"  # its batch methods


@pytest.mark.parametrize("integrator", ["rk4", "semi_implicit_euler"])
def test_batch_derivatives_equal_the_systems_framework_path(rng, integrator):
    """The model's batch methods against EvalTimeDerivatives on its AutoDiffXd form."""
    x = np.array([random_state(rng) for _ in range(7)])
    u = rng.normal(scale=10, size=(6, 6))
    fast = DiscreteDynamics(ComputedTorqueModel(), time_step=0.002, integrator=integrator)
    framework = DiscreteDynamics(ComputedTorqueModel(), time_step=0.002, integrator=integrator,
                                 derivatives="autodiff")
    for got, expected in zip(fast.jacobians(x, u), framework.jacobians(x, u), strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(fast.rollout(x[0], u), framework.rollout(x[0], u), rtol=1e-13, atol=1e-13)


def test_model_is_m_inverse_u_of_drake(rng):
    dut = ComputedTorqueModel()
    context = dut.CreateDefaultContext()
    plant = make_ur10_plant()
    plant_context = plant.CreateDefaultContext()
    for _ in range(5):
        x, u = random_state(rng), rng.normal(scale=10, size=6)
        context.SetContinuousState(x)
        dut.get_control_input_port().FixValue(context, u)
        plant.SetPositionsAndVelocities(plant_context, x)
        expected = np.linalg.solve(plant.CalcMassMatrix(plant_context), u)
        xdot = dut.EvalTimeDerivatives(context).CopyToVector()
        np.testing.assert_allclose(xdot[:6], x[6:])
        np.testing.assert_allclose(xdot[6:], expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("integrator", ["rk4", "semi_implicit_euler"])
def test_model_jacobians_match_central_differences(rng, integrator):
    dynamics = DiscreteDynamics(ComputedTorqueModel(), time_step=0.001, integrator=integrator)
    x, u = random_state(rng), rng.normal(scale=10, size=6)
    x_next, a, b = dynamics.step_jacobian(x, u)
    np.testing.assert_allclose(x_next, dynamics.step(x, u), atol=1e-14)
    eps = 1e-6
    a_fd = np.column_stack([(dynamics.step(x + eps * e, u) - dynamics.step(x - eps * e, u)) / (2 * eps)
                            for e in np.eye(12)])
    b_fd = np.column_stack([(dynamics.step(x, u + eps * e) - dynamics.step(x, u - eps * e)) / (2 * eps)
                            for e in np.eye(6)])
    np.testing.assert_allclose(a, a_fd, atol=1e-8)
    np.testing.assert_allclose(b, b_fd, atol=1e-8)


def test_compensation_equals_drake_inverse_dynamics(rng):
    dut = ComputedTorqueCompensation()
    plant = make_ur10_plant()
    context = plant.CreateDefaultContext()
    for _ in range(5):
        x, u = random_state(rng), rng.normal(scale=10, size=6)
        plant.SetPositionsAndVelocities(context, x)
        vdot = np.linalg.solve(plant.CalcMassMatrix(context), u)
        forces = MultibodyForces(plant)
        plant.CalcForceElementsContribution(context, forces)  # gravity
        expected = plant.CalcInverseDynamics(context, vdot, forces)
        np.testing.assert_allclose(dut.torque(x, u), expected, rtol=1e-10, atol=1e-9)


def test_known_friction_is_added():
    friction = JointFriction(viscous=(1, 2, 3, 4, 5, 6), coulomb=(1,) * 6, smoothing_velocity=0.1)
    with_friction = ComputedTorqueCompensation(friction=friction)
    without = ComputedTorqueCompensation()
    x = np.concatenate([np.zeros(6), np.full(6, 0.5)])
    np.testing.assert_allclose(with_friction.torque(x, np.zeros(6)) - without.torque(x, np.zeros(6)),
                               np.arange(1, 7) * 0.5 + np.tanh(5.0))


def test_compensated_robot_follows_the_model_when_the_model_is_perfect(rng):
    x, u = random_state(rng), rng.normal(scale=10, size=6)
    builder = DiagramBuilder()
    robot = builder.AddNamedSystem("robot", make_ur10_plant())
    comp = builder.AddNamedSystem("compensation", ComputedTorqueCompensation())
    control = builder.AddSystem(ConstantVectorSource(u))
    builder.Connect(robot.get_state_output_port(), comp.get_state_input_port())
    builder.Connect(control.get_output_port(), comp.get_control_input_port())
    builder.Connect(comp.get_torque_output_port(), robot.get_actuation_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    robot.SetPositionsAndVelocities(robot.GetMyMutableContextFromRoot(context), x)
    robot_xdot = diagram.EvalTimeDerivatives(context).CopyToVector()
    model = ComputedTorqueModel()
    model_context = model.CreateDefaultContext()
    model_context.SetContinuousState(x)
    model.get_control_input_port().FixValue(model_context, u)
    np.testing.assert_allclose(robot_xdot, model.EvalTimeDerivatives(model_context).CopyToVector(),
                               rtol=1e-9, atol=1e-9)


def test_model_error_is_seeded_and_changes_the_robot():
    error = ModelError.draw(7)
    assert error == ModelError.draw(7) and error != ModelError.draw(8)
    assert all(0.95 <= s <= 1.05 for s in error.link_scales)
    nominal, perturbed = make_ur10_plant(), make_ur10_plant(model_error=error)
    for name, scale in zip(JOINT_NAMES, error.link_scales, strict=True):
        assert perturbed.GetBodyByName(f"{name}_link").default_mass() == pytest.approx(
            scale * nominal.GetBodyByName(f"{name}_link").default_mass())
    assert perturbed.GetBodyByName("payload").default_mass() == pytest.approx(0.5)
    np.testing.assert_allclose(error.known_friction.viscous, 0.5 * np.asarray(error.friction.viscous))
    with pytest.raises(ValueError, match="viscous must have shape"):
        JointFriction(viscous=(1.0, 2.0))


def test_friction_force_opposes_motion():
    dut = JointFrictionForce(JointFriction(viscous=(1.0,) * 6, coulomb=(2.0,) * 6))
    context = dut.CreateDefaultContext()
    dut.get_state_input_port().FixValue(context, np.concatenate([np.zeros(6), np.linspace(-1, 1, 6)]))
    force = dut.get_output_port(0).Eval(context)
    assert np.all(force * np.linspace(-1, 1, 6) <= 0)

