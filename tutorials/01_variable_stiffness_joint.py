"""Tutorial 1: the variable-stiffness joint of the paper, step by step.

Run it with ``python tutorials/01_variable_stiffness_joint.py [--out DIR]``. It
builds the closed-loop diagram by hand, solves the optimal-control problem,
simulates CI with and without the perturbation, plots, and writes a Meshcat
replay. ``COFC_TUTORIAL_HORIZON`` shortens the run (the test suite uses 2 s).
"""

# %%
from __future__ import annotations

import argparse
import os
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import LogVectorOutput  # noqa: E402

from cofc_drake import (  # noqa: E402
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
    simulator_config_for,
    start_meshcat,
)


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


# %%
def simulate(diagram, state_log, input_log, x0, horizon, time_step):
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config_for(time_step), simulator)
    context = simulator.get_mutable_context()
    plant = diagram.GetSubsystemByName("plant")
    diagram.GetMutableSubsystemContext(plant, context).SetContinuousState(x0)
    simulator.AdvanceTo(horizon)
    states = state_log.FindLog(context)
    inputs = input_log.FindLog(context)
    return states.sample_times(), states.data().T, inputs.data().T


# %%
def main(out_dir: pathlib.Path, horizon: float) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    # 1. The plant (22) and the problem (23): damp the joint's energy by time T.
    params = VariableStiffnessJointParams(beta=0.05, kmin=1.0, eps=0.5, alpha=5.0)
    plant = VariableStiffnessJoint(params=params)
    x0 = np.array([0.6, 0.0, 0.0, 0.0])
    problem = OptimalControlProblem(
        plant, x0=x0, horizon=horizon, time_step=0.01, u_min=[0.0], u_max=[1.0],
        terminal_cost=QuadraticTerminalCost(weight=np.diag([params.kmin, 1.0, 0.0, 0.0])),
        input_port="actuator_position")

    # 2. Solve offline: u_opt, x_opt and the cQP coefficients of (18) at every knot. The
    #    problem is nonconvex, so the default solve tries several starts (zero, the bounds'
    #    midpoint and ends, random inputs) on a coarser grid, drops those far above the best
    #    after 20 iterations, and refines the two most promising on this grid.
    #    min_eigenvalue is the floor of footnote 1 on the cQP Hessian CI uses (Luu = 0 here).
    solver = SuccessiveApproximationSolver(problem, options=SolverOptions(min_eigenvalue=3e-5))
    solution = solver.solve(progress=True)
    costs = {s["name"]: f"{s['cost']:.3g}" + (" (dropped)" if "dropped" in s else "")
             for s in solution.diagnostics["starts"] if "cost" in s}
    print(f"starts on the coarse grid: {costs}; refined: {solution.diagnostics['candidates']}")
    print(f"solved: {solution.status}, {solution.iterations} iterations, cost {solution.cost:.4g}")

    # 3. Close the loop with CI, without and with a square-pulse perturbation.
    pulses = [Pulse(1.0, 1.45, (-0.12,))]
    runs = {}
    for label, perturbation in (("unperturbed", []), ("perturbed", pulses)):
        diagram, state_log, input_log = build_loop(params, solution, perturbation)
        runs[label] = simulate(diagram, state_log, input_log, x0, horizon, problem.time_step)
    energies = {k: float(mechanical_energy(v[1][-1], params.kmin)) for k, v in runs.items()}
    print("terminal energy:", energies)

    # 4. Plot q and u of both runs beside the plan.
    fig, (ax_q, ax_u) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    ax_q.plot(solution.t, solution.x[:, 0], color="0.6", lw=3, label="x_opt")
    for label, (t, x, u) in runs.items():
        ax_q.plot(t, x[:, 0], label=f"CI, {label}")
        ax_u.step(t, u[:, 0], where="pre", label=f"CI, {label}")
    ax_q.set_ylabel("q [rad]")
    ax_u.set_ylabel("u")
    ax_u.set_xlabel("t [s]")
    ax_q.legend()
    fig.savefig(out_dir / "tutorial01.png", dpi=100)
    plt.close(fig)

    # 5. Replay the perturbed run in Meshcat (listening on 127.0.0.1 only) and save it.
    meshcat = start_meshcat()
    diagram, state_log, input_log = build_loop(params, solution, pulses, meshcat=meshcat)
    meshcat.StartRecording(set_visualizations_while_recording=False)
    simulate(diagram, state_log, input_log, x0, horizon, problem.time_step)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    (out_dir / "tutorial01_replay.html").write_text(meshcat.StaticHtml())
    print(f"wrote {out_dir}/tutorial01.png and tutorial01_replay.html")
    return {"solution": solution, "energies": energies}


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/tutorial01")
    args = parser.parse_args()
    main(pathlib.Path(args.out), float(os.environ.get("COFC_TUTORIAL_HORIZON", "10.0")))
