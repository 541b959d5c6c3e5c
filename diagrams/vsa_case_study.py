"""The case study of Section IV (Fig. 2): the variable-stiffness joint as a `Case`.

`VsaScenario` is everything that defines the runs (a YAML file for
``cofc-drake vsa --scenario``); `VsaCase` poses the problem (22)-(23), builds the
Fig. 2 loop (with the analytic law (24) beside the registry's controllers) and
measures a run by the cost (23) over the unperturbed feed-forward baseline.
``Experiment(VsaCase())`` runs it.
"""

import dataclasses
import pathlib
import time

import numpy as np
from matplotlib.figure import Figure
from pydrake.geometry import Cylinder, Rgba
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Diagram, DiagramBuilder

from cofc_drake._validation import check_field_types
from cofc_drake.controllers import AnalyticStiffnessLaw, ControllerOptions
from cofc_drake.dynamics.discrete import simulator_config_for
from cofc_drake.experiment import Case, Experiment, RunLog, RunOptions, Shorthand, add_loggers
from cofc_drake.experiment.case import solve_time_text
from cofc_drake.files import save_figure
from cofc_drake.perturbations import Pulse, PulseDistribution, make_pulse_source
from cofc_drake.plants.variable_stiffness_joint import (
    VariableStiffnessJoint,
    VariableStiffnessJointParams,
    make_variable_stiffness_problem,
    mechanical_energy,
)
from cofc_drake.solvers.reference import solve_by_transcription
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
from cofc_drake.visualization.vsa_meshcat import LINK_LENGTH, VariableStiffnessJointVisualizer

RESPONSES = ("feedforward", "offline_gated_feedback", "analytic_law", "ci", "cii",
             "baseline_unperturbed")
"""The six responses of Fig. 2, in the paper's order."""


@dataclasses.dataclass
class VsaScenario:
    """Everything that defines the case-study runs (times in seconds).

    The paper does not print beta, kmin, eps, alpha, T or x0; these defaults are the
    project's.

    Attributes:
        plant: The joint's parameters (22).
        x0: Initial state (q, qdot, theta, z).
        horizon: T of the problem and of every run.
        time_step: Knot spacing of the problem and the controllers' period.
        u_min, u_max: Bounds of the stiffness actuator's position command.
        run: The run options: torque pulses on the joint (Fig. 2's two pushes); the
            offline solve (its Hessian floor 3e-5 is also CI's cQP floor, footnote 1);
            error-controlled RK5 with steps of at most the period (keep
            ``max_step_size`` at most `time_step`); the online controllers; the pulses a
            sweep draws per run.
    """

    plant: VariableStiffnessJointParams = dataclasses.field(default_factory=VariableStiffnessJointParams)
    x0: list[float] = dataclasses.field(default_factory=lambda: [0.6, 0.0, 0.0, 0.0])
    horizon: float = 10.0
    time_step: float = 0.01
    u_min: float = 0.0
    u_max: float = 1.0
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
        perturbations=[Pulse(1.0, 1.45, [-0.12]), Pulse(7.0, 7.45, [-0.2])],
        solver=SolverOptions(max_iterations=300, min_eigenvalue=3e-5),
        simulator=simulator_config_for(0.01),
        controllers=ControllerOptions(cii_horizon_knots=0, rti_horizon_knots=50),
        sweep=PulseDistribution()))

    def __post_init__(self):
        check_field_types(self)
        if len(self.x0) != 4:
            raise ValueError(f"x0 must have the joint's 4 states (q, qdot, z, zdot), got x0={self.x0!r}")


