"""Tutorial 1: the variable-stiffness joint of the paper, step by step.

Run it as a script, ``python tutorials/01_variable_stiffness_joint.py [--out DIR]
[--horizon T]``, or open it as a notebook (Jupyter with jupytext, or VS Code) and run
its cells: the figure is then shown inline as well. It builds the closed-loop diagram
by hand, solves the optimal-control problem, simulates CI with and without the
perturbation, plots, and writes a Meshcat replay.
"""

# %%
from __future__ import annotations

import argparse
import pathlib

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from cofc_drake import (
    ConstrainedFeedbackController,
    OptimalControlProblem,
    Pulse,
    QuadraticTerminalCost,
    SolverOptions,
    SuccessiveApproximationSolver,
    VariableStiffnessJoint,
    VariableStiffnessJointParams,
    VariableStiffnessJointVisualizer,
    make_pulse_source,
    mechanical_energy,
    script_arguments,
    show_figure,
    simulator_config_for,
    start_meshcat,
)

# %% tags=["parameters"]
# The options: from the command line in a script, these defaults in a notebook.
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/tutorial01"), help="output folder")
parser.add_argument("--horizon", type=float, default=10.0, help="the horizon T [s] (the paper's: 10)")
options = script_arguments(parser)


# %%
def build_loop(plant_params, solution, pulses, meshcat=None):
    """Plant, CI controller, perturbation source and loggers, wired by name."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", VariableStiffnessJoint(params=plant_params))
    controller = builder.AddNamedSystem("controller", ConstrainedFeedbackController(solution))
    builder.Connect(plant.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), plant.get_actuator_position_input_port())
    if pulses:
        source = builder.AddNamedSystem("perturbation", make_pulse_source(pulses, 1))
        builder.Connect(source.get_output_port(), plant.get_perturbation_input_port())
    state_log = LogVectorOutput(plant.get_state_output_port(), builder, solution.time_step)
    input_log = LogVectorOutput(controller.get_actuation_output_port(), builder, solution.time_step)
    if meshcat is not None:
        viz = builder.AddNamedSystem("visualizer", VariableStiffnessJointVisualizer(meshcat=meshcat))
        builder.Connect(plant.get_state_output_port(), viz.get_state_input_port())
    return builder.Build(), state_log, input_log


def simulate(diagram, state_log, input_log, x0, horizon, time_step):
    """Runs the diagram from x0 over the horizon; returns the logged (t, x, u)."""
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config_for(time_step), simulator)
    context = simulator.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    diagram.GetMutableSubsystemContext(plant, context).SetContinuousState(x0)
    simulator.AdvanceTo(horizon)
    states = state_log.FindLog(context)
    inputs = input_log.FindLog(context)
    return states.sample_times(), states.data().T, inputs.data().T


# %% [markdown]
# ## 1. The plant (22) and the problem (23)
# Damp the joint's mechanical energy by time T with the stiffness actuator u in [0, 1].

# %%
params = VariableStiffnessJointParams(beta=0.05, kmin=1.0, eps=0.5, alpha=5.0)
plant = VariableStiffnessJoint(params=params)
x0 = np.array([0.6, 0.0, 0.0, 0.0])
problem = OptimalControlProblem(
    plant, x0=x0, horizon=options.horizon, time_step=0.01, u_min=[0.0], u_max=[1.0],
    terminal_cost=QuadraticTerminalCost(weight=np.diag([params.kmin, 1.0, 0.0, 0.0])),
    input_port="actuator_position")

# %% [markdown]
# ## 2. Solve offline
# u_opt, x_opt and the cQP coefficients of (18) at every knot. The problem is nonconvex,
# so the default solve tries several starts (zero, the bounds' midpoint and ends, random
# inputs) on a coarser grid, drops those far above the best after 20 iterations, and
# refines the most promising on this grid. `min_eigenvalue` is the floor of footnote 1
# on the cQP Hessian CI uses (Luu = 0 here).

# %%
solver = SuccessiveApproximationSolver(problem, options=SolverOptions(min_eigenvalue=3e-5))
solution = solver.solve(progress=True)
for start in solution.diagnostics["starts"]:
    fate = start.get("dropped", "refined" if start["name"] in solution.diagnostics["candidates"] else "kept")
    cost = f"coarse cost {start['cost']:.4g}" if "cost" in start else "not solved"
    print(f"  start {start['name']!r}: {cost}; {fate}")
print(f"solved: {solution.status}, {solution.iterations} iterations, cost {solution.cost:.4g}")

# %% [markdown]
# ## 3. Close the loop with CI, without and with a square-pulse perturbation

# %%
pulses = [Pulse(1.0, 1.45, (-0.12,))]
runs = {}
for label, perturbation in (("unperturbed", []), ("perturbed", pulses)):
    diagram, state_log, input_log = build_loop(params, solution, perturbation)
    runs[label] = simulate(diagram, state_log, input_log, x0, options.horizon, problem.time_step)
energies = {label: float(mechanical_energy(x[-1], params.kmin)) for label, (_, x, _) in runs.items()}

# %% [markdown]
# ## 4. Replay the perturbed run in Meshcat (listening on 127.0.0.1 only) and save it

# %%
meshcat = start_meshcat(announce=False)  # records the replay file; no live view announced
diagram, state_log, input_log = build_loop(params, solution, pulses, meshcat=meshcat)
meshcat.StartRecording(set_visualizations_while_recording=False)
simulate(diagram, state_log, input_log, x0, options.horizon, problem.time_step)
meshcat.StopRecording()
meshcat.PublishRecording()
options.out.mkdir(parents=True, exist_ok=True)
(options.out / "tutorial01_replay.html").write_text(meshcat.StaticHtml())
print(f"wrote {options.out / 'tutorial01_replay.html'} (open it in a browser)")

# %% [markdown]
# ## 5. The result: q and u of both runs beside the plan, and the energy left at T

# %%
print(f"{'run':>12}  terminal energy   (plan: {solution.cost:.4g})")
for label, energy in energies.items():
    print(f"{label:>12}  {energy:.4g}")
fig, (ax_q, ax_u) = plt.subplots(2, 1, sharex=True, figsize=(8, 5), constrained_layout=True)
ax_q.plot(solution.t, solution.x[:, 0], color="0.6", lw=3, label="plan x_opt")
for label, (t, x, u) in runs.items():
    ax_q.plot(t, x[:, 0], label=f"CI, {label}")
    ax_u.step(t, u[:, 0], where="pre", label=f"CI, {label}")
for ax in (ax_q, ax_u):
    ax.axvspan(pulses[0].start, pulses[0].stop, color="tab:red", alpha=0.12, lw=0, label="pulse")
ax_q.set_ylabel("q [rad]")
ax_u.set_ylabel("u")
ax_u.set_xlabel("t [s]")
ax_q.legend(loc="upper right", fontsize=8)
print("wrote", show_figure(fig, options.out / "tutorial01.png"))
