"""The UR10 URDF written by models/ur10/make_ur10_urdf.py: it loads, and says what we wrote."""

import importlib.resources
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from cofc_drake.models.ur10 import make_ur10_urdf as source

URDF = importlib.resources.files("cofc_drake.models") / "ur10" / "ur10.urdf"


@pytest.fixture(scope="module")
def plant():
    dut = MultibodyPlant(0.0)
    Parser(dut).AddModels(str(URDF))
    dut.WeldFrames(dut.world_frame(), dut.GetFrameByName("base_link"))
    dut.Finalize()
    return dut


def test_committed_urdf_is_what_the_generator_writes():
    assert URDF.read_text() == source.make_urdf()


def test_six_revolute_joints_with_the_published_limits(plant):
    joints = [plant.GetJointByName(f"{name}_joint") for name in source.NAMES]
    assert all(isinstance(j, RevoluteJoint) for j in joints)
    assert (plant.num_positions(), plant.num_velocities(), plant.num_actuators()) == (6, 6, 6)
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), 2 * np.pi, rtol=1e-6)
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), -2 * np.pi, rtol=1e-6)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), np.deg2rad([120, 120, 180, 180, 180, 180]),
                               rtol=1e-6)
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), [330, 330, 150, 56, 56, 56])


def test_masses_and_centres_of_mass(plant):
    masses = [plant.GetBodyByName(f"{name}_link").default_mass() for name in source.NAMES]
    np.testing.assert_allclose(masses, [7.1, 12.7, 4.27, 2.0, 2.0, 0.365])
    context = plant.CreateDefaultContext()
    q = np.array([0.4, -1.1, 0.9, 0.3, -0.6, 1.2])
    plant.SetPositions(context, q)
    # The published centres of mass are given in the DH frame at the end of each link.
    transform = np.eye(4)
    for i, name in enumerate(source.NAMES):
        transform = transform @ dh(q[i], source.D[i], source.A[i], source.ALPHA[i])
        expected = (transform @ np.array([*source.COM_DH[i], 1.0]))[:3]
        body = plant.GetBodyByName(f"{name}_link")
        com = body.EvalPoseInWorld(context) @ body.default_com()
        np.testing.assert_allclose(com, expected, atol=1e-9)


def dh(theta, d, a, alpha):
    """Standard Denavit-Hartenberg transform, written out independently of the generator."""
    c, s, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d],
                     [0, 0, 0, 1]])


def test_tool_pose_matches_the_dh_forward_kinematics(plant, rng):
    context = plant.CreateDefaultContext()
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        plant.SetPositions(context, q)
        expected = np.eye(4)
        for i in range(6):
            expected = expected @ dh(q[i], source.D[i], source.A[i], source.ALPHA[i])
        actual = plant.GetFrameByName("tool0").CalcPoseInWorld(context).GetAsMatrix4()
        np.testing.assert_allclose(actual, expected, atol=1e-10)


def test_geometry_is_primitives_only():
    root = ET.fromstring(URDF.read_text())
    shapes = {child.tag for geometry in root.iter("geometry") for child in geometry}
    assert shapes <= {"cylinder", "box", "sphere", "capsule"}
    assert len(list(root.iter("visual"))) >= 12
