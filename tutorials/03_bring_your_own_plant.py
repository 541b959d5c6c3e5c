"""Tutorial 3: CI on a plant of your own, here Drake's cart-pole, with a tight force limit.

Run it as a script, ``python tutorials/03_bring_your_own_plant.py [--out DIR] [--time-step H]``,
or open it as a notebook (jupytext, VS Code) and run its cells. Nothing in cofc-drake
knows the cart-pole: any Drake System with continuous state, one vector input (name it
when there are several) and AutoDiffXd support will do, and a MultibodyPlant loaded
from your own URDF/SDF is one. The tutorial swings the pole up
with the cart force limited to 40 N (the plan sits on that limit most of the time),
pushes the pole during the swing, and compares CI with the saturated LQR (28) and with
feed-forward alone. It ends with the errors a plant that cannot be used gives.
"""

# %%
from __future__ import annotations

import argparse
import pathlib

import matplotlib.pyplot as plt
import numpy as np
from pydrake.common import FindResourceOrThrow
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from cofc_drake import (
    PLAN_COLOR,
    ConstrainedFeedbackController,
    DiscreteDynamics,
    FeedforwardController,
    OptimalControlProblem,
    Pulse,
    QuadraticRunningCost,
    QuadraticTerminalCost,
    SaturatedLinearFeedbackController,
    SolverOptions,
    SuccessiveApproximationSolver,
    controller_color,
    lqr_gains,
    make_pulse_source,
    script_arguments,
    show_figure,
    simulator_config_for,
)

CART_POLE = "drake/examples/multibody/cart_pole/cart_pole.sdf"
FORCE_LIMIT = 40.0  # [N] on the cart
UPRIGHT = np.array([0.0, np.pi, 0.0, 0.0])  # [cart x, pole angle (0 = hanging), their rates]

# %% tags=["parameters"]
# The options: from the command line in a script, these defaults in a notebook.
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/tutorial03"), help="output folder")
parser.add_argument("--time-step", type=float, default=0.01, help="the knots' spacing [s]")
options = script_arguments(parser)


# %%
def cart_pole(time_step: float = 0.0) -> MultibodyPlant:
    """Step 1: your plant. Here Drake's own cart-pole model; any URDF/SDF works the same way."""
    plant = MultibodyPlant(time_step)
    Parser(plant).AddModels(FindResourceOrThrow(CART_POLE))
    plant.Finalize()
    return plant


# %%
def swing_up_problem(plant, *, time_step: float, horizon: float = 3.0) -> OptimalControlProblem:
    """Step 2: the optimal-control problem: reach the upright at T with little force."""
    return OptimalControlProblem(
        plant, x0=np.zeros(4), horizon=horizon, time_step=time_step,
        u_min=[-FORCE_LIMIT], u_max=[FORCE_LIMIT],
        terminal_cost=QuadraticTerminalCost(weight=np.diag([1e3, 1e4, 1e3, 1e3]), target=UPRIGHT),
        running_cost=QuadraticRunningCost(num_states=4, num_inputs=1, input_weight=[[0.02]]),
        input_port="actuation",  # the default for a port of that name; another plant names its own
        integrator="semi_implicit_euler")  # its state is [q, v] with qdot = v


# %%
def simulate(plant, controller, problem, pulse: Pulse):
    """Step 3: the closed loop, with a push on the pole through the applied-force port."""
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    builder.AddSystem(controller)
    push = builder.AddSystem(make_pulse_source([pulse], plant.num_velocities()))
    builder.Connect(plant.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), plant.get_actuation_input_port())
    builder.Connect(push.get_output_port(), plant.get_applied_generalized_force_input_port())
    x_log = LogVectorOutput(plant.get_state_output_port(), builder, problem.time_step)
    u_log = LogVectorOutput(controller.get_actuation_output_port(), builder, problem.time_step)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config_for(problem.time_step, accuracy=1e-7), simulator)
    simulator.AdvanceTo(problem.horizon)
    context = simulator.get_context()
    return (x_log.FindLog(context).sample_times(), x_log.FindLog(context).data().T,
            u_log.FindLog(context).data().T)


