"""Deterministic mode gives the same run on any machine: every controller of the registry, on
both case studies and on Drake's pendulum, recorded on this machine as it is and then again
while busy processes load every core, must agree bit for bit.

A run here is the state, the input and the status columns that are not wall times
(qp_status, fallback, deadline_misses, budget_overruns, state_bounds). CI and CII with
the feedback's state bounds run on the pendulum within a velocity bound, where they act.
The load is bounded twice: the test stops it, and each busy process ends by itself after
`LOAD_SECONDS`.
"""

import contextlib
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import PENDULUM_VELOCITY_LIMIT, pendulum_swing_up, vsa_experiment_for
from pydrake.examples import PendulumPlant

from cofc_drake.controllers import CONTROLLERS, ControllerOptions, make_controller, make_plan
from cofc_drake.diagrams.ur10_experiment import X_A
from cofc_drake.experiment import run_diagram, simulate_closed_loop
from cofc_drake.perturbations import Pulse
from cofc_drake.plants.drake_examples import make_pendulum_swing_up_problem
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver
from cofc_drake.solvers.starts import SolveWarning

LOAD_SECONDS = 900.0
"""How long a busy process lives at most, should the test not stop it."""

UR10_SECONDS = 0.1
"""The UR10's runs: its first 100 control periods."""

_NOT_WALL_TIMES = [0, 1, 3, 5, 6]  # status columns that are not wall times


@contextlib.contextmanager
def busy_cores(per_core: int = 2):
    """`per_core` busy processes per core this process may run on, for the with block."""
    count = per_core * len(os.sched_getaffinity(0))
    code = f"import time\nend = time.monotonic() + {LOAD_SECONDS}\nwhile time.monotonic() < end:\n    pass\n"
    processes = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(count)]
    try:
        yield processes
    finally:
        for process in processes:
            process.kill()
        for process in processes:
            process.wait(timeout=60)


def fingerprint(log) -> tuple[np.ndarray, ...]:
    return log.x, log.u, np.asarray(log.status)[:, _NOT_WALL_TIMES]


@pytest.fixture(scope="module")
def runs(vsa_scenario, ur10_experiment):
    """{(case, controller): a function that runs it and returns its fingerprint}."""
    vsa = vsa_experiment_for(vsa_scenario, horizon=1.0, max_iterations=60)
    problem = make_pendulum_swing_up_problem(horizon=3.5)
    solution = SuccessiveApproximationSolver(problem, options=SolverOptions(max_iterations=100)).solve()
    pendulum_plan = make_plan([(problem, solution)], solver=SolverOptions())
    options = ControllerOptions(cii_horizon_knots=50)

    def vsa_run(name):
        return fingerprint(vsa.simulate(name))

    def ur10_run(name):
        diagram = ur10_experiment.make_diagram(controller=name)
        robot = diagram.GetSubsystemByName("ur10")
        return fingerprint(run_diagram(
            diagram, controller=name, duration=UR10_SECONDS,
            simulator_config=ur10_experiment.run.simulator,
            set_initial_state=lambda context: robot.SetPositionsAndVelocities(
                robot.GetMyMutableContextFromRoot(context), X_A)))

    def pendulum_run(name):
        controller = make_controller(name, pendulum_plan, options=options)
        return fingerprint(simulate_closed_loop(PendulumPlant(), controller, x0=problem.x0,
                                                duration=problem.horizon, name=name,
                                                perturbation=[Pulse(1.0, 1.2, [0.4])]))

    limit = PENDULUM_VELOCITY_LIMIT
    bounded = pendulum_swing_up(x_min=[np.nan, -limit], x_max=[np.nan, limit])
    with pytest.warns(SolveWarning, match="the terminal cost is 100% of the plan's cost"):
        bounded_solution = SuccessiveApproximationSolver(bounded).solve()
    bounded_plan = make_plan([(bounded, bounded_solution)], solver=SolverOptions())

    def bounded_run(name):
        controller = make_controller(name, bounded_plan,
                                     options=ControllerOptions(feedback_state_bounds=True))
        return fingerprint(simulate_closed_loop(PendulumPlant(), controller, x0=bounded.x0,
                                                duration=bounded.horizon, name=name,
                                                perturbation=[Pulse(1.0, 1.2, [0.4])]))

    cases = {("vsa", name): vsa_run for name in vsa.controllers}
    cases.update({("pendulum within a bound", name): bounded_run for name in ("ci", "cii")})
    cases.update({("ur10", name): ur10_run for name in ur10_experiment.controllers})
    cases.update({("pendulum", name): pendulum_run for name in CONTROLLERS})
    return cases


def test_every_controller_gives_the_same_run_bit_for_bit_while_every_core_is_busy(runs):
    assert {name for case, name in runs if case == "pendulum"} == set(CONTROLLERS)
    assert set(CONTROLLERS) <= {name for case, name in runs if case == "vsa"}
    assert set(CONTROLLERS) <= {name for case, name in runs if case == "ur10"}
    quiet = {key: run(key[1]) for key, run in runs.items()}
    with busy_cores() as load:
        loaded = {key: run(key[1]) for key, run in runs.items()}
        assert all(process.poll() is None for process in load), "the load stopped before the runs ended"
    differ = [f"{case}/{name}" for (case, name), signals in quiet.items()
              if not all(np.array_equal(a, b, equal_nan=True) for a, b in zip(signals, loaded[case, name],
                                                                             strict=True))]
    assert not differ, f"runs that changed under load: {differ}"
    # the runs are the controllers' own: feedback where it should be, not a fallback
    for (case, name), (_, _, status) in quiet.items():
        assert np.all(status[:, 1] == 0.0), f"{case}/{name} fell back"
    # the state bounds shaped CI's feedback on some steps; CII's preparation keeps them itself
    # on this plan (its forward pass has the rows), so its feedback's rows are checked, not needed
    assert np.any(quiet["pendulum within a bound", "ci"][2][:, 4] == 2.0)
    assert np.all(quiet["pendulum within a bound", "cii"][2][1:, 4] >= 1.0)
