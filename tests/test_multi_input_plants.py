"""Plants with several inputs and fast or unstable dynamics: our planar quadrotor and
two-link arm, checked against independent models, and the default solve on them against
SNOPT on the same discrete problem from several starts."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from cofc_drake.plants.multi_input import (
    GRAVITY,
    PlanarQuadrotor,
    TwoLinkArm,
    make_planar_quadrotor_problem,
    make_two_link_arm_problem,
)
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SuccessiveApproximationSolver
from cofc_drake.solvers.starts import inputs_for


def derivatives(system, x, u):
    context = system.CreateDefaultContext()
    context.SetContinuousState(x)
    system.get_input_port(0).FixValue(context, u)
    return system.EvalTimeDerivatives(context).CopyToVector()


@pytest.mark.parametrize("make, port, sizes", [(PlanarQuadrotor, "thrust", (6, 2)),
                                               (TwoLinkArm, "torque", (4, 2))])
def test_ports_sizes_and_scalar_types(make, port, sizes):
    dut = make()
    assert dut.num_input_ports() == 1 and dut.get_input_port(0).get_name() == port
    assert dut.get_input_port(0).size() == sizes[1]
    assert dut.GetOutputPort("state").size() == sizes[0] == dut.num_continuous_states()
    for converted in (dut.ToAutoDiffXd(), dut.ToSymbolic()):
        assert converted.get_input_port(0).get_name() == port
    with pytest.raises(ValueError, match="mass must be finite and > 0, got mass=-1.0"):
        PlanarQuadrotor(mass=-1.0)
    with pytest.raises(ValueError, match=r"lengths must be two finite values > 0, got lengths=\[0.5, 0.0\]"):
        TwoLinkArm(lengths=(0.5, 0.0))


def test_planar_quadrotor_matches_rigid_body_vector_mechanics(rng):
    """The scalar equations against forces and moments composed as vectors: each rotor's
    thrust along the body's z axis at its position +-arm along the body's x axis."""
    dut = PlanarQuadrotor(mass=0.7, arm=0.25, inertia=0.01)
    for _ in range(10):
        x = rng.normal(size=6)
        f = rng.uniform(0.0, 8.0, 2)
        theta = x[2]
        # body -> world in the (x, z) plane; theta > 0 turns the body's z axis towards -x
        rotation = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        forces = [rotation @ [0.0, fi] for fi in f]
        arms = [rotation @ [0.25, 0.0], rotation @ [-0.25, 0.0]]
        # the moment that turns z towards -x: minus the y component of r x F
        moment = sum(r[0] * F[1] - r[1] * F[0] for r, F in zip(arms, forces, strict=True))
        expected = np.concatenate([x[3:], (sum(forces) / 0.7 + [0.0, -GRAVITY]), [moment / 0.01]])
        np.testing.assert_allclose(derivatives(dut, x, f), expected, rtol=1e-12, atol=1e-12)
    hover = np.full(2, dut.hover_thrust())
    np.testing.assert_allclose(derivatives(dut, np.zeros(6), hover), np.zeros(6), atol=1e-12)


ARM_URDF = """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"/>
  <link name="upper"><inertial><origin xyz="0 0 -{l1}"/><mass value="{m1}"/>
    <inertia ixx="1e-12" iyy="1e-12" izz="1e-12" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="lower"><inertial><origin xyz="0 0 -{l2}"/><mass value="{m2}"/>
    <inertia ixx="1e-12" iyy="1e-12" izz="1e-12" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="shoulder" type="continuous"><parent link="base"/><child link="upper"/>
    <axis xyz="0 1 0"/><dynamics damping="{b}"/></joint>
  <joint name="elbow" type="continuous"><parent link="upper"/><child link="lower"/>
    <origin xyz="0 0 -{l1}"/><axis xyz="0 1 0"/><dynamics damping="{b}"/></joint>
</robot>
"""


def test_two_link_arm_matches_drakes_multibody_plant(rng):
    """Against the same arm as a MultibodyPlant from URDF (point masses, joint damping),
    the joint torques applied as generalized forces."""
    masses, lengths, damping = (1.2, 0.8), (0.6, 0.4), 0.07
    dut = TwoLinkArm(masses=masses, lengths=lengths, damping=damping)
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(ARM_URDF.format(m1=masses[0], m2=masses[1], l1=lengths[0],
                                                      l2=lengths[1], b=damping), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    for _ in range(10):
        x = rng.normal(size=4) * [3.0, 3.0, 2.0, 2.0]
        tau = rng.normal(size=2) * 3.0
        plant.SetPositionsAndVelocities(context, x)
        plant.get_applied_generalized_force_input_port().FixValue(context, tau)
        expected = plant.EvalTimeDerivatives(context).CopyToVector()
        np.testing.assert_allclose(derivatives(dut, x, tau), expected, rtol=1e-8, atol=1e-8)


def default_and_snopt(problem, start_names):
    """Our default solve, then SNOPT on the multiple-shooting transcription of the same
    discrete map from each named default start."""
    solver = SuccessiveApproximationSolver(problem)
    ours = solver.solve()
    references = {s.name: solve_by_transcription(problem, initial_inputs=inputs_for(problem, s.guess))
                  for s in solver.default_starts() if s.name in start_names}
    return ours, references


def test_planar_quadrotor_default_solve_matches_the_best_snopt_optimum():
    """Measured on the 10 ms grid: SNOPT from the random starts ends at 0.3 to 280 (our
    screening abandons them), from the midpoint and the upper bound at the optimum the
    default refines, from zero at 0.35."""
    problem = make_planar_quadrotor_problem(time_step=0.02)
    ours, references = default_and_snopt(problem, ("zero", "midpoint", "random 0"))
    best = min(r.cost for r in references.values())
    assert ours.cost <= 1.005 * best, (ours.cost, {k: r.cost for k, r in references.items()})
    assert max(r.cost for r in references.values()) > 10 * best  # the starts matter here
    assert np.all((ours.u >= problem.u_min) & (ours.u <= problem.u_max))
    np.testing.assert_allclose(ours.x[-1, :2], [2.0, 1.0], atol=0.02)
    assert ours.diagnostics["warnings"] == []


def test_two_link_arm_default_solve_matches_the_best_snopt_optimum():
    """Measured on the 20 ms grid: SNOPT from zero and from the lower bound ends at 41.70,
    an arm that never swings up, from random 0 at 38.74, from the upper bound at 0.14215
    (the best of these starts; random 2 ends unconverged at 0.16-0.18)."""
    problem = make_two_link_arm_problem(time_step=0.02)
    ours, references = default_and_snopt(problem, ("zero", "upper bound", "random 0"))
    best = min(r.cost for r in references.values())
    assert ours.cost <= 1.005 * best, (ours.cost, {k: r.cost for k, r in references.items()})
    assert np.all(np.abs(ours.u) <= problem.u_max + 1e-12)
    assert np.mean(np.isclose(np.abs(ours.u), problem.u_max)) > 0.3  # the limits shape the plan
    np.testing.assert_allclose(ours.x[-1, :2], [np.pi, 0.0], atol=0.05)
    assert len(ours.diagnostics["refinements"]) == 2
