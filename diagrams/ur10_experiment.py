"""The UR10 experiment of Section V (Fig. 3) in simulation, as a `Case`.

The simulated robot is a continuous-time MultibodyPlant of ``models/ur10/ur10.urdf``
with a seeded `ModelError` (link masses and inertias, a tool payload, joint
friction the model only half knows), integrated by error-controlled RK3 with
steps of at most the control period. Its torque is the computed-torque
compensation (25) of the controller's *nominal* model, tau = u + C + G + F_known,
plus the true friction and the perturbation torques on the applied generalized
force port. The controllers see the robot's exact state at 1 kHz.

The composite task (27) plays the sub-task solutions A -> B, B -> A for
`cycles` cycles as one plan (`cofc_drake.controllers.make_plan`), so that at each
boundary the controller switches to the next sub-task's plan and coefficients.
"""

import dataclasses
import functools
import importlib.resources
import pathlib

import numpy as np
from matplotlib.figure import Figure
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Rgba, SceneGraph, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from cofc_drake._validation import check_field_types
from cofc_drake.controllers import ControllerOptions
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.experiment import (
    Case,
    Experiment,
    RunLog,
    RunOptions,
    Shorthand,
    add_loggers,
    default_plan_cache,
)
from cofc_drake.files import save_figure
from cofc_drake.limits import plan_bytes, require_memory
from cofc_drake.perturbations import Pulse, PulseDistribution, make_pulse_source
from cofc_drake.plan_cache import PlanCache
from cofc_drake.plants.ur10 import (
    JOINT_NAMES,
    NUM_JOINTS,
    ComputedTorqueCompensation,
    ComputedTorqueModel,
    JointFrictionForce,
    ModelError,
    make_ur10_plant,
    ur10_urdf_text,
)
from cofc_drake.problem import OptimalControlProblem, state_bounds_of
from cofc_drake.solvers.solver import SolverOptions
from cofc_drake.visualization.playback import (
    GHOST_ALPHA,
    LEGEND_TAIL,
    Playback,
    PulseMarkers,
    framing_camera,
    run_colors,
    trajectory_source,
)
from cofc_drake.visualization.style import (
    PLAN_COLOR,
    PULSE_COLOR,
    controller_color,
    figure_legend,
    shade_pulses,
)

PI = np.pi
X_A = np.array([0.0, -4 / 9 * PI, 1 / 6 * PI, 1 / 2 * PI, 1 / 2 * PI, 0.0, *[0.0] * 6])
"""Pose A of the paper's Section V, with zero velocity."""
X_B = np.array([1 / 4 * PI, -7 / 36 * PI, 2 / 9 * PI, 1 / 3 * PI, 1 / 9 * PI, 1 / 6 * PI, *[0.0] * 6])
"""Pose B of Section V (our reading of the flattened text), with zero velocity."""
U_MAX = np.array([40.0, 35.0, 15.0, 5.0, 10.0, 5.0])
"""Bounds on the computed-torque control u [Nm], u_min = -U_MAX."""
W_U = 200.0 * np.eye(NUM_JOINTS)
W_X = {
    "AB": 100.0 * np.diag([2e6, 2e6, 2e6, 5e4, 100, 100, 20, 1, 1, 1, 1, 1]),
    "BA": 100.0 * np.diag([5e6, 3e6, 2e6, 5e4, 100, 100, 20, 1, 1, 1, 1, 1]),
}
"""Terminal weights Wx of (26) per sub-task."""
SUBTASKS = ("AB", "BA")


def _default_perturbations() -> list[Pulse]:
    """The perturbation torques of Section V [Nm]."""
    return [Pulse(0.48, 0.68, [10.0, 10.0, 10.0, 2.0, 2.0, 2.0]),
            Pulse(4.64, 4.84, [-10.0, -10.0, -10.0, -2.0, -2.0, -2.0])]


def _default_solver() -> SolverOptions:
    # One start, u = 0: from it both we and crocoddyl reach the same optimum (3397.2 for
    # A -> B), and each further coarse start costs about 0.7 s here.
    return SolverOptions(max_iterations=100, starts=["zero"], random_starts=0, coarsening=10,
                         coarse_iterations=300, initial_regularization=1e-3, relative_tolerance=1e-10,
                         extrapolation=False)


