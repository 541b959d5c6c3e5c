"""A Drake MultibodyPlant's forward dynamics and their exact derivatives, from pinocchio.

Drake's AutoDiffXd mass matrix costs about 150 us per knot from Python (UR10, six
partials); pinocchio's analytic derivatives of the articulated-body algorithm
(Carpentier and Mansard, RSS 2018) give the same numbers in about 6 us.
`PinocchioModel` rebuilds the plant's kinematic tree in pinocchio body by body from
the plant itself (frames, axes, spatial inertias, reflected rotor inertias, gravity),
not from a URDF, so that the two models are the same by construction, and then checks
it: M(q) and the bias terms must agree with Drake's at random states to 1e-10
(relative), or the constructor raises.

Supported: trees of revolute, prismatic and weld joints (any axis, any frame offsets)
with qdot = v. A floating, ball or planar joint, a closed loop or a mismatch raises
ValueError naming the cause; `DiscreteDynamics` then keeps Drake's AutoDiffXd, which
works for every plant.
"""

from __future__ import annotations

import numpy as np
import pinocchio
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (
    BodyIndex,
    JointActuatorIndex,
    JointIndex,
    PrismaticJoint,
    RevoluteJoint,
    WeldJoint,
)

AGREEMENT = 1e-10
"""Largest relative difference from Drake's M(q) and bias terms that the check accepts."""


def _se3(pose) -> pinocchio.SE3:
    return pinocchio.SE3(pose.rotation().matrix(), pose.translation())


def _joint_model(joint):
    """The pinocchio joint of a 1-dof Drake joint (a unit-axis joint where it can be)."""
    if isinstance(joint, RevoluteJoint):
        axis = np.asarray(joint.revolute_axis(), float)
        simple = (pinocchio.JointModelRX, pinocchio.JointModelRY, pinocchio.JointModelRZ)
        unaligned = pinocchio.JointModelRevoluteUnaligned
    elif isinstance(joint, PrismaticJoint):
        axis = np.asarray(joint.translation_axis(), float)
        simple = (pinocchio.JointModelPX, pinocchio.JointModelPY, pinocchio.JointModelPZ)
        unaligned = pinocchio.JointModelPrismaticUnaligned
    else:
        raise ValueError(f"joint {joint.name()!r} is a {joint.type_name()} joint; the pinocchio "
                         "bridge supports revolute, prismatic and weld joints")
    i = int(np.argmax(np.abs(axis)))
    if axis[i] == 1.0 and not np.any(np.delete(axis, i)):
        return simple[i]()
    return unaligned(axis)


