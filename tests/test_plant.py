"""The variable-stiffness joint (22): structure, scalar conversion, and its vector field."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.symbolic import Expression
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from cofc_drake.plants.variable_stiffness_joint import (
    VariableStiffnessJoint,
    VariableStiffnessJoint_,
    VariableStiffnessJointParams,
    mechanical_energy,
)


def reference_field(x, u, w, p: VariableStiffnessJointParams):
    """(22) as we read the paper's flattened text, written directly in numpy."""
    q, qd, z, zd = x
    return np.array([
        qd,
        -p.beta * qd - p.kmin * np.sin(2 * q) / (2 * (1 - p.eps * z) ** 3) + w,
        zd,
        -2 * p.alpha * zd - p.alpha**2 * z + p.alpha**2 * u,
    ])


def test_ports_and_sizes():
    dut = VariableStiffnessJoint()
    assert dut.num_input_ports() == 2
    assert dut.get_input_port(0).get_name() == "actuator_position"
    assert dut.get_input_port(1).get_name() == "perturbation"
    assert dut.get_actuator_position_input_port().size() == 1
    assert dut.get_perturbation_input_port().size() == 1
    assert dut.get_output_port(0).get_name() == "state"
    assert dut.get_state_output_port().size() == 4
    assert dut.CreateDefaultContext().num_continuous_states() == 4


@pytest.mark.parametrize("convert", ["ToAutoDiffXd", "ToSymbolic"])
def test_scalar_conversion_keeps_parameters(convert):
    params = VariableStiffnessJointParams(beta=0.2, kmin=2.0, eps=0.3, alpha=7.0)
    dut = getattr(VariableStiffnessJoint(params=params), convert)()
    scalar = AutoDiffXd if convert == "ToAutoDiffXd" else Expression
    assert isinstance(dut, VariableStiffnessJoint_[scalar])
    assert dut.params == params
    context = dut.CreateDefaultContext()
    np.testing.assert_array_equal(
        [float(v.value()) if scalar is AutoDiffXd else float(v.Evaluate())
         for v in context.get_numeric_parameter(0).CopyToVector()],
        params.as_vector())


def test_vector_field_matches_numpy_reference(rng):
    params = VariableStiffnessJointParams(beta=0.1, kmin=1.5, eps=0.4, alpha=3.0)
    dut = VariableStiffnessJoint(params=params)
    context = dut.CreateDefaultContext()
    for _ in range(20):
        x = rng.uniform([-1, -2, 0, -1], [1, 2, 1, 1])
        u, w = rng.uniform(0, 1), rng.normal()
        context.SetContinuousState(x)
        dut.get_actuator_position_input_port().FixValue(context, [u])
        dut.get_perturbation_input_port().FixValue(context, [w])
        np.testing.assert_allclose(dut.EvalTimeDerivatives(context).CopyToVector(),
                                   reference_field(x, u, w, params), rtol=1e-14, atol=1e-14)


def test_unconnected_perturbation_reads_zero_and_connected_one_adds():
    builder = DiagramBuilder()
    plant = builder.AddSystem(VariableStiffnessJoint())
    u = builder.AddSystem(ConstantVectorSource([0.5]))
    builder.Connect(u.get_output_port(), plant.get_actuator_position_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    x = np.array([0.3, 0.2, 0.1, 0.0])
    context.SetContinuousState(x)
    unperturbed = diagram.EvalTimeDerivatives(context).CopyToVector()
    np.testing.assert_allclose(unperturbed, reference_field(x, 0.5, 0.0, plant.params), atol=1e-15)
    plant.get_perturbation_input_port().FixValue(
        diagram.GetMutableSubsystemContext(plant, context), [-0.2])
    perturbed = diagram.EvalTimeDerivatives(context).CopyToVector()
    np.testing.assert_allclose(perturbed - unperturbed, [0, -0.2, 0, 0], atol=1e-15)


def test_set_params_changes_the_dynamics():
    dut = VariableStiffnessJoint()
    context = dut.CreateDefaultContext()
    context.SetContinuousState([0.0, 1.0, 0.0, 0.0])
    dut.get_actuator_position_input_port().FixValue(context, [0.0])
    dut.SetParams(context, VariableStiffnessJointParams(beta=0.5))
    assert dut.EvalTimeDerivatives(context).CopyToVector()[1] == pytest.approx(-0.5)


@pytest.mark.parametrize("field, value", [("beta", -0.1), ("kmin", 0.0), ("eps", 1.0),
                                          ("alpha", -1.0), ("kmin", float("nan"))])
def test_bad_parameters_name_the_value(field, value):
    with pytest.raises(ValueError, match=field):
        VariableStiffnessJointParams(**{field: value})


def test_mechanical_energy():
    assert mechanical_energy([0.6, 0.0, 0.3, 0.1], kmin=2.0) == pytest.approx(0.36)
    np.testing.assert_allclose(mechanical_energy(np.array([[0, 1, 0, 0], [1, 0, 0, 0]]), 1.0),
                               [0.5, 0.5])