def make_vsa_diagram(scenario: VsaScenario, *, controller, perturbed: bool = True,
                     meshcat=None) -> Diagram:
    """The Fig. 2 loop: joint <- `controller` (a system) <- joint state, pulses into the joint.

    Subsystems are named ``plant``, ``controller``, ``perturbation`` and
    ``state_logger``, ``actuation_logger``, ``status_logger``; the diagram exports
    ``state``, ``actuation`` and ``status``. With a Meshcat, a joint visualiser named
    ``visualizer`` is added.
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", VariableStiffnessJoint(params=scenario.plant))
    builder.AddNamedSystem("controller", controller)
    builder.Connect(plant.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), plant.get_actuator_position_input_port())
    if perturbed and scenario.run.perturbations:
        source = builder.AddNamedSystem("perturbation", make_pulse_source(scenario.run.perturbations, 1))
        builder.Connect(source.get_output_port(), plant.get_perturbation_input_port())
    add_loggers(builder, period=scenario.time_step, state=plant.get_state_output_port(),
                actuation=controller.get_actuation_output_port(),
                status=controller.get_status_output_port())
    if meshcat is not None:
        viz = builder.AddNamedSystem("visualizer", VariableStiffnessJointVisualizer(meshcat=meshcat))
        builder.Connect(plant.get_state_output_port(), viz.get_state_input_port())
    diagram = builder.Build()
    diagram.set_name(f"vsa_{controller.get_name() or type(controller).__name__}")
    return diagram


def plan_shape(solution, u_min: float, u_max: float, *, tolerance: float = 1e-6) -> dict:
    """How bang-bang a plan is: the fraction of knots at a bound and the switches between
    the bounds (a run of interior knots between two opposite bounds is one switch)."""
    u = solution.u[:, 0]
    at_lower, at_upper = u <= u_min + tolerance, u >= u_max - tolerance
    sides = np.where(at_upper, 1, np.where(at_lower, -1, 0))
    sides = sides[sides != 0]
    return {"bound_fraction": float(np.mean(at_lower | at_upper)),
            "switches": int(np.sum(sides[1:] != sides[:-1])),
            "interior_knots": int(np.sum(~(at_lower | at_upper)))}


class VsaCase(Case):
    """The case study of Section IV: problem (22)-(23), Fig. 2's responses, cost (23)."""

    name = "vsa"
    scenario_type = VsaScenario
    controllers = ("feedforward", "offline_gated_feedback", "analytic_law", "ci", "cii",
                   "saturated_lqr", "riccati_cqp", "rti")
    default_controllers = RESPONSES[:-1]
    sweep_controllers = ("feedforward", "offline_gated_feedback", "ci")
    labels = {"feedforward": "1 feed-forward", "offline_gated_feedback": "2 gated offline FB [6]",
              "analytic_law": "3 analytic law (24)", "ci": "4 CI (17)-(18)", "cii": "5 CII (19)-(21)",
              "baseline_unperturbed": "6 unperturbed FF", "saturated_lqr": "saturated LQR (28)",
              "riccati_cqp": "Riccati cQP (37)", "rti": "RTI-MPC (29)"}
    replay_controllers = ("ci", "cii", "feedforward")
    figure_name = "fig2.png"
    cost_name = "cost (23) / unperturbed baseline"
    task_error_name = "cost (23) / unperturbed baseline"
    success_threshold = 5.0
    table1_horizons = (5, 10, 20, 50, 100, 200, 500)
    in_table1 = True
    offline_files = ("solution.npz",)
    shorthands = (Shorthand("horizon", "horizon", float, "T [s] (default 10; shorter for a quick look)"),)

    # the model
    def problems(self, scenario: VsaScenario):
        return {"vsa": make_variable_stiffness_problem(
            params=scenario.plant, x0=scenario.x0, horizon=scenario.horizon, time_step=scenario.time_step,
            u_min=scenario.u_min, u_max=scenario.u_max)[1]}

    def extra_controllers(self, scenario: VsaScenario) -> dict:
        return {"analytic_law": lambda: AnalyticStiffnessLaw(
            time_step=scenario.time_step, u_min=scenario.u_min, u_max=scenario.u_max)}

    def make_diagram(self, scenario: VsaScenario, *, controller, perturbed: bool = True,
                     meshcat=None) -> Diagram:
        return make_vsa_diagram(scenario, controller=controller, perturbed=perturbed, meshcat=meshcat)

    def set_initial_state(self, scenario: VsaScenario, diagram: Diagram, context) -> None:
        plant = diagram.GetSubsystemByName("plant")
        plant_context = diagram.GetMutableSubsystemContext(plant, context)
        plant_context.SetContinuousState(np.asarray(scenario.x0, dtype=float))
        plant.SetParams(plant_context, scenario.plant)

    # evaluation
    def cost(self, experiment: Experiment, log: RunLog) -> float:
        """Cost (23) of a run: the mechanical energy at T."""
        return float(mechanical_energy(log.final_state, experiment.scenario.plant.kmin))

    def baseline_run(self, experiment: Experiment) -> RunLog:
        """Feed-forward without perturbation (Fig. 2's response 6), run once."""
        return experiment.kept_run("baseline", lambda: experiment.simulate("feedforward", perturbed=False))

    def baseline_cost(self, experiment: Experiment) -> float:
        return self.cost(experiment, self.baseline_run(experiment))

    def task_error(self, experiment: Experiment, log: RunLog) -> float:
        return self.cost(experiment, log) / experiment.baseline_cost()

    def figures(self, experiment: Experiment, log: RunLog) -> dict:
        return {"final_angle_error": float(abs(log.final_state[0]))}

    def check_solution(self, experiment: Experiment, name, problem, solution) -> dict:
        """SNOPT on the same discrete problem started from our plan (a local-optimality
        check; the multi-start comparison is benchmarks/bench_solver.py)."""
        start = time.perf_counter()
        cost = float(solve_by_transcription(problem, initial_inputs=solution.u).cost)
        return {"reference_cost": cost, "reference_seconds": time.perf_counter() - start,
                "reference": "SNOPT on the transcription of the same discrete problem, started from our plan"}

    # report
    def describe_solve(self, experiment: Experiment, solver: dict) -> str:
        entry, d = solver["vsa"], experiment.solution.diagnostics
        refined = ", ".join(repr(r["name"]) for r in d.get("refinements", []))
        starts = d.get("starts", [])
        same = [s["name"] for s in starts if "same_as" in s]
        text = (f"solver: {len(starts) - len(same)} starts on {d.get('grid_knots')} knots "
                + (f"(not solved, the same as another: {', '.join(map(repr, same))}; " if same else "(")
                + f"{len(d.get('survivors', []))} past screening), refined {refined}, kept "
                f"{d.get('refined')!r}; {entry['status']} after {entry['iterations']} iterations on "
                f"{experiment.solution.num_knots} knots, cost {entry['cost']:.6g}" + solve_time_text(entry))
        if entry.get("reference_cost") is not None:
            text += f"; SNOPT started from our plan: {entry['reference_cost']:.6g}"
        shape = self.plan_summary(experiment)
        return text + (f"\nplan: at a bound at {100 * shape['bound_fraction']:.1f} % of the knots, "
                       f"{shape['switches']} switches")

    def plan_summary(self, experiment: Experiment) -> dict:
        return plan_shape(experiment.solution, experiment.scenario.u_min, experiment.scenario.u_max)

    def save_offline(self, experiment: Experiment, out_dir: pathlib.Path) -> list[str]:
        experiment.solution.save(out_dir / "solution.npz")
        return ["solution.npz"]

    def extra_responses(self, experiment: Experiment, *, progress: bool = False) -> dict[str, RunLog]:
        return {"baseline_unperturbed": self.baseline_run(experiment)}

    def format_table(self, experiment: Experiment, results: dict) -> str:
        rows = [f"{'response':<26}{'cost (23)':>14}{'normalised':>12}"]
        for name, entry in results["responses"].items():
            rows.append(f"{self.label(name):<26}{entry['cost']:>14.6g}{entry['normalized']:>12.3f}")
        return "\n".join(rows)

    def make_playback(self, experiment: Experiment, meshcat, logs: dict[str, RunLog]) -> Playback:
        """The joints side by side, left to right in the order of `logs` and of the legend,
        each tinted in its controller's colour and labelled, with the plan's joint as an
        orange ghost and a red arrow at the link's tip while a pulse pushes it; seen from
        above, the camera framing them."""
        builder = DiagramBuilder()
        spacing, legend, windows, labels = 1.8, [], [], []
        plan = experiment.solution
        for i, ((name, log), tint) in enumerate(zip(logs.items(), run_colors(logs), strict=True)):
            origin = (0.0, i * spacing, 0.0)
            for prefix, states, times, color, alpha in (
                    (f"vsa/{name}", log.x, log.t, tint, 1.0),
                    (f"vsa/{name}_plan", plan.x, plan.t, PLAN_COLOR, GHOST_ALPHA)):
                viz = builder.AddSystem(VariableStiffnessJointVisualizer(
                    meshcat=meshcat, prefix=prefix, origin=origin, tint=color, alpha=alpha))
                source = builder.AddSystem(trajectory_source(times, states))
                builder.Connect(source.get_output_port(), viz.get_state_input_port())
            arrow = f"/vsa/{name}/link/push"  # tangential at the tip: the pulse's torque
            meshcat.SetObject(arrow, Cylinder(0.035, 0.5), Rgba(*PULSE_COLOR, 1.0))
            meshcat.SetTransform(arrow, RigidTransform(RotationMatrix.MakeXRotation(np.pi / 2),
                                                       [LINK_LENGTH, 0.3, 0.1]))
            meshcat.SetProperty(arrow, "visible", False)
            windows += [(arrow, pulse.start, pulse.stop) for pulse in experiment.run.perturbations]
            legend.append((self.label(name), tint, 1.0))
            labels.append((self.label(name), tint, [0.5, origin[1], 0.45]))
        legend += LEGEND_TAIL
        builder.AddSystem(PulseMarkers(meshcat, windows=windows))
        # the links (1 m) swing by about +-0.7 rad around +x; the label sits above
        camera = framing_camera([-0.2, -0.7, -0.3], [1.05, (len(logs) - 1) * spacing + 0.7, 0.5],
                                direction=[0.3, 0.0, 1.0], fill=0.95)
        return Playback(builder.Build(), experiment.duration, legend, camera, labels=labels)

    def plot(self, experiment: Experiment, logs: dict[str, RunLog], path: pathlib.Path) -> pathlib.Path:
        """A Fig. 2-style figure: bar chart of normalised costs, u(t) and q(t) of every response."""
        names = list(logs)
        normalized = {name: self.cost(experiment, log) / experiment.baseline_cost()
                      for name, log in logs.items()}
        colors = {name: controller_color(name, i) for i, name in enumerate(names)}  # as in the replay
        styles = {"feedforward": "--", "analytic_law": "--", "cii": ":"}
        fig = Figure(figsize=(11, 7.5), constrained_layout=True)
        grid = fig.add_gridspec(2, 2, width_ratios=[1, 2.2])
        ax_bar = fig.add_subplot(grid[:, 0])
        ax_bar.bar(range(len(names)), [normalized[n] for n in names], color=[colors[n] for n in names])
        ax_bar.set_xticks(range(len(names)), [self.label(n) for n in names], rotation=60, ha="right")
        ax_bar.set_yscale("log")
        ax_bar.set_ylabel(self.cost_name)
        ax_bar.set_title("(a) normalised cost")
        ax_u = fig.add_subplot(grid[0, 1])
        ax_q = fig.add_subplot(grid[1, 1], sharex=ax_u)
        for name, log in logs.items():
            # the logger samples u at t_k before the update at t_k: sample k holds u_{k-1}
            ax_u.step(log.t, log.u[:, 0], where="pre", color=colors[name], ls=styles.get(name, "-"),
                      lw=1.0, label=self.label(name))
            ax_q.plot(log.t, log.x[:, 0], color=colors[name], ls=styles.get(name, "-"), lw=1.0)
        pulse = shade_pulses((ax_u, ax_q), experiment.run.perturbations, end=experiment.duration)
        ax_u.set_ylabel("u (actuator position)")
        ax_u.set_title("(b) input")
        ax_q.set_ylabel("q [rad]")
        ax_q.set_xlabel("t [s]")
        ax_q.set_title("(c) joint angle")
        ax_u.set_xlim(0.0, experiment.duration)
        # the legend beside the panels, where it covers no data (the plateaus at u = 1)
        figure_legend(fig, [ax_u], pulse, title="responses")
        save_figure(fig, path, dpi=120)
        return path
