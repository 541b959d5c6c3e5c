"""Two plants with several inputs and fast or unstable dynamics, and their problems.

Neither comes from the paper; both are test beds for the default solve on plants with
m = 2 inputs, each input with a bound of its own:

- `PlanarQuadrotor_`: a rigid body in the vertical plane lifted by two rotor thrusts.
  Its attitude is open-loop unstable (a tilt turns the thrust sideways) and fast (a
  small inertia), and the thrusts are one-sided (0 <= f_i <= f_max).
- `TwoLinkArm_`: a double pendulum with both joints actuated, the elbow much weaker
  than the shoulder, both below the torques that hold the arm horizontal, so an
  upswing must pump energy and the problem has several local optima.

Both are `TemplateSystem`s (float, AutoDiffXd, Expression), so the solver gets their
exact derivatives through the symbolic form.
"""

from __future__ import annotations

import sys

import numpy as np
import pydrake.math as drake_math
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem

GRAVITY = 9.81  # [m/s^2]


@TemplateSystem.define("PlanarQuadrotor_", scope=sys.modules[__name__])
def PlanarQuadrotor_(T):
    class Impl(LeafSystem_[T]):
        """A quadrotor in the vertical x-z plane driven by the thrusts of its two rotors.

        The state is [x, z, theta, xdot, zdot, thetadot]: position [m], pitch [rad]
        (0 level, positive turns the thrust towards -x) and their rates. The input
        [f_1, f_2] [N] are the thrusts of the rotors at +arm and -arm along the
        body's x axis::

            m xddot = -(f_1 + f_2) sin(theta)
            m zddot =  (f_1 + f_2) cos(theta) - m g
            I thetaddot = arm (f_1 - f_2)

        Args:
            mass: m [kg], > 0.
            arm: Distance of each rotor from the centre [m], > 0.
            inertia: I, the pitch inertia [kg m^2], > 0.

        .. pydrake_system::

            name: PlanarQuadrotor
            input_ports:
            - thrust
            output_ports:
            - state
        """

        def _construct(self, converter=None, *, mass: float = 0.5, arm: float = 0.2,
                       inertia: float = 0.005):
            LeafSystem_[T].__init__(self, converter)
            for name, value in (("mass", mass), ("arm", arm), ("inertia", inertia)):
                if not (np.isfinite(value) and value > 0):
                    raise ValueError(f"{name} must be finite and > 0, got {name}={value!r}")
            self.mass, self.arm, self.inertia = float(mass), float(arm), float(inertia)
            state_index = self.DeclareContinuousState(3, 3, 0)
            self._thrust = self.DeclareVectorInputPort("thrust", 2)
            self._state = self.DeclareStateOutputPort("state", state_index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter, mass=other.mass, arm=other.arm, inertia=other.inertia)

        def get_thrust_input_port(self):
            return self._thrust

        def get_state_output_port(self):
            return self._state

        def hover_thrust(self) -> float:
            """The thrust of each rotor that holds the body level and still [N]."""
            return 0.5 * self.mass * GRAVITY

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            f_1, f_2 = self._thrust.Eval(context)
            theta = x[2]
            total = (f_1 + f_2) / self.mass
            accelerations = [-total * drake_math.sin(theta),
                             total * drake_math.cos(theta) - GRAVITY,
                             self.arm * (f_1 - f_2) / self.inertia]
            derivatives.get_mutable_vector().SetFromVector(np.concatenate([x[3:], accelerations]))

    return Impl


PlanarQuadrotor = PlanarQuadrotor_[None]
"""The float instantiation of PlanarQuadrotor_."""


