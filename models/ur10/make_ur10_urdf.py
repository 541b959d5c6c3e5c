"""Writes ur10.urdf beside this file from the UR10's published parameters.

    python models/ur10/make_ur10_urdf.py

Sources of the figures (Universal Robots' published "DH parameters for
calculations of kinematics and dynamics" of the UR10, CB3):
- standard DH: d1 = 0.1273, a2 = -0.612, a3 = -0.5723, d4 = 0.163941,
  d5 = 0.1157, d6 = 0.0922 [m]; alpha = (pi/2, 0, 0, pi/2, -pi/2, 0);
- link masses 7.1, 12.7, 4.27, 2.0, 2.0, 0.365 [kg];
- centres of mass, in the DH frame at the end of each link:
  (0.021, 0, 0.027), (0.38, 0, 0.158), (0.24, 0, 0.068), (0, 0.007, 0.018),
  (0, 0.007, 0.018), (0, 0, -0.026) [m].
The UR10 data sheet gives the joint ranges (+-360 deg), the speed limits
(base and shoulder 120 deg/s, elbow and wrists 180 deg/s) and the joint torque
ratings (330, 330, 150, 56, 56, 56 Nm), used as URDF effort limits.
Inertias are not published: each link's is that of a solid cylinder of the
link's mass along its longest segment (our approximation, stated in the URDF).
Nor are the motors' rotor inertias. Seen through a gear ratio near 100 they add
to each joint's diagonal of M(q) (the armature) and dominate the light wrists;
without them the wrist-3 inertia about its axis is 4e-4 kg m^2 and the optimal
plans of (26) spin that joint at over 200 rad/s. We use a reflected rotor inertia
of 0.1 kg m^2 per joint, the armature of the UR10e model in MuJoCo Menagerie
(marked there as not carefully tuned), written as drake:rotor_inertia with
drake:gear_ratio 1 so that the value is the reflected one.
"""

from __future__ import annotations

import pathlib

import numpy as np

D = [0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922]
A = [0.0, -0.612, -0.5723, 0.0, 0.0, 0.0]
ALPHA = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]
MASS = [7.1, 12.7, 4.27, 2.0, 2.0, 0.365]
COM_DH = [(0.021, 0.0, 0.027), (0.38, 0.0, 0.158), (0.24, 0.0, 0.068), (0.0, 0.007, 0.018),
          (0.0, 0.007, 0.018), (0.0, 0.0, -0.026)]
VELOCITY = np.deg2rad([120, 120, 180, 180, 180, 180])
EFFORT = [330.0, 330.0, 150.0, 56.0, 56.0, 56.0]
JOINT_RADIUS = [0.075, 0.075, 0.06, 0.045, 0.045, 0.045]
ARMATURE = [0.1] * 6  # reflected rotor inertia [kg m^2], see the docstring
NAMES = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
COLORS = {"joint": "0.1 0.45 0.75 1", "link": "0.78 0.8 0.82 1"}


def dh_fixed(i: int) -> np.ndarray:
    """Tz(d_i) Tx(a_i) Rx(alpha_i): from link i's joint frame to DH frame i."""
    c, s = np.cos(ALPHA[i]), np.sin(ALPHA[i])
    return np.array([[1, 0, 0, A[i]], [0, c, -s, 0], [0, s, c, D[i]], [0, 0, 0, 1]])


