"""The discrete-time map x_{k+1} = F(x_k, u_k) of a Drake System, with exact Jacobians.

The input is held constant over each step of length h (zero-order hold) and the
state is advanced by one step of the classical fourth-order Runge-Kutta method.
Closed-loop runs integrate the plant independently with Drake's error-controlled
``runge_kutta5`` (``simulator_config_for``); the two agree to the RK4 truncation
error, about 1e-9 per step for the case study at h = 10 ms.

Jacobians are exact: the Jacobian of f at every Runge-Kutta stage, chained, so
A = dF/dx and B = dF/du are the exact derivatives of the discrete map. f's Jacobian
comes from the system's AutoDiffXd form, or from a faster source giving the same
values (see `DiscreteDynamics`, ``derivatives``), each stage evaluated for all knots
at once.
"""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.framework import InputPort, PortDataType, System

from cofc_drake._validation import require_positive
from cofc_drake.dynamics.pinocchio_bridge import MultibodyPlantField
from cofc_drake.dynamics.symbolic_field import SymbolicVectorField
from cofc_drake.kernels.compiler import load_kernels
from cofc_drake.kernels.python import PythonLoops

# Classical RK4 as (weight in the sum, time offset of the stage, scale of the next stage point).
_RK4_STAGES = ((1.0, 0.0, 0.5), (2.0, 0.5, 0.5), (2.0, 0.5, 1.0), (1.0, 1.0, None))


def control_input_port(system: System, input_port: str | InputPort | None = None) -> InputPort:
    """Resolves the control input port of `system`: by name or handle; else the port named
    "actuation" when there is one (a `MultibodyPlant`'s), else the only vector input.

    Raises:
        ValueError: if the system has no vector input, several and none is named,
            or the named port does not exist or is abstract.
    """
    if isinstance(input_port, InputPort):
        port = input_port
    elif input_port is not None and not isinstance(input_port, str):
        raise ValueError(f"input_port must be a port name or an InputPort, got input_port={input_port!r}")
    elif input_port is not None:
        if not system.HasInputPort(input_port):
            names = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
            raise ValueError(f"input_port={input_port!r} is not an input of the system; it has {names}")
        port = system.GetInputPort(input_port)
    elif system.HasInputPort("actuation"):
        port = system.GetInputPort("actuation")
    else:
        vector_ports = [
            system.get_input_port(i)
            for i in range(system.num_input_ports())
            if system.get_input_port(i).get_data_type() == PortDataType.kVectorValued
        ]
        if len(vector_ports) != 1:
            names = [p.get_name() for p in vector_ports]
            raise ValueError(
                f"the system has {len(vector_ports)} vector input ports {names}; "
                "name the control input with input_port="
            )
        port = vector_ports[0]
    if port.get_data_type() != PortDataType.kVectorValued:
        raise ValueError(f"input port {port.get_name()!r} is abstract; a vector input is required")
    return port


