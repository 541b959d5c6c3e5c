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
writes the report (results.json, acrobot.png, scenario.yaml, replay.html) and a
small sweep (runs.jsonl, summary.json, sweep.png). ``register_case(AcrobotCase)``
would make it a ``cofc-drake`` command in this process; an entry point in the group
``cofc_drake.cases`` of a package does so for good.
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
    simulator_config_for,
)
from cofc_drake.jobs import report, sweep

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
    run: RunOptions = dataclasses.field(default_factory=lambda: RunOptions(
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


# %%
def main(out_dir: pathlib.Path, scenario: AcrobotScenario | None = None, *, runs: int = 4,
         progress: bool = True) -> dict:
    """The report and a `runs`-run sweep of the acrobot, with the project's jobs."""
    experiment = Experiment(AcrobotCase(), scenario)
    results = report.run_and_report(experiment, out_dir=out_dir / "report", progress=progress)
    summary = sweep.run(out_dir / "sweep", experiment, runs=runs, workers=1, progress=progress)
    return {"experiment": experiment, "results": results, "sweep": summary}


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/acrobot")
    main(pathlib.Path(parser.parse_args().out))