def rpy_aligning_z_to(v: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw of a frame whose z axis points along v (for cylinder visuals)."""
    v = v / np.linalg.norm(v)
    pitch = np.arctan2(np.hypot(v[0], v[1]), v[2])
    yaw = np.arctan2(v[1], v[0])
    return 0.0, float(pitch), float(yaw)


def fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def cylinder_inertia(mass: float, radius: float, length: float, axis: np.ndarray) -> np.ndarray:
    """Solid cylinder inertia about its centre, with its axis along unit vector `axis`."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12
    axis = axis / np.linalg.norm(axis)
    return transverse * np.eye(3) + (axial - transverse) * np.outer(axis, axis)


def link_xml(i: int) -> str:
    fixed = dh_fixed(i)
    end = fixed[:3, 3]  # next joint's origin, in this link's frame
    com = (fixed @ np.array([*COM_DH[i], 1.0]))[:3]
    r = JOINT_RADIUS[i]
    parts = [f'  <link name="{NAMES[i]}_link">']
    length = float(np.linalg.norm(end))
    axis = end if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    inertia = cylinder_inertia(MASS[i], r, max(length, 2 * r), axis)
    parts.append(f'    <inertial>\n      <origin xyz="{fmt(com)}" rpy="0 0 0"/>\n'
                 f'      <mass value="{MASS[i]}"/>\n'
                 f'      <inertia ixx="{inertia[0, 0]:.6g}" ixy="{inertia[0, 1]:.6g}" '
                 f'ixz="{inertia[0, 2]:.6g}" iyy="{inertia[1, 1]:.6g}" iyz="{inertia[1, 2]:.6g}" '
                 f'izz="{inertia[2, 2]:.6g}"/>\n    </inertial>')
    # The joint housing: a cylinder along the joint axis (z of this frame).
    parts.append(f'    <visual>\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
                 f'      <geometry><cylinder radius="{r}" length="{2.2 * r:.4g}"/></geometry>\n'
                 f'      <material name="ur_joint"><color rgba="{COLORS["joint"]}"/></material>\n'
                 f'    </visual>')
    parts.append(f'    <collision>\n      <origin xyz="0 0 0" rpy="0 0 0"/>\n'
                 f'      <geometry><cylinder radius="{r}" length="{2.2 * r:.4g}"/></geometry>\n'
                 f'    </collision>')
    if length > 1e-9:  # the tube to the next joint
        rpy = rpy_aligning_z_to(end)
        tube = 0.8 * r
        parts.append(f'    <visual>\n      <origin xyz="{fmt(end / 2)}" rpy="{fmt(rpy)}"/>\n'
                     f'      <geometry><cylinder radius="{tube:.4g}" length="{length:.6g}"/></geometry>\n'
                     f'      <material name="ur_link"><color rgba="{COLORS["link"]}"/></material>\n'
                     f'    </visual>')
        parts.append(f'    <collision>\n      <origin xyz="{fmt(end / 2)}" rpy="{fmt(rpy)}"/>\n'
                     f'      <geometry><cylinder radius="{tube:.4g}" length="{length:.6g}"/></geometry>\n'
                     f'    </collision>')
    parts.append("  </link>")
    return "\n".join(parts)


def joint_xml(i: int, parent: str, origin: np.ndarray) -> str:
    rpy = (float(ALPHA[i - 1]), 0.0, 0.0) if i > 0 else (0.0, 0.0, 0.0)
    return (f'  <joint name="{NAMES[i]}_joint" type="revolute">\n'
            f'    <parent link="{parent}"/>\n    <child link="{NAMES[i]}_link"/>\n'
            f'    <origin xyz="{fmt(origin)}" rpy="{fmt(rpy)}"/>\n    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{-2 * np.pi:.6f}" upper="{2 * np.pi:.6f}" '
            f'velocity="{VELOCITY[i]:.6f}" effort="{EFFORT[i]}"/>\n  </joint>')


def make_urdf() -> str:
    out = ['<?xml version="1.0"?>',
           "<!-- UR10 written by cofc-drake's models/ur10/make_ur10_urdf.py from Universal Robots'",
           "     published DH, mass and centre-of-mass figures; inertias are solid-cylinder",
           "     approximations; reflected rotor inertia 0.1 kg m^2 per joint (estimated).",
           "     Geometry from primitives only. -->",
           '<robot name="ur10" xmlns:drake="http://drake.mit.edu">',
           '  <link name="base_link">\n    <inertial><mass value="4.0"/>'
           '<inertia ixx="0.0061" ixy="0" ixz="0" iyy="0.0061" iyz="0" izz="0.0113"/></inertial>\n'
           '    <visual><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.09" '
           'length="0.04"/></geometry><material name="ur_base"><color rgba="0.25 0.25 0.28 1"/>'
           '</material></visual>\n  </link>']
    parent = "base_link"
    for i in range(6):
        origin = np.zeros(3) if i == 0 else np.array([A[i - 1], 0.0, D[i - 1]])
        out.append(joint_xml(i, parent, origin))
        out.append(link_xml(i))
        parent = f"{NAMES[i]}_link"
    out.append(f'  <joint name="tool0_fixed_joint" type="fixed">\n    <parent link="{parent}"/>\n'
               f'    <child link="tool0"/>\n    <origin xyz="{fmt([A[5], 0, D[5]])}" '
               f'rpy="{fmt([ALPHA[5], 0, 0])}"/>\n  </joint>')
    out.append('  <link name="tool0"/>')
    for i in range(6):  # one torque actuator per joint (Drake reads SimpleTransmission)
        out.append(f'  <transmission type="SimpleTransmission" name="{NAMES[i]}_transmission">\n'
                   f'    <actuator name="{NAMES[i]}_motor">\n'
                   f'      <drake:rotor_inertia value="{ARMATURE[i]}"/>\n'
                   f'      <drake:gear_ratio value="1.0"/>\n    </actuator>\n'
                   f'    <joint name="{NAMES[i]}_joint"/>\n'
                   f'    <mechanicalReduction>1</mechanicalReduction>\n  </transmission>')
    out.append("</robot>")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    path = pathlib.Path(__file__).with_name("ur10.urdf")
    path.write_text(make_urdf())
    print(f"wrote {path}")
