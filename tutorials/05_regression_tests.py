"""Tutorial 5: guard your controller with a golden run, on Drake's pendulum.

Run it with ``python tutorials/05_regression_tests.py [--out DIR]``. The pendulum swings
up under a torque limit below its gravity torque; CI follows the plan through a push.
The tutorial records the closed loop as a golden (`cofc_drake.testing.record_golden`),
checks a fresh run against it (bit for bit here: deterministic mode), checks the run's
invariants, and then "breaks" the controller (its feedback gain off by 10 %) to show the
report a regression test gives: the first time the runs part, the signal, the largest
error, and a plot. In a test suite the ``golden`` fixture of the pytest plugin does the
same (``pytest --update-goldens`` records), see README "Regression tests".
"""

# %%
from __future__ import annotations

import argparse
import dataclasses
import pathlib
import tempfile

import matplotlib

matplotlib.use("Agg")
from pydrake.examples import PendulumPlant  # noqa: E402
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import Adder, LogVectorOutput  # noqa: E402

from cofc_drake import testing  # noqa: E402
from cofc_drake.controllers import ConstrainedFeedbackController  # noqa: E402
from cofc_drake.dynamics import simulator_config_for  # noqa: E402
from cofc_drake.experiment import RunLog  # noqa: E402
from cofc_drake.perturbations import Pulse, make_pulse_source  # noqa: E402
from cofc_drake.plants.drake_examples import make_pendulum_swing_up_problem  # noqa: E402
from cofc_drake.solver import SolverOptions, SuccessiveApproximationSolver  # noqa: E402


# %%
def closed_loop(problem, solution, *, gain_scale: float = 1.0) -> RunLog:
    """Step 1: the run to guard: CI on the pendulum, pushed by 0.4 N m over [1.0, 1.2) s."""
    if gain_scale != 1.0:  # the "regression": a feedback gain 10 % off
        solution = dataclasses.replace(solution, feedback_gain=gain_scale * solution.feedback_gain)
    builder = DiagramBuilder()
    pendulum = builder.AddNamedSystem("pendulum", PendulumPlant())  # a fresh plant per diagram
    controller = builder.AddNamedSystem("controller", ConstrainedFeedbackController(solution))
    push = builder.AddNamedSystem("push", make_pulse_source([Pulse(1.0, 1.2, [0.4])], 1))
    total = builder.AddSystem(Adder(2, 1))  # the push adds to the controller's torque
    builder.Connect(pendulum.get_state_output_port(), controller.get_estimated_state_input_port())
    builder.Connect(controller.get_actuation_output_port(), total.get_input_port(0))
    builder.Connect(push.get_output_port(), total.get_input_port(1))
    builder.Connect(total.get_output_port(), pendulum.get_input_port())
    logs = {name: LogVectorOutput(port, builder, publish_period=problem.time_step) for name, port in (
        ("x", pendulum.get_state_output_port()), ("u", controller.get_actuation_output_port()),
        ("status", controller.get_status_output_port()))}
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config_for(problem.time_step), simulator)
    context = simulator.get_mutable_context()
    pendulum.GetMyMutableContextFromRoot(context).SetContinuousState(problem.x0)
    simulator.AdvanceTo(problem.horizon)
    data = {name: log.FindLog(context).data().T for name, log in logs.items()}
    return RunLog("ci", t=logs["x"].FindLog(context).sample_times(), x=data["x"], u=data["u"],
                  status=data["status"], wall_seconds=0.0)


# %%
def main(out_dir: pathlib.Path) -> dict:
    """Step 2: record, check, break, read the report."""
    out_dir.mkdir(parents=True, exist_ok=True)
    problem = make_pendulum_swing_up_problem(horizon=3.5)
    solution = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=100)).solve()
    golden = testing.record_golden(closed_loop(problem, solution), out_dir / "pendulum_ci.npz")
    again = testing.compare_with_golden(closed_loop(problem, solution), golden)
    print("the same controller:", again.report())
    invariants = testing.check_invariants(closed_loop(problem, solution), u_min=problem.u_min,
                                          u_max=problem.u_max, max_fallbacks=0, problem=problem,
                                          plan_cost=solution.cost, max_cost_factor=10.0)
    print("invariants:", "all hold" if not invariants else "; ".join(invariants))
    broken_log = closed_loop(problem, solution, gain_scale=1.1)
    broken = testing.compare_with_golden(broken_log, golden)
    print("a gain 10 % off:", broken.report())
    plot = testing.plot_comparison(broken_log, golden, out_dir / "pendulum_ci_comparison.png", broken)
    print(f"wrote {golden} and {plot}")
    return {"again": again, "invariants": invariants, "broken": broken, "plot": plot}


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(tempfile.mkdtemp()))
    main(parser.parse_args().out)
