"""Benchmarks of the case study (Fig. 2). Prints and writes JSON; not a test.

    python benchmarks/bench_vsa.py [--out benchmarks/results/vsa.json] [--repeats 3]

1. Solver: our default solve (cost, iterations, seconds, every start). Its comparison
   with SNOPT on the same discrete problem from the same starts is
   `bench_solver.py` (about 15 minutes, as SNOPT needs 10 to 50 s a start).
2. Controllers: CI and CII update time per step (median, p99), as measured inside
   the update and reported on the ``status`` port during the 10 s closed loop.
3. Closed loop: real-time factor of the 10 s perturbed case study with CI and CII.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.diagrams.vsa_case_study import VsaCase
from cofc_drake.experiment import Experiment


def bench_solver(experiment: VsaCase) -> dict:
    experiment.solve(check=False)
    problem, solution = experiment.problem, experiment.solution
    return {
        "cost": solution.cost, "iterations": solution.iterations, "seconds": solution.seconds,
        "status": solution.status, "starts": solution.diagnostics["starts"],
        "refined_start": solution.diagnostics["refined"],
        "multi_start_seconds": solution.diagnostics["initial_guess_seconds"],
        "seconds_per_iteration": (solution.seconds - solution.diagnostics["initial_guess_seconds"])
        / max(solution.iterations, 1),
        "derivatives": problem.dynamics.derivatives,
    }


def bench_closed_loop(experiment: VsaCase, controller: str) -> dict:
    log = experiment.simulate(controller)
    update = log.update_seconds  # measured inside every update
    return {
        "update_median_us": 1e6 * float(np.median(update)),
        "update_p99_us": 1e6 * float(np.percentile(update, 99)),
        "update_max_us": 1e6 * float(np.max(update)),
        "wall_seconds": log.wall_seconds,
        "realtime_factor": experiment.duration / log.wall_seconds,
        "cost": experiment.cost(log),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "vsa.json"))
    parser.add_argument("--repeats", type=int, default=3, help="closed-loop repeats (median)")
    args = parser.parse_args()
    experiment = Experiment(VsaCase())
    solver = bench_solver(experiment)
    print(f"solver: {len(solver['starts'])} starts ({solver['multi_start_seconds']:.1f} s), then "
          f"{solver['iterations']} iterations, {solver['seconds']:.1f} s in all, cost {solver['cost']:.6g}; "
          "the comparison with SNOPT is benchmarks/bench_solver.py")
    loops = {}
    for controller in ("ci", "cii", "feedforward"):
        runs = [bench_closed_loop(experiment, controller) for _ in range(args.repeats)]
        loops[controller] = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
        print(f"{controller}: update median {loops[controller]['update_median_us']:.1f} us, "
              f"p99 {loops[controller]['update_p99_us']:.1f} us; real-time factor "
              f"{loops[controller]['realtime_factor']:.1f}x")
    results = {"machine": machine(),
               "solver": solver, "closed_loop": loops,
               "targets": {"ci_update_median_us": 50.0,
                           "ci_realtime_factor": 50.0}}
    write(results, args.out)


if __name__ == "__main__":
    main()
