"""The UR10's two bounded plans solved as a user who changes the task meets them: no plan cache.

    python benchmarks/bench_ur10_cold_solve.py [--out benchmarks/results/ur10_cold_solve.json]

(about 6 minutes on the 2-core VM: the default solve, then the same with every
continuation's stages run, `SolverOptions(continuation_gap=0)`).

Per sub-task: the wall time of the solve (compiled loops warm, no plan cache), its cost,
whether the continuation from the unbounded optimum ran its tightening stages, the plan's
stationarity at its KKT point and how far its inputs are from the shipped plan's.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import tempfile
import time
import warnings

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.diagrams.ur10_experiment import Ur10Case, shipped_plans_directory
from cofc_drake.experiment import Experiment
from cofc_drake.experiment.experiment import PlanCache
from cofc_drake.solvers.starts import SolveWarning


def solve_cold(gap: float | None) -> list[dict]:
    experiment = Experiment(Ur10Case())
    if gap is not None:
        solver = dataclasses.replace(experiment.run.solver, continuation_gap=gap)
        experiment = experiment.replace(solver=solver)
    rows = []
    with tempfile.TemporaryDirectory() as empty, warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveWarning)
        clock = time.perf_counter()
        figures = experiment.solve(check=False, cache=PlanCache(empty))
        total = time.perf_counter() - clock
    for name, solution in experiment.solutions.items():
        with np.load(shipped_plans_directory() / f"ur10_{name}.npz") as shipped:  # its inputs only
            shipped_u = shipped["u"]
        report = solution.diagnostics["state_bounds"]
        rows.append({"sub_task": name, "continuation_gap": experiment.run.solver.continuation_gap,
                     "seconds": figures[name]["seconds"], "cost": float(solution.cost),
                     "continuation": solution.diagnostics.get("continuation"),
                     "refined_start": solution.diagnostics.get("refined"),
                     "stationarity": report.get("stationarity"), "polish_steps": report.get("polish_steps"),
                     "largest_input_difference_from_shipped": float(np.abs(solution.u - shipped_u).max())})
        row = rows[-1]
        print(f"{name} (continuation_gap={row['continuation_gap']:g}): {row['seconds']:.1f} s, cost "
              f"{row['cost']:.10g}, continuation ran: {row['continuation']['ran']}, kept "
              f"{row['refined_start']!r}, stationarity {row['stationarity']:.2g}, |u - shipped| "
              f"{row['largest_input_difference_from_shipped']:.2g}", flush=True)
    print(f"both plans: {total:.1f} s", flush=True)
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/ur10_cold_solve.json")
    args = parser.parse_args(argv)
    results = {"machine": machine(), "runs": solve_cold(None) + solve_cold(0.0)}
    write(results, pathlib.Path(args.out))


if __name__ == "__main__":
    main(sys.argv[1:])
