"""A `Case`: the plant side of an experiment, all a user writes to bring a plant.

A case names its scenario type and says what the library cannot know: the
optimal-control problem(s), the plant in the closed loop and what a run's task
error is. Everything else has a default that a case may override: the closed-loop
diagram (by default the plant, the controller and the perturbation pulses added at
the plant's input, as `simulate_closed_loop` wires them), the initial state, the
cost and baseline of a run, the sweep's draws, and the presentation (table, figure,
replay). `cofc_drake.experiment.Experiment` runs a case.

A case is stateless: every method gets the scenario, or the experiment that holds it
and the offline solutions.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from matplotlib.figure import Figure
from pydrake.geometry import MeshcatVisualizer
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, System

from cofc_drake.controllers import CONTROLLERS
from cofc_drake.experiment.runs import RunLog, connect_closed_loop, initial_state_setter
from cofc_drake.experiment.scenario import require_run_options
from cofc_drake.files import save_figure
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.visualization.style import PLAN_COLOR, controller_color, figure_legend, shade_pulses

if TYPE_CHECKING:  # the experiment runs a case; the case only reads it
    from cofc_drake.experiment.experiment import Experiment


@dataclasses.dataclass(frozen=True)
class Shorthand:
    """A command-line short-hand for one scenario field of a case.

    Attributes:
        flag: The option without its dashes (``"horizon"`` gives ``--horizon``).
        field: The field's path in the scenario, dotted (``"model_error.seed"``).
        type: Parses the option's text (`bool` makes a flag that sets True).
        help: One line for ``--help``.
    """

    flag: str
    field: str
    type: Callable = float
    help: str = ""


def solve_time_text(entry: dict) -> str:
    """How long a report's solve took this run, and whether it was a solve at all: " in 2.1 s",
    or " loaded from the plan cache in 0.05 s (solved in 55.2 s when it was cached)"."""
    if entry.get("from_cache"):
        return (f" loaded from the plan cache in {entry['seconds']:.2g} s (solved in "
                f"{entry['cached_solve_seconds']:.1f} s when it was cached)")
    return f" in {entry['seconds']:.1f} s"


class Case:
    """The plant side of an experiment: subclass it, set `name` and `scenario_type`, and
    implement `problems`, `plant` (or `add_plant` or `make_diagram`) and `task_error`.

    Class attributes (the ones a subclass must set first):
        name: The case's command name (``cofc-drake report <name>``); an identifier.
        scenario_type: The scenario dataclass, with a field ``run: RunOptions`` and a
            default for every field.
        controllers: The registry names the case offers, in display order (default:
            every registry controller).
        default_controllers: The responses a report runs by default.
        slow_controllers: Those far slower than real time (asked for by name; Table I
            estimates them unless asked).
        sweep_controllers: A sweep's default controllers (empty: `default_controllers`).
        replay_controllers: The runs a replay shows side by side.
        closed_loop_controllers: Those Table I runs in the perturbed closed loop.
        table1_horizons: Windows nT [knots] at which Table I times the controllers.
        in_table1: Whether ``cofc-drake table1`` runs the case when no case is named.
        labels: Display names of the responses (their colours are the registry's,
            `cofc_drake.visualization.style.CONTROLLER_COLORS`, in every figure and replay).
        figure_name: The report's figure file (default ``<name>.png``).
        cost_name: What ``normalized`` in a summary measures (axis labels, tables).
        task_error_name: What ``task_error`` measures, with its unit.
        success_threshold: A sweep run succeeds when its ``task_error`` is at most this.
        closed_loop_fields: Scenario fields besides ``run`` that change only the closed
            loop (the problems and the plan stay); every other field defines the problems.
        plant_name: The plant's subsystem name in the diagram.
        signals: Further exported ports of the diagram logged into ``RunLog.signals``.
        plan_cache: Whether solves go through the plan cache by default.
        appendix_knots: Knots of the main problem at which ``cofc-drake appendix`` compares
            the first corrections (empty: the case is not offered there).
        shorthands: Command-line short-hands for scenario fields (`Shorthand`); any field
            can be set with ``--scenario-text`` too.
    """

    name: ClassVar[str]
    scenario_type: ClassVar[type]
    controllers: ClassVar[tuple[str, ...]] = CONTROLLERS
    default_controllers: ClassVar[tuple[str, ...]] = ("feedforward", "saturated_lqr", "ci")
    slow_controllers: ClassVar[tuple[str, ...]] = ()
    sweep_controllers: ClassVar[tuple[str, ...]] = ()
    replay_controllers: ClassVar[tuple[str, ...]] = ("ci", "saturated_lqr", "feedforward")
    closed_loop_controllers: ClassVar[tuple[str, ...]] = ("feedforward", "ci", "cii", "rti",
                                                          "riccati_cqp", "saturated_lqr")
    table1_horizons: ClassVar[tuple[int, ...]] = (5, 10, 20, 50, 100, 200)
    in_table1: ClassVar[bool] = False
    labels: ClassVar[dict[str, str]] = {}
    figure_name: ClassVar[str] = ""
    cost_name: ClassVar[str] = "cost of the run / the plan's"
    task_error_name: ClassVar[str] = "task error"
    success_threshold: ClassVar[float] = 1.0
    closed_loop_fields: ClassVar[tuple[str, ...]] = ()
    plant_name: ClassVar[str] = "plant"
    signals: ClassVar[tuple[str, ...]] = ()
    plan_cache: ClassVar[bool] = False
    appendix_knots: ClassVar[tuple[int, ...]] = ()
    shorthands: ClassVar[tuple[Shorthand, ...]] = ()

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" in cls.__dict__ and not cls.figure_name:
            cls.figure_name = f"{cls.name}.png"

    @classmethod
    def check(cls) -> None:
        """TypeError naming what the case class lacks (run when it is registered or used)."""
        for attribute in ("name", "scenario_type"):
            if not hasattr(cls, attribute):
                raise TypeError(f"{cls.__name__} must set the class attribute {attribute!r}")
        if not (isinstance(cls.name, str) and cls.name.isidentifier()):
            raise TypeError(f"{cls.__name__}.name must be an identifier, got {cls.name!r}")
        require_run_options(cls.scenario_type)
        unknown = [n for n in (*cls.default_controllers, *cls.sweep_controllers, *cls.slow_controllers)
                   if n not in cls.controllers]
        if unknown:
            raise TypeError(f"{cls.__name__} lists controllers it does not offer: {unknown}")
        builders = ("plant", "add_plant", "make_diagram")
        if all(getattr(cls, name) is getattr(Case, name) for name in builders):
            raise TypeError(f"{cls.__name__} must implement plant() (or add_plant() or make_diagram())")
        for method in ("problems", "task_error"):
            if getattr(cls, method) is getattr(Case, method):
                raise TypeError(f"{cls.__name__} must implement {method}()")

    # --- the model: what a case must say ---------------------------------------------------------

    def problems(self, scenario) -> dict[str, OptimalControlProblem]:
        """The optimal-control problems by name; the first is the main one."""
        raise NotImplementedError

    def plant(self, scenario) -> System:
        """A fresh plant for the closed loop of the default `make_diagram`: an input of the
        problem's input size (named "actuation", or the only one) and a state output
        (named "state", or the only one). A `MultibodyPlant` works as it is."""
        raise NotImplementedError

    def task_error(self, experiment: Experiment, log: RunLog) -> float:
        """How far one run is from doing its task (`task_error_name`); a sweep run succeeds
        when this is at most `success_threshold`."""
        raise NotImplementedError

    # --- the closed loop: defaults -----------------------------------------------------------------

    def plan_sequence(self, scenario) -> list[str]:
        """The problems whose solutions the controllers play, in order (default: the main one)."""
        return [next(iter(self.problems(scenario)))]

    def initial_state(self, scenario) -> np.ndarray:
        """The closed loop's initial state (default: the first planned problem's x0)."""
        return self.problems(scenario)[self.plan_sequence(scenario)[0]].x0

    def duration(self, scenario) -> float:
        """Simulated time of a run [s] (default: the planned problems' horizons)."""
        problems = self.problems(scenario)
        return float(sum(problems[name].horizon for name in self.plan_sequence(scenario)))

    def extra_controllers(self, scenario) -> dict:
        """Controllers beyond the registry's, as {name: factory()} (e.g. an analytic law)."""
        return {}

    def make_diagram(self, scenario, *, controller, perturbed: bool = True, meshcat=None) -> Diagram:
        """The closed loop with the controller system `controller` (its subsystem named
        ``controller``), the plant named `plant_name`, the loggers of `add_loggers`
        (``state``, ``actuation``, ``status``) and, with a Meshcat, `add_visualization`.

        The default: `plant` with the run's pulses added at its input
        (`connect_closed_loop`)."""
        builder = DiagramBuilder()
        plant = self.add_plant(builder, scenario)
        pulses = list(scenario.run.perturbations) if perturbed else []
        connect_closed_loop(builder, plant, controller, perturbation=pulses)
        if meshcat is not None:
            self.add_visualization(builder, scenario, plant, meshcat)
        diagram = builder.Build()
        diagram.set_name(f"{self.name}_{controller.get_name() or 'loop'}")
        return diagram

    def add_plant(self, builder: DiagramBuilder, scenario) -> System:
        """Adds the plant to `builder` under `plant_name` (default: `plant`); a case whose
        plant needs a `SceneGraph` (for a Meshcat drawing) adds both here."""
        return builder.AddNamedSystem(self.plant_name, self.plant(scenario))

    def add_visualization(self, builder: DiagramBuilder, scenario, plant: System, meshcat) -> None:
        """Draws the plant in `meshcat` (default: a `MeshcatVisualizer` on the builder's
        ``scene_graph`` if there is one, else nothing)."""
        if builder.HasSubsystemNamed("scene_graph"):
            MeshcatVisualizer.AddToBuilder(builder, builder.GetSubsystemByName("scene_graph"), meshcat)

    def set_initial_state(self, scenario, diagram: Diagram, context) -> None:
        """Sets the plant's state in the root `context` to `initial_state`."""
        plant = diagram.GetSubsystemByName(self.plant_name)
        initial_state_setter(plant, self.initial_state(scenario))(context)

    def state_names(self, diagram: Diagram) -> dict[str, tuple[str, ...]]:
        """Element names of x and u for reports (default: a MultibodyPlant's, else none)."""
        plant = diagram.GetSubsystemByName(self.plant_name)
        if not isinstance(plant, MultibodyPlant):
            return {}
        return {"x": tuple(plant.GetStateNames(add_model_instance_prefix=False)),
                "u": tuple(plant.GetActuatorNames(add_model_instance_prefix=False))}

    # --- evaluation: defaults -----------------------------------------------------------------------

    def cost(self, experiment: Experiment, log: RunLog) -> float:
        """The cost of a run (default: each planned problem's discrete cost along its part
        of the run, summed)."""
        problems, total, start = experiment.problems(), 0.0, 0
        for name in self.plan_sequence(experiment.scenario):
            problem = problems[name]
            x, u = log.knot_trajectory(start + problem.num_knots)
            total += float(problem.trajectory_cost(x[start:], u[start:]))
            start += problem.num_knots
        return total

    def baseline_cost(self, experiment: Experiment) -> float:
        """What ``normalized`` divides by (default: the plan's own cost)."""
        solutions = experiment.solutions
        return float(sum(solutions[name].cost for name in self.plan_sequence(experiment.scenario)))

    def figures(self, experiment: Experiment, log: RunLog) -> dict:
        """Figures a summary adds to the library's (none by default)."""
        return {}

    def draw(self, scenario, rng: np.random.Generator) -> tuple[dict, dict]:
        """Changes to the scenario beyond the drawn pulses for one sweep run, as
        (scenario changes, JSON-able record) (default: none); e.g. a model error."""
        return {}, {}

    def check_solution(self, experiment: Experiment, name: str, problem: OptimalControlProblem,
                       solution) -> dict:
        """An independent check of one offline solution for the report (default: none)."""
        return {}

    def shipped_plans(self) -> pathlib.Path | None:
        """A directory of committed plans behind the user's plan cache (default: none)."""
        return None

    # --- presentation: defaults ---------------------------------------------------------------------

    def label(self, name: str) -> str:
        return self.labels.get(name, name)

    def describe_solve(self, experiment: Experiment, solver: dict) -> str:
        """Lines on the offline solve for the report's printout."""
        return "\n".join(
            f"solver {name}: {entry['status']}, {entry['iterations']} iterations, cost {entry['cost']:.6g}"
            + solve_time_text(entry) for name, entry in solver.items())

    def plan_summary(self, experiment: Experiment) -> dict:
        """The report's ``plan`` entry: figures of the offline plan."""
        return {}

    def extra_responses(self, experiment: Experiment, *, progress: bool = False) -> dict[str, RunLog]:
        """Runs the report adds to the controllers' (e.g. an unperturbed baseline)."""
        return {}

    def format_table(self, experiment: Experiment, results: dict) -> str:
        """The report's printed table of its ``responses``."""
        width = max([len(self.label(name)) for name in results["responses"]] + [8]) + 2
        rows = [f"{'response':<{width}}{'cost':>14}{'normalised':>12}{self.task_error_name:>20}"]
        for name, entry in results["responses"].items():
            rows.append(f"{self.label(name):<{width}}{entry['cost']:>14.6g}{entry['normalized']:>12.4g}"
                        f"{entry['task_error']:>20.4g}")
        return "\n".join(rows)

    def plot(self, experiment: Experiment, logs: dict[str, RunLog], path: pathlib.Path) -> pathlib.Path:
        """The report's figure: every state and input of the runs over the plan's (grey),
        the perturbation windows shaded."""
        plan = experiment.plan.solution
        n, m = plan.x.shape[1], plan.u.shape[1]
        names = next(iter(logs.values())).names if logs else {}
        rows = max(n, m)
        fig = Figure(figsize=(11, 1.9 * rows + 1), constrained_layout=True)  # no pyplot: no global state
        axes = fig.subplots(rows, 2, sharex=True, squeeze=False)
        colors = {name: controller_color(name, k) for k, name in enumerate(logs)}  # as in the replay
        pulse = None
        for i in range(rows):
            ax_x, ax_u = axes[i]
            if i < n:
                ax_x.plot(plan.t, plan.x[:, i], color=PLAN_COLOR, alpha=0.6, lw=2.5, label="plan")
                ax_x.set_ylabel(names.get("x", [f"x{j}" for j in range(n)])[i])
            else:
                ax_x.set_visible(False)
            if i < m:
                ax_u.step(plan.t[:-1], plan.u[:, i], where="post", color=PLAN_COLOR, alpha=0.6, lw=2.5)
                ax_u.set_ylabel(names.get("u", [f"u{j}" for j in range(m)])[i])
            else:
                ax_u.set_visible(False)
            for name, log in logs.items():
                color = colors[name]
                if i < n:
                    ax_x.plot(log.t, log.x[:, i], lw=1.0, color=color, label=self.label(name))
                if i < m:  # sample k holds the input held over the previous period
                    ax_u.step(log.t, log.u[:, i], where="pre", lw=0.8, color=color)
            pulse = shade_pulses((ax_x, ax_u), experiment.run.perturbations, end=experiment.duration)
        axes[0, 0].set_xlim(0.0, experiment.duration)
        figure_legend(fig, [axes[0, 0]], pulse, loc="outside upper center", ncol=min(len(logs) + 2, 5))
        axes[0, 0].set_title("state")
        axes[0, 1].set_title("input")
        axes[-1, 0].set_xlabel("t [s]")
        axes[-1, 1].set_xlabel("t [s]")
        save_figure(fig, path)
        return path

    offline_files: ClassVar[tuple[str, ...]] = ()
    """The files `save_offline` writes."""

    def save_offline(self, experiment: Experiment, out_dir: pathlib.Path) -> list[str]:
        """Writes the offline solutions the report keeps (`offline_files`); returns their names."""
        return []

    def replay_camera(self, experiment: Experiment) -> tuple | None:
        """(camera position, target) of a replay without `make_playback`, or None."""
        return None

    def make_playback(self, experiment: Experiment, meshcat, logs: dict[str, RunLog]):
        """The `cofc_drake.visualization.playback.Playback` of `logs` in `meshcat`, or None
        (the default): a replay then re-runs the first replay controller with the
        diagram's own Meshcat drawing."""
        return None
