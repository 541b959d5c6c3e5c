"""The UR10 of Section V: the simulated robot, the controller's model (25), and its compensation.

- `make_ur10_plant`: the simulated robot, a continuous-time MultibodyPlant from
  ``models/ur10/ur10.urdf`` with gravity, optionally with a `ModelError`.
- `ComputedTorqueModel`: the controller's model (25), x = [q, qdot],
  xdot = [qdot; M(q)^-1 u], for the solver (float and AutoDiffXd).
- `ComputedTorqueCompensation`: tau = u + C(q, qdot) qdot - tau_g(q) + F(qdot),
  from the *controller's* model, sent to the robot.
- `JointFrictionForce`: the robot's true joint friction as an applied force.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import pathlib
import sys
import xml.etree.ElementTree as ET

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.symbolic import Variable
from pydrake.symbolic import tanh as symbolic_tanh
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem_
from pydrake.systems.primitives import Adder, ConstantVectorSource, SymbolicVectorSystem
from pydrake.systems.scalar_conversion import TemplateSystem

from cofc_drake._validation import as_vector
from cofc_drake.dynamics.pinocchio_bridge import PinocchioModel
from cofc_drake.kernels.multibody import tree_of

NUM_JOINTS = 6
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")


def ur10_urdf_path() -> str:
    """Path of the installed ``ur10.urdf``."""
    return str(importlib.resources.files("cofc_drake.models") / "ur10" / "ur10.urdf")


@dataclasses.dataclass(frozen=True)
class JointFriction:
    """F(qdot) = viscous * qdot + coulomb * tanh(qdot / smoothing_velocity), per joint [Nm].

    The Coulomb term is smoothed over `smoothing_velocity` [rad/s] so that the
    plant stays smooth for the integrator.
    """

    viscous: tuple[float, ...] = (0.0,) * NUM_JOINTS
    coulomb: tuple[float, ...] = (0.0,) * NUM_JOINTS
    smoothing_velocity: float = 0.01

    def __post_init__(self):
        as_vector("viscous", self.viscous, NUM_JOINTS)
        as_vector("coulomb", self.coulomb, NUM_JOINTS)
        if not self.smoothing_velocity > 0:
            raise ValueError(f"smoothing_velocity must be > 0, got {self.smoothing_velocity!r}")

    def torque(self, qdot: np.ndarray) -> np.ndarray:
        return (np.asarray(self.viscous) * qdot
                + np.asarray(self.coulomb) * np.tanh(qdot / self.smoothing_velocity))

    def scaled(self, factor: float) -> JointFriction:
        return JointFriction(tuple(factor * np.asarray(self.viscous)),
                             tuple(factor * np.asarray(self.coulomb)), self.smoothing_velocity)


@dataclasses.dataclass(frozen=True)
class ModelError:
    """How the simulated UR10 differs from the controller's model.

    Attributes:
        link_scales: Per-link factor on mass and rotational inertia (6,).
        payload_mass: A point mass at the tool flange [kg] the model does not know.
        friction: The robot's true joint friction.
        known_friction_fraction: The fraction of `friction` the model knows (and
            the compensation cancels).
    """

    link_scales: tuple[float, ...] = (1.0,) * NUM_JOINTS
    payload_mass: float = 0.0
    friction: JointFriction = JointFriction()
    known_friction_fraction: float = 1.0

    @classmethod
    def draw(cls, seed: int, *, mass_spread: float = 0.05, payload_mass: float = 0.5,
             viscous=(2.0, 2.0, 1.0, 0.3, 0.3, 0.3), coulomb=(3.0, 3.0, 1.5, 0.5, 0.5, 0.5),
             known_friction_fraction: float = 0.5) -> ModelError:
        """The default error of the project: link masses and inertias off by up to
        +-`mass_spread` (uniform, seeded), a `payload_mass` kg payload, and joint
        friction of which the model knows `known_friction_fraction`."""
        rng = np.random.default_rng(seed)
        scales = 1.0 + rng.uniform(-mass_spread, mass_spread, NUM_JOINTS)
        return cls(tuple(scales), payload_mass, JointFriction(tuple(viscous), tuple(coulomb)),
                   known_friction_fraction)

    @property
    def known_friction(self) -> JointFriction:
        return self.friction.scaled(self.known_friction_fraction)


def ur10_urdf_text(link_scales=None, *, model_name: str | None = None, tint=None,
                   alpha: float = 1.0) -> str:
    """The URDF, with each link's mass and rotational inertia scaled by `link_scales` (6,);
    for drawing several robots in one scene, renamed to `model_name` and with every
    visual colour pulled towards `tint` (rgb) and given opacity `alpha`."""
    text = pathlib.Path(ur10_urdf_path()).read_text()
    if model_name is not None or tint is not None or alpha != 1.0:
        ET.register_namespace("drake", "http://drake.mit.edu")
        root = ET.fromstring(text)
        if model_name is not None:
            root.set("name", model_name)
        for color in root.iter("color"):
            rgb = [float(v) for v in color.get("rgba").split()[:3]]
            if tint is not None:
                rgb = [0.35 * a + 0.65 * b for a, b in zip(rgb, tint, strict=True)]
            color.set("rgba", " ".join(repr(float(v)) for v in (*rgb, alpha)))
        text = ET.tostring(root, encoding="unicode")
    if link_scales is None:
        return text
    scales = as_vector("link_scales", link_scales, NUM_JOINTS)
    if np.any(scales <= 0):
        raise ValueError(f"link_scales must be positive, got link_scales={scales.tolist()}")
    ET.register_namespace("drake", "http://drake.mit.edu")  # keep the drake: prefix on output
    root = ET.fromstring(text)
    for name, scale in zip(JOINT_NAMES, scales, strict=True):
        inertial = root.find(f"./link[@name='{name}_link']/inertial")
        mass = inertial.find("mass")
        mass.set("value", repr(float(mass.get("value")) * float(scale)))
        inertia = inertial.find("inertia")
        for key, value in inertia.attrib.items():
            inertia.set(key, repr(float(value) * float(scale)))
    return ET.tostring(root, encoding="unicode")


def make_ur10_plant(*, model_error: ModelError | None = None, builder=None) -> MultibodyPlant:
    """A continuous-time, finalized UR10 MultibodyPlant with gravity, base welded to the world.

    Args:
        model_error: Scales the link inertias and adds the tool payload (the
            friction is a separate system, `JointFrictionForce`).
        builder: If given, the plant is added to it with a SceneGraph, so that
            its geometry can be visualised.
    """
    if builder is not None:
        plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    else:
        plant = MultibodyPlant(0.0)
    scales = None if model_error is None else model_error.link_scales
    (model,) = Parser(plant).AddModelsFromString(ur10_urdf_text(scales), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link"))
    if model_error is not None and model_error.payload_mass > 0:
        payload = plant.AddRigidBody("payload", model, SpatialInertia(
            model_error.payload_mass, np.zeros(3), UnitInertia.SolidSphere(0.03)))
        plant.WeldFrames(plant.GetFrameByName("tool0"), payload.body_frame(),
                         RigidTransform([0.0, 0.0, 0.03]))
    plant.Finalize()
    return plant


@TemplateSystem.define("ComputedTorqueModel_", T_list=[float, AutoDiffXd], scope=sys.modules[__name__])
def ComputedTorqueModel_(T):
    class Impl(LeafSystem_[T]):
        """The controller's model (25): x = [q, qdot], xdot = [qdot; M(q)^-1 u].

        u [Nm] is the computed-torque control, tau - C(q, qdot) qdot + tau_g(q) - F(qdot).
        M(q) comes from a MultibodyPlant of the URDF (the nominal model unless a
        `model_error` is given). For AutoDiffXd the derivatives are exact and
        come from Drake: dM/dq from the AutoDiffXd plant (six seeds), then
        d(M^-1 u) = M^-1 (du - dM M^-1 u). Float and AutoDiffXd only: M^-1 has
        no useful symbolic form. Scratch contexts are kept on the system, so one
        instance must not be evaluated from two threads at once.

        The batch methods the solver uses (`batch_time_derivatives`, `batch_jacobians`)
        take M^-1 u and its derivatives from pinocchio's analytic ABA derivatives on
        the same plant (`PinocchioModel` without gravity at v = 0, about 20x faster here, equal to the
        AutoDiffXd path to rounding, tested) unless ``derivatives="autodiff"``.

        Args:
            model_error: The model's parameters (None: the nominal URDF).
            derivatives: "pinocchio" (default) or "autodiff" (Drake's AutoDiffXd
                mass matrix, in the batch methods too).

        .. pydrake_system::

            name: ComputedTorqueModel
            input_ports:
            - control
            output_ports:
            - state
        """

        def _construct(self, converter=None, model_error=None, derivatives="pinocchio"):
            LeafSystem_[T].__init__(self, converter)
            if derivatives not in ("pinocchio", "autodiff"):
                raise ValueError("derivatives must be 'pinocchio' or 'autodiff', "
                                 f"got derivatives={derivatives!r}")
            self._model_error = model_error
            self._derivatives = derivatives
            self._plant = make_ur10_plant(model_error=model_error)
            self._plant_context = self._plant.CreateDefaultContext()
            self._plant_ad = self._plant.ToAutoDiffXd() if T is AutoDiffXd else None
            self._plant_ad_context = (self._plant_ad.CreateDefaultContext()
                                      if self._plant_ad is not None else None)
            self._plant_ad_batch = None  # built on first use by batch_jacobians
            self._plant_ad_batch_context = None
            # M^-1 u is pinocchio's forward dynamics at v = 0 without gravity
            self._pinocchio = (PinocchioModel(self._plant, context=self._plant_context, gravity=False)
                               if derivatives == "pinocchio" and T is float else None)
            self._zero_velocity = np.zeros((1, NUM_JOINTS))
            self._control = self.DeclareVectorInputPort("control", NUM_JOINTS)
            index = self.DeclareContinuousState(NUM_JOINTS, NUM_JOINTS, 0)
            self._state = self.DeclareStateOutputPort("state", index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, converter, model_error=other._model_error, derivatives=other._derivatives)

        def compiled_field(self):
            """xdot = [v; M(q)^-1 u] and its Jacobian as source for numba
            (`cofc_drake.kernels.multibody`, the tree read from the pinocchio model), which
            `DiscreteDynamics` compiles; None with ``derivatives="autodiff"``."""
            if self._pinocchio is None or not self._pinocchio.in_drake_order:
                return None
            return tree_of(self._pinocchio.model).field_source()

        @property
        def derivatives(self) -> str:
            """Where the batch methods' M^-1 u and its derivatives come from."""
            return self._derivatives

        def time_derivatives(self, x: np.ndarray, u: np.ndarray, t=None) -> np.ndarray:
            """xdot (12,) for one state and control, without the systems framework."""
            if self._pinocchio is not None:
                qddot = self._pinocchio.forward_dynamics_at(x[:NUM_JOINTS], self._zero(1)[0], u)
                return np.concatenate([x[NUM_JOINTS:], qddot])
            return self.batch_time_derivatives(x[None], u[None])[0]

        def batch_time_derivatives(self, x: np.ndarray, u: np.ndarray, t=None) -> np.ndarray:
            """xdot for K states and controls at once (K, 12), (K, 6) -> (K, 12), without
            the systems framework; equal to EvalTimeDerivatives (tested)."""
            if self._pinocchio is not None:
                qddot = self._pinocchio.forward_dynamics(x[:, :NUM_JOINTS], self._zero(len(x)), u)
                return np.concatenate([x[:, NUM_JOINTS:], qddot], axis=1)
            plant, context = self._plant, self._plant_context
            out = np.empty((len(x), 2 * NUM_JOINTS))
            out[:, :NUM_JOINTS] = x[:, NUM_JOINTS:]
            for k in range(len(x)):
                plant.SetPositions(context, x[k, :NUM_JOINTS])
                out[k, NUM_JOINTS:] = np.linalg.solve(plant.CalcMassMatrix(context), u[k])
            return out

        def batch_jacobians(self, x: np.ndarray, u: np.ndarray, t=None):
            """(xdot (K, 12), d xdot / d(x, u) (K, 12, 18)) for K points, exact: dM/dq from
            pinocchio's ABA derivatives, or (``derivatives="autodiff"``) dM/dq from the
            AutoDiffXd plant (six seeds), then d(M^-1 u) = M^-1 (du - dM M^-1 u)."""
            n = NUM_JOINTS
            if self._pinocchio is not None:
                qddot, d_q, _, inverse = self._pinocchio.forward_dynamics_derivatives(
                    x[:, :n], self._zero(len(x)), u)
                jac = np.zeros((len(x), 2 * n, 3 * n))
                jac[:, :n, n:2 * n] = np.eye(n)
                jac[:, n:, :n] = d_q
                jac[:, n:, 2 * n:] = inverse
                return np.concatenate([x[:, n:], qddot], axis=1), jac
            if self._plant_ad_batch is None:
                self._plant_ad_batch = make_ur10_plant(model_error=self._model_error).ToAutoDiffXd()
                self._plant_ad_batch_context = self._plant_ad_batch.CreateDefaultContext()
            plant, context = self._plant_ad_batch, self._plant_ad_batch_context
            num = len(x)
            mass = np.empty((num, n, n))
            d_mass = np.empty((num, n, n, n))  # (row, col, q_i)
            for k in range(num):
                plant.SetPositions(context, InitializeAutoDiff(x[k, :n])[:, 0])
                m_ad = plant.CalcMassMatrix(context)
                mass[k] = ExtractValue(m_ad)
                d_mass[k] = ExtractGradient(m_ad.reshape(-1, 1)[:, 0]).reshape(n, n, n)
            inverse = np.linalg.inv(mass)
            qddot = np.einsum("kij,kj->ki", inverse, u)
            jac = np.zeros((num, 2 * n, 3 * n))
            jac[:, :n, n:2 * n] = np.eye(n)
            jac[:, n:, :n] = -np.einsum("kij,kjl->kil", inverse, np.einsum("kjmi,km->kji", d_mass, qddot))
            jac[:, n:, 2 * n:] = inverse
            return np.concatenate([x[:, n:], qddot], axis=1), jac

        def _zero(self, num: int) -> np.ndarray:
            if len(self._zero_velocity) != num:
                self._zero_velocity = np.zeros((num, NUM_JOINTS))
            return self._zero_velocity

        def describe(self) -> dict:
            """What identifies this model, for `OptimalControlProblem.fingerprint`."""
            scales = None if self._model_error is None else self._model_error.link_scales
            text = ur10_urdf_text(scales)
            return {"urdf_sha256": hashlib.sha256(text.encode()).hexdigest(),
                    "model_error": (None if self._model_error is None
                                    else dataclasses.asdict(self._model_error))}

        def get_control_input_port(self):
            return self._control

        def get_state_output_port(self):
            return self._state

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self._control.Eval(context)
            if T is float:
                self._plant.SetPositions(self._plant_context, x[:NUM_JOINTS])
                qddot = np.linalg.solve(self._plant.CalcMassMatrix(self._plant_context), u)
                derivatives.get_mutable_vector().SetFromVector(np.concatenate([x[NUM_JOINTS:], qddot]))
                return
            xv, uv = ExtractValue(x)[:, 0], ExtractValue(u)[:, 0]
            x_grad, u_grad = _gradient(x), _gradient(u)
            q_seeded = InitializeAutoDiff(xv[:NUM_JOINTS])[:, 0]
            self._plant_ad.SetPositions(self._plant_ad_context, q_seeded)
            mass = self._plant_ad.CalcMassMatrix(self._plant_ad_context)
            m_value = ExtractValue(mass)
            dm_dq = ExtractGradient(mass.reshape(-1, 1)[:, 0]).reshape(NUM_JOINTS, NUM_JOINTS, NUM_JOINTS)
            # (row, col, q_i) with the matrix flattened row-major by reshape above
            qddot = np.linalg.solve(m_value, uv)
            d_qddot_dq = -np.linalg.solve(m_value, np.einsum("ijk,j->ik", dm_dq, qddot))
            k = max(x_grad.shape[1], u_grad.shape[1])
            x_grad, u_grad = _pad(x_grad, k), _pad(u_grad, k)
            grad = d_qddot_dq @ x_grad[:NUM_JOINTS] + np.linalg.solve(m_value, u_grad)
            qddot_ad = [AutoDiffXd(v, g) for v, g in zip(qddot, grad, strict=True)]
            derivatives.get_mutable_vector().SetFromVector(
                np.concatenate([x[NUM_JOINTS:], np.array(qddot_ad, dtype=object)]))

    return Impl


