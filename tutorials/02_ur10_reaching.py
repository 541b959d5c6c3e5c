"""Tutorial 2: a UR10 reach with CI, built by hand.

Run it as a script, ``python tutorials/02_ur10_reaching.py [--out DIR] [--time-step H]``,
or open it as a notebook (jupytext, VS Code) and run its cells. It loads the robot
from ``models/ur10/ur10.urdf``, solves the reach A -> B of the paper's Section V on the
controller's model (25), wires CI, the computed-torque compensation and a perturbation
source around a robot that differs from the model, simulates with and without
feedback, plots, and writes a Meshcat replay. The default grid is 5 ms; the test
suite runs it at 10 ms.
"""

# %%
from __future__ import annotations

import argparse
import pathlib

import matplotlib.pyplot as plt
import numpy as np
from pydrake.geometry import MeshcatVisualizer
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput

from cofc_drake import (
    ComputedTorqueCompensation,
    ComputedTorqueModel,
    ConstrainedFeedbackController,
    FeedforwardController,
    JointFrictionForce,
    ModelError,
    OptimalControlProblem,
    Pulse,
    QuadraticRunningCost,
    QuadraticTerminalCost,
    SolverOptions,
    SuccessiveApproximationSolver,
    make_pulse_source,
    make_ur10_plant,
    script_arguments,
    show_figure,
    start_meshcat,
)

PI = np.pi
# Poses A and B of the paper's Section V, at rest.
X_A = np.array([0, -4 / 9 * PI, 1 / 6 * PI, 1 / 2 * PI, 1 / 2 * PI, 0, 0, 0, 0, 0, 0, 0])
X_B = np.array([1 / 4 * PI, -7 / 36 * PI, 2 / 9 * PI, 1 / 3 * PI, 1 / 9 * PI, 1 / 6 * PI, 0, 0, 0, 0, 0, 0])
U_MAX = np.array([40.0, 35.0, 15.0, 5.0, 10.0, 5.0])  # bounds on the computed-torque control [Nm]

# %% tags=["parameters"]
# The options: from the command line in a script, these defaults in a notebook.
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/tutorial02"), help="output folder")
parser.add_argument("--time-step", type=float, default=0.005, help="the knots' spacing [s]")
options = script_arguments(parser)


# %%
def solve_reach(time_step: float, horizon: float = 1.5):
    """Step 1: the optimal-control problem (26) on the controller's model, and its solution."""
    # The controller's model (25): x = [q, qdot], xdot = [qdot; M(q)^-1 u], from the nominal URDF.
    model = ComputedTorqueModel()
    # Our costs are 1/2 e'We, so the paper's ||e||^2_W is written with 2 W.
    terminal = QuadraticTerminalCost(
        weight=2 * 100 * np.diag([2e6, 2e6, 2e6, 5e4, 100, 100, 20, 1, 1, 1, 1, 1]), target=X_B)
    running = QuadraticRunningCost(num_states=12, num_inputs=6, input_weight=2 * 200 * np.eye(6))
    problem = OptimalControlProblem(
        model, x0=X_A, horizon=horizon, time_step=time_step, u_min=-U_MAX, u_max=U_MAX,
        terminal_cost=terminal, running_cost=running, integrator="semi_implicit_euler")
    # The default subproblem solves (5) exactly; with no running state term it is condensed
    # onto 12 dual variables whatever the horizon (see SolverOptions.subproblem). One start,
    # u = 0, instead of the default multi-start: on this task it reaches the same optimum
    # as crocoddyl, and every further start costs another coarse solve.
    options = SolverOptions(max_iterations=100, initial_regularization=1e-3, relative_tolerance=1e-10,
                            starts=("zero",), random_starts=0)
    solution = SuccessiveApproximationSolver(problem, options=options).solve(progress=True)
    print(f"solved: {solution.status} after {solution.iterations} iterations, cost {solution.cost:.6g}, "
          f"{solution.seconds:.1f} s")
    return problem, solution


