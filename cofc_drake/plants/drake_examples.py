"""Problems on Drake's own example plants, plants cofc-drake does not own.

None of the plants is ours: `PendulumPlant` (input ``tau``), `AcrobotPlant` (input
``elbow_torque``) and `QuadrotorPlant` (four rotor thrusts) come with pydrake, and the
cart-pole is Drake's SDF model loaded into a `MultibodyPlant` (input ``actuation``). The
pendulum and acrobot problems swing the plant from hanging down to upright at T with a
torque bound and a small running torque cost, so their optima ride the bound and the
problems have several local optima; the quadrotor's moves it with four one-sided
thrusts and an open-loop unstable attitude. They are test beds for the default
multi-start solve against SNOPT on the same discrete problem.
"""

from __future__ import annotations

import numpy as np
from pydrake.examples import AcrobotPlant, PendulumPlant, QuadrotorPlant
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem

CART_POLE_URL = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
"""Drake's cart-pole model."""


def make_pendulum_swing_up_problem(*, torque_limit: float = 1.5, horizon: float = 3.5,
                                   time_step: float = 0.01, torque_weight: float = 0.01,
                                   terminal_weight=(100.0, 10.0)) -> OptimalControlProblem:
    """Drake's pendulum from theta = 0 (down) to theta = pi at T, |tau| <= `torque_limit` [N m].

    Cost: 1/2 (x(T) - [pi, 0])' diag(terminal_weight) (x(T) - [pi, 0]) + sum_k h 1/2 w tau_k^2,
    w = `torque_weight`. The default limit is below the pendulum's gravity torque
    (m g l = 4.9 N m), so it must pump energy over several swings.
    """
    return OptimalControlProblem(
        PendulumPlant(), x0=np.zeros(2), horizon=horizon, time_step=time_step,
        u_min=[-torque_limit], u_max=[torque_limit], input_port="tau",
        terminal_cost=QuadraticTerminalCost(weight=np.diag(terminal_weight), target=[np.pi, 0.0]),
        running_cost=QuadraticRunningCost(input_weight=[torque_weight]))


def make_acrobot_swing_up_problem(*, torque_limit: float = 8.0, horizon: float = 4.0,
                                  time_step: float = 0.01, torque_weight: float = 0.01,
                                  terminal_weight=(100.0, 100.0, 10.0, 10.0)) -> OptimalControlProblem:
    """Drake's acrobot from hanging ([0, 0, 0, 0]) to upright ([pi, 0, 0, 0]) at T,
    |elbow torque| <= `torque_limit` [N m]; costs as in `make_pendulum_swing_up_problem`."""
    return OptimalControlProblem(
        AcrobotPlant(), x0=np.zeros(4), horizon=horizon, time_step=time_step,
        u_min=[-torque_limit], u_max=[torque_limit], input_port="elbow_torque",
        terminal_cost=QuadraticTerminalCost(weight=np.diag(terminal_weight),
                                            target=[np.pi, 0.0, 0.0, 0.0]),
        running_cost=QuadraticRunningCost(input_weight=[torque_weight]))


def make_quadrotor_problem(*, horizon: float = 1.5, time_step: float = 0.025,
                           target=(1.0, 1.0, 0.5), max_thrust_ratio: float = 2.5,
                           thrust_weight: float = 0.1) -> OptimalControlProblem:
    """Drake's quadrotor from hovering at the origin to hovering at `target` [m] at T.

    The state is Drake's [x, y, z, roll, pitch, yaw, their rates]; each rotor's thrust
    lies in [0, `max_thrust_ratio` f_hover], f_hover = m g / 4. Cost:
    1/2 (x(T) - x_target)' diag(100 (position), 10 (the rest)) (x(T) - x_target)
    + sum_k h 1/2 w |f_k - f_hover|^2, w = `thrust_weight`. A random thrust sequence
    tumbles the body into the singularity of its Euler angles (pitch = pi/2), where
    the roll-out stops being finite.
    """
    plant = QuadrotorPlant()
    hover = plant.m() * plant.g() / 4
    goal = np.zeros(12)
    goal[:3] = target
    return OptimalControlProblem(
        plant, x0=np.zeros(12), horizon=horizon, time_step=time_step,
        u_min=[0.0] * 4, u_max=[max_thrust_ratio * hover] * 4,
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0] * 3 + [10.0] * 9), target=goal),
        running_cost=QuadraticRunningCost(input_weight=[thrust_weight] * 4, input_reference=[hover] * 4))


def make_cart_pole_swing_up_problem(*, force_limit: float = 40.0, horizon: float = 4.0,
                                    time_step: float = 0.01,
                                    force_weight: float = 0.02) -> OptimalControlProblem:
    """Drake's cart-pole (its SDF in a continuous MultibodyPlant) from hanging to the pole
    upright over the cart at rest at x = 0, |f| <= `force_limit` [N] on the cart.

    The state is [x, theta, xdot, thetadot] (theta = 0 hanging); the map is semi-implicit
    Euler. Cost: 1/2 (x(T) - [0, pi, 0, 0])' diag(1e3, 1e4, 1e3, 1e3) (x(T) - ...)
    + sum_k h 1/2 w f_k^2, w = `force_weight` (the problem of tutorials/03 over 4 s).
    """
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromUrl(CART_POLE_URL)
    plant.Finalize()
    return OptimalControlProblem(
        plant, x0=np.zeros(4), horizon=horizon, time_step=time_step,
        u_min=[-force_limit], u_max=[force_limit], input_port="actuation",
        terminal_cost=QuadraticTerminalCost(weight=np.diag([1e3, 1e4, 1e3, 1e3]),
                                            target=[0.0, np.pi, 0.0, 0.0]),
        running_cost=QuadraticRunningCost(input_weight=[force_weight]), integrator="semi_implicit_euler")