ComputedTorqueModel = ComputedTorqueModel_[None]
"""The float instantiation of ComputedTorqueModel_."""


def _gradient(values) -> np.ndarray:
    grad = ExtractGradient(values)
    return grad if grad.ndim == 2 and grad.shape[0] == len(values) else np.zeros((len(values), 0))


def _pad(grad: np.ndarray, width: int) -> np.ndarray:
    if grad.shape[1] == width:
        return grad
    return np.hstack([grad, np.zeros((grad.shape[0], width - grad.shape[1]))])


def _friction_system(friction: JointFriction, sign: float) -> SymbolicVectorSystem:
    """sign * F(qdot) of a state x = [q, qdot] (12,) as a Drake system evaluated in C++.

    It carries one continuous state of constant value (zero derivative): Drake 1.51's
    SymbolicVectorSystem without state cannot sit in a continuous diagram (its time
    derivatives demand dynamics). The error-controlled integrator sees no error in it."""
    x = [Variable(f"x{i}") for i in range(2 * NUM_JOINTS)]
    v = x[NUM_JOINTS:]
    output = [sign * (friction.viscous[i] * v[i]
                      + friction.coulomb[i] * symbolic_tanh(v[i] / friction.smoothing_velocity))
              for i in range(NUM_JOINTS)]
    idle = Variable("idle")
    return SymbolicVectorSystem(state=[idle], dynamics=[0.0 * idle], input=x, output=output)


