"""Swing-up problems on Drake's own example plants, plants cofc-drake does not own.

Neither plant is ours: `PendulumPlant` (input ``tau``) and `AcrobotPlant` (input
``elbow_torque``) come with pydrake. Each problem swings the plant from hanging down
to upright at T with a torque bound and a small running torque cost, so its optimum
rides the bound and the problem has several local optima: the test bed for the
default multi-start solve against SNOPT on the same discrete problem.
"""

from __future__ import annotations

import numpy as np
from pydrake.examples import AcrobotPlant, PendulumPlant

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem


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