@dataclasses.dataclass
class ModelErrorDistribution:
    """How the simulated robot's `ModelError` is drawn (`ModelError.draw`).

    Attributes:
        exact_model: The robot equals the controller's model (no error drawn).
        seed: Seed of the draw.
        mass_spread: Links' masses and inertias off by up to +-this fraction (uniform).
        payload_mass: A tool payload the model does not know [kg].
        known_friction_fraction: The fraction of the joint friction the model knows.
    """

    exact_model: bool = False
    seed: int = 0
    mass_spread: float = 0.05
    payload_mass: float = 0.5
    known_friction_fraction: float = 0.5

    def __post_init__(self):
        check_field_types(self)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"model error seed must be an integer >= 0, got seed={self.seed!r}")
        for name in ("mass_spread", "payload_mass"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {name}={getattr(self, name)!r}")
        if not 0 <= self.known_friction_fraction <= 1:
            raise ValueError("known_friction_fraction must lie in [0, 1], "
                             f"got {self.known_friction_fraction!r}")

    def draw(self) -> ModelError | None:
        if self.exact_model:
            return None
        return ModelError.draw(int(self.seed), mass_spread=self.mass_spread, payload_mass=self.payload_mass,
                               known_friction_fraction=self.known_friction_fraction)


@dataclasses.dataclass
class Ur10Scenario:
    """Everything that defines the UR10 runs (times in seconds).

    Attributes:
        time_step: Control period and the solver's knot spacing.
        t_ab, t_ba: Sub-task durations T_AB, T_BA.
        cycles: Repetitions of A -> B -> A.
        plan_within_limits: The offline plans keep the URDF's joint position and velocity
            limits (`state_limits`, state bounds of the problems); False gives the paper's
            task (26) as it is, whose optimum exceeds wrist 1's velocity limit 2.3 times.
        limit_margin: The fraction of each limit's range the plan keeps clear on either side
            (`state_bounds_of`'s margin): the plan's velocity bounds are 98 % of the URDF's,
            so a plan on its bound does not trip the limit, and the feedback has room.
        model_error: The simulated robot's difference from the model.
        run: The run options: torque pulses on the robot's applied generalized force
            [Nm]; the offline solves (the proximal subproblem from u = 0); the robot's
            integration (error-controlled RK3, steps of at most the period); the online
            controllers (CII and RTI over 50 knots, each window's end costed by the
            cost-to-go (10) around the offline plan); the pulses a sweep draws per run
            (up to the paper's [10, 10, 10, 2, 2, 2] Nm in either direction, anywhere in
            three cycles).
    """

    time_step: float = 1e-3
    t_ab: float = 1.5
    t_ba: float = 3.0
    cycles: int = 3
    plan_within_limits: bool = True
    limit_margin: float = 0.01
    model_error: ModelErrorDistribution = dataclasses.field(default_factory=ModelErrorDistribution)
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
        perturbations=_default_perturbations(), solver=_default_solver(),
        simulator=SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=1e-3, accuracy=1e-6,
                                  use_error_control=True, target_realtime_rate=0.0,
                                  publish_every_time_step=False),
        # the paper's preparation (compiled, 0.3-0.5 ms at 50 knots): on this task it costs less
        # than CII's bounded one (one cycle: 171830 against 183933, both within the limits with
        # the feedback's rows, `cofc_drake.solvers.bounded_window`), which takes 5.7 ms in Python
        controllers=ControllerOptions(cii_horizon_knots=50, rti_horizon_knots=50,
                                      cii_bounded_preparation=False),
        sweep=PulseDistribution(count=2, start=[0.2, 12.0], duration=[0.1, 0.3], amplitude=[-10.0, 10.0],
                                scale=[1.0, 1.0, 1.0, 0.2, 0.2, 0.2])))

    def __post_init__(self):
        check_field_types(self)
        if isinstance(self.cycles, bool) or int(self.cycles) != self.cycles or self.cycles < 1:
            raise ValueError(f"cycles must be an integer >= 1, got cycles={self.cycles!r}")
        for name in ("time_step", "t_ab", "t_ba"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {name}={value!r}")
        if not 0 <= self.limit_margin < 0.5:
            raise ValueError(f"limit_margin must be in [0, 0.5), got limit_margin={self.limit_margin!r}")
        knots = round(self.duration / self.time_step)
        require_memory("cycles", self.cycles, plan_bytes(knots, 12, 6),
                       what=f"a plan of {knots:,} knots of the UR10 and its runs")

    @property
    def sequence(self) -> list[str]:
        """The sub-tasks in the order they run."""
        return list(SUBTASKS) * self.cycles

    @property
    def duration(self) -> float:
        return self.cycles * (self.t_ab + self.t_ba)

    def boundaries(self) -> np.ndarray:
        """End time of every sub-task in `sequence`."""
        return np.cumsum([self.t_ab if s == "AB" else self.t_ba for s in self.sequence])


def subtask_problem(name: str, scenario: Ur10Scenario) -> OptimalControlProblem:
    """Sub-problem (26) A -> B ("AB") or B -> A ("BA") on the controller's model (25).

    The cost is ||x(T) - x_target||^2_Wx + int ||u||^2_Wu dt; our costs carry a
    factor 1/2, hence the weights 2 Wx and 2 Wu. Semi-implicit Euler on 1 ms knots. With
    `Ur10Scenario.plan_within_limits` (the default) the URDF's joint limits bound x_1 .. x_N.
    """
    if name not in SUBTASKS:
        raise ValueError(f"sub-task must be one of {SUBTASKS}, got {name!r}")
    start, target, horizon = (X_A, X_B, scenario.t_ab) if name == "AB" else (X_B, X_A, scenario.t_ba)
    return OptimalControlProblem(
        ComputedTorqueModel(), x0=start, horizon=horizon, time_step=scenario.time_step,
        u_min=-U_MAX, u_max=U_MAX,
        terminal_cost=QuadraticTerminalCost(weight=2.0 * W_X[name], target=target),
        running_cost=QuadraticRunningCost(num_states=2 * NUM_JOINTS, num_inputs=NUM_JOINTS,
                                          input_weight=2.0 * W_U),
        integrator="semi_implicit_euler",
        **(dict(zip(("x_min", "x_max"), state_limits(margin=scenario.limit_margin), strict=True))
           if scenario.plan_within_limits else {}))


def shipped_plans_directory() -> pathlib.Path:
    """Where the package keeps the committed sub-task plans."""
    return pathlib.Path(str(importlib.resources.files("cofc_drake.diagrams") / "ur10_plans"))


def default_cache(directory=None) -> PlanCache:
    """The user's plan cache (default ``~/.cache/cofc-drake/plans``) with the shipped plans behind it."""
    return default_plan_cache(Ur10Case(), directory)


@functools.cache
def joint_limits() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position lower, position upper, velocity limit) of the URDF, each (6,)."""
    plant = make_ur10_plant()
    return (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits(),
            plant.GetVelocityUpperLimits())


def state_limits(margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The emulated safety limits as bounds on the state (12,): joint positions inside the
    URDF's limits, velocities inside +- its velocity limits (`testing.check_invariants`'s
    x_min, x_max; an `OptimalControlProblem`'s state bounds), each range shrunk by `margin`
    of it on either side (`state_bounds_of`)."""
    return state_bounds_of(make_ur10_plant(), margin=margin)


