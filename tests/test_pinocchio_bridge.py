"""The pinocchio form of a MultibodyPlant against Drake's own AutoDiffXd derivatives.

The reference is Drake: EvalTimeDerivatives of the float plant and the Jacobians of the
discrete map through the plant's AutoDiffXd form (``derivatives="autodiff"``).
"""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    BallRpyJoint,
    FixedOffsetFrame,
    LinearSpringDamper,
    PrismaticJoint,
    RevoluteJoint,
    RotationalInertia,
    SpatialInertia,
    WeldJoint,
)

from cofc_drake.dynamics.discrete import DiscreteDynamics
from cofc_drake.dynamics.pinocchio_bridge import PinocchioModel
from cofc_drake.plants.ur10 import ComputedTorqueModel, ModelError


def inertia(rng):
    mass = rng.uniform(0.5, 3.0)
    return SpatialInertia.MakeFromCentralInertia(mass, rng.uniform(-0.1, 0.1, 3),
                                                 RotationalInertia(*rng.uniform(0.03, 0.05, 3)))


def pose(rng):
    return RigidTransform(RollPitchYaw(rng.uniform(-1, 1, 3)), rng.uniform(-0.3, 0.3, 3))


def branched_plant(*, extra=None, seed=0):
    """A tree that is not a chain: two branches off one body, unaligned revolute axes, a
    prismatic joint, welds with offsets, a rotor inertia with a gear ratio and joint damping.
    Joints are added so that Drake's velocity order is not a breadth-first walk."""
    rng = np.random.default_rng(seed)
    plant = MultibodyPlant(0.0)
    bodies = {name: plant.AddRigidBody(name, inertia(rng)) for name in ("base", "a1", "a2", "b1", "w", "tip")}
    world = plant.world_frame()

    def frames(parent, child):
        return (plant.AddFrame(FixedOffsetFrame(f"{child.name()}_F", parent.body_frame(), pose(rng))),
                plant.AddFrame(FixedOffsetFrame(f"{child.name()}_M", child.body_frame(), pose(rng))))

    plant.AddJoint(WeldJoint("weld_base", world, bodies["base"].body_frame(), pose(rng)))
    f, m = frames(bodies["base"], bodies["b1"])
    b1 = plant.AddJoint(PrismaticJoint("slide_b1", f, m, [0.6, 0.0, 0.8], damping=0.7))
    f, m = frames(bodies["base"], bodies["a1"])
    a1 = plant.AddJoint(RevoluteJoint("pin_a1", f, m, [0.0, 0.0, 1.0]))
    f, m = frames(bodies["a1"], bodies["a2"])
    a2 = plant.AddJoint(RevoluteJoint("pin_a2", f, m, [1.0, 2.0, -0.5] / np.linalg.norm([1.0, 2.0, -0.5]),
                                      damping=0.3))
    plant.AddJoint(WeldJoint("weld_w", bodies["a2"].body_frame(), bodies["w"].body_frame(), pose(rng)))
    f, m = frames(bodies["w"], bodies["tip"])
    tip = plant.AddJoint(RevoluteJoint("pin_tip", f, m, [0.0, -1.0, 0.0]))
    for joint in (b1, a1, a2, tip):
        actuator = plant.AddJointActuator(f"motor_{joint.name()}", joint)
        if joint is a2:
            actuator.set_default_rotor_inertia(0.02)
            actuator.set_default_gear_ratio(3.0)
    if extra is not None:
        extra(plant, bodies)
    plant.Finalize()
    return plant


