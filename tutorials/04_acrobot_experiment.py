"""Tutorial 04: a third case in one file, Drake's acrobot, run by the project's own jobs.

The report (`cofc_drake.jobs.report`), the Monte Carlo sweep (`cofc_drake.jobs.sweep`)
and Table I run any `cofc_drake.Case` through the library's `cofc_drake.Experiment`.
This file is everything a new plant needs:

1. a scenario dataclass (YAML-loadable: lists, not tuples; no ``from __future__ import
   annotations``, so that Drake's ``yaml_load_typed`` sees the field types) with a
   field ``run: RunOptions`` (solver, simulator, controllers, perturbations, sweep);
2. a `Case`: its problem, its plant and what a run's task error is. The closed loop
   (the pulses added at the plant's input), the controllers (from the registry), the
   summary, the sweep's draws and a default figure come from the library; this case
   adds its own Meshcat drawing.

Then the jobs run it: ``python tutorials/04_acrobot_experiment.py --out out/acrobot``
(or its cells, opened as a notebook) writes the report (results.json, acrobot.png,
scenario.yaml, replay.html) and a small sweep (runs.jsonl, summary.json, sweep.png).
``register_case(AcrobotCase)`` would make it a ``cofc-drake`` command in this process;
an entry point in the group ``cofc_drake.cases`` of a package does so for good.
"""

# %%
import argparse
import dataclasses
import pathlib

import numpy as np
from pydrake.examples import AcrobotGeometry, AcrobotPlant
from pydrake.geometry import MeshcatVisualizer, SceneGraph

from cofc_drake import (
    Case,
    ControllerOptions,
    Experiment,
    OptimalControlProblem,
    Pulse,
    PulseDistribution,
    QuadraticRunningCost,
    QuadraticTerminalCost,
    RunOptions,
    SolverOptions,
    override_scenario,
    script_arguments,
    show_image,
    simulator_config_for,
)
from cofc_drake.jobs import report, sweep

UPRIGHT = np.array([np.pi, 0.0, 0.0, 0.0])

# %% tags=["parameters"]
# The options: from the command line in a script, these defaults in a notebook.
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/acrobot"), help="output folder")
parser.add_argument("--runs", type=int, default=4, help="runs of the sweep")
parser.add_argument("--scenario-text", default="{}", metavar="YAML",
                    help="fields set over the scenario, e.g. '{run: {solver: {max_iterations: 60}}}'")
options = script_arguments(parser)


# %%
@dataclasses.dataclass
class AcrobotScenario:
    """The acrobot's swing-up from hanging to upright at T, |elbow torque| <= torque_limit [N m]."""

    torque_limit: float = 8.0
    horizon: float = 4.0
    time_step: float = 0.01
    torque_weight: float = 0.01
    terminal_weight: list[float] = dataclasses.field(default_factory=lambda: [100.0, 100.0, 10.0, 10.0])
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
        solver=SolverOptions(max_iterations=500),  # the refinement converges after about 320
        perturbations=[Pulse(1.5, 1.7, [2.0])], simulator=simulator_config_for(0.01, 1e-8),
        controllers=ControllerOptions(cii_horizon_knots=50, rti_horizon_knots=30),
        sweep=PulseDistribution(count=1, start=[0.5, 3.0], duration=[0.1, 0.3], amplitude=[-2.0, 2.0])))


# %%
class AcrobotCase(Case):
    """Drake's `AcrobotPlant`, a perturbation torque added at the elbow."""

    name = "acrobot"
    scenario_type = AcrobotScenario
    controllers = ("feedforward", "ci", "saturated_lqr", "riccati_cqp", "cii", "rti")
    task_error_name = "|x(T) - upright|"
    success_threshold = 0.5

    def problems(self, scenario):
        return {"swing_up": OptimalControlProblem(
            AcrobotPlant(), x0=np.zeros(4), horizon=scenario.horizon, time_step=scenario.time_step,
            u_min=[-scenario.torque_limit], u_max=[scenario.torque_limit],
            terminal_cost=QuadraticTerminalCost(weight=np.diag(scenario.terminal_weight), target=UPRIGHT),
            running_cost=QuadraticRunningCost(input_weight=[scenario.torque_weight]))}

    def plant(self, scenario):
        return AcrobotPlant()

    def task_error(self, experiment, log):
        return float(np.linalg.norm(log.final_state - UPRIGHT))

    def add_visualization(self, builder, scenario, plant, meshcat):
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        AcrobotGeometry.AddToBuilder(builder, plant.get_output_port(0), scene_graph)
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)


# %% [markdown]
# ## The report and a small sweep, by the project's own jobs

# %%
experiment = Experiment(AcrobotCase(), override_scenario(AcrobotScenario(), options.scenario_text))
results = report.run_and_report(experiment, out_dir=options.out / "report")
summary = sweep.run(options.out / "sweep", experiment, runs=options.runs, workers=1)

# %% [markdown]
# ## The result, and why CI loses to the saturated LQR here
#
# Through the push, CI ends nearer the upright than feed-forward by a factor of about 40,
# but the saturated LQR (28) does better than CI: about 0.98 of the plan's cost against
# about 2.3 in the report (in the 4-run sweep of smaller pulses the medians are closer,
# about 1.04 against 1.06). That is a property of the law, not of
# this case's set-up. CI's feedback (18) is the box QP on the cQP coefficients of the
# plan, whose Hessian comes from the Lyapunov-type R of (11): the cost-to-go of the
# *open-loop* plan, as if no later input reacted to the push. The first-order optimal
# correction where the input is free is the Riccati one, which the LQR gains are. The
# acrobot's plan is free at about 95 % of its knots (the line above the table) and the upright is
# unstable, so every later input does react, and the open-loop R misjudges the push.
# Where the input sits at its bound, (18) is exact and (28) is not; `cofc-drake
# appendix` measures both against re-solves (docs/comparisons.md, "The Appendix's claim").

# %%
plan, problem = experiment.solution, experiment.problem
at_bound = np.mean(np.isclose(plan.u, problem.u_min) | np.isclose(plan.u, problem.u_max))
print(f"plan: {plan.status} after {plan.iterations} iterations, cost {plan.cost:.6g}, "
      f"input at its bound on {100 * at_bound:.0f} % of the knots")
print(f"{'response':>14} {'cost / plan':>12} {'|x(T) - upright|':>17} {'sweep median':>13}")
for name, entry in results["responses"].items():
    print(f"{name:>14} {entry['normalized']:12.4g} {entry['task_error']:17.4g} "
          f"{summary[name]['normalized_median']:13.4g}")
show_image(options.out / "report" / experiment.case.figure_name)