def first_limit_trip(t: np.ndarray, x: np.ndarray, *, kinds=("position", "velocity")) -> dict | None:
    """When and where the UR10's emulated safety limits (the URDF's joint position and
    velocity limits, or only the `kinds` named) are first exceeded along states x (K, 12)
    at times t, or None."""
    lower, upper, velocity = joint_limits()
    q, v = x[:, :NUM_JOINTS], x[:, NUM_JOINTS:]
    tripped = np.zeros(q.shape, dtype=bool)
    if "position" in kinds:
        tripped |= (q < lower) | (q > upper)
    if "velocity" in kinds:
        tripped |= np.abs(v) > velocity
    if not np.any(tripped):
        return None
    k = int(np.argmax(np.any(tripped, axis=1)))
    kind = "position" if np.any((q[k] < lower) | (q[k] > upper)) else "velocity"
    return {"time": float(t[k]), "joints": np.flatnonzero(tripped[k]).tolist(), "kind": kind,
            "value": float(np.max(np.abs(x[k, NUM_JOINTS:] if kind == "velocity" else x[k, :NUM_JOINTS])))}


def targets(scenario: Ur10Scenario) -> list[np.ndarray]:
    """The target state of every sub-task in `scenario.sequence`."""
    return [X_B if name == "AB" else X_A for name in scenario.sequence]


