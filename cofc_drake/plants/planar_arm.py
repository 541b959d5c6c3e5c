"""A planar arm of revolute links as a `MultibodyPlant` from a URDF, with joint limits.

The kind of plant users bring: a URDF with `<limit>` tags, loaded by Drake's parser, its
limits read as state bounds (`state_bounds_of`). The links are uniform rods of mass m and
length l hanging from a fixed base under gravity, each joint turning about the same axis
and driven by a torque of at most `effort`.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem, state_bounds_of


def planar_arm_urdf(*, links: int = 3, mass: float = 1.0, length: float = 0.4, effort: float = 8.0,
                    velocity: float = 10.0, position: float = 3.0, damping: float = 0.05) -> str:
    """The URDF text of the arm: `links` rods [kg, m], joint limits |tau| <= effort [N m],
    |qdot| <= velocity [rad/s], |q| <= position [rad] (each a scalar or one per joint)."""
    effort, velocity, position = (np.broadcast_to(np.asarray(v, dtype=float), (links,))
                                  for v in (effort, velocity, position))
    inertia = mass * length**2 / 12.0
    parts = ['<?xml version="1.0"?>', '<robot name="planar_arm">', '  <link name="base"/>']
    parent = "base"
    for i in range(links):
        offset = 0.0 if i == 0 else -length
        parts += [
            f'  <link name="link{i + 1}">',
            '    <inertial>',
            f'      <origin xyz="0 0 {-length / 2}"/>',
            f'      <mass value="{mass}"/>',
            f'      <inertia ixx="{inertia}" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="1e-6"/>',
            '    </inertial>',
            '  </link>',
            f'  <joint name="joint{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="link{i + 1}"/>',
            f'    <origin xyz="0 0 {offset}"/>',
            '    <axis xyz="0 1 0"/>',
            f'    <limit lower="{-position[i]}" upper="{position[i]}" effort="{effort[i]}" '
            f'velocity="{velocity[i]}"/>',
            f'    <dynamics damping="{damping}"/>',
            '  </joint>',
            f'  <transmission name="t{i + 1}" type="SimpleTransmission">',
            f'    <joint name="joint{i + 1}"/>',
            f'    <actuator name="motor{i + 1}"/>',
            '  </transmission>',
        ]
        parent = f"link{i + 1}"
    parts.append('</robot>')
    return "\n".join(parts)


def make_planar_arm_plant(**urdf) -> MultibodyPlant:
    """The finalized continuous-time `MultibodyPlant` of `planar_arm_urdf(**urdf)`."""
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(planar_arm_urdf(**urdf), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    plant.Finalize()
    return plant


def make_planar_arm_problem(*, target=None, horizon: float = 1.0, time_step: float = 0.02,
                            torque_weight: float = 0.01, terminal_weight: float = 100.0,
                            velocity_weight: float = 10.0, rate_weight: float = 0.1,
                            within_limits: bool = True,
                            **urdf) -> OptimalControlProblem:
    """The arm from hanging at rest to `target` joint angles at rest at T (default: the first
    joint at 1.2 rad, the others at 0), torques inside the URDF's efforts; with
    `within_limits` the URDF's position and velocity limits bound the plan
    (`state_bounds_of`).

    Cost: 1/2 |q(T) - target|^2 terminal_weight + 1/2 |qdot(T)|^2 velocity_weight
    + sum_k h 1/2 (torque_weight |tau_k|^2 + rate_weight |qdot_k|^2).
    """
    plant = make_planar_arm_plant(**urdf)
    n = plant.num_positions()
    target = np.r_[1.2, np.zeros(n - 1)] if target is None else np.asarray(target, dtype=float)
    effort = plant.GetEffortUpperLimits()
    bounds = dict(zip(("x_min", "x_max"), state_bounds_of(plant), strict=True)) if within_limits else {}
    return OptimalControlProblem(
        plant, x0=np.zeros(2 * n), horizon=horizon, time_step=time_step, u_min=-effort, u_max=effort,
        input_port="actuation",
        terminal_cost=QuadraticTerminalCost(weight=np.r_[np.full(n, terminal_weight),
                                                         np.full(n, velocity_weight)],
                                            target=np.r_[target, np.zeros(n)]),
        running_cost=QuadraticRunningCost(state_weight=np.r_[np.zeros(n), np.full(n, rate_weight)],
                                          input_weight=np.full(n, torque_weight)), **bounds)
