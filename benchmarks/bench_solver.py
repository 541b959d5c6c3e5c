"""Benchmark of the default solve against SNOPT on the same discrete problems.

    python benchmarks/bench_solver.py [--cases vsa pendulum acrobot] [--ipopt]
                                      [--out benchmarks/results/solver.json]

For every case: our default solve (multi-start on the coarse grid, the best refined),
then SNOPT (and IPOPT with --ipopt) on the multiple-shooting transcription of the same
discrete map (`solve_by_transcription`) from each of the same starts. Printed and
written: every start's cost and time for both, the best reference optimum, our final
cost against it, and the ratio of our time to reach the best SNOPT cost (to 1e-6
relative) to SNOPT's time, in the same run. SNOPT's time is given as the sum over the starts (what it needs
to find that optimum from this set) and for the one start that found it; each also less
the time spent in our Python defect evaluations ("own").
"""

from __future__ import annotations

import argparse
import pathlib
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.costs import QuadraticRunningCost
from cofc_drake.plants.drake_examples import (
    make_acrobot_swing_up_problem,
    make_pendulum_swing_up_problem,
)
from cofc_drake.plants.variable_stiffness_joint import make_variable_stiffness_problem
from cofc_drake.reference import solve_by_transcription
from cofc_drake.solver import SuccessiveApproximationSolver
from cofc_drake.starts import inputs_for


def pendulum_with_state_cost():
    """The pendulum swing-up with a running state cost too: the proximal subproblem's
    sparse-QP branch (running state terms), where the others take the condensed one."""
    problem = make_pendulum_swing_up_problem()
    problem.running_cost = QuadraticRunningCost(num_states=2, num_inputs=1, input_weight=[0.01],
                                                state_weight=[0.1, 0.01], state_reference=[np.pi, 0.0])
    return problem


CASES = {
    "vsa": lambda: make_variable_stiffness_problem()[1],  # the case study, T = 10 s
    "pendulum": make_pendulum_swing_up_problem,
    "pendulum_state_cost": pendulum_with_state_cost,
    "acrobot": make_acrobot_swing_up_problem,
}


def bench_case(name: str, solvers) -> dict:
    problem = CASES[name]()
    solver = SuccessiveApproximationSolver(problem)
    trace = []
    start = time.perf_counter()
    ours = solver.solve(callback=lambda i, c: trace.append((i, c, time.perf_counter() - start)))
    # the refinement's first cost is the best coarse start's, known when the starts end
    trace.insert(0, (0, float(ours.cost_history[0]), ours.diagnostics["initial_guess_seconds"]))
    print(f"{name}: ours {ours.cost:.8g} in {ours.seconds:.2f} s ({len(ours.diagnostics['starts'])} "
          f"starts on {ours.diagnostics['grid_knots']} knots, {ours.iterations} iterations on "
          f"{problem.num_knots}, best start {ours.diagnostics['refined']!r})", flush=True)
    references = {}
    for nlp in solvers:
        rows = []
        for s in solver.default_starts():
            ref = solve_by_transcription(problem, solver=nlp, initial_inputs=inputs_for(problem, s.guess))
            rows.append({"start": s.name, "cost": ref.cost, "success": ref.success,
                         "seconds": ref.seconds, "own_seconds": ref.seconds - ref.evaluation_seconds})
            print(f"  {nlp} from {s.name!r}: {ref.cost:.8g} ({'ok' if ref.success else 'not converged'}) "
                  f"in {ref.seconds:.1f} s (own {rows[-1]['own_seconds']:.1f} s)", flush=True)
        references[nlp] = rows
    snopt = references.get("snopt", [])
    best_ref = min(snopt, key=lambda r: r["cost"]) if snopt else None
    result = {"knots": problem.num_knots, "cost": ours.cost, "seconds": ours.seconds,
              "iterations": ours.iterations, "status": ours.status, "diagnostics": ours.diagnostics,
              "references": references}
    if best_ref is not None:
        # "reached": within 1e-6 of SNOPT's best (the final gap is reported on its own)
        reached = next((t for _, c, t in trace if c <= best_ref["cost"] * (1 + 1e-6)), None)
        total = sum(r["seconds"] for r in snopt)
        total_own = sum(r["own_seconds"] for r in snopt)
        result.update({
            "best_snopt_cost": best_ref["cost"], "best_snopt_start": best_ref["start"],
            "relative_gap": (ours.cost - best_ref["cost"]) / best_ref["cost"],
            "seconds_to_reach_best_snopt": reached,
            "ratio_to_snopt_all_starts": None if reached is None else reached / total,
            "ratio_to_snopt_all_starts_own": None if reached is None else reached / total_own,
            "ratio_to_snopt_best_start": None if reached is None else reached / best_ref["seconds"],
            "ratio_to_snopt_best_start_own": None if reached is None else reached / best_ref["own_seconds"],
        })
        print(f"  best SNOPT {best_ref['cost']:.8g} (from {best_ref['start']!r}); ours "
              f"{100 * result['relative_gap']:+.4f} %; reached after {reached} s; ratio to SNOPT over all "
              f"starts {result['ratio_to_snopt_all_starts']} (own time "
              f"{result['ratio_to_snopt_all_starts_own']}), to its best start "
              f"{result['ratio_to_snopt_best_start']} (own {result['ratio_to_snopt_best_start_own']})",
              flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--ipopt", action="store_true", help="also IPOPT from every start")
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "solver.json"))
    args = parser.parse_args()
    solvers = ("snopt", "ipopt") if args.ipopt else ("snopt",)
    results = {"machine": machine(), "cases": {name: bench_case(name, solvers) for name in args.cases},
               "targets": {"ratio_to_snopt": 1.0, "relative_gap": 0.005}}
    write(results, args.out)


if __name__ == "__main__":
    main()