def subtask_errors(scenario: Ur10Scenario, log) -> tuple[list[float], list[float]]:
    """(joint-position error norm at the end of every sub-task [rad], its objective (26))
    along a run."""
    terminal, objective = [], []
    start = 0.0
    for i, (end, target) in enumerate(zip(scenario.boundaries(), targets(scenario), strict=True)):
        k_end = int(np.argmin(np.abs(log.t - end)))
        error = log.x[k_end] - target
        terminal.append(float(np.linalg.norm(error[:NUM_JOINTS])))
        knots = (log.t >= start - 1e-9) & (log.t < end - 1e-9)
        effort = float(scenario.time_step * np.sum(np.einsum("ki,ij,kj->k", log.u[knots], W_U, log.u[knots])))
        objective.append(float(error @ W_X[scenario.sequence[i]] @ error) + effort)
        start = end
    return terminal, objective


def make_ur10_diagram(scenario: Ur10Scenario, *, controller, perturbed: bool = True,
                      meshcat=None) -> Diagram:
    """Robot, friction, perturbation, compensation and `controller` (a system), with 1 kHz logs.

    Subsystems: ``ur10`` (the robot), ``compensation``, ``controller``,
    ``applied_forces``, ``perturbation``, ``friction`` (or ``no_friction``) and the
    loggers ``state_logger``, ``actuation_logger``, ``status_logger``,
    ``torque_logger``; exported outputs ``state``, ``actuation``, ``status``,
    ``torque``. With a Meshcat, the robot's geometry is drawn at 32 Hz.
    """
    builder = DiagramBuilder()
    error = scenario.model_error.draw()
    plant = make_ur10_plant(model_error=error, builder=builder if meshcat is not None else None)
    if meshcat is None:
        builder.AddSystem(plant)
    plant.set_name("ur10")
    compensation = builder.AddNamedSystem("compensation", ComputedTorqueCompensation(
        friction=None if error is None else error.known_friction))
    builder.AddNamedSystem("controller", controller)
    forces = builder.AddNamedSystem("applied_forces", Adder(2, NUM_JOINTS))
    pulses = scenario.run.perturbations if perturbed else []
    perturbation = builder.AddNamedSystem("perturbation", make_pulse_source(pulses, NUM_JOINTS))
    builder.Connect(perturbation.get_output_port(), forces.get_input_port(0))
    if error is not None:
        friction = builder.AddNamedSystem("friction", JointFrictionForce(error.friction))
        builder.Connect(plant.get_state_output_port(), friction.get_state_input_port())
        builder.Connect(friction.get_output_port(), forces.get_input_port(1))
    else:
        zero = builder.AddNamedSystem("no_friction", ConstantVectorSource(np.zeros(NUM_JOINTS)))
        builder.Connect(zero.get_output_port(), forces.get_input_port(1))
    builder.Connect(forces.get_output_port(), plant.get_applied_generalized_force_input_port())
    builder.Connect(plant.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(plant.get_state_output_port(), compensation.get_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), compensation.get_control_input_port())
    builder.Connect(compensation.get_torque_output_port(), plant.get_actuation_input_port())
    add_loggers(builder, period=scenario.time_step, state=plant.get_state_output_port(),
                actuation=controller.get_actuation_output_port(),
                status=controller.get_status_output_port(),
                torque=compensation.get_torque_output_port())
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, builder.GetSubsystemByName("scene_graph"), meshcat,
                                       MeshcatVisualizerParams(publish_period=1 / 32))
    diagram = builder.Build()
    diagram.set_name("ur10_experiment")
    return diagram


