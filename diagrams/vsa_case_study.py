"""The case study of Section IV (Fig. 2): diagrams for each response and the runner."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from tqdm.auto import tqdm

from cofc_drake.controllers import (
    AnalyticStiffnessLaw,
    ConstrainedFeedbackController,
    FeedforwardController,
    GatedLinearFeedbackController,
    RealTimeIterationController,
    RiccatiConstrainedFeedbackController,
    SaturatedLinearFeedbackController,
    UpdatedConstrainedFeedbackController,
    riccati_coefficients,
)
from cofc_drake.dynamics import simulator_config_for
from cofc_drake.perturbations import Pulse, make_pulse_source
from cofc_drake.plants.variable_stiffness_joint import (
    VariableStiffnessJoint,
    VariableStiffnessJointParams,
    make_variable_stiffness_problem,
    mechanical_energy,
)
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution
from cofc_drake.solver import SolverOptions, SuccessiveApproximationSolver

CONTROLLERS = ("feedforward", "offline_gated_feedback", "analytic_law", "ci", "cii",
               "saturated_lqr", "riccati_cqp", "rti")
"""Controllers the Fig. 2 diagram can be built with (the last three are the comparisons of
Sections VI-VII: (28) with Riccati gains, the cQP (37), RTI-MPC (29))."""

RESPONSES = ("feedforward", "offline_gated_feedback", "analytic_law", "ci", "cii",
             "baseline_unperturbed")
"""The six responses of Fig. 2, in the paper's order."""


@dataclasses.dataclass
class VsaCaseStudyConfig:
    """Everything that defines the case-study runs.

    The paper does not print beta, kmin, eps, alpha, T or x0; these defaults are
    the project's. Times in seconds.
    """

    beta: float = 0.05
    kmin: float = 1.0
    eps: float = 0.5
    alpha: float = 5.0
    x0: tuple[float, ...] = (0.6, 0.0, 0.0, 0.0)
    horizon: float = 10.0
    time_step: float = 0.01
    u_min: float = 0.0
    u_max: float = 1.0
    perturbations: tuple[Pulse, ...] = (Pulse(1.0, 1.45, (-0.12,)), Pulse(7.0, 7.45, (-0.2,)))
    max_iterations: int = 300
    min_eigenvalue: float = 3e-5
    cii_iterations: int = 1
    cii_max_horizon_knots: int | None = None
    cii_mode: str = "deterministic"
    rti_horizon_knots: int | None = 50
    random_seed: int = 0

    @property
    def params(self) -> VariableStiffnessJointParams:
        return VariableStiffnessJointParams(self.beta, self.kmin, self.eps, self.alpha)

    def solver_options(self) -> SolverOptions:
        return SolverOptions(max_iterations=self.max_iterations, min_eigenvalue=self.min_eigenvalue)

    def make_problem(self):
        """Returns (plant, problem) for this configuration."""
        return make_variable_stiffness_problem(
            params=self.params, x0=self.x0, horizon=self.horizon, time_step=self.time_step,
            u_min=self.u_min, u_max=self.u_max)


def make_controller(name: str, *, problem: OptimalControlProblem, solution: Solution,
                    config: VsaCaseStudyConfig):
    """The controller system for one of `CONTROLLERS`."""
    if name == "feedforward":
        return FeedforwardController(solution)
    if name == "offline_gated_feedback":
        return GatedLinearFeedbackController(solution)
    if name == "analytic_law":
        return AnalyticStiffnessLaw(time_step=config.time_step, u_min=config.u_min,
                                    u_max=config.u_max)
    if name == "ci":
        return ConstrainedFeedbackController(solution)
    if name == "cii":
        return UpdatedConstrainedFeedbackController(
            problem, solution, iterations=config.cii_iterations, options=config.solver_options(),
            max_horizon_knots=config.cii_max_horizon_knots, mode=config.cii_mode)
    if name in ("saturated_lqr", "riccati_cqp"):
        riccati = riccati_coefficients(problem, solution, min_eigenvalue=config.min_eigenvalue)
        if name == "saturated_lqr":
            return SaturatedLinearFeedbackController(solution, riccati.gains)
        return RiccatiConstrainedFeedbackController(solution, riccati)
    if name == "rti":
        return RealTimeIterationController(problem, solution, horizon_knots=config.rti_horizon_knots)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got controller={name!r}")