class ComputedTorqueCompensation(Diagram):
    """tau = u + C(q, qdot) qdot - tau_g(q) + F(qdot), evaluated on the controller's model.

    With the model equal to the robot, the robot then moves as qddot = M(q)^-1 u. Built of
    Drake systems only (`InverseDynamics` at zero acceleration, the known friction as a
    `SymbolicVectorSystem`, an `Adder`), so that a simulation evaluates it without the
    Python interpreter.

    Args:
        model_error: The model's own parameters (None: the nominal URDF).
        friction: The friction the model knows, F(qdot) (None: none).

    .. pydrake_system::

        name: ComputedTorqueCompensation
        input_ports:
        - state
        - control
        output_ports:
        - torque
    """

    def __init__(self, *, model_error: ModelError | None = None, friction: JointFriction | None = None):
        super().__init__()
        builder = DiagramBuilder()
        self._plant = make_ur10_plant(model_error=model_error)
        dynamics = builder.AddNamedSystem("inverse_dynamics", InverseDynamics(
            self._plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics))
        zero = builder.AddNamedSystem("zero_acceleration", ConstantVectorSource(np.zeros(NUM_JOINTS)))
        builder.Connect(zero.get_output_port(), dynamics.get_input_port_desired_acceleration())
        total = builder.AddNamedSystem("sum", Adder(2 if friction is None else 3, NUM_JOINTS))
        builder.Connect(dynamics.get_output_port_generalized_force(), total.get_input_port(1))
        state = builder.ExportInput(dynamics.get_input_port_estimated_state(), "state")
        builder.ExportInput(total.get_input_port(0), "control")
        if friction is not None:
            known = builder.AddNamedSystem("known_friction", _friction_system(friction, 1.0))
            builder.ConnectInput(state, known.get_input_port())
            builder.Connect(known.get_output_port(), total.get_input_port(2))
        builder.ExportOutput(total.get_output_port(), "torque")
        builder.BuildInto(self)
        self._context = self.CreateDefaultContext()

    def get_state_input_port(self):
        return self.GetInputPort("state")

    def get_control_input_port(self):
        return self.GetInputPort("control")

    def get_torque_output_port(self):
        return self.GetOutputPort("torque")

    def torque(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The compensation for one state and control (the output's value there)."""
        self.get_state_input_port().FixValue(self._context, np.asarray(x, dtype=float))
        self.get_control_input_port().FixValue(self._context, np.asarray(u, dtype=float))
        return self.get_torque_output_port().Eval(self._context).copy()


class JointFrictionForce(Diagram):
    """The robot's joint friction as a generalized force, -F(qdot) (a `SymbolicVectorSystem`
    inside, evaluated in C++).

    .. pydrake_system::

        name: JointFrictionForce
        input_ports:
        - state
        output_ports:
        - generalized_force
    """

    def __init__(self, friction: JointFriction):
        super().__init__()
        builder = DiagramBuilder()
        force = builder.AddNamedSystem("friction", _friction_system(friction, -1.0))
        builder.ExportInput(force.get_input_port(), "state")
        builder.ExportOutput(force.get_output_port(), "generalized_force")
        builder.BuildInto(self)
        self._friction = friction

    def get_state_input_port(self):
        return self.GetInputPort("state")