# %%
def unusable_plants() -> dict[str, str]:
    """Step 6: what a plant that cannot be used says."""
    messages = {}
    try:  # a discrete-time MultibodyPlant: the solver needs continuous state
        DiscreteDynamics(cart_pole(time_step=0.01), time_step=0.01, input_port="actuation")
    except ValueError as error:
        messages["discrete state"] = str(error)
    try:  # a control input the plant does not have
        DiscreteDynamics(cart_pole(), time_step=0.01, input_port="force")
    except ValueError as error:
        messages["unknown input"] = str(error)
    return messages


# %% [markdown]
# ## 4. Solve the swing-up
# The default solve: the starts of `SolverOptions.starts` and three random input sequences
# on a 5x coarser grid, screened after 20 iterations, the cheapest on the coarse grid and
# the cheapest rolled out on this grid refined here by the exact (proximal) subproblem.

# %%
problem = swing_up_problem(cart_pole(), time_step=options.time_step)
solver = SuccessiveApproximationSolver(problem, options=SolverOptions(
    max_iterations=200, initial_regularization=1e-3, relative_tolerance=1e-10))
solution = solver.solve(progress=True)
saturated_fraction = float(np.mean(np.abs(solution.u) >= FORCE_LIMIT * (1 - 1e-9)))
print(f"solved: {solution.status} after {solution.iterations} iterations, cost {solution.cost:.4g}; "
      f"the plan is at the force limit {100 * saturated_fraction:.0f} % of the time")

# %% [markdown]
# ## 5. The same push for every controller, each in its own diagram (a fresh plant)

# %%
pulse = Pulse(1.0, 1.1, (0.0, 1.5))  # 1.5 N m on the pole for 0.1 s
controllers = {
    "feed-forward": lambda: FeedforwardController(solution),
    "saturated LQR (28)": lambda: SaturatedLinearFeedbackController(
        solution, gains=lqr_gains(problem, solution)),
    "CI": lambda: ConstrainedFeedbackController(solution),
}
runs = {name: simulate(cart_pole(), make(), problem, pulse) for name, make in controllers.items()}
errors = {name: float(np.linalg.norm(x[-1] - UPRIGHT)) for name, (_, x, _) in runs.items()}

# %% [markdown]
# ## 6. What a plant that cannot be used says

# %%
messages = unusable_plants()
for case, message in messages.items():
    print(f"unusable plant ({case}): {message}")

# %% [markdown]
# ## 7. The result: the distance from the upright at T, and the runs

# %%
for name, error in errors.items():
    print(f"{name:>20}: |x(T) - upright| = {error:.4f}")
fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
# the project's colours: the registry's name of each response, the plan in orange
registry = {"feed-forward": "feedforward", "saturated LQR (28)": "saturated_lqr", "CI": "ci"}
axes[0].plot(solution.t, solution.x[:, 1], color=PLAN_COLOR, alpha=0.6, lw=3, label="plan")
for name, (t, x, u) in runs.items():
    axes[0].plot(t, x[:, 1], lw=1, color=controller_color(registry[name]), label=name)
    axes[1].step(t, u[:, 0], where="pre", lw=0.8, color=controller_color(registry[name]), label=name)
for ax in axes:
    ax.axvspan(pulse.start, pulse.stop, color="tab:red", alpha=0.12, lw=0, label="push")
axes[1].axhline(FORCE_LIMIT, color="k", ls="--", lw=0.8, label="force limit")
axes[1].axhline(-FORCE_LIMIT, color="k", ls="--", lw=0.8)
axes[0].set_ylabel("pole angle [rad]")
axes[0].legend(fontsize=8, loc="lower right")
axes[1].set_ylabel("cart force [N]")
axes[1].set_xlabel("t [s]")
print("wrote", show_figure(fig, options.out / "tutorial03.png"))