class DiscreteDynamics:
    """Zero-order-hold discretisation of a continuous-state Drake System (RK4 by default).

    Args:
        system: A System (float) with continuous state only and AutoDiffXd support.
        time_step: The step h [s], equal to the control period.
        input_port: The control input (name or handle); optional when the system
            has exactly one vector input. Every other input must be optional
            (read as zero when unconnected), like ``perturbation`` of our plants.
        context: Optional float Context whose parameters (and nothing else) are
            used; defaults to the system's default parameters.
        derivatives: "autodiff" (always possible), "symbolic" (the system's
            Expression form compiled to numpy, see `SymbolicVectorField`; much
            faster, same values to rounding), "system" (the system's own batch
            methods ``batch_time_derivatives(x, u, t)`` and ``batch_jacobians(x, u, t)``
            (optionally ``time_derivatives(x, u, t)`` for one point),
            as `ComputedTorqueModel` has: the same values without the systems
            framework's per-call cost), "pinocchio" (a MultibodyPlant rebuilt in
            pinocchio, its analytic ABA derivatives; see `MultibodyPlantField`) or
            "auto" (system, else pinocchio, else symbolic, else autodiff).
        integrator: "rk4" (classical Runge-Kutta, 4 evaluations a step) or
            "semi_implicit_euler" (v+ = v + h a(q, v, u), q+ = q + h v+; one
            evaluation a step) for systems whose state is [q, v] with qdot = v,
            as crocoddyl's Euler integration of a MultibodyPlant.
        compiled: With the symbolic form, or a system that gives its f as source
            (``compiled_field()``, as `ComputedTorqueModel`), run the sequential loops (a
            step, a roll-out, the solvers' forward passes, and A, B of either integrator
            where f's Jacobian compiles too: the system's own, or a symbolic one no
            longer than `cofc_drake.kernels.source.MAX_JACOBIAN_CHARS`) as numba-compiled
            code (`cofc_drake.kernels`; 20-40x faster, equal to rounding); False keeps
            them in Python.
    """

    def __init__(self, system: System, *, time_step: float, input_port=None, context=None,
                 derivatives: str = "auto", integrator: str = "rk4", compiled: bool = True):
        if derivatives not in ("auto", "autodiff", "symbolic", "system", "pinocchio"):
            raise ValueError("derivatives must be 'auto', 'autodiff', 'symbolic', 'system' or "
                             f"'pinocchio', got {derivatives!r}")
        if integrator not in ("rk4", "semi_implicit_euler"):
            raise ValueError(
                f"integrator must be 'rk4' or 'semi_implicit_euler', got integrator={integrator!r}")
        self.integrator = integrator
        self._compiled = bool(compiled)
        self._loops = None
        self.operating_point = None  # (x, u) where f is defined, for the compiled loops' first call
        self.time_step = require_positive("time_step", time_step)
        self.system = system
        port = control_input_port(system, input_port)
        self.input_port_name = port.get_name()
        if context is not None:
            try:
                system.ValidateContext(context)
            except RuntimeError as error:
                raise ValueError("context must be a Context of the problem's system (made by its "
                                 f"CreateDefaultContext), got one of another system: {error}") from error
        self._context = context.Clone() if context is not None else system.CreateDefaultContext()
        if self._context.num_discrete_state_groups() or self._context.num_abstract_states():
            raise ValueError(
                f"{system.get_name() or type(system).__name__} has discrete or abstract state; "
                "the solver needs a system with continuous state only"
            )
        self.num_states = self._context.num_continuous_states()
        if self.num_states == 0:
            raise ValueError("the system has no continuous state")
        self.num_inputs = port.size()
        try:
            self.system_ad = system.ToAutoDiffXd()
        except RuntimeError as error:
            raise ValueError(
                f"{type(system).__name__} does not support AutoDiffXd scalar conversion, "
                "which the solver needs for exact derivatives"
            ) from error
        self._context_ad = self.system_ad.CreateDefaultContext()
        self._context_ad.SetTimeStateAndParametersFrom(self._context)
        port_index = port.get_index()
        self._input = port.FixValue(self._context, np.zeros(self.num_inputs))
        self._input_ad = self.system_ad.get_input_port(port_index).FixValue(
            self._context_ad, np.array([AutoDiffXd(0.0)] * self.num_inputs)
        )
        self._n_derivs = self.num_states + self.num_inputs
        self._field = None
        has_batch = hasattr(system, "batch_time_derivatives") and hasattr(system, "batch_jacobians")
        if derivatives == "system" and not has_batch:
            raise ValueError(f"{type(system).__name__} has no batch_time_derivatives/batch_jacobians")
        self._batch = system if (has_batch and derivatives in ("auto", "system")) else None
        self.derivatives = "system" if self._batch is not None else None
        if self._batch is None and derivatives in ("auto", "pinocchio"):
            try:
                if not isinstance(system, MultibodyPlant):
                    raise ValueError(f"the system is a {type(system).__name__}, not a MultibodyPlant")
                field = MultibodyPlantField(system, input_port=port, context=self._context)
                self._check_batch(field)
                self._batch, self.derivatives = field, "pinocchio"
            except ValueError as error:
                if derivatives == "pinocchio":
                    raise ValueError(f"derivatives='pinocchio' is not possible here: {error}") from error
        if self._batch is None and derivatives not in ("autodiff", "system", "pinocchio"):
            try:
                self._field = SymbolicVectorField(system, input_port_index=port_index, context=self._context)
            except ValueError:
                if derivatives == "symbolic":
                    raise
        if self.derivatives is None:
            self.derivatives = "symbolic" if self._field is not None else "autodiff"
        # a batch source may also evaluate one point without the batch's overhead
        self._point = getattr(self._batch, "time_derivatives", None)
        if integrator == "semi_implicit_euler":
            self._check_second_order()

    def _check_batch(self, field) -> None:
        """A batch source of f must equal the system's own EvalTimeDerivatives (1e-9, relative)."""
        rng = np.random.default_rng(0)
        for _ in range(3):
            x = rng.uniform(-1.0, 1.0, self.num_states)
            u = rng.uniform(-1.0, 1.0, self.num_inputs)
            self._context.SetContinuousState(x)
            self._input.GetMutableData().get_mutable_value().SetFromVector(u)
            drake = self.system.EvalTimeDerivatives(self._context).CopyToVector()
            ours = field.batch_time_derivatives(x[None], u[None], np.zeros(1))[0]
            error = np.abs(ours - drake).max() / max(np.abs(drake).max(), 1.0)
            if not error <= 1e-9:
                raise ValueError(f"its xdot differs from the system's by {error:.3g} (relative) "
                                 f"at x={x.tolist()}")

    def _check_second_order(self) -> None:
        """Semi-implicit Euler needs x = [q, v] with qdot = v; checked at a random state."""
        n = self.num_states
        if n % 2:
            raise ValueError(f"semi_implicit_euler needs a state [q, v] of even size, got {n}")
        x = np.random.default_rng(0).uniform(-1, 1, n)
        xdot = self.f(x, np.zeros(self.num_inputs))
        if not np.allclose(xdot[: n // 2], x[n // 2:], rtol=1e-12, atol=1e-12):
            raise ValueError("semi_implicit_euler needs qdot = v (the first half of xdot equal "
                             "to the second half of x); use integrator='rk4'")

    @property
    def loops(self):
        """The solver's inner loops on this map: compiled (`cofc_drake.kernels.compiler`)
        where f has a source form (a symbolic form, or the system's ``compiled_field``) and
        numba compiles it, else in numpy (`cofc_drake.kernels.python`); one interface."""
        if self._loops is None:
            python = PythonLoops(step=self._python_step, rollout=self._python_rollout,
                                 steps_and_jacobians=self._python_steps_and_jacobians)
            source, jacobian = None, None
            if self._compiled and self._field is not None:
                source, jacobian = self._field.f_texts, self._field.jacobian_texts
            elif self._compiled and hasattr(self._batch, "compiled_field"):
                source = self._batch.compiled_field()  # e.g. `ComputedTorqueModel`'s M(q)^-1 u
            compiled = None if source is None else load_kernels(source, self.integrator, self.num_inputs,
                                                                 jacobian_texts=jacobian,
                                                                 at=self.operating_point)
            if compiled is not None:  # what it cannot do goes to numpy, on its own step
                compiled.fallback = PythonLoops(step=compiled.step, rollout=compiled.rollout,
                                                steps_and_jacobians=self._python_steps_and_jacobians)
            self._loops = python if compiled is None else compiled
        return self._loops

    @property
    def kernels(self):
        """The compiled loops (`loops` when they are compiled), or None (no source form of f,
        ``compiled=False``, or numba could not compile them)."""
        return self.loops if self.loops.compiled else None

    def compile(self) -> bool:
        """Compiles (or loads from the cache) the loops now, e.g. before a real-time run;
        True when they are compiled (see `loops`)."""
        return self.loops.compiled

    # -- continuous vector field --------------------------------------------------------
    def f(self, x: np.ndarray, u: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Time derivative of the state, from the float system."""
        if self._point is not None:
            return self._point(x, u, t)
        if self._batch is not None:
            return self._batch.batch_time_derivatives(x[None], u[None], np.array([t]))[0]
        if self._field is not None:
            return self._field.f(x, u, t)
        self._context.SetTime(t)
        self._context.SetContinuousState(x)
        self._input.GetMutableData().get_mutable_value().SetFromVector(u)
        return self.system.EvalTimeDerivatives(self._context).CopyToVector()

    def f_and_jacobian(self, x: np.ndarray, u: np.ndarray, t: float = 0.0):
        """Returns f(x, u) and its Jacobian [f_x, f_u] from the AutoDiffXd system."""
        n = self.num_states
        if self._batch is not None:
            xdot, jac = self._batch.batch_jacobians(x[None], u[None], np.array([t]))
            return xdot[0], jac[0]
        seeded = InitializeAutoDiff(np.concatenate([x, u]))[:, 0]
        self._context_ad.SetTime(t)
        self._context_ad.SetContinuousState(seeded[:n])
        self._input_ad.GetMutableData().get_mutable_value().SetFromVector(seeded[n:])
        xdot = self.system_ad.EvalTimeDerivatives(self._context_ad).CopyToVector()
        jac = ExtractGradient(xdot)
        if jac.shape[1] != self._n_derivs:  # all entries constant
            jac = np.zeros((n, self._n_derivs))
        return ExtractValue(xdot)[:, 0], jac

    # -- discrete map -------------------------------------------------------------------
    def step(self, x: np.ndarray, u: np.ndarray, t: float = 0.0) -> np.ndarray:
        """One step of length h with u held constant."""
        return self.loops.step(x, u, t, self.time_step)

    def _python_step(self, x: np.ndarray, u: np.ndarray, t: float, h: float) -> np.ndarray:
        if self.integrator == "semi_implicit_euler":
            nq = self.num_states // 2
            v_next = x[nq:] + h * self.f(x, u, t)[nq:]
            return np.concatenate([x[:nq] + h * v_next, v_next])
        if self._field is not None:  # the same arithmetic on Python floats: ~3x faster than numpy
            return np.array(self._field.rk4_step(x.tolist(), u.tolist(), float(t), h))
        k1 = self.f(x, u, t)
        k2 = self.f(x + 0.5 * h * k1, u, t + 0.5 * h)
        k3 = self.f(x + 0.5 * h * k2, u, t + 0.5 * h)
        k4 = self.f(x + h * k3, u, t + h)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def step_jacobian(self, x: np.ndarray, u: np.ndarray, t: float = 0.0):
        """Returns (x_next, A, B): one step and its exact Jacobians."""
        h, n = self.time_step, self.num_states
        if self.integrator == "semi_implicit_euler":
            xdot, jac = self.f_and_jacobian(x, u, t)
            d_next = self._semi_implicit_chain(jac[None])[0]
            nq = n // 2
            v_next = x[nq:] + h * xdot[nq:]
            return np.concatenate([x[:nq] + h * v_next, v_next]), d_next[:, :n], d_next[:, n:]
        d_point = np.hstack([np.eye(n), np.zeros((n, self.num_inputs))])  # d(stage point)/d(x,u)
        d_u = np.hstack([np.zeros((self.num_inputs, n)), np.eye(self.num_inputs)])
        k_sum = np.zeros(n)
        dk_sum = np.zeros((n, self._n_derivs))
        point, d_stage = x, d_point
        for weight, offset, next_scale in _RK4_STAGES:
            k, jac = self.f_and_jacobian(point, u, t + offset * h)
            dk = jac[:, :n] @ d_stage + jac[:, n:] @ d_u
            k_sum += weight * k
            dk_sum += weight * dk
            if next_scale is not None:
                point = x + next_scale * h * k
                d_stage = d_point + next_scale * h * dk
        x_next = x + (h / 6.0) * k_sum
        d_next = d_point + (h / 6.0) * dk_sum
        return x_next, d_next[:, :n], d_next[:, n:]

    def rollout(self, x0: np.ndarray, u: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """States x_0..x_N under the input sequence u (N, m), starting at x0."""
        return self.loops.rollout(x0, u, t0, self.time_step)

    def _python_rollout(self, x0: np.ndarray, u: np.ndarray, t0: float, h: float) -> np.ndarray:
        x = np.empty((len(u) + 1, self.num_states))
        x[0] = x0
        if self.integrator == "semi_implicit_euler" and self._point is not None:
            nq, point = self.num_states // 2, self._point  # `step`, inlined
            for k in range(len(u)):
                v_next = x[k, nq:] + h * point(x[k], u[k], t0 + k * h)[nq:]
                x[k + 1, nq:] = v_next
                x[k + 1, :nq] = x[k, :nq] + h * v_next
            return x
        for k in range(len(u)):
            x[k + 1] = self.step(x[k], u[k], t0 + k * h)
        return x

    def jacobians(self, x: np.ndarray, u: np.ndarray, t0: float = 0.0):
        """Per-knot A_k (N, n, n) and B_k (N, n, m) along a trajectory x (N+1, n), u (N, m)."""
        _, a, b = self.steps_and_jacobians(x[:-1], u, t0 + self.time_step * np.arange(len(u)))
        return a, b

    def steps_and_jacobians(self, x: np.ndarray, u: np.ndarray, t: np.ndarray):
        """F(x_k, u_k) (K, n) with A_k (K, n, n) and B_k (K, n, m) for K independent pairs
        of states x (K, n) and inputs u (K, m) at times t (K,), vectorised over the K
        points when the system's own batch methods, its pinocchio form or its compiled
        symbolic form are available (each Runge-Kutta stage one call for all points)."""
        return self.loops.steps_and_jacobians(x, u, t, self.time_step, integrator=self.integrator)

    def _python_steps_and_jacobians(self, x: np.ndarray, u: np.ndarray, t: np.ndarray, h: float):
        n = self.num_states
        if self._batch is not None:
            many = self._batch.batch_jacobians
        elif self._field is not None:
            field = self._field

            def many(points, inputs, times):
                return field.f_many(points, inputs, times), field.jacobian_many(points, inputs, times)
        else:
            x_next = np.empty_like(x)
            a = np.empty((len(u), n, n))
            b = np.empty((len(u), n, self.num_inputs))
            for k in range(len(u)):
                x_next[k], a[k], b[k] = self.step_jacobian(x[k], u[k], t[k])
            return x_next, a, b
        if self.integrator == "semi_implicit_euler":
            xdot, jac = many(x, u, t)
            d_next = self._semi_implicit_chain(jac)
            nq = n // 2
            v_next = x[:, nq:] + h * xdot[:, nq:]
            x_next = np.concatenate([x[:, :nq] + h * v_next, v_next], axis=1)
            return x_next, d_next[:, :, :n], d_next[:, :, n:]
        d_point = np.hstack([np.eye(n), np.zeros((n, self.num_inputs))])
        d_u = np.hstack([np.zeros((self.num_inputs, n)), np.eye(self.num_inputs)])
        k_sum, dk_sum = 0.0, 0.0
        point, d_stage = x, np.broadcast_to(d_point, (len(u), *d_point.shape))
        for weight, offset, next_scale in _RK4_STAGES:
            k, jac = many(point, u, t + offset * h)
            dk = jac[:, :, :n] @ d_stage + jac[:, :, n:] @ d_u
            k_sum = k_sum + weight * k
            dk_sum = dk_sum + weight * dk
            if next_scale is not None:
                point = x + next_scale * h * k
                d_stage = d_point + next_scale * h * dk
        x_next = x + (h / 6.0) * k_sum
        d_next = d_point + (h / 6.0) * dk_sum
        return x_next, d_next[:, :, :n], d_next[:, :, n:]

    def _semi_implicit_chain(self, jac: np.ndarray) -> np.ndarray:
        """d(x_next)/d(x, u) of semi-implicit Euler from f's Jacobians (K, n, n + m)."""
        h, n = self.time_step, self.num_states
        nq = n // 2
        d_v = np.zeros((n - nq, self._n_derivs))
        d_v[:, nq:n] = np.eye(n - nq)
        d_v_next = d_v + h * jac[:, nq:, :]  # v+ = v + h a
        d_q = np.zeros((nq, self._n_derivs))
        d_q[:, :nq] = np.eye(nq)
        d_q_next = d_q + h * d_v_next  # q+ = q + h v+
        return np.concatenate([d_q_next, d_v_next], axis=1)


def simulator_config_for(time_step: float, accuracy: float = 1e-9) -> SimulatorConfig:
    """An accurate, error-controlled SimulatorConfig with steps no longer than the period."""
    return SimulatorConfig(
        integration_scheme="runge_kutta5",
        max_step_size=float(time_step),
        accuracy=float(accuracy),
        use_error_control=True,
        target_realtime_rate=0.0,
        publish_every_time_step=False,
    )
