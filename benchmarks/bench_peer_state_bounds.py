"""Benchmark of the UR10 A -> B within its joint limits against the peers' state-bound forms.

    pip install crocoddyl mim-solvers     # benchmark only, never a runtime dependency
    python benchmarks/bench_peer_state_bounds.py [--grids 0.01 0.001] [--weights 1e2 1e4 1e6]
                                                 [--out benchmarks/results/peer_state_bounds.json]

(10 ms grid: a few minutes; the 1 ms grid: about half an hour on the 2-core VM.)

The problem is the default UR10 task's A -> B (`subtask_problem`, plans within the URDF's
limits less 1 % of each range) on each grid. Solved by:

- ours: the default solve with the scenario's solver options (the bounded proximal
  subproblem, u = 0 on a 10x coarser grid, and the continuation from the unbounded
  optimum), timed after an untimed solve on the coarsest grid loads the compiled kernels;
- crocoddyl's `SolverBoxFDDP` with its barrier form, a quadratic barrier cost on the
  state (`ActivationModelQuadraticBarrier`), for each barrier weight, from u = 0 (its
  default start; `benchmarks/crocoddyl_ur10.py`), and with the largest weight from our
  plan (whether it stays there);
- mim-solvers' `SolverCSQP` with the bounds and the input box as hard constraints, from
  u = 0 and x0 at every node.

Every result's inputs are rolled out and costed by our map (`check` in bench_ur10.py
shows the map is the same): printed and written are that objective, the largest bound
violation (absolute and relative to the bound's scale), the iterations and the wall time,
and our time over each peer's (in the same run). The crocoddyl model is a Python callback
(the peer of bench_ur10.py), not a native C++ model: the times compare with that form.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.diagrams.ur10_experiment import Ur10Scenario, subtask_problem
from cofc_drake.solvers.proximal import bound_excess
from cofc_drake.solvers.solver import SuccessiveApproximationSolver, state_bound_scale

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import crocoddyl_ur10  # noqa: E402  (benchmarks/crocoddyl_ur10.py; needs crocoddyl)


def evaluated(problem, u) -> dict:
    """Our objective and the largest bound violation of inputs `u` on our map."""
    u = np.clip(np.asarray(u, dtype=float), problem.u_min, problem.u_max)
    x = problem.dynamics.rollout(problem.x0, u)
    excess = bound_excess(x, problem.x_min, problem.x_max)
    return {"objective": float(problem.trajectory_cost(x, u)), "largest_violation": float(excess.max()),
            "relative_violation": float((excess / state_bound_scale(problem)).max())}


def bench_grid(time_step: float, weights) -> dict:
    config = Ur10Scenario(time_step=time_step)
    problem = subtask_problem("AB", config)
    clock = time.perf_counter()
    ours = SuccessiveApproximationSolver(problem, options=config.run.solver).solve()
    seconds = time.perf_counter() - clock
    entry = {"knots": problem.num_knots, "time_step": time_step,
             "ours": {**evaluated(problem, ours.u), "iterations": ours.iterations, "status": ours.status,
                      "seconds": seconds}}
    print(f"[{problem.num_knots} knots] ours: {describe(entry['ours'])}", flush=True)
    bounds = (problem.x_min, problem.x_max)
    for weight in weights:
        peer = crocoddyl_ur10.solve_box_fddp("AB", time_step, problem.horizon, state_bounds=bounds,
                                             barrier_weight=weight, max_iterations=1000)
        row = {**evaluated(problem, peer["u"]), "iterations": peer["iterations"], "seconds": peer["seconds"],
               "converged": peer["converged"], "barrier_weight": weight,
               "our_time_over_its": seconds / peer["seconds"]}
        entry[f"box_fddp_barrier_{weight:g}"] = row
        print(f"[{problem.num_knots} knots] crocoddyl BoxFDDP, barrier weight {weight:g}: {describe(row)}",
              flush=True)
    # the same barrier problem started from our plan: does crocoddyl stay at our optimum?
    weight = max(weights)
    peer = crocoddyl_ur10.solve_box_fddp("AB", time_step, problem.horizon, state_bounds=bounds,
                                         barrier_weight=weight, max_iterations=1000, initial_inputs=ours.u)
    row = {**evaluated(problem, peer["u"]), "iterations": peer["iterations"], "seconds": peer["seconds"],
           "converged": peer["converged"], "barrier_weight": weight}
    entry["box_fddp_barrier_from_our_plan"] = row
    print(f"[{problem.num_knots} knots] crocoddyl BoxFDDP from our plan, barrier weight {weight:g}: "
          f"{describe(row)}", flush=True)
    if crocoddyl_ur10.mim_solvers is None:
        print("mim-solvers is not installed: CSQP skipped")
        return entry
    peer = crocoddyl_ur10.solve_csqp("AB", time_step, problem.horizon, state_bounds=bounds)
    gaps = np.abs(peer["x"][1:] - problem.dynamics.rollout(problem.x0, peer["u"])[1:]).max()
    row = {**evaluated(problem, peer["u"]), "iterations": peer["iterations"], "seconds": peer["seconds"],
           "converged": peer["converged"], "qp_iterations": peer["qp_iterations"],
           "largest_state_gap": float(gaps), "our_time_over_its": seconds / peer["seconds"]}
    entry["csqp"] = row
    print(f"[{problem.num_knots} knots] mim-solvers CSQP: {describe(row)}; its states differ from the "
          f"roll-out of its inputs by up to {gaps:.2e}", flush=True)
    return entry


def describe(row: dict) -> str:
    converged = "" if "converged" not in row else (" (converged)" if row["converged"] else " (not converged)")
    ratio = "" if "our_time_over_its" not in row else f"; our time / its {row['our_time_over_its']:.3g}"
    return (f"objective {row['objective']:.8g}, largest violation {row['largest_violation']:.3g} "
            f"({row['relative_violation']:.2e} of the bound's scale), {row['iterations']} iterations"
            f"{converged}, {row['seconds']:.2f} s{ratio}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grids", type=float, nargs="+", default=[0.01, 0.001], help="time steps [s]")
    parser.add_argument("--weights", type=float, nargs="+", default=[1e2, 1e4, 1e6],
                        help="crocoddyl's barrier weights")
    parser.add_argument("--out", default="benchmarks/results/peer_state_bounds.json")
    args = parser.parse_args()
    warm = Ur10Scenario(time_step=max(args.grids))
    SuccessiveApproximationSolver(subtask_problem("AB", warm), options=warm.run.solver).solve()  # kernels
    results = {"machine": machine(), "grids": []}
    for time_step in args.grids:
        results["grids"].append(bench_grid(time_step, args.weights))
        write(results, pathlib.Path(args.out))  # after each grid: a long run keeps what it measured


if __name__ == "__main__":
    main()
