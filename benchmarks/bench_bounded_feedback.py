"""Benchmark of CI and CII on plans that ride their state bounds, with and without the one-step rows.

    python benchmarks/bench_bounded_feedback.py [--out benchmarks/results/bounded_feedback.json]

(about 3 minutes on the 2-core VM, deterministic mode).

First the nominal case: every law on the exact model with nothing perturbing it, its largest
|x - plan| over feed-forward's (which the plant's integrator against the plan's RK4 map
sets) and its largest excess over a bound, on the issue's pendulum (10 ms knots, |v| within
0.9 of the unbounded plan's peak), the same on 50 ms knots, and the arm below (exact links).

Plants of two kinds the case studies are not: Drake's pendulum (`PendulumPlant`, a velocity
bound, 50 ms knots, exact model) and a 3-link arm from a URDF (`cofc_drake.plants.planar_arm`,
its velocity limits as state bounds, 20 ms knots, the plant's links 10 % heavier than the
model's), each also with a position limit holding its first joint (the arm) and each also
unbounded (the same task without the bounds, for the costs relative to their plans). Per
task a torque pulse in the middle of the run. Per law (feed-forward, CI, CII, each of CI and
CII also with `feedback_state_bounds`): the run's cost over its plan's, the largest excess
over a state bound as a fraction of the bound's scale, and how many feedbacks the rows
shaped.
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import sys
import warnings

import numpy as np
from _results import machine, write  # benchmarks/_results.py
from pydrake.examples import PendulumPlant

from cofc_drake import (
    ConstrainedFeedbackController,
    FeedforwardController,
    OptimalControlProblem,
    Pulse,
    RealTimeIterationController,
    RiccatiConstrainedFeedbackController,
    SaturatedLinearFeedbackController,
    SuccessiveApproximationSolver,
    UpdatedConstrainedFeedbackController,
    lqr_gains,
    riccati_coefficients,
    simulate_closed_loop,
    status_columns,
)
from cofc_drake.controllers.state_bounds import OneStepStateBounds
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.plants.drake_examples import make_pendulum_swing_up_problem
from cofc_drake.plants.planar_arm import make_planar_arm_plant, make_planar_arm_problem
from cofc_drake.solvers.solver import state_bound_scale
from cofc_drake.solvers.starts import SolveWarning

ARM = dict(effort=(20.0, 10.0, 5.0), velocity=(1.8, 0.6, 0.12), position=(3.0, 3.0, 3.0))


def pendulum_task(bounded: bool) -> tuple:
    limit = 7.0
    bounds = dict(x_min=[np.nan, -limit], x_max=[np.nan, limit]) if bounded else {}
    problem = OptimalControlProblem(
        PendulumPlant(), x0=np.zeros(2), horizon=3.5, time_step=0.05, u_min=[-1.5], u_max=[1.5],
        input_port="tau",
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 10.0]), target=[np.pi, 0.0]),
        running_cost=QuadraticRunningCost(input_weight=[0.01]), **bounds)
    return problem, PendulumPlant, [Pulse(1.5, 1.7, [0.3])]


def arm_task(bounded: bool, position: tuple = ARM["position"]) -> tuple:
    urdf = {**ARM, "position": position}
    problem = make_planar_arm_problem(horizon=1.5, time_step=0.02, within_limits=bounded, **urdf)
    heavier = functools.partial(make_planar_arm_plant, mass=1.1, **urdf)
    return problem, heavier, [Pulse(0.6, 0.7, [1.0, 0.5, 0.1])]


TASKS = {
    "pendulum, velocity bound": functools.partial(pendulum_task, True),
    "pendulum, unbounded": functools.partial(pendulum_task, False),
    "arm, velocity limits": functools.partial(arm_task, True),
    "arm, velocity and position limits": functools.partial(arm_task, True, (1.1, 3.0, 3.0)),
    "arm, unbounded": functools.partial(arm_task, False),
}


def issues_pendulum_task() -> tuple:
    limit = 0.9 * 7.668  # of the unbounded 10 ms plan's largest speed
    problem = make_pendulum_swing_up_problem(horizon=3.5).with_state_bounds([np.nan, -limit], [np.nan, limit])
    return problem, PendulumPlant, []


def exact_arm_task(position: tuple = ARM["position"]) -> tuple:
    urdf = {**ARM, "position": position}
    problem = make_planar_arm_problem(horizon=1.5, time_step=0.02, **urdf)
    return problem, functools.partial(make_planar_arm_plant, **urdf), []


NOMINAL = {
    "pendulum, velocity bound, 10 ms": issues_pendulum_task,
    "pendulum, velocity bound, 50 ms": lambda: pendulum_task(True)[:2] + ([],),
    "arm, velocity limits": exact_arm_task,
    "arm, velocity and position limits": functools.partial(exact_arm_task, (1.1, 3.0, 3.0)),
}


def every_law(problem, solution) -> dict:
    return {"feedforward": lambda: FeedforwardController(solution),
            "ci": lambda: ConstrainedFeedbackController(solution),
            "cii": lambda: UpdatedConstrainedFeedbackController(problem, solution=solution),
            "saturated lqr": lambda: SaturatedLinearFeedbackController(
                solution, gains=lqr_gains(problem, solution)),
            "rti (20 knots)": lambda: RealTimeIterationController(
                problem, solution=solution, horizon_knots=20),
            "riccati cqp": lambda: RiccatiConstrainedFeedbackController(
                solution, coefficients=riccati_coefficients(problem, solution))}


def measure_nominal(name: str) -> list[dict]:
    problem, plant, _ = NOMINAL[name]()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveWarning)
        solution = SuccessiveApproximationSolver(problem).solve()
    report = solution.diagnostics["state_bounds"]
    rows, reference = [], None
    for law, make in every_law(problem, solution).items():
        log = simulate_closed_loop(plant(), make(), x0=problem.x0, duration=problem.horizon)
        count = min(len(log.x), len(solution.x))
        distance = float(np.abs(log.x[:count] - solution.x[:count]).max())
        reference = distance if reference is None else reference
        excess = np.maximum(np.maximum(log.x - problem.x_max, problem.x_min - log.x), 0.0)
        rows.append({"task": name, "law": law, "largest_distance": distance,
                     "over_feedforward": distance / reference,
                     "largest_excess": float((excess / state_bound_scale(problem)).max()),
                     "plan_stationarity": report.get("stationarity"),
                     "polish_steps": report.get("polish_steps")})
        print(f"{name} (exact model): {law}: largest |x - plan| {distance:.2e} ({distance / reference:.2g} x "
              f"feed-forward's), excess {rows[-1]['largest_excess']:.2e} of scale", flush=True)
    return rows


def laws(problem, solution) -> dict:
    made = {"feedforward": lambda: FeedforwardController(solution),
            "ci": lambda: ConstrainedFeedbackController(solution),
            "cii": lambda: UpdatedConstrainedFeedbackController(problem, solution=solution)}
    if problem.has_state_bounds:
        rows = OneStepStateBounds.along(problem, solution.x, solution.u)
        made["ci + rows"] = lambda: ConstrainedFeedbackController(solution, state_bounds=rows)
        made["cii + rows"] = lambda: UpdatedConstrainedFeedbackController(problem, solution=solution,
                                                                          state_bounds=True)
    return made


def measure(name: str) -> list[dict]:
    problem, plant, pulses = TASKS[name]()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveWarning)
        solution = SuccessiveApproximationSolver(problem).solve()
    rows = []
    for law, make in laws(problem, solution).items():
        log = simulate_closed_loop(plant(), make(), x0=problem.x0, duration=problem.horizon,
                                   perturbation=pulses)
        count = problem.num_knots
        cost = problem.trajectory_cost(log.x[:count + 1], log.u[:count])
        excess = np.maximum(np.maximum(log.x - problem.x_max, problem.x_min - log.x), 0.0)
        status = status_columns(log.status)
        rows.append({"task": name, "law": law, "plan_cost": float(solution.cost), "cost": float(cost),
                     "normalized": float(cost / solution.cost),
                     "largest_excess": float((excess / state_bound_scale(problem)).max())
                     if problem.has_state_bounds else None,
                     "rows_active": int(np.sum(status.state_bounds == 2)),
                     "rows_relaxed": int(np.sum(status.state_bounds == 3)),
                     "fallbacks": int(np.sum(status.fallback))})
        row = rows[-1]
        excess = row["largest_excess"]
        excess_text = "" if excess is None else f", excess {excess:.2e} of scale"
        print(f"{name}: {law}: cost {row['normalized']:.4f} x the plan's{excess_text}, rows active "
              f"{row['rows_active']}, relaxed {row['rows_relaxed']}, fallbacks {row['fallbacks']}",
              flush=True)
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--out", default="benchmarks/results/bounded_feedback.json")
    args = parser.parse_args(argv)
    results = {"machine": machine(), "nominal": [], "runs": []}
    for name in NOMINAL:
        results["nominal"].extend(measure_nominal(name))
    for name in args.tasks:
        results["runs"].extend(measure(name))
    write(results, pathlib.Path(args.out))


if __name__ == "__main__":
    main(sys.argv[1:])