def test_the_rebuilt_tree_has_drakes_mass_matrix_and_forward_dynamics():
    plant = branched_plant()
    model = PinocchioModel(plant)
    assert not model._identity  # the orders differ, so the permutation is exercised
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v = rng.uniform(-2, 2, 4), rng.uniform(-2, 2, 4)
        tau = rng.uniform(-5, 5, 4)
        plant.SetPositionsAndVelocities(context, np.concatenate([q, v]))
        np.testing.assert_allclose(model.mass_matrix(q), plant.CalcMassMatrix(context),
                                   rtol=1e-12, atol=1e-12)
        plant.get_actuation_input_port().FixValue(context, np.linalg.pinv(plant.MakeActuationMatrix()) @ tau)
        drake = plant.EvalTimeDerivatives(context).CopyToVector()[4:]
        np.testing.assert_allclose(model.forward_dynamics(q[None], v[None], tau[None])[0], drake,
                                   rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("integrator", ["rk4", "semi_implicit_euler"])
def test_pinocchio_jacobians_equal_drakes_autodiff(integrator):
    plant = branched_plant()
    fast = DiscreteDynamics(plant, time_step=0.01, input_port="actuation", integrator=integrator)
    exact = DiscreteDynamics(plant, time_step=0.01, input_port="actuation", integrator=integrator,
                             derivatives="autodiff")
    assert fast.derivatives == "pinocchio" and exact.derivatives == "autodiff"
    rng = np.random.default_rng(4)
    x, u = rng.uniform(-2, 2, (20, 8)), rng.uniform(-5, 5, (20, 4))
    for got, want in zip(fast.steps_and_jacobians(x, u, np.zeros(20)),
                         exact.steps_and_jacobians(x, u, np.zeros(20)), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
    np.testing.assert_allclose(fast.rollout(x[0], u), exact.rollout(x[0], u), rtol=1e-10, atol=1e-10)


def test_ur10_model_with_a_payload_matches_autodiff_to_1e_10():
    error = ModelError.draw(5)
    fast, exact = ComputedTorqueModel(model_error=error), ComputedTorqueModel(model_error=error,
                                                                            derivatives="autodiff")
    rng = np.random.default_rng(5)
    x = np.hstack([rng.uniform(-np.pi, np.pi, (30, 6)), rng.uniform(-1, 1, (30, 6))])
    u = rng.uniform(-100, 100, (30, 6))
    for got, want in zip(fast.batch_jacobians(x, u), exact.batch_jacobians(x, u), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
    np.testing.assert_allclose(fast.batch_time_derivatives(x, u), exact.batch_time_derivatives(x, u),
                               rtol=1e-10, atol=1e-10)
    assert fast.derivatives == "pinocchio" and fast.ToAutoDiffXd().derivatives == "pinocchio"
    with pytest.raises(ValueError, match="derivatives='fd'"):
        ComputedTorqueModel(derivatives="fd")


def ball_joint(plant, bodies):
    extra = plant.AddRigidBody("ball_body", inertia(np.random.default_rng(9)))
    plant.AddJoint(BallRpyJoint("shoulder_ball", bodies["tip"].body_frame(), extra.body_frame()))


def spring(plant, bodies):
    plant.AddForceElement(LinearSpringDamper(bodies["a1"], [0.1, 0, 0], bodies["tip"], [0, 0.1, 0],
                                             0.2, 50.0, 1.0))


def test_what_pinocchio_cannot_model_falls_back_to_autodiff_or_names_the_cause():
    with pytest.raises(ValueError, match="'shoulder_ball' is a ball_rpy joint"):
        PinocchioModel(branched_plant(extra=ball_joint))
    for extra, cause in ((ball_joint, "shoulder_ball"), (spring, "1 force elements besides gravity")):
        plant = branched_plant(extra=extra)
        assert DiscreteDynamics(plant, time_step=0.01, input_port="actuation").derivatives == "autodiff"
        with pytest.raises(ValueError, match=f"derivatives='pinocchio' is not possible here: .*{cause}"):
            DiscreteDynamics(plant, time_step=0.01, input_port="actuation", derivatives="pinocchio")
    with pytest.raises(ValueError, match="not a MultibodyPlant"):
        DiscreteDynamics(ComputedTorqueModel(), time_step=0.01, derivatives="pinocchio")
    with pytest.raises(ValueError, match="finalized MultibodyPlant"):
        PinocchioModel(MultibodyPlant(0.0))
