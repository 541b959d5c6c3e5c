"""Tutorial 04: a third experiment in one file, Drake's acrobot, run by the project's own jobs.

The report (`cofc_drake.jobs.report`), the Monte Carlo sweep (`cofc_drake.jobs.sweep`)
and Table I work on any `cofc_drake.experiment.Experiment`. This file is everything a
new plant needs:

1. a scenario dataclass (YAML-loadable: lists, not tuples; no ``from __future__ import
   annotations``, so that Drake's ``yaml_load_typed`` sees the field types);
2. an `Experiment` subclass: its problem, its controllers (from the registry), its
   closed-loop diagram, and what a run's summary says.

Then the jobs run it: ``python tutorials/04_acrobot_experiment.py --out out/acrobot``
writes the report (results.json, acrobot.png, scenario.yaml, replay.html) and a
small sweep (runs.jsonl, summary.json, sweep.png).
"""

# %%
import argparse
import dataclasses
import pathlib

import numpy as np
from pydrake.examples import AcrobotGeometry, AcrobotPlant
from pydrake.geometry import MeshcatVisualizer, SceneGraph
from pydrake.systems.analysis import SimulatorConfig
from pydrake.systems.framework import DiagramBuilder

from cofc_drake.controllers import ControllerOptions, make_controller, make_plan
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.dynamics import simulator_config_for
from cofc_drake.experiment import Experiment, RunLog, add_loggers, run_diagram
from cofc_drake.jobs import report, sweep
from cofc_drake.perturbations import Pulse, PulseDistribution, add_perturbation_input, make_pulse_source
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solver import SolverOptions, SuccessiveApproximationSolver

UPRIGHT = np.array([np.pi, 0.0, 0.0, 0.0])


# %%
@dataclasses.dataclass
class AcrobotScenario:
    """The acrobot's swing-up from hanging to upright at T, |elbow torque| <= torque_limit [N m]."""

    torque_limit: float = 8.0
    horizon: float = 4.0
    time_step: float = 0.01
    torque_weight: float = 0.01
    terminal_weight: list[float] = dataclasses.field(default_factory=lambda: [100.0, 100.0, 10.0, 10.0])
    perturbations: list[Pulse] = dataclasses.field(default_factory=lambda: [Pulse(1.5, 1.7, [2.0])])
    solver: SolverOptions = dataclasses.field(default_factory=SolverOptions)
    simulator: SimulatorConfig = dataclasses.field(default_factory=lambda: simulator_config_for(0.01, 1e-8))
    controllers: ControllerOptions = dataclasses.field(
        default_factory=lambda: ControllerOptions(cii_horizon_knots=50, rti_horizon_knots=30))
    sweep: PulseDistribution = dataclasses.field(default_factory=lambda: PulseDistribution(
        count=1, start=[0.5, 3.0], duration=[0.1, 0.3], amplitude=[-2.0, 2.0]))


