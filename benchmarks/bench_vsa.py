"""Benchmarks of the case study (issue #2, section 7). Prints and writes JSON; not a test.

    python benchmarks/bench_vsa.py [--out benchmarks/results/vsa.json] [--repeats 3]

1. Solver: iterations and wall time until our plan is within 1 % of the
   DirectCollocation + SNOPT reference cost, beside SNOPT's own time (same run).
2. Controllers: CI and CII update time per step (median, p99), as measured inside
   the update and reported on the ``status`` port during the 10 s closed loop.
3. Closed loop: real-time factor of the 10 s perturbed case study with CI and CII.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py
from cofc_drake.diagrams.vsa_case_study import VsaCaseStudyConfig, make_vsa_diagram, simulate_vsa

from cofc_drake.reference import solve_by_direct_collocation
from cofc_drake.solver import SuccessiveApproximationSolver


def bench_solver(config: VsaCaseStudyConfig) -> dict:
    _, problem = config.make_problem()
    solver = SuccessiveApproximationSolver(problem, config.solver_options())
    # Both start from the same point: the cheapest constant input (our default then
    # solves a 10x coarser grid from there; that time is counted in ours).
    reference = solve_by_direct_collocation(problem, initial_inputs=solver.best_constant_inputs())
    trace = []
    start = time.perf_counter()
    solution = solver.solve(callback=lambda i, c: trace.append((i, c, time.perf_counter() - start)))
    target = 1.01 * reference.cost
    reached = next(((i, t) for i, c, t in trace if c <= target), None)
    # For information: SNOPT polishing our final plan, and SNOPT from our coarse-grid start.
    polished = solve_by_direct_collocation(problem, initial_inputs=solution.u)
    from_coarse = solve_by_direct_collocation(problem, initial_inputs=solver.initial_inputs(None))
    return {
        "snopt_from_our_plan_cost": polished.cost,
        "snopt_from_our_coarse_start_cost": from_coarse.cost,
        "reference_cost": reference.cost, "reference_seconds": reference.seconds,
        "reference_solver": reference.solver, "reference_success": reference.success,
        "cost": solution.cost, "iterations": solution.iterations, "seconds": solution.seconds,
        "status": solution.status,
        "iterations_to_1pct": reached[0] if reached else None,
        "seconds_to_1pct": reached[1] if reached else None,
        "ratio_to_snopt": (reached[1] / reference.seconds) if reached else None,
        "seconds_per_iteration": solution.seconds / max(solution.iterations, 1),
        "derivatives": problem.dynamics.derivatives,
    }, solution, problem


def bench_closed_loop(config, problem, solution, controller: str) -> dict:
    diagram = make_vsa_diagram(config, controller=controller, solution=solution, problem=problem)
    log = simulate_vsa(diagram, config)
    update = log.status[1:, 2]  # solve_time of every update, measured inside it
    return {
        "update_median_us": 1e6 * float(np.median(update)),
        "update_p99_us": 1e6 * float(np.percentile(update, 99)),
        "update_max_us": 1e6 * float(np.max(update)),
        "wall_seconds": log.wall_time,
        "realtime_factor": config.horizon / log.wall_time,
        "cost": log.cost,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "vsa.json"))
    parser.add_argument("--repeats", type=int, default=3, help="closed-loop repeats (median)")
    args = parser.parse_args()
    config = VsaCaseStudyConfig()
    solver, solution, problem = bench_solver(config)
    print(f"solver: {solver['iterations']} iterations, {solver['seconds']:.1f} s, cost {solver['cost']:.6g}; "
          f"SNOPT {solver['reference_cost']:.6g} in {solver['reference_seconds']:.1f} s; within 1 % after "
          f"{solver['iterations_to_1pct']} iterations / {solver['seconds_to_1pct']} s "
          f"(ratio to SNOPT {solver['ratio_to_snopt']})")
    loops = {}
    for controller in ("ci", "cii", "feedforward"):
        runs = [bench_closed_loop(config, problem, solution, controller) for _ in range(args.repeats)]
        loops[controller] = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
        print(f"{controller}: update median {loops[controller]['update_median_us']:.1f} us, "
              f"p99 {loops[controller]['update_p99_us']:.1f} us; real-time factor "
              f"{loops[controller]['realtime_factor']:.1f}x")
    results = {"machine": machine(),
               "solver": solver, "closed_loop": loops,
               "targets": {"solver_ratio_to_snopt": 1.0, "ci_update_median_us": 50.0,
                           "ci_realtime_factor": 50.0}}
    write(results, args.out)


if __name__ == "__main__":
    main()
