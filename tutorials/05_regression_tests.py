"""Tutorial 5: guard your controller with a golden run, on Drake's pendulum.

Run it as a script, ``python tutorials/05_regression_tests.py [--out DIR]``, or open it
as a notebook (jupytext, VS Code) and run its cells. The pendulum swings
up under a torque limit below its gravity torque; CI follows the plan through a push.
The tutorial records the closed loop as a golden (`cofc_drake.testing.record_golden`),
checks a fresh run against it (bit for bit here: deterministic mode), checks the run's
invariants, and then "breaks" the controller (its feedback gain off by 10 %) to show the
report a regression test gives: per signal, the first time the runs part, the element by
name, both values there, the tolerance and by how much it is exceeded, the largest error;
and a plot of both runs with each signal's error against its tolerance. The closed loop
is one call, `simulate_closed_loop`. In a test suite the ``golden`` fixture of the pytest
plugin does the same (``pytest --update-goldens`` records), see README "Regression tests".
"""

# %%
from __future__ import annotations

import argparse
import dataclasses
import pathlib
import tempfile

from pydrake.examples import PendulumPlant

from cofc_drake import (
    ConstrainedFeedbackController,
    Pulse,
    RunLog,
    SolverOptions,
    SuccessiveApproximationSolver,
    make_pendulum_swing_up_problem,
    script_arguments,
    show_image,
    simulate_closed_loop,
    testing,
)

# %% tags=["parameters"]
# The options: from the command line in a script, these defaults in a notebook.
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(tempfile.mkdtemp()),
                    help="where the golden and the plot go (default: a fresh temporary folder)")
options = script_arguments(parser)


# %%
def closed_loop(problem, solution, *, gain_scale: float = 1.0) -> RunLog:
    """Step 1: the run to guard: CI on the pendulum, pushed by 0.4 N m over [1.0, 1.2) s.

    `simulate_closed_loop` wires the plant's state to the controller and the controller's
    torque, plus the push, to the plant; it logs x, u and the status at the control period.
    """
    if gain_scale != 1.0:  # the "regression": a feedback gain 10 % off
        solution = dataclasses.replace(solution, feedback_gain=gain_scale * solution.feedback_gain)
    return simulate_closed_loop(PendulumPlant(), ConstrainedFeedbackController(solution), x0=problem.x0,
                                duration=problem.horizon, perturbation=[Pulse(1.0, 1.2, [0.4])], name="ci",
                                state_names=["theta", "theta_dot"], input_names=["tau"])


# %% [markdown]
# ## 2. Record the golden, compare a fresh run with it, check the invariants

# %%
options.out.mkdir(parents=True, exist_ok=True)
problem = make_pendulum_swing_up_problem(horizon=3.5)
solution = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=100)).solve()
golden = testing.record_golden(closed_loop(problem, solution), options.out / "pendulum_ci.npz")
again = testing.compare_with_golden(closed_loop(problem, solution), golden)
print("the same controller:", again.report())
invariants = testing.check_invariants(closed_loop(problem, solution), u_min=problem.u_min,
                                      u_max=problem.u_max, max_fallbacks=0, problem=problem,
                                      plan_cost=solution.cost, max_cost_factor=10.0)
print("invariants:", "all hold" if not invariants else "; ".join(invariants))

# %% [markdown]
# ## 3. The result: break the controller and read the report and the plot

# %%
broken_log = closed_loop(problem, solution, gain_scale=1.1)
broken = testing.compare_with_golden(broken_log, golden)
print("a gain 10 % off:", broken.report())
plot = testing.plot_comparison(broken_log, golden, options.out / "pendulum_ci_comparison.png", broken)
print(f"wrote {golden} and {plot}")
show_image(plot)