# %%
class AcrobotExperiment(Experiment):
    """Drake's `AcrobotPlant` with a perturbation torque added at the elbow."""

    name = "acrobot"
    scenario_type = AcrobotScenario
    controllers = ("feedforward", "ci", "saturated_lqr", "riccati_cqp", "cii", "rti")
    default_controllers = ("feedforward", "saturated_lqr", "ci")
    figure_name = "acrobot.png"
    cost_name = "cost of the run / the plan's"
    success_threshold = 0.5  # |x(T) - upright|
    problem_fields = ("torque_limit", "horizon", "time_step", "torque_weight", "terminal_weight")

    def plant(self):
        # the perturbation input comes from a wrapper: the acrobot has only ``elbow_torque``
        return add_perturbation_input(AcrobotPlant(), input_port="elbow_torque")

    def problems(self):
        s = self.scenario
        return self._memo("problems", lambda: {"swing_up": OptimalControlProblem(
            self.plant(), x0=np.zeros(4), horizon=s.horizon, time_step=s.time_step,
            u_min=[-s.torque_limit], u_max=[s.torque_limit], input_port="actuation",
            terminal_cost=QuadraticTerminalCost(weight=np.diag(s.terminal_weight), target=UPRIGHT),
            running_cost=QuadraticRunningCost(input_weight=[s.torque_weight]))})

    def solve(self, *, progress=False, check=True, cache=None) -> dict:
        solver = SuccessiveApproximationSolver(self.problem, options=self.scenario.solver)
        solution = solver.solve(progress=progress)
        self.use_solutions({"swing_up": solution})
        return {"cost": solution.cost, "iterations": solution.iterations, "status": solution.status,
                "seconds": solution.seconds}

    def make_controller(self, name):
        plan = self._memo("plan", lambda: make_plan([(self.problem, self.solution)],
                                                    min_eigenvalue=self.scenario.solver.min_eigenvalue))
        return make_controller(name, plan, options=self.scenario.controllers, solver=self.scenario.solver)

    def make_diagram(self, *, controller, meshcat=None, perturbed=True):
        builder = DiagramBuilder()
        plant = builder.AddNamedSystem("plant", self.plant())
        control = builder.AddNamedSystem("controller", self.make_controller(controller))
        builder.Connect(plant.GetOutputPort("acrobot_state"), control.get_estimated_state_input_port())
        builder.Connect(control.get_actuation_output_port(), plant.GetInputPort("actuation"))
        pulses = builder.AddNamedSystem("perturbation", make_pulse_source(
            self.scenario.perturbations if perturbed else [], 1))
        builder.Connect(pulses.get_output_port(), plant.GetInputPort("perturbation"))
        add_loggers(builder, period=self.scenario.time_step, state=plant.GetOutputPort("acrobot_state"),
                    actuation=control.get_actuation_output_port(), status=control.get_status_output_port())
        if meshcat is not None:
            scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
            AcrobotGeometry.AddToBuilder(builder, plant.GetOutputPort("acrobot_state"), scene_graph)
            MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
        return builder.Build()

    def simulate(self, controller, *, meshcat=None, perturbed=True, realtime=False, progress=False) -> RunLog:
        diagram = self.make_diagram(controller=controller, meshcat=meshcat, perturbed=perturbed)
        plant = diagram.GetSubsystemByName("plant")
        return run_diagram(diagram, controller=controller, duration=self.scenario.horizon,
                           simulator_config=self.scenario.simulator,
                           set_initial_state=lambda context: plant.GetMyMutableContextFromRoot(
                               context).SetContinuousState(np.zeros(4)),
                           realtime=realtime, progress=progress)

    def baseline_cost(self) -> float:
        return self.solution.cost

    def summary(self, log: RunLog) -> dict:
        # the logger samples just before each update: u[k + 1] is the input held over knot k
        cost = self.problem.trajectory_cost(log.x, log.u[1:])
        return {"cost": cost, "normalized": cost / self.baseline_cost(),
                "task_error": float(np.linalg.norm(log.final_state - UPRIGHT)),
                "bound_violations": log.bound_violations(self.problem.u_min, self.problem.u_max),
                "fallbacks": log.fallbacks}

    def drawn(self, rng):
        pulses = self.scenario.sweep.draw(rng, 1)
        return self.replace(perturbations=pulses), {"pulses": [dataclasses.asdict(p) for p in pulses]}

    def format_table(self, results) -> str:
        return "\n".join(f"{name:<16} cost / plan {entry['normalized']:9.3g}   |x(T) - upright| "
                         f"{entry['task_error']:.3g}" for name, entry in results["responses"].items())

    def plot(self, logs, path):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax_q, ax_u) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
        ax_q.plot(self.solution.t, self.solution.x[:, 0], color="0.6", lw=2.5, label="plan")
        for name, log in logs.items():
            ax_q.plot(log.t, log.x[:, 0], lw=1.0, label=name)
            ax_u.step(log.t, log.u[:, 0], where="pre", lw=0.8)
        for pulse in self.scenario.perturbations:
            for ax in (ax_q, ax_u):
                ax.axvspan(pulse.start, pulse.stop, color="tab:red", alpha=0.12, lw=0)
        ax_q.set_ylabel("shoulder angle [rad]")
        ax_u.set_ylabel("elbow torque [N m]")
        ax_u.set_xlabel("t [s]")
        ax_q.legend(fontsize=8)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path


# %%
def main(out_dir: pathlib.Path, scenario: AcrobotScenario | None = None, *, runs: int = 4,
         progress: bool = True) -> dict:
    """The report and a `runs`-run sweep of the acrobot, with the project's jobs."""
    experiment = AcrobotExperiment(scenario)
    results = report.run_and_report(experiment, out_dir=out_dir / "report", progress=progress)
    summary = sweep.run(out_dir / "sweep", experiment, runs=runs, workers=1, progress=progress)
    return {"experiment": experiment, "results": results, "sweep": summary}


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/acrobot")
    main(pathlib.Path(parser.parse_args().out))