class PinocchioModel:
    """A finalized, continuous Drake MultibodyPlant as a pinocchio model.

    All arrays are in Drake's orders (positions, velocities), K points at a time.
    Not thread-safe: one pinocchio Data per model.

    Args:
        plant: A finalized MultibodyPlant (float) of revolute, prismatic and weld joints.
        context: Its parameters (inertias, rotor inertias, damping); default context if None.
        gravity: Include the plant's gravity (False: M(q) qddot + C(q, v) v = tau only,
            as the computed-torque model (25) wants).

    Raises:
        ValueError: for an unsupported joint or plant, or if the rebuilt dynamics differ
            from Drake's at the check states.
    """

    def __init__(self, plant: MultibodyPlant, *, context=None, gravity: bool = True):
        if not isinstance(plant, MultibodyPlant) or not plant.is_finalized():
            raise ValueError(f"plant must be a finalized MultibodyPlant, got {plant!r}")
        if plant.time_step() > 0:
            raise ValueError("the pinocchio bridge needs a continuous-time plant (time_step = 0)")
        context = plant.CreateDefaultContext() if context is None else context
        self.num_velocities = plant.num_velocities()
        if plant.num_positions() != self.num_velocities:
            raise ValueError("the pinocchio bridge needs qdot = v (no quaternion joints), got "
                             f"{plant.num_positions()} positions and {self.num_velocities} velocities")
        model, order, damping = self._build(plant, context)
        model.gravity.linear[:] = plant.gravity_field().gravity_vector() if gravity else 0.0
        self._order = order  # pinocchio index -> Drake index (1-dof joints)
        self._inverse_order = np.argsort(order)  # Drake index -> pinocchio index
        self._identity = bool(np.array_equal(order, np.arange(model.nv)))
        self._damping = damping[order]  # in pinocchio's order
        self._any_damping = bool(np.any(damping))
        self._model, self._data = model, model.createData()
        self._gravity = gravity
        self._check(plant, context)

    @staticmethod
    def _build(plant, context):
        model = pinocchio.Model()
        inboard = {}
        for i in range(plant.num_joints()):
            joint = plant.get_joint(JointIndex(i))
            child = joint.child_body().index()
            if child in inboard:
                raise ValueError(f"body {joint.child_body().name()!r} has two inboard joints (a closed loop)")
            inboard[child] = joint
        children = {}
        for child, joint in inboard.items():
            children.setdefault(joint.parent_body().index(), []).append(child)
        # carrier[b] = (pinocchio joint that body b rides on, pose of b in that joint's frame)
        world = plant.world_body().index()
        carrier = {world: (0, pinocchio.SE3.Identity())}
        drake_v = []  # Drake's velocity index of each pinocchio joint, in pinocchio's order
        damping = np.zeros(plant.num_velocities())

        # depth first: pinocchio needs each subtree's velocities contiguous
        def visit(parent):
            for child in sorted(children.get(parent, []), key=int):
                joint = inboard[child]
                parent_id, X_JP = carrier[parent]
                X_PF = _se3(joint.frame_on_parent().GetFixedPoseInBodyFrame())
                X_BM = _se3(joint.frame_on_child().GetFixedPoseInBodyFrame())
                if isinstance(joint, WeldJoint):
                    carrier[child] = (parent_id, X_JP * X_PF * _se3(joint.X_FM()) * X_BM.inverse())
                else:
                    joint_id = model.addJoint(parent_id, _joint_model(joint), X_JP * X_PF, joint.name())
                    drake_v.append(joint.velocity_start())
                    damping[joint.velocity_start()] = joint.GetDampingVector(context)[0]
                    carrier[child] = (joint_id, X_BM.inverse())
                joint_id, X_JB = carrier[child]
                if joint_id != 0:  # bodies welded to the world do not move
                    spatial = plant.get_body(BodyIndex(int(child))).CalcSpatialInertiaInBodyFrame(context)
                    mass, com = spatial.get_mass(), np.asarray(spatial.get_com())
                    about_origin = spatial.CalcRotationalInertia().CopyToFullMatrix3()
                    about_com = about_origin - mass * (com @ com * np.eye(3) - np.outer(com, com))
                    model.appendBodyToJoint(joint_id, pinocchio.Inertia(mass, com, about_com), X_JB)
                visit(child)

        visit(world)
        if model.nv != plant.num_velocities():
            raise ValueError(f"rebuilt {model.nv} of the plant's {plant.num_velocities()} velocities "
                             "(a body not connected to the world?)")
        order = np.asarray(drake_v, dtype=int)
        for i in range(plant.num_actuators()):
            actuator = plant.get_joint_actuator(JointActuatorIndex(i))
            pin_index = int(np.flatnonzero(order == actuator.joint().velocity_start())[0])
            model.armature[pin_index] += actuator.calc_reflected_inertia(context)
        return model, order, damping

    def _check(self, plant, context) -> None:
        scratch = context.Clone()
        rng = np.random.default_rng(0)
        n = self.num_velocities
        for _ in range(3):
            q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.0, 1.0, n)
            plant.SetPositionsAndVelocities(scratch, np.concatenate([q, v]))
            pairs = [("M(q)", self.mass_matrix(q), plant.CalcMassMatrix(scratch))]
            bias = plant.CalcBiasTerm(scratch) - (plant.CalcGravityGeneralizedForces(scratch)
                                                  if self._gravity else 0.0)
            pairs.append(("C(q, v) v - tau_g(q)", self.bias(q[None], v[None])[0], bias))
            for name, ours, drake in pairs:
                error = np.abs(ours - drake).max() / max(np.abs(drake).max(), 1.0)
                if not error <= AGREEMENT:
                    raise ValueError(f"the pinocchio model's {name} differs from the plant's by "
                                     f"{error:.3g} (relative) at q={q.tolist()}")

    @property
    def model(self) -> pinocchio.Model:
        return self._model

    @property
    def in_drake_order(self) -> bool:
        """Whether pinocchio's velocity order is Drake's (a serial chain built in order)."""
        return self._identity

    @property
    def joint_damping(self) -> np.ndarray:
        """Each velocity's joint damping [N m s / rad or N s / m], Drake's order."""
        return self._damping[self._inverse_order]

    def _to_pinocchio(self, values: np.ndarray) -> np.ndarray:
        return values if self._identity else values[:, self._order]

    def _to_drake(self, values: np.ndarray, matrix: bool = False) -> np.ndarray:
        if self._identity:
            return values
        back = self._inverse_order
        return values[:, back][:, :, back] if matrix else values[:, back]

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) (n, n) for one configuration."""
        mass = pinocchio.crba(self._model, self._data, np.asarray(q, float)[self._order])
        mass = np.triu(mass) + np.triu(mass, 1).T
        return self._to_drake(mass[None], matrix=True)[0]

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, v) v - tau_g(q) (K, n) (without gravity when built with gravity=False)."""
        q, v = self._to_pinocchio(q), self._to_pinocchio(v)
        out = np.array([pinocchio.nonLinearEffects(self._model, self._data, q[k], v[k])
                        for k in range(len(q))])
        return self._to_drake(out)

    def forward_dynamics_at(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """vdot (n,) at one point (q, v, tau) (n,); `forward_dynamics` for one point, cheaper."""
        if self._identity:
            if self._any_damping:
                tau = tau - self._damping * v
            return pinocchio.aba(self._model, self._data, q, v, tau)
        return self.forward_dynamics(q[None], v[None], tau[None])[0]

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """vdot (K, n) = M^-1 (tau - D v - C v + tau_g) for K points (D: joint damping)."""
        model, data, damping = self._model, self._data, self._damping
        q, v, tau = self._to_pinocchio(q), self._to_pinocchio(v), self._to_pinocchio(tau)
        out = np.empty((len(q), self.num_velocities))
        for k in range(len(q)):
            out[k] = pinocchio.aba(model, data, q[k], v[k], tau[k] - damping * v[k])
        return self._to_drake(out)

    def forward_dynamics_derivatives(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray):
        """(vdot, d vdot/dq, d vdot/dv, d vdot/dtau = M^-1): (K, n) and three (K, n, n),
        exact (analytic ABA derivatives; the damping's -M^-1 D is in d vdot/dv)."""
        model, data, damping = self._model, self._data, self._damping
        q, v, tau = self._to_pinocchio(q), self._to_pinocchio(v), self._to_pinocchio(tau)
        num, n = len(q), self.num_velocities
        vdot = np.empty((num, n))
        d_q, d_v, inverse = np.empty((num, n, n)), np.empty((num, n, n)), np.empty((num, n, n))
        for k in range(num):
            pinocchio.computeABADerivatives(model, data, q[k], v[k], tau[k] - damping * v[k])
            vdot[k] = data.ddq
            d_q[k] = data.ddq_dq
            d_v[k] = data.ddq_dv
            inverse[k] = data.Minv  # its upper triangle is filled
        inverse = np.triu(inverse) + np.swapaxes(np.triu(inverse, 1), 1, 2)
        if np.any(damping):
            d_v -= inverse * damping  # d/dv of M^-1 (-D v): column j scaled by -d_j
        return (self._to_drake(vdot), self._to_drake(d_q, True), self._to_drake(d_v, True),
                self._to_drake(inverse, True))


class MultibodyPlantField:
    """xdot = [v; vdot] of a MultibodyPlant with state x = [q, v] and its Jacobian
    d xdot / d(x, u), K points at a time, for `DiscreteDynamics` (the batch interface
    ``batch_time_derivatives(x, u, t)``, ``batch_jacobians(x, u, t)``).

    u enters through the plant's ``actuation`` port (tau = B u, B its actuation matrix)
    or its ``applied_generalized_force`` port (tau = u); every other input reads zero.
    `time_derivatives(x, u, t)` is the one-point form of ``batch_time_derivatives``.

    Raises:
        ValueError: if the plant is not supported (see `PinocchioModel`), has collision
            geometry (contact forces, which pinocchio's ABA does not know) or force
            elements other than gravity, or `input_port` is another port.
    """

    def __init__(self, plant: MultibodyPlant, *, input_port, context=None):
        if plant.num_collision_geometries() > 0:
            raise ValueError("the plant has collision geometry; contact forces are not in the "
                             "pinocchio model")
        if plant.num_force_elements() > 1:  # the first is gravity
            raise ValueError(f"the plant has {plant.num_force_elements() - 1} force elements besides "
                             "gravity, which the pinocchio model does not have")
        name = input_port.get_name()
        if name == plant.get_actuation_input_port().get_name():
            self._actuation = plant.MakeActuationMatrix()
        elif name == plant.get_applied_generalized_force_input_port().get_name():
            self._actuation = np.eye(plant.num_velocities())
        else:
            raise ValueError(f"the control input {name!r} is neither the plant's actuation nor its "
                             "applied generalized force")
        self.model = PinocchioModel(plant, context=context)
        self._n = plant.num_velocities()

    def time_derivatives(self, x: np.ndarray, u: np.ndarray, t=None) -> np.ndarray:
        """xdot (2n,) at one point."""
        n = self._n
        return np.concatenate([x[n:], self.model.forward_dynamics_at(x[:n], x[n:], self._actuation @ u)])

    def batch_time_derivatives(self, x: np.ndarray, u: np.ndarray, t=None) -> np.ndarray:
        n = self._n
        vdot = self.model.forward_dynamics(x[:, :n], x[:, n:], u @ self._actuation.T)
        return np.concatenate([x[:, n:], vdot], axis=1)

    def batch_jacobians(self, x: np.ndarray, u: np.ndarray, t=None):
        n = self._n
        vdot, d_q, d_v, inverse = self.model.forward_dynamics_derivatives(
            x[:, :n], x[:, n:], u @ self._actuation.T)
        jac = np.zeros((len(x), 2 * n, 2 * n + self._actuation.shape[1]))
        jac[:, :n, n:2 * n] = np.eye(n)
        jac[:, n:, :n] = d_q
        jac[:, n:, n:2 * n] = d_v
        jac[:, n:, 2 * n:] = inverse @ self._actuation
        return np.concatenate([x[:, n:], vdot], axis=1), jac