@TemplateSystem.define("TwoLinkArm_", scope=sys.modules[__name__])
def TwoLinkArm_(T):
    class Impl(LeafSystem_[T]):
        """A double pendulum with a motor at each joint: point masses at the link ends.

        The state is [q_1, q_2, qdot_1, qdot_2]: the shoulder angle from hanging down and
        the elbow angle relative to the first link [rad], and their rates. The input
        [tau_1, tau_2] [N m] are the joint torques. With M(q) qddot + c(q, qdot) + g(q)
        + b qdot = tau::

            M = [[(m_1 + m_2) l_1^2 + m_2 l_2^2 + 2 h, m_2 l_2^2 + h], [m_2 l_2^2 + h, m_2 l_2^2]],
            h = m_2 l_1 l_2 cos(q_2),   s = m_2 l_1 l_2 sin(q_2),
            c = [-s (2 qdot_1 qdot_2 + qdot_2^2), s qdot_1^2],
            g = grav [(m_1 + m_2) l_1 sin(q_1) + m_2 l_2 sin(q_1 + q_2), m_2 l_2 sin(q_1 + q_2)].

        Args:
            masses: (m_1, m_2) [kg], > 0.
            lengths: (l_1, l_2) [m], > 0.
            damping: b, viscous damping of each joint [N m s], >= 0.

        .. pydrake_system::

            name: TwoLinkArm
            input_ports:
            - torque
            output_ports:
            - state
        """

        def _construct(self, converter=None, *, masses=(1.0, 1.0), lengths=(0.5, 0.5),
                       damping: float = 0.05):
            LeafSystem_[T].__init__(self, converter)
            for name, values in (("masses", masses), ("lengths", lengths)):
                values = np.asarray(values, dtype=float)
                if values.shape != (2,) or not np.all(np.isfinite(values) & (values > 0)):
                    raise ValueError(f"{name} must be two finite values > 0, got {name}={values.tolist()!r}")
            if not (np.isfinite(damping) and damping >= 0):
                raise ValueError(f"damping must be finite and >= 0, got damping={damping!r}")
            self.masses = tuple(float(v) for v in masses)
            self.lengths = tuple(float(v) for v in lengths)
            self.damping = float(damping)
            state_index = self.DeclareContinuousState(2, 2, 0)
            self._torque = self.DeclareVectorInputPort("torque", 2)
            self._state = self.DeclareStateOutputPort("state", state_index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter, masses=other.masses, lengths=other.lengths,
                            damping=other.damping)

        def get_torque_input_port(self):
            return self._torque

        def get_state_output_port(self):
            return self._state

        def DoCalcTimeDerivatives(self, context, derivatives):
            q_1, q_2, v_1, v_2 = context.get_continuous_state_vector().CopyToVector()
            tau_1, tau_2 = self._torque.Eval(context)
            (m_1, m_2), (l_1, l_2), b = self.masses, self.lengths, self.damping
            h = m_2 * l_1 * l_2 * drake_math.cos(q_2)
            s = m_2 * l_1 * l_2 * drake_math.sin(q_2)
            m_11 = (m_1 + m_2) * l_1**2 + m_2 * l_2**2 + 2.0 * h
            m_12 = m_2 * l_2**2 + h
            m_22 = m_2 * l_2**2
            outer = drake_math.sin(q_1 + q_2)
            rhs_1 = (tau_1 + s * (2.0 * v_1 * v_2 + v_2**2) - b * v_1
                     - GRAVITY * ((m_1 + m_2) * l_1 * drake_math.sin(q_1) + m_2 * l_2 * outer))
            rhs_2 = tau_2 - s * v_1**2 - b * v_2 - GRAVITY * m_2 * l_2 * outer
            det = m_11 * m_22 - m_12 * m_12  # = m_2 l_1^2 l_2^2 (m_1 + m_2 sin^2 q_2) > 0
            accelerations = [(m_22 * rhs_1 - m_12 * rhs_2) / det, (m_11 * rhs_2 - m_12 * rhs_1) / det]
            derivatives.get_mutable_vector().SetFromVector(np.array([v_1, v_2, *accelerations]))

    return Impl


TwoLinkArm = TwoLinkArm_[None]
"""The float instantiation of TwoLinkArm_."""


def make_planar_quadrotor_problem(*, horizon: float = 2.0, time_step: float = 0.01,
                                  target=(2.0, 1.0), max_thrust_ratio: float = 1.6,
                                  thrust_weight: float = 0.1) -> OptimalControlProblem:
    """The planar quadrotor from hovering at the origin to hovering at `target` = (x, z) [m].

    Cost: 1/2 (x(T) - x_target)' W (x(T) - x_target) + sum_k h 1/2 w |f_k - f_hover|^2, with
    W = diag(100, 100, 10, 10, 10, 10) and w = `thrust_weight`; each thrust in
    [0, `max_thrust_ratio` f_hover].
    """
    plant = PlanarQuadrotor()
    hover = plant.hover_thrust()
    goal = np.array([target[0], target[1], 0.0, 0.0, 0.0, 0.0])
    return OptimalControlProblem(
        plant, x0=np.zeros(6), horizon=horizon, time_step=time_step,
        u_min=[0.0, 0.0], u_max=[max_thrust_ratio * hover] * 2, input_port="thrust",
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 100.0, 10.0, 10.0, 10.0, 10.0]),
                                            target=goal),
        running_cost=QuadraticRunningCost(input_weight=[thrust_weight] * 2, input_reference=[hover] * 2))


def make_two_link_arm_problem(*, horizon: float = 3.0, time_step: float = 0.01,
                              torque_limits=(4.0, 1.0), torque_weight: float = 0.01) -> OptimalControlProblem:
    """The two-link arm from hanging to upright ([pi, 0, 0, 0]) at T, |tau_i| <= torque_limits[i].

    With the default masses and lengths, holding the arm horizontal takes 14.7 N m at
    the shoulder and 2.5 N m at the elbow, so neither limit lifts it directly.
    Cost: 1/2 (x(T) - x_up)' diag(100, 100, 10, 10) (x(T) - x_up) + sum_k h 1/2 w |tau_k|^2.
    """
    limits = np.asarray(torque_limits, dtype=float)
    return OptimalControlProblem(
        TwoLinkArm(), x0=np.zeros(4), horizon=horizon, time_step=time_step,
        u_min=-limits, u_max=limits, input_port="torque",
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 100.0, 10.0, 10.0]),
                                            target=[np.pi, 0.0, 0.0, 0.0]),
        running_cost=QuadraticRunningCost(input_weight=[torque_weight] * 2))
