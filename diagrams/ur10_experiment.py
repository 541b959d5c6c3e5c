"""The UR10 experiment of Section V (Fig. 3) in simulation: problems, diagram and runner.

The simulated robot is a continuous-time MultibodyPlant of ``models/ur10/ur10.urdf``
with a seeded `ModelError` (link masses and inertias, a tool payload, joint
friction the model only half knows), integrated by error-controlled RK3 with
steps of at most the control period. Its torque is the computed-torque
compensation (25) of the controller's *nominal* model, tau = u + C + G + F_known,
plus the true friction and the perturbation torques on the applied generalized
force port. The controllers see the robot's exact state at 1 kHz.

The composite task (27) plays the sub-task solutions A -> B, B -> A for
`cycles` cycles as one plan (`concatenate_solutions`), so that at each boundary
the controller switches to the next sub-task's plan and coefficients.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput
from tqdm.auto import tqdm

from cofc_drake.controllers import (
    ConstrainedFeedbackController,
    FeedforwardController,
    RiccatiCoefficients,
    RiccatiConstrainedFeedbackController,
    SaturatedLinearFeedbackController,
    ScheduledRealTimeIterationController,
    ScheduledUpdatedController,
    riccati_coefficients,
    status_columns,
)
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.perturbations import Pulse, make_pulse_source
from cofc_drake.plan_cache import PlanCache
from cofc_drake.plants.ur10 import (
    NUM_JOINTS,
    ComputedTorqueCompensation,
    ComputedTorqueModel,
    JointFrictionForce,
    ModelError,
    make_ur10_plant,
)
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution, concatenate_solutions
from cofc_drake.solver import SolverOptions, SuccessiveApproximationSolver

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

CONTROLLERS = ("feedforward", "ci", "saturated_lqr", "cii", "riccati_cqp", "rti")
"""Responses the diagram can be built with."""
DEFAULT_CONTROLLERS = ("feedforward", "ci", "saturated_lqr")
"""Those run by default; CII re-optimises 50 knots every 1 ms step and runs about 20x
slower than real time here, so it is asked for by name."""

DEFAULT_PERTURBATIONS = (
    Pulse(0.48, 0.68, (10.0, 10.0, 10.0, 2.0, 2.0, 2.0)),
    Pulse(4.64, 4.84, (-10.0, -10.0, -10.0, -2.0, -2.0, -2.0)),
)
"""The perturbation torques of Section V [Nm]."""


@dataclasses.dataclass(frozen=True)
class Ur10Config:
    """Everything that defines the UR10 runs (times in seconds).

    Attributes:
        time_step: Control period and the solver's knot spacing.
        t_ab, t_ba: Sub-task durations T_AB, T_BA.
        cycles: Repetitions of A -> B -> A.
        model_error_seed: Seed of `ModelError.draw` (the project's default error:
            links +-5 %, a 0.5 kg payload, friction known at half); None for a
            robot equal to the model.
        mass_spread, payload_mass, known_friction_fraction: The model error's
            distribution (`ModelError.draw`).
        perturbations: Torque pulses on the robot's applied generalized force.
        max_iterations, coarsening, coarse_iterations: Solver settings of the
            offline solves (`SolverOptions`, the default proximal subproblem from u = 0).
        accuracy: Simulator integration accuracy (RK3, error-controlled).
        cii_horizon_knots: CII's cap on the re-optimised horizon (knots); the cap's
            end is costed by the cost-to-go (10) around the offline plan.
        cii_iterations: CII's solver iterations per step (the paper's sweep (14)).
        cii_mode: "deterministic" or "realtime" (preparation on a worker thread with a
            deadline of one control period; see `UpdatedConstrainedFeedbackController`).
        rti_horizon_knots: RTI-MPC's window nT (knots), ending with the same cost-to-go.
    """

    time_step: float = 1e-3
    t_ab: float = 1.5
    t_ba: float = 3.0
    cycles: int = 3
    model_error_seed: int | None = 0
    mass_spread: float = 0.05
    payload_mass: float = 0.5
    known_friction_fraction: float = 0.5
    perturbations: tuple[Pulse, ...] = DEFAULT_PERTURBATIONS
    max_iterations: int = 100
    coarsening: int = 10
    coarse_iterations: int = 300
    accuracy: float = 1e-6
    cii_horizon_knots: int = 50
    cii_iterations: int = 1
    cii_mode: str = "deterministic"
    rti_horizon_knots: int = 50

    def __post_init__(self):
        if self.cycles < 1:
            raise ValueError(f"cycles must be >= 1, got {self.cycles!r}")
        for name in ("time_step", "t_ab", "t_ba", "accuracy"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")

    @property
    def model_error(self) -> ModelError | None:
        if self.model_error_seed is None:
            return None
        return ModelError.draw(self.model_error_seed, mass_spread=self.mass_spread,
                               payload_mass=self.payload_mass,
                               known_friction_fraction=self.known_friction_fraction)

    @property
    def sequence(self) -> list[str]:
        """The sub-tasks in the order they run."""
        return list(SUBTASKS) * self.cycles

    @property
    def duration(self) -> float:
        return self.cycles * (self.t_ab + self.t_ba)

    def boundaries(self) -> np.ndarray:
        """End time of every sub-task in `sequence`."""
        lengths = [self.t_ab if s == "AB" else self.t_ba for s in self.sequence]
        return np.cumsum(lengths)

    def solver_options(self) -> SolverOptions:
        # One start, u = 0: from it both we and crocoddyl reach the same optimum (3397.2
        # for A -> B), and each further coarse start costs about 0.7 s here.
        return SolverOptions(max_iterations=self.max_iterations, starts=("zero",), random_starts=0,
                             coarsening=self.coarsening, coarse_iterations=self.coarse_iterations,
                             initial_regularization=1e-3, relative_tolerance=1e-10,
                             extrapolation=False)


def subtask_problem(name: str, config: Ur10Config) -> OptimalControlProblem:
    """Sub-problem (26) A -> B ("AB") or B -> A ("BA") on the controller's model (25).

    The cost is ||x(T) - x_target||^2_Wx + int ||u||^2_Wu dt; our costs carry a
    factor 1/2, hence the weights 2 Wx and 2 Wu. Semi-implicit Euler on 1 ms knots.
    """
    if name not in SUBTASKS:
        raise ValueError(f"sub-task must be one of {SUBTASKS}, got {name!r}")
    start, target, horizon = (X_A, X_B, config.t_ab) if name == "AB" else (X_B, X_A, config.t_ba)
    return OptimalControlProblem(
        ComputedTorqueModel(), x0=start, horizon=horizon, time_step=config.time_step,
        u_min=-U_MAX, u_max=U_MAX,
        terminal_cost=QuadraticTerminalCost(weight=2.0 * W_X[name], target=target),
        running_cost=QuadraticRunningCost(num_states=2 * NUM_JOINTS, num_inputs=NUM_JOINTS,
                                          input_weight=2.0 * W_U),
        integrator="semi_implicit_euler")


def shipped_plans_directory():
    """Where the package keeps the committed sub-task plans."""
    import importlib.resources

    return importlib.resources.files("cofc_drake.diagrams") / "ur10_plans"


def solve_subtasks(config: Ur10Config, *, cache: PlanCache | None = None,
                   progress: bool = False) -> dict[str, tuple[SuccessiveApproximationSolver, Solution, bool]]:
    """{name: (solver, solution, came_from_cache)} for both sub-tasks."""
    out = {}
    for name in SUBTASKS:
        solver = SuccessiveApproximationSolver(subtask_problem(name, config), config.solver_options())
        if cache is None:
            out[name] = (solver, solver.solve(progress=progress), False)
        else:
            solution, cached = cache.get_or_solve(f"ur10_{name}", solver, progress=progress)
            out[name] = (solver, solution, cached)
    return out


@dataclasses.dataclass
class Schedule:
    """The composite plan (27), its Riccati coefficients, and where each sub-task ends."""

    solution: Solution
    riccati: object  # RiccatiCoefficients of (35)-(37) and the gains of (28), like the plan
    boundaries: np.ndarray
    targets: list[np.ndarray]
    segments: list  # (problem, solution) per sub-task in the order they run


def make_schedule(config: Ur10Config, solved) -> Schedule:
    parts, targets, segments, riccati = [], [], [], []
    coefficients = {name: riccati_coefficients(solver.problem, solution,
                                               min_eigenvalue=solver.options.min_eigenvalue)
                    for name, (solver, solution, _) in solved.items()}
    for name in config.sequence:
        solution = solved[name][1]
        parts.append(solution)
        riccati.append(coefficients[name])
        targets.append(X_B if name == "AB" else X_A)
        segments.append((solved[name][0].problem, solution))
    last = len(riccati) - 1
    joined = RiccatiCoefficients(
        R_hat=np.concatenate([c.R_hat[:-1] if i < last else c.R_hat for i, c in enumerate(riccati)]),
        r_hat=np.concatenate([c.r_hat[:-1] if i < last else c.r_hat for i, c in enumerate(riccati)]),
        **{key: np.concatenate([getattr(c, key) for c in riccati])
           for key in ("hessian", "feedback_gain", "gradient", "gains")})
    return Schedule(concatenate_solutions(parts), joined, config.boundaries(), targets, segments)


def make_controller(name: str, schedule: Schedule, config: Ur10Config | None = None):
    if name == "feedforward":
        return FeedforwardController(schedule.solution)
    if name == "ci":
        return ConstrainedFeedbackController(schedule.solution)
    if name == "saturated_lqr":
        return SaturatedLinearFeedbackController(schedule.solution, schedule.riccati.gains)
    if name == "riccati_cqp":
        return RiccatiConstrainedFeedbackController(schedule.solution, schedule.riccati)
    if name == "rti":
        config = config or Ur10Config()
        return ScheduledRealTimeIterationController(schedule.segments,
                                                    horizon_knots=config.rti_horizon_knots)
    if name == "cii":
        config = config or Ur10Config()
        return ScheduledUpdatedController(schedule.segments, iterations=config.cii_iterations,
                                          max_horizon_knots=config.cii_horizon_knots,
                                          mode=config.cii_mode)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")


@dataclasses.dataclass
class Ur10Handles:
    diagram: object
    plant: object
    controller: object
    state_log: object
    control_log: object
    torque_log: object
    status_log: object


def make_ur10_diagram(config: Ur10Config, controller, *, meshcat=None) -> Ur10Handles:
    """Robot, friction, perturbation, compensation and `controller`, with 1 kHz logs."""
    builder = DiagramBuilder()
    error = config.model_error
    plant = make_ur10_plant(model_error=error, builder=builder if meshcat is not None else None)
    if meshcat is None:
        builder.AddSystem(plant)
    plant.set_name("ur10")
    compensation = builder.AddNamedSystem("compensation", ComputedTorqueCompensation(
        friction=None if error is None else error.known_friction))
    builder.AddNamedSystem("controller", controller)
    forces = builder.AddNamedSystem("applied_forces", Adder(2, NUM_JOINTS))
    perturbation = builder.AddNamedSystem("perturbation",
                                          make_pulse_source(config.perturbations, NUM_JOINTS))
    builder.Connect(perturbation.get_output_port(), forces.get_input_port(0))
    if error is not None:
        friction = builder.AddNamedSystem("friction", JointFrictionForce(error.friction))
        builder.Connect(plant.get_state_output_port(), friction.get_state_input_port())
        builder.Connect(friction.get_output_port(), forces.get_input_port(1))
    else:
        from pydrake.systems.primitives import ConstantVectorSource

        zero = builder.AddNamedSystem("no_friction", ConstantVectorSource(np.zeros(NUM_JOINTS)))
        builder.Connect(zero.get_output_port(), forces.get_input_port(1))
    builder.Connect(forces.get_output_port(), plant.get_applied_generalized_force_input_port())
    builder.Connect(plant.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(plant.get_state_output_port(), compensation.get_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), compensation.get_control_input_port())
    builder.Connect(compensation.get_torque_output_port(), plant.get_actuation_input_port())
    h = config.time_step
    state_log = LogVectorOutput(plant.get_state_output_port(), builder, h)
    control_log = LogVectorOutput(controller.get_actuation_output_port(), builder, h)
    torque_log = LogVectorOutput(compensation.get_torque_output_port(), builder, h)
    status_log = LogVectorOutput(controller.get_status_output_port(), builder, h)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        MeshcatVisualizer.AddToBuilder(builder, builder.GetSubsystemByName("scene_graph"), meshcat,
                                       MeshcatVisualizerParams(publish_period=1 / 32))
    diagram = builder.Build()
    diagram.set_name("ur10_experiment")
    return Ur10Handles(diagram, plant, controller, state_log, control_log, torque_log, status_log)


@dataclasses.dataclass
class Ur10Run:
    """Logs of one response at the control period (t_0 .. t_end)."""

    name: str
    t: np.ndarray
    x: np.ndarray  # (K, 12) robot state
    u: np.ndarray  # (K, 6) controller output
    tau: np.ndarray  # (K, 6) torque sent to the robot
    status: np.ndarray  # (K, 4)
    wall_seconds: float
    preparation_seconds: list = dataclasses.field(default_factory=list)  # CII only


def simulate(config: Ur10Config, schedule: Schedule, controller_name: str, *, meshcat=None,
             progress: bool = False, realtime: bool = False) -> Ur10Run:
    """Runs one response over the whole composite task from x_A (`realtime`: paced to
    wall-clock time)."""
    handles = make_ur10_diagram(config, make_controller(controller_name, schedule, config),
                                meshcat=meshcat)
    simulator = Simulator(handles.diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta3",
                                         max_step_size=config.time_step,
                                         accuracy=config.accuracy, use_error_control=True,
                                         target_realtime_rate=0.0, publish_every_time_step=False),
                         simulator)
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    handles.plant.SetPositionsAndVelocities(handles.plant.GetMyMutableContextFromRoot(context), X_A)
    simulator.Initialize()
    end = config.duration
    chunks = max(1, int(round(end / 0.1)))
    bar = tqdm(total=chunks, desc=f"simulate {controller_name}", disable=not progress, leave=False)
    start = time.perf_counter()
    try:
        for i in range(1, chunks + 1):
            simulator.AdvanceTo(end * i / chunks)
            bar.update(1)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    logs = [log.FindLog(context) for log in
            (handles.state_log, handles.control_log, handles.torque_log, handles.status_log)]
    t = logs[0].sample_times()
    return Ur10Run(controller_name, t, logs[0].data().T, logs[1].data().T, logs[2].data().T,
                   logs[3].data().T, wall,
                   list(getattr(handles.controller, "preparation_seconds", [])))


def joint_limits():
    """(position lower, position upper, velocity limit) of the URDF, each (6,)."""
    plant = make_ur10_plant()
    return (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits(),
            plant.GetVelocityUpperLimits())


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


def summarize(run: Ur10Run, config: Ur10Config, schedule: Schedule) -> dict:
    """The per-response figures of `results.json`."""
    h = config.time_step
    boundaries = schedule.boundaries
    terminal, objective = [], []
    start = 0.0
    for i, (end, target) in enumerate(zip(boundaries, schedule.targets, strict=True)):
        k_end = int(np.argmin(np.abs(run.t - end)))
        error = run.x[k_end] - target
        terminal.append(float(np.linalg.norm(error[:NUM_JOINTS])))
        name = config.sequence[i]
        knots = (run.t >= start - 1e-9) & (run.t < end - 1e-9)
        effort = float(h * np.sum(np.einsum("ki,ij,kj->k", run.u[knots], W_U, run.u[knots])))
        objective.append(float(error @ W_X[name] @ error) + effort)
        start = end
    controlled = run.t < config.duration - 1e-9
    at_bound = np.any(np.abs(run.u[controlled]) >= U_MAX * (1 - 1e-9), axis=1)
    trip = first_limit_trip(run.t, run.x)
    position_trip = first_limit_trip(run.t, run.x, kinds=("position",))
    return {
        "terminal_errors": terminal,
        "terminal_errors_units": "rad, norm of the joint-position error at the end of each sub-task",
        "objective": objective,
        "saturated_fraction": float(np.mean(at_bound)),
        "limit_trip_time": None if trip is None else trip["time"],
        "limit_trip": trip,
        "position_limit_trip": position_trip,
        "velocity_limit_exceeded_fraction": float(np.mean(np.any(
            np.abs(run.x[:, NUM_JOINTS:]) > joint_limits()[2], axis=1))),
        "max_abs_u_over_bound": float(np.max(np.abs(run.u) / U_MAX)),
        "fallbacks": int(np.sum(status_columns(run.status).fallback > 0)),
        "real_time_factor": config.duration / run.wall_seconds,
    }
