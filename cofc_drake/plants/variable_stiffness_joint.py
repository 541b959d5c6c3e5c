"""The variable-stiffness joint of the paper's case study (Section IV, eq. (22))."""

import dataclasses
import sys

import numpy as np
import pydrake.math as drake_math
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from cofc_drake._validation import check_field_types, require_finite
from cofc_drake.costs import QuadraticTerminalCost
from cofc_drake.problem import OptimalControlProblem


@dataclasses.dataclass
class VariableStiffnessJointParams:
    """Physical parameters of (22); the paper does not print its values.

    Attributes:
        beta: Linear viscous damping coefficient [1/s], beta >= 0.
        kmin: Minimum joint stiffness at q = 0, per unit inertia [1/s^2], kmin > 0.
        eps: Admissible stiffness range, 0 < eps < 1 (stiffness ranges over
            [kmin, kmin / (1 - eps)^3] as z goes from 0 to 1).
        alpha: Bandwidth of the position-controlled actuator [1/s], alpha > 0.
    """

    beta: float = 0.05
    kmin: float = 1.0
    eps: float = 0.5
    alpha: float = 5.0

    def __post_init__(self):
        check_field_types(self)
        for name in ("beta", "kmin", "eps", "alpha"):
            require_finite(name, getattr(self, name))
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got beta={self.beta!r}")
        if self.kmin <= 0:
            raise ValueError(f"kmin must be > 0, got kmin={self.kmin!r}")
        if not 0 < self.eps < 1:
            raise ValueError(f"eps must lie in (0, 1), got eps={self.eps!r}")
        if self.alpha <= 0:
            raise ValueError(f"alpha must be > 0, got alpha={self.alpha!r}")

    def as_vector(self) -> np.ndarray:
        return np.array([self.beta, self.kmin, self.eps, self.alpha])

    def models(self, x) -> bool:
        """Whether (22) holds at state x = [q, qdot, z, zdot]: the stiffness kmin / (1 - eps z)^3
        diverges at the singularity z = 1/eps, past the spring's physical range z in [0, 1].
        A state counts as modelled while 1 - eps z >= (1 - eps) / 2, a stiffness at most 8
        times its largest over z in [0, 1] (z <= 1.5 for eps = 0.5)."""
        return bool(1.0 - self.eps * x[2] >= 0.5 * (1.0 - self.eps))


@TemplateSystem.define("VariableStiffnessJoint_", scope=sys.modules[__name__])
def VariableStiffnessJoint_(T):
    class Impl(LeafSystem_[T]):
        """A compliant joint whose leaf-spring length sets its stiffness, eq. (22).

        The state is x = [q, qdot, z, zdot]: joint angle q [rad], its rate, the
        normalised active spring length z in [0, 1] and its rate. The actuator
        position u in [0, 1] drives z through a critically damped second-order
        servo of bandwidth alpha. The perturbation w [rad/s^2] is added to qddot::

            qddot = -beta qdot - kmin sin(2 q) / (2 (1 - eps z)^3) + w
            zddot = -2 alpha zdot - alpha^2 z + alpha^2 u

        beta, kmin, eps and alpha are a numeric parameter of the Context, so one
        system serves any parameter set. Supports float, AutoDiffXd and
        Expression scalars.

        .. pydrake_system::

            name: VariableStiffnessJoint
            input_ports:
            - actuator_position
            - perturbation (optional, zero when unconnected)
            output_ports:
            - state
        """

        def _construct(self, converter=None, params=None):
            LeafSystem_[T].__init__(self, converter)
            self._params = params if params is not None else VariableStiffnessJointParams()
            self._params_index = self.DeclareNumericParameter(
                BasicVector_[T](self._params.as_vector())
            )
            state_index = self.DeclareContinuousState(2, 2, 0)
            self._actuator_position = self.DeclareVectorInputPort("actuator_position", 1)
            self._perturbation = self.DeclareVectorInputPort("perturbation", 1)
            self._state = self.DeclareStateOutputPort("state", state_index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter, params=other._params)

        @property
        def params(self) -> VariableStiffnessJointParams:
            """The default parameters this system was constructed with."""
            return self._params

        def get_actuator_position_input_port(self):
            return self._actuator_position

        def get_perturbation_input_port(self):
            return self._perturbation

        def get_state_output_port(self):
            return self._state

        def SetParams(self, context, params: VariableStiffnessJointParams):
            """Writes `params` into the numeric parameter of `context`."""
            context.get_mutable_numeric_parameter(self._params_index).SetFromVector(
                params.as_vector()
            )

        def DoCalcTimeDerivatives(self, context, derivatives):
            q, qdot, z, zdot = context.get_continuous_state_vector().CopyToVector()
            u = self._actuator_position.Eval(context)[0]
            w = self._perturbation.Eval(context)[0] if self._perturbation.HasValue(context) else 0.0
            beta, kmin, eps, alpha = context.get_numeric_parameter(
                self._params_index
            ).CopyToVector()
            # (22): stiffness kmin / (1 - eps z)^3, torque kmin sin(2q) / (2 (1 - eps z)^3).
            softness = 1.0 - eps * z
            qddot = -beta * qdot - kmin * drake_math.sin(2.0 * q) / (2.0 * softness**3) + w
            zddot = -2.0 * alpha * zdot - alpha**2 * z + alpha**2 * u
            derivatives.get_mutable_vector().SetFromVector(np.array([qdot, qddot, zdot, zddot]))

    return Impl


VariableStiffnessJoint = VariableStiffnessJoint_[None]
"""The float instantiation of VariableStiffnessJoint_."""


def mechanical_energy(x: np.ndarray, kmin: float) -> np.ndarray:
    """Cost (23): 1/2 (kmin q^2 + qdot^2) for a state or an array of states (..., 4)."""
    x = np.asarray(x, dtype=float)
    return 0.5 * (kmin * x[..., 0] ** 2 + x[..., 1] ** 2)


def make_variable_stiffness_problem(*, params: VariableStiffnessJointParams | None = None,
                                    x0=(0.6, 0.0, 0.0, 0.0), horizon: float = 10.0,
                                    time_step: float = 0.01, u_min: float = 0.0,
                                    u_max: float = 1.0):
    """The case-study problem of Section IV: cost (23), u in [u_min, u_max].

    Returns:
        (plant, problem): the float plant and its `OptimalControlProblem`.
    """
    params = params or VariableStiffnessJointParams()
    plant = VariableStiffnessJoint(params=params)

    def analytic_law(t, x):  # (24), a start of the default multi-start solve
        return [u_max if x[0] * x[1] > 0.0 else u_min]

    # (23): 1/2 [q, qdot] diag(kmin, 1) [q, qdot]', the joint's mechanical energy.
    cost = QuadraticTerminalCost(weight=np.diag([params.kmin, 1.0, 0.0, 0.0]))
    problem = OptimalControlProblem(
        plant, x0=x0, horizon=horizon, time_step=time_step, u_min=[u_min], u_max=[u_max],
        terminal_cost=cost, input_port="actuator_position", initial_policy=analytic_law,
        state_validity=params.models)
    return plant, problem