class Ur10Case(Case):
    """The UR10 experiment of Section V: A -> B -> A (27) on a robot that differs from the model."""

    name = "ur10"
    scenario_type = Ur10Scenario
    controllers = ("feedforward", "ci", "saturated_lqr", "cii", "riccati_cqp", "rti",
                   "offline_gated_feedback")
    default_controllers = ("feedforward", "ci", "saturated_lqr")
    """Fig. 3's responses. CII (50 knots re-optimised every 1 ms step: the three cycles
    take 11 s here, 1.2x real time) and the others are asked for by name."""
    slow_controllers = ("cii", "rti")
    sweep_controllers = ("feedforward", "ci", "saturated_lqr")
    labels = {"feedforward": "feed-forward", "ci": "CI (17)-(18)", "saturated_lqr": "saturated LQR (28)",
              "cii": "CII (19)-(21), capped", "riccati_cqp": "Riccati cQP (37)",
              "rti": "RTI-MPC (29), nT = 50", "offline_gated_feedback": "gated offline FB [6]"}
    figure_name = "fig3.png"
    cost_name = "objective (26), summed / the plan's"
    task_error_name = "largest |q(T) - q*| [rad]"
    success_threshold = 0.1
    table1_horizons = (5, 10, 20, 50, 100, 200)
    in_table1 = True
    closed_loop_controllers = ("feedforward", "ci", "riccati_cqp", "saturated_lqr", "cii", "rti")
    closed_loop_fields = ("model_error",)
    plant_name = "ur10"
    signals = ("torque",)
    plan_cache = True
    appendix_knots = (700, 1300)
    shorthands = (Shorthand("cycles", "cycles", int, "A -> B -> A cycles (default 3)"),
                  Shorthand("model-error-seed", "model_error.seed", int,
                            "seed of the robot's model error (default 0)"),
                  Shorthand("perfect-model", "model_error.exact_model", bool, "the robot equal to the model"))

    # the model
    def problems(self, scenario: Ur10Scenario):
        return {name: subtask_problem(name, scenario) for name in SUBTASKS}

    def plan_sequence(self, scenario: Ur10Scenario) -> list[str]:
        return scenario.sequence

    def duration(self, scenario: Ur10Scenario) -> float:
        return scenario.duration

    def make_diagram(self, scenario: Ur10Scenario, *, controller, perturbed: bool = True,
                     meshcat=None) -> Diagram:
        return make_ur10_diagram(scenario, controller=controller, perturbed=perturbed, meshcat=meshcat)

    def shipped_plans(self) -> pathlib.Path:
        return shipped_plans_directory()

    def draw(self, scenario: Ur10Scenario, rng: np.random.Generator):
        """A drawn model-error seed (the distribution's spreads kept)."""
        error_seed = int(rng.integers(0, 2**31 - 1))
        return ({"model_error": dataclasses.replace(scenario.model_error, seed=error_seed)},
                {"model_error_seed": error_seed})

    # evaluation
    def baseline_cost(self, experiment: Experiment) -> float:
        """The plans' own objective (26), summed over the cycles."""
        return float(experiment.scenario.cycles * sum(s.cost for s in experiment.solutions.values()))

    def cost(self, experiment: Experiment, log: RunLog) -> float:
        """The objective (26) of every sub-task, summed."""
        return float(sum(subtask_errors(experiment.scenario, log)[1]))

    def task_error(self, experiment: Experiment, log: RunLog) -> float:
        return float(max(subtask_errors(experiment.scenario, log)[0]))

    def figures(self, experiment: Experiment, log: RunLog) -> dict:
        """Per sub-task: the joint error at its end and its objective (26); the time at a
        bound, the first limit trips and the real-time factor."""
        s = experiment.scenario
        terminal, objective = subtask_errors(s, log)
        controlled = log.t < s.duration - 1e-9
        at_bound = np.any(np.abs(log.u[controlled]) >= U_MAX * (1 - 1e-9), axis=1)
        return {
            "terminal_errors": terminal,
            "objective": objective,
            "saturated_fraction": float(np.mean(at_bound)),
            "limit_trip": first_limit_trip(log.t, log.x),
            "position_limit_trip": first_limit_trip(log.t, log.x, kinds=("position",)),
            "velocity_limit_exceeded_fraction": float(np.mean(np.any(
                np.abs(log.x[:, NUM_JOINTS:]) > joint_limits()[2], axis=1))),
            "max_abs_u_over_bound": float(np.max(np.abs(log.u) / U_MAX)),
            "real_time_factor": s.duration / log.wall_seconds,
        }

    def plan_summary(self, experiment: Experiment) -> dict:
        plan = experiment.plan.solution
        return {"limit_trip": first_limit_trip(plan.t, plan.x),
                "velocity_limit_exceeded_fraction": float(np.mean(np.any(
                    np.abs(plan.x[:, NUM_JOINTS:]) > joint_limits()[2], axis=1))),
                "max_abs_velocity": np.abs(plan.x[:, NUM_JOINTS:]).max(axis=0).tolist()}

    # report
    def format_table(self, experiment: Experiment, results: dict) -> str:
        s = experiment.scenario
        lines = []
        for name, entry in results["responses"].items():
            lines.append(f"{self.label(name)}:")
            lines.append(f"  {'sub-task':<10}{'end [s]':>9}{'|q(T)-q*| [rad]':>18}{'objective (26)':>16}")
            for i, (task, end) in enumerate(zip(s.sequence, s.boundaries(), strict=True)):
                lines.append(f"  {task:<10}{end:>9.2f}{entry['terminal_errors'][i]:>18.4g}"
                             f"{entry['objective'][i]:>16.5g}")
            trip = entry["limit_trip"]
            trip_text = ("none" if trip is None else
                         f"{trip['kind']} limit at t = {trip['time']:.3f} s, joints "
                         + ", ".join(JOINT_NAMES[j] for j in trip["joints"]))
            position = entry["position_limit_trip"]
            position_text = "none" if position is None else f"t = {position['time']:.3f} s"
            lines.append(f"  saturated {100 * entry['saturated_fraction']:.1f} % of the time; "
                         f"max |u|/u_max {entry['max_abs_u_over_bound']:.3f}; "
                         f"{entry['real_time_factor']:.1f}x real time")
            lines.append(f"  first limit trip: {trip_text}; first position-limit trip: {position_text}; "
                         f"over a velocity limit {100 * entry['velocity_limit_exceeded_fraction']:.1f} % "
                         "of the time")
        trip = results["plan"]["limit_trip"]
        if trip is not None:
            joints = ", ".join(JOINT_NAMES[j] for j in trip["joints"])
            lines.append(f"note: the offline plan itself exceeds the {trip['kind']} limit at t = "
                         f"{trip['time']:.3f} s (joints {joints}), so every response trips it")
        return "\n".join(lines)

    def plot(self, experiment: Experiment, logs: dict[str, RunLog], path: pathlib.Path) -> pathlib.Path:
        """Fig. 3-style: joint angles (with the plan) and controls u (with bounds) of every response."""
        s = experiment.scenario
        fig = Figure(figsize=(13, 12), constrained_layout=True)
        axes = fig.subplots(6, 2, sharex=True)
        plan = experiment.plan.solution
        lower, upper, _ = joint_limits()
        colors = {name: controller_color(name, i) for i, name in enumerate(logs)}  # as in the replay
        pulse = None
        for j in range(NUM_JOINTS):
            ax_q, ax_u = axes[j]
            ax_q.plot(plan.t, plan.x[:, j], color=PLAN_COLOR, alpha=0.6, lw=2.5, label="plan (optimum)")
            for name, log in logs.items():
                ax_q.plot(log.t, log.x[:, j], color=colors[name], lw=1.0, label=self.label(name))
                # the logger samples u at t_k before the update at t_k: sample k holds u_{k-1}
                ax_u.step(log.t, log.u[:, j], where="pre", color=colors[name], lw=0.8)
            ax_u.axhline(U_MAX[j], color="k", ls="--", lw=0.8, label="input bound")
            ax_u.axhline(-U_MAX[j], color="k", ls="--", lw=0.8)
            span = np.ptp(plan.x[:, j])
            low, high = plan.x[:, j].min() - 0.5 * span - 0.1, plan.x[:, j].max() + 0.5 * span + 0.1
            ax_q.set_ylim(max(low, lower[j]), min(high, upper[j]))
            ax_q.set_ylabel(f"q{j + 1} [rad]")
            ax_u.set_ylabel(f"u{j + 1} [Nm]")
            pulse = shade_pulses((ax_q, ax_u), experiment.run.perturbations, end=experiment.duration)
            for end in s.boundaries()[:-1]:
                for ax in (ax_q, ax_u):
                    ax.axvline(end, color="0.8", lw=0.6)
        axes[0, 0].set_xlim(0.0, experiment.duration)
        figure_legend(fig, [axes[0, 0], axes[0, 1]], pulse, loc="outside upper center", ncol=4)
        axes[0, 0].set_title("joint angles (grey lines: sub-task ends)")
        axes[0, 1].set_title("computed-torque control u")
        axes[-1, 0].set_xlabel("t [s]")
        axes[-1, 1].set_xlabel("t [s]")
        save_figure(fig, path)
        return path

    def replay_camera(self, experiment: Experiment):
        return [2.0, -2.4, 1.4], [0.0, 0.0, 0.5]

    def make_playback(self, experiment: Experiment, meshcat, logs: dict[str, RunLog]) -> Playback:
        """The robots side by side, left to right in the order of `logs` and of the legend,
        each tinted in its controller's colour and labelled, with the plan as an orange
        ghost on the same base, and a red sphere on every link a pulse pushes while it
        pushes; the camera frames them."""
        builder = DiagramBuilder()
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        plant = MultibodyPlant(0.0)  # kinematics only: it is not in the diagram, nothing integrates it
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        spacing, legend, windows, columns, labels = 1.8, [], [], [], []
        plan = experiment.plan.solution
        for i, ((name, log), tint) in enumerate(zip(logs.items(), run_colors(logs), strict=True)):
            base = RigidTransform([0.0, i * spacing, 0.0])
            for model_name, color, alpha, times, states in (
                    (name, tint, 1.0, log.t, log.x),
                    (f"{name}_plan", PLAN_COLOR, GHOST_ALPHA, plan.t, plan.x)):
                (model,) = Parser(plant).AddModelsFromString(
                    ur10_urdf_text(model_name=model_name, tint=color, alpha=alpha), "urdf")
                plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", model), base)
                columns.append((model, times, states[:, :NUM_JOINTS]))
            for pulse in experiment.run.perturbations:
                for joint, amplitude in enumerate(pulse.amplitude):
                    if amplitude != 0.0:
                        path = f"/drake/visualizer/{name}/{JOINT_NAMES[joint]}_link/push"
                        windows.append((path, pulse.start, pulse.stop))
            legend.append((self.label(name), tint, 1.0))
            labels.append((self.label(name), tint, [0.0, i * spacing, 1.45]))
        plant.Finalize()
        # one position trajectory for the whole plant, on the runs' knots
        times = logs[next(iter(logs))].t
        positions = np.zeros((len(times), plant.num_positions()))
        for model, t, q in columns:
            index = np.zeros(plant.num_positions())
            plant.SetPositionsInArray(model, np.arange(1, NUM_JOINTS + 1, dtype=float), index)
            slots = np.argsort(index)[-NUM_JOINTS:]  # the model's slots, in its own order
            for j in range(NUM_JOINTS):
                positions[:, slots[j]] = np.interp(times, t, q[:, j])
        source = builder.AddSystem(trajectory_source(times, positions))
        to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
        builder.Connect(source.get_output_port(), to_pose.get_input_port())
        builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, MeshcatVisualizerParams(
            publish_period=1 / 32, delete_on_initialization_event=False))
        for path in {path for path, _, _ in windows}:
            meshcat.SetObject(path, Sphere(0.09), Rgba(*PULSE_COLOR, 0.9))
            meshcat.SetProperty(path, "visible", False)
        builder.AddSystem(PulseMarkers(meshcat, windows=windows))
        legend += LEGEND_TAIL
        # the arms reach about 1.2 m from their bases, at A and B in front (+x) of them
        camera = framing_camera([-0.2, -0.5, 0.0], [0.6, (len(logs) - 1) * spacing + 0.5, 1.35],
                                direction=[1.0, -0.1, 0.3], fill=0.95)
        return Playback(builder.Build(), experiment.duration, legend, camera, labels=labels, keep=[plant])