# %%
def build(controller, *, model_error: ModelError, pulse: Pulse, meshcat=None):
    """Step 2: robot, friction, perturbation, compensation and controller in one diagram."""
    builder = DiagramBuilder()
    # The simulated robot: the URDF with the model error (heavier/lighter links, a payload).
    robot = make_ur10_plant(model_error=model_error, builder=builder)
    # tau = u + C + G + F_known, computed from the *controller's* (nominal) model.
    compensation = builder.AddNamedSystem(
        "compensation", ComputedTorqueCompensation(friction=model_error.known_friction))
    builder.AddNamedSystem("controller", controller)
    friction = builder.AddNamedSystem("friction", JointFrictionForce(model_error.friction))
    perturbation = builder.AddNamedSystem("perturbation", make_pulse_source([pulse], 6))
    forces = builder.AddNamedSystem("forces", Adder(2, 6))
    builder.Connect(robot.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(robot.get_state_output_port(), compensation.get_state_input_port())
    builder.Connect(robot.get_state_output_port(), friction.get_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), compensation.get_control_input_port())
    builder.Connect(compensation.get_torque_output_port(), robot.get_actuation_input_port())
    builder.Connect(friction.get_output_port(), forces.get_input_port(0))
    builder.Connect(perturbation.get_output_port(), forces.get_input_port(1))
    builder.Connect(forces.get_output_port(), robot.get_applied_generalized_force_input_port())
    state_log = LogVectorOutput(robot.get_state_output_port(), builder, controller.time_step)
    u_log = LogVectorOutput(controller.get_actuation_output_port(), builder, controller.time_step)
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, builder.GetSubsystemByName("scene_graph"), meshcat)
    return builder.Build(), robot, state_log, u_log


# %%
def simulate(diagram, robot, state_log, u_log, duration: float, time_step: float):
    """Step 3: integrate (RK3 with error control, steps no longer than the control period)."""
    simulator = Simulator(diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=time_step,
                                         accuracy=1e-6, use_error_control=True), simulator)
    context = simulator.get_mutable_context()
    robot.SetPositionsAndVelocities(robot.GetMyMutableContextFromRoot(context), X_A)
    simulator.AdvanceTo(duration)
    states, inputs = state_log.FindLog(context), u_log.FindLog(context)
    return states.sample_times(), states.data().T, inputs.data().T


# %% [markdown]
# ## 1. Solve the reach on the controller's model

# %%
problem, solution = solve_reach(options.time_step)

# %% [markdown]
# ## 2. Feed-forward and CI on a robot that differs from the model, through the same push
# The CI run is recorded for a Meshcat replay. Past T the controllers would hold their
# last knot; the plan ends moving (its terminal velocity weights are small), so the runs
# stop at T.

# %%
model_error = ModelError.draw(seed=1)  # links +-5 %, 0.5 kg payload, friction half known
pulse = Pulse(0.48, 0.68, (10.0, 10.0, 10.0, 2.0, 2.0, 2.0))  # torques on the robot [Nm]
runs = {}
meshcat = start_meshcat(announce=False)  # 127.0.0.1 only; it records the replay file
for name, controller in (("feed-forward", FeedforwardController(solution)),
                         ("CI", ConstrainedFeedbackController(solution))):
    record = name == "CI"
    parts = build(controller, model_error=model_error, pulse=pulse, meshcat=meshcat if record else None)
    if record:
        meshcat.StartRecording(frames_per_second=32.0, set_visualizations_while_recording=False)
    runs[name] = simulate(*parts, problem.horizon, options.time_step)
    if record:
        meshcat.StopRecording()
        meshcat.PublishRecording()
options.out.mkdir(parents=True, exist_ok=True)
(options.out / "tutorial02_replay.html").write_text(meshcat.StaticHtml())
print(f"wrote {options.out / 'tutorial02_replay.html'} (open it in a browser)")

# %% [markdown]
# ## 3. The result: the error at T and the joints against the plan

# %%
errors = {name: float(np.linalg.norm(x[problem.num_knots, :6] - X_B[:6])) for name, (_, x, _) in runs.items()}
for name, error in errors.items():
    print(f"{name:>12}: |q(T) - q_B| = {error:.4f} rad")
fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
for j, color in zip(range(6), plt.cm.tab10.colors, strict=False):
    axes[0].plot(solution.t, solution.x[:, j], color=color, lw=2.5, alpha=0.35)
    for name, style in (("feed-forward", ":"), ("CI", "-")):
        t, x, u = runs[name]
        axes[0].plot(t, x[:, j], color=color, ls=style, lw=1)
        axes[1].step(t, u[:, j] / U_MAX[j], where="pre", color=color, ls=style, lw=0.8)
for ax in axes:
    ax.axvspan(pulse.start, pulse.stop, color="tab:red", alpha=0.12, lw=0)
axes[0].set_ylabel("q [rad]")
axes[0].set_title("thick: plan; dotted: feed-forward; solid: CI; shaded: perturbation; colour: joint")
axes[1].set_ylabel("u / u_max")
axes[1].set_xlabel("t [s]")
print("wrote", show_figure(fig, options.out / "tutorial02.png"))