def make_vsa_diagram(config: VsaCaseStudyConfig, *, controller: str, solution: Solution,
                     problem: OptimalControlProblem | None = None, perturbed: bool = True,
                     meshcat=None) -> Diagram:
    """The Fig. 2 loop: plant <- controller <- plant state, perturbation into the plant.

    Subsystems are named ``plant``, ``controller``, ``perturbation`` and
    ``state_logger``, ``actuation_logger``, ``status_logger``; the diagram exports
    ``state``, ``actuation`` and ``status``. With a Meshcat, a joint visualiser
    named ``visualizer`` is added.
    """
    if problem is None:
        _, problem = config.make_problem()
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", VariableStiffnessJoint(params=config.params))
    ctrl = builder.AddNamedSystem(
        "controller", make_controller(controller, problem=problem, solution=solution, config=config))
    builder.Connect(plant.get_state_output_port(), ctrl.get_estimated_state_input_port())
    builder.Connect(ctrl.get_actuation_output_port(), plant.get_actuator_position_input_port())
    if perturbed and config.perturbations:
        source = builder.AddNamedSystem("perturbation", make_pulse_source(config.perturbations, 1))
        builder.Connect(source.get_output_port(), plant.get_perturbation_input_port())
    for name, port in (("state", plant.get_state_output_port()),
                       ("actuation", ctrl.get_actuation_output_port()),
                       ("status", ctrl.get_status_output_port())):
        logger = LogVectorOutput(port, builder, publish_period=config.time_step)
        logger.set_name(f"{name}_logger")
        builder.ExportOutput(port, name)
    if meshcat is not None:
        from cofc_drake.visualization.vsa_meshcat import VariableStiffnessJointVisualizer

        viz = builder.AddNamedSystem("visualizer", VariableStiffnessJointVisualizer(meshcat=meshcat))
        builder.Connect(plant.get_state_output_port(), viz.get_state_input_port())
    diagram = builder.Build()
    diagram.set_name(f"vsa_{controller}")
    return diagram


@dataclasses.dataclass
class ResponseLog:
    """Logged signals of one closed-loop run, sampled at the control period."""

    t: np.ndarray
    x: np.ndarray  # (K, 4)
    u: np.ndarray  # (K, 1)
    status: np.ndarray  # (K, 4)
    cost: float
    wall_time: float


def simulate_vsa(diagram: Diagram, config: VsaCaseStudyConfig, *, realtime: bool = False) -> ResponseLog:
    """Runs `diagram` over [0, T] (error-controlled RK5, steps of at most the control period);
    `realtime` paces the simulator to wall-clock time (target real-time rate 1)."""
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config_for(config.time_step), simulator)
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    diagram.GetMutableSubsystemContext(plant, context).SetContinuousState(np.asarray(config.x0))
    plant.SetParams(diagram.GetMutableSubsystemContext(plant, context), config.params)
    start = time.perf_counter()
    simulator.AdvanceTo(config.horizon)
    wall = time.perf_counter() - start
    logs = {}
    for name in ("state", "actuation", "status"):
        log = diagram.GetSubsystemByName(f"{name}_logger").FindLog(context)
        logs[name] = (log.sample_times(), log.data().T)
    t, x = logs["state"]
    final_state = diagram.GetOutputPort("state").Eval(context)
    return ResponseLog(t=t, x=x, u=logs["actuation"][1], status=logs["status"][1],
                       cost=float(mechanical_energy(final_state, config.kmin)), wall_time=wall)


@dataclasses.dataclass
class CaseStudyResult:
    problem: OptimalControlProblem
    solution: Solution
    responses: dict[str, ResponseLog]
    config_perturbations: tuple[Pulse, ...] = ()

    def normalized_costs(self) -> dict[str, float]:
        base = self.responses["baseline_unperturbed"].cost
        return {name: log.cost / base for name, log in self.responses.items()}


def solve_vsa(config: VsaCaseStudyConfig, *, progress: bool = False):
    """Returns (problem, solution) of the case-study optimal-control problem."""
    _, problem = config.make_problem()
    solver = SuccessiveApproximationSolver(problem, config.solver_options())
    return problem, solver.solve(progress=progress)


def run_vsa_case_study(config: VsaCaseStudyConfig, *, solution: Solution | None = None,
                       responses=RESPONSES, progress: bool = False) -> CaseStudyResult:
    """Solves (unless given a solution) and runs the requested Fig. 2 responses."""
    if solution is None:
        problem, solution = solve_vsa(config, progress=progress)
    else:
        _, problem = config.make_problem()
    logs = {}
    for name in tqdm(responses, desc="responses", disable=not progress, leave=False):
        if name not in RESPONSES:
            raise ValueError(f"response must be one of {RESPONSES}, got {name!r}")
        controller = "feedforward" if name == "baseline_unperturbed" else name
        diagram = make_vsa_diagram(config, controller=controller, solution=solution,
                                   problem=problem, perturbed=name != "baseline_unperturbed")
        logs[name] = simulate_vsa(diagram, config)
    return CaseStudyResult(problem, solution, logs, tuple(config.perturbations))
