"""The box-constrained optimal-control problem (1)-(2) over a Drake System."""

from __future__ import annotations

import hashlib
import json

import numpy as np
from pydrake.systems.framework import System

from cofc_drake._validation import as_vector, require_positive
from cofc_drake.dynamics.discrete import DiscreteDynamics
from cofc_drake.limits import require_memory, solve_bytes


class OptimalControlProblem:
    """min phi(x_N) + sum_k h L(x_k, u_k, t_k)  s.t.  x_{k+1} = F(x_k, u_k), u_min <= u_k <= u_max,
    and x_min <= x_k <= x_max for k = 1 .. N where state bounds are given.

    F is the zero-order-hold RK4 map of `system` (see `DiscreteDynamics`), with
    N = T / h knots; T must be a whole number of steps.

    Args:
        system: A float Drake System with continuous state and AutoDiffXd support.
        x0: Initial state (n,).
        horizon: T [s], > 0.
        time_step: h [s], the control period, > 0.
        u_min: Lower input bound (m,).
        u_max: Upper input bound (m,), u_min <= u_max.
        terminal_cost: phi, e.g. `QuadraticTerminalCost`; zero when omitted.
        running_cost: L, e.g. `QuadraticRunningCost`; zero when omitted.
        input_port: The control input port (name); optional with one vector input.
        context: Optional float Context supplying the system's parameters.
        integrator: The discrete map, "rk4" or "semi_implicit_euler" (see
            `DiscreteDynamics`).
        initial_policy: Optional ``policy(t, x) -> u`` that the default multi-start
            solve adds to its starts (the analytic law (24) for the case study).
        compiled: Let the map's loops run compiled where the system has a symbolic
            form (see `DiscreteDynamics`).
        x_min: Optional lower state bounds (n,) on the knots after x0 (a robot's joint
            position and velocity limits, `state_bounds_of`); NaN or -inf leaves an entry free.
        x_max: Optional upper state bounds (n,); NaN or +inf leaves an entry free. x0 itself
            is given, so it is not bounded.
        state_validity: Optional ``valid(x) -> bool``: whether the model holds at state x
            (e.g. short of a singularity). The controllers that evaluate the model online
            (CII, RTI) give their fallback at a measured state it rejects, and RTI does not
            solve on a window whose prediction leaves it. x0 must be valid.

    Raises:
        ValueError: naming the bad value for wrong shapes, non-finite entries,
            u_min > u_max, x_min > x_max, a bound of +inf below or -inf above, T <= 0,
            h <= 0 or T not a multiple of h.
    """

    def __init__(self, system: System, *, x0, horizon: float, time_step: float, u_min, u_max,
                 terminal_cost=None, running_cost=None, input_port=None, context=None,
                 integrator: str = "rk4", initial_policy=None, compiled: bool = True,
                 x_min=None, x_max=None, state_validity=None):
        self.horizon = require_positive("horizon", horizon)
        self.time_step = require_positive("time_step", time_step)
        steps = self.horizon / self.time_step
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
            raise ValueError(
                f"horizon must be a whole number of time steps, got horizon={horizon!r} "
                f"with time_step={time_step!r}"
            )
        self.num_knots = int(round(steps))
        self.dynamics = DiscreteDynamics(system, time_step=self.time_step, input_port=input_port,
                                         context=context, integrator=integrator, compiled=compiled)
        n, m = self.dynamics.num_states, self.dynamics.num_inputs
        require_memory("horizon", horizon, solve_bytes(self.num_knots, n, m),
                       what=f"a solve over {self.num_knots:,} knots (time_step={time_step!r}) of {n} states "
                            f"and {m} inputs")
        self.x0 = as_vector("x0", x0, n)
        self.u_min = as_vector("u_min", u_min, m)
        self.u_max = as_vector("u_max", u_max, m)
        bad = np.flatnonzero(self.u_min > self.u_max)
        if bad.size:
            raise ValueError(
                f"u_min must not exceed u_max, got u_min={self.u_min.tolist()} > "
                f"u_max={self.u_max.tolist()} at index {bad.tolist()}"
            )
        self.x_min, self.x_max = state_bounds(x_min, x_max, n)
        # the compiled loops are first called where the problem starts (its first input: zero in the box)
        self.dynamics.operating_point = (self.x0, np.clip(0.0, self.u_min, self.u_max))
        self.terminal_cost = terminal_cost
        self.running_cost = running_cost
        if terminal_cost is None and running_cost is None:
            raise ValueError("the problem needs a terminal_cost, a running_cost or both")
        if terminal_cost is not None and hasattr(terminal_cost, "weight"):
            if terminal_cost.weight.shape != (n, n):
                raise ValueError(
                    f"terminal_cost weight must be ({n}, {n}) for this system's {n} states, "
                    f"got {terminal_cost.weight.shape}")
        if hasattr(running_cost, "sized_for"):  # a cost built without sizes takes the system's
            self.running_cost = running_cost = running_cost.sized_for(n, m)
        for name, expected in (("state_weight", (n, n)), ("input_weight", (m, m)),
                               ("state_reference", (n,)), ("input_reference", (m,))):
            value = getattr(running_cost, name, None)
            if value is not None and np.shape(value) != expected:
                raise ValueError(
                    f"running_cost {name} must have shape {expected} for this system's {n} states "
                    f"and {m} inputs, got shape {np.shape(value)}")
        if initial_policy is not None and not callable(initial_policy):
            raise ValueError(f"initial_policy must be callable as policy(t, x), got {initial_policy!r}")
        self.initial_policy = initial_policy
        if state_validity is not None and not callable(state_validity):
            raise ValueError(f"state_validity must be callable as valid(x) -> bool, got {state_validity!r}")
        self.state_validity = state_validity
        if not self.valid_state(self.x0):
            raise ValueError(f"x0={self.x0.tolist()} is a state where the model does not hold "
                             "(state_validity rejects it)")
        self._context = context

    def valid_state(self, x) -> bool:
        """Whether the model holds at state x (`state_validity`; any finite state without one)."""
        return self.state_validity is None or bool(self.state_validity(np.asarray(x, dtype=float)))

    def with_time_step(self, time_step: float) -> OptimalControlProblem:
        """The same problem on another grid (e.g. a coarser one for a first solve)."""
        return OptimalControlProblem(
            self.system, x0=self.x0, horizon=self.horizon, time_step=time_step, u_min=self.u_min,
            u_max=self.u_max, terminal_cost=self.terminal_cost, running_cost=self.running_cost,
            input_port=self.dynamics.input_port_name, context=self._context,
            integrator=self.dynamics.integrator, initial_policy=self.initial_policy,
            x_min=self.x_min, x_max=self.x_max, state_validity=self.state_validity)

    def with_state_bounds(self, x_min=None, x_max=None) -> OptimalControlProblem:
        """The same problem with other state bounds (None: none on that side)."""
        return OptimalControlProblem(
            self.system, x0=self.x0, horizon=self.horizon, time_step=self.time_step, u_min=self.u_min,
            u_max=self.u_max, terminal_cost=self.terminal_cost, running_cost=self.running_cost,
            input_port=self.dynamics.input_port_name, context=self._context,
            integrator=self.dynamics.integrator, initial_policy=self.initial_policy,
            x_min=x_min, x_max=x_max, state_validity=self.state_validity)

    def tail(self, start_knot: int, x_start) -> OptimalControlProblem:
        """The problem from knot `start_knot` on, started at `x_start` (same costs and grid).

        The costs must not depend on time (ours do not), since the tail starts at t = 0.
        """
        if not 0 <= int(start_knot) < self.num_knots:
            raise ValueError(f"start_knot must be in [0, {self.num_knots}), got {start_knot!r}")
        return OptimalControlProblem(
            self.system, x0=x_start, horizon=(self.num_knots - int(start_knot)) * self.time_step,
            time_step=self.time_step, u_min=self.u_min, u_max=self.u_max,
            terminal_cost=self.terminal_cost, running_cost=self.running_cost,
            input_port=self.dynamics.input_port_name, context=self._context,
            integrator=self.dynamics.integrator, x_min=self.x_min, x_max=self.x_max,
            state_validity=self.state_validity)

    @property
    def has_state_bounds(self) -> bool:
        """Whether any state entry is bounded."""
        return bool(np.any(np.isfinite(self.x_min)) or np.any(np.isfinite(self.x_max)))

    @property
    def system(self) -> System:
        return self.dynamics.system

    @property
    def num_states(self) -> int:
        return self.dynamics.num_states

    @property
    def num_inputs(self) -> int:
        return self.dynamics.num_inputs

    @property
    def knot_times(self) -> np.ndarray:
        """t_0 .. t_N."""
        return self.time_step * np.arange(self.num_knots + 1)

    def clip(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, self.u_min, self.u_max)

    def trajectory_cost(self, x: np.ndarray, u: np.ndarray, start_knot: int = 0,
                        terminal_cost=None) -> float:
        """Discrete cost of states x (K+1, n) and inputs u (K, m) from knot `start_knot`.

        `terminal_cost` replaces the problem's phi at x[-1] (used for a capped horizon).
        """
        terminal = self.terminal_cost if terminal_cost is None else terminal_cost
        total = 0.0
        if self.running_cost is not None and len(u):
            t = self.time_step * (start_knot + np.arange(len(u)))
            total += self.time_step * float(np.sum(self.running_cost.value(x[:-1], u, t)))
        if terminal is not None:
            total += terminal.value(x[-1])
        return total

    def cost_of_inputs(self, u: np.ndarray) -> float:
        """Cost of rolling the discrete map out from x0 under u (N, m)."""
        x = self.dynamics.rollout(self.x0, u)
        return self.trajectory_cost(x, u)

    def describe(self) -> dict:
        """A JSON-friendly description, also the basis of `fingerprint`."""
        params = []
        context = self._context or self.system.CreateDefaultContext()
        for i in range(context.num_numeric_parameter_groups()):
            params.append(context.get_numeric_parameter(i).CopyToVector().tolist())
        description = {
            "system": type(self.system).__name__,
            "parameters": params,
            "input_port": self.dynamics.input_port_name,
            "x0": self.x0.tolist(),
            "horizon": self.horizon,
            "time_step": self.time_step,
            "integrator": self.dynamics.integrator,
            "u_min": self.u_min.tolist(),
            "u_max": self.u_max.tolist(),
            **({"x_min": _finite_or_none(self.x_min), "x_max": _finite_or_none(self.x_max)}
               if self.has_state_bounds else {}),  # unbounded problems keep their fingerprints
            "terminal_cost": _describe(self.terminal_cost),
            "running_cost": _describe(self.running_cost),
        }
        if hasattr(self.system, "describe"):  # e.g. which model file a plant was built from
            description["system_description"] = self.system.describe()
        return description

    def fingerprint(self) -> str:
        """A short hash identifying this problem definition."""
        text = json.dumps(self.describe(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def state_bounds(x_min, x_max, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(x_min, x_max) as (n,) arrays, a free entry as -inf / +inf (given as NaN, an infinity
    of its side, or no bounds at all).

    Raises:
        ValueError: naming the bound and the entries for a wrong shape, a non-numeric value,
            an infinity on the wrong side, or x_min > x_max.
    """
    bounds = []
    for name, value, free in (("x_min", x_min, -np.inf), ("x_max", x_max, np.inf)):
        if value is None:
            bounds.append(np.full(n, free))
            continue
        try:
            array = np.array(value, dtype=float).reshape(-1) if np.ndim(value) <= 1 else None
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name} must be numeric, got {name}={value!r}") from error
        if array is None or array.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got shape {np.shape(value)}")
        wrong = np.flatnonzero(np.isinf(array) & (np.sign(array) != np.sign(free)))
        if wrong.size:
            raise ValueError(f"{name} must not be {-free} (it would exclude every state), got "
                             f"{name}={array.tolist()} at index {wrong.tolist()}")
        bounds.append(np.where(np.isnan(array), free, array))
    low, high = bounds
    bad = np.flatnonzero(low > high)
    if bad.size:
        raise ValueError(f"x_min must not exceed x_max, got x_min={low.tolist()} > x_max={high.tolist()} "
                         f"at index {bad.tolist()}")
    return low, high


def state_bounds_of(plant, *, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(x_min, x_max) of a `MultibodyPlant`'s state [q, v]: its joints' position limits and
    velocity limits (``GetPositionLowerLimits``, ``GetVelocityUpperLimits``, ...; infinite
    where the model states none).

    Args:
        plant: A finalized MultibodyPlant.
        margin: A fraction in [0, 0.5) of each finite interval's width kept clear at each
            end (0.05 keeps 5 % of the range from each limit).

    Raises:
        ValueError: naming a margin outside [0, 0.5), or a plant that is not finalized.
    """
    margin = float(margin)
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin must be in [0, 0.5), got margin={margin!r}")
    if not plant.is_finalized():
        raise ValueError("state_bounds_of needs a finalized MultibodyPlant (call Finalize() first)")
    low = np.concatenate([plant.GetPositionLowerLimits(), plant.GetVelocityLowerLimits()])
    high = np.concatenate([plant.GetPositionUpperLimits(), plant.GetVelocityUpperLimits()])
    width = np.where(np.isfinite(low) & np.isfinite(high), high - low, 0.0)
    return low + margin * width, high - margin * width


def _finite_or_none(values: np.ndarray) -> list:
    return [float(v) if np.isfinite(v) else None for v in values]


def _describe(cost) -> dict | None:
    if cost is None:
        return None
    if hasattr(cost, "describe"):
        return cost.describe()
    return {"type": type(cost).__name__}
