"""Benchmark of the default solve against SNOPT on the same discrete problems.

    python benchmarks/bench_solver.py [--cases vsa pendulum ...] [--ipopt]
                                      [--out benchmarks/results/solver.json]

For every case: our default solve (multi-start: every start screened and solved on the
coarse grid, the most promising refined), timed after an untimed first solve that loads
the compiled kernels, then again serially (``start_workers=1``) and refining only one
start (``refined_starts=1``: what the second refinement costs); then SNOPT (and IPOPT
with --ipopt) on the multiple-shooting transcription of the same discrete map
(`solve_by_transcription`) from each of the same starts. Printed and written: every
start's cost and time for both, the best reference optimum, our final cost against it,
and, in the same run, our time to reach the best SNOPT cost (to 1e-6 relative) and our
whole solve's time over SNOPT's, both for the sum over the starts (what SNOPT needs to
find that optimum from this set) and for the one start that found it; SNOPT's time is
also given less the time spent in our Python defect evaluations ("own").
"""

from __future__ import annotations

import argparse
import os
import pathlib
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.costs import QuadraticRunningCost
from cofc_drake.plants.drake_examples import (
    make_acrobot_swing_up_problem,
    make_cart_pole_swing_up_problem,
    make_pendulum_swing_up_problem,
    make_quadrotor_problem,
)
from cofc_drake.plants.multi_input import make_planar_quadrotor_problem, make_two_link_arm_problem
from cofc_drake.plants.thermal import make_heated_body_problem, make_jacketed_reactor_problem
from cofc_drake.plants.variable_stiffness_joint import make_variable_stiffness_problem
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver
from cofc_drake.solvers.starts import first_nonfinite_knot, inputs_for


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
    "cart_pole": make_cart_pole_swing_up_problem,  # a MultibodyPlant from Drake's SDF, 400 knots
    "planar_quadrotor": make_planar_quadrotor_problem,  # 2 inputs, unstable attitude
    "two_link_arm": make_two_link_arm_problem,  # 2 inputs, both joints actuated
    "quadrotor": make_quadrotor_problem,  # Drake's, 4 inputs
    "jacketed_reactor": make_jacketed_reactor_problem,  # stiff for the coarse grid
    "heated_body": make_heated_body_problem,  # not defined at T = 0
}


def timed_solve(problem, **options):
    """(solver, solution, [(cost, seconds)] after each refinement iteration) of one solve."""
    solver = SuccessiveApproximationSolver(problem, options=SolverOptions(**options))
    trace = []
    start = time.perf_counter()
    ours = solver.solve(callback=lambda i, c: trace.append((c, time.perf_counter() - start)))
    for refinement in ours.diagnostics["refinements"]:  # its first cost is known when the starts end
        trace.append((refinement["initial_cost"], ours.diagnostics["initial_guess_seconds"]))
    return solver, ours, sorted(trace, key=lambda item: item[1])


def bench_case(name: str, solvers) -> dict:
    problem = CASES[name]()
    clock = time.perf_counter()
    SuccessiveApproximationSolver(problem).solve()  # loads (or compiles) the kernels
    first_seconds = time.perf_counter() - clock
    solver, ours, trace = timed_solve(problem)
    _, serial, _ = timed_solve(problem, start_workers=1)
    _, single, _ = timed_solve(problem, refined_starts=1)  # what refining a second start costs
    d = ours.diagnostics
    refinements = ", ".join(f"{r['name']!r} {r['cost']:.8g} in {r['iterations']} iterations "
                            f"({r['seconds']:.2f} s)" for r in d["refinements"])
    print(f"{name}: ours {ours.cost:.8g} in {ours.seconds:.2f} s ({serial.seconds:.2f} s serially, "
          f"{single.seconds:.2f} s refining one start to {single.cost:.8g}, first solve "
          f"{first_seconds:.2f} s); {len(d['starts'])} starts on {d['grid_knots']} knots "
          f"({d['initial_guess_seconds']:.2f} s), {len(d['survivors'])} survived screening; refined on "
          f"{problem.num_knots}: {refinements}", flush=True)
    for record in d["starts"]:
        print(f"    {record['name']}: " + (f"dropped: {record['dropped']}" if "dropped" in record else
              f"coarse {record['cost']:.6g}, rolled out on the problem's grid {record['fine_cost']}, "
              f"{record['iterations']} iterations"), flush=True)
    references = {}
    for nlp in solvers:
        rows = []
        for s in solver.default_starts():
            u = inputs_for(problem, s.guess)
            with np.errstate(all="ignore"):
                bad = first_nonfinite_knot(problem.dynamics.rollout(problem.x0, u))
            if bad is not None:  # no finite states to seed the transcription with
                rows.append({"start": s.name, "cost": None, "success": False, "seconds": 0.0,
                             "own_seconds": 0.0, "note": f"roll-out not finite from knot {bad}"})
                print(f"  {nlp} from {s.name!r}: not run, its roll-out is not finite", flush=True)
                continue
            ref = solve_by_transcription(problem, solver=nlp, initial_inputs=u)
            rows.append({"start": s.name, "cost": ref.cost, "success": ref.success,
                         "seconds": ref.seconds, "own_seconds": ref.seconds - ref.evaluation_seconds})
            print(f"  {nlp} from {s.name!r}: {ref.cost:.8g} ({'ok' if ref.success else 'not converged'}) "
                  f"in {ref.seconds:.1f} s (own {rows[-1]['own_seconds']:.1f} s)", flush=True)
        references[nlp] = rows
    snopt = [r for r in references.get("snopt", []) if r["cost"] is not None and np.isfinite(r["cost"])]
    best_ref = min(snopt, key=lambda r: r["cost"]) if snopt else None
    result = {"knots": problem.num_knots, "inputs": problem.num_inputs, "cost": ours.cost,
              "seconds": ours.seconds, "serial_seconds": serial.seconds, "first_solve_seconds": first_seconds,
              "one_refinement": {"cost": single.cost, "seconds": single.seconds},
              "iterations": ours.iterations, "status": ours.status, "diagnostics": d,
              "references": references}
    if best_ref is not None:
        # "reached": within 1e-6 of SNOPT's best (the final gap is reported on its own). Refinements
        # in parallel report their iterations only when they end: then it is when the first
        # refinement that reaches it ends, all of them having started with the multi-start's end
        target = best_ref["cost"] * (1 + 1e-6)
        if d.get("refinement_workers", 1) > 1:
            reached = min((d["initial_guess_seconds"] + r["seconds"] for r in d["refinements"]
                           if r["cost"] <= target), default=None)
        else:
            reached = next((t for c, t in trace if c <= target), None)
        total = sum(r["seconds"] for r in snopt)
        total_own = sum(r["own_seconds"] for r in snopt)

        def ratio(ours_seconds, theirs):
            return None if ours_seconds is None else ours_seconds / theirs

        result.update({
            "best_snopt_cost": best_ref["cost"], "best_snopt_start": best_ref["start"],
            "relative_gap": (ours.cost - best_ref["cost"]) / best_ref["cost"],
            "seconds_to_reach_best_snopt": reached,
            "ratio_to_snopt_best_start": ratio(reached, best_ref["seconds"]),
            "ratio_to_snopt_best_start_own": ratio(reached, best_ref["own_seconds"]),
            "ratio_to_snopt_all_starts": ratio(reached, total),
            "ratio_to_snopt_all_starts_own": ratio(reached, total_own),
            "whole_solve_ratio_to_snopt_best_start": ours.seconds / best_ref["seconds"],
            "whole_solve_ratio_to_snopt_all_starts": ours.seconds / total,
        })
        print(f"  best SNOPT {best_ref['cost']:.8g} (from {best_ref['start']!r}, "
              f"{best_ref['seconds']:.2f} s); "
              f"ours {100 * result['relative_gap']:+.4f} %; reached after {reached} s; ratio to SNOPT's best "
              f"start {result['ratio_to_snopt_best_start']} (whole solve "
              f"{result['whole_solve_ratio_to_snopt_best_start']:.3f}), to all its starts "
              f"{result['ratio_to_snopt_all_starts']} (whole solve "
              f"{result['whole_solve_ratio_to_snopt_all_starts']:.3f})", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--ipopt", action="store_true", help="also IPOPT from every start")
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "solver.json"))
    args = parser.parse_args()
    solvers = ("snopt", "ipopt") if args.ipopt else ("snopt",)
    load = os.getloadavg()[0]
    results = {"machine": machine(), "load_average_at_start": load,
               "cases": {name: bench_case(name, solvers) for name in args.cases},
               "targets": {"ratio_to_snopt": 1.0, "relative_gap": 0.005}}
    write(results, args.out)


if __name__ == "__main__":
    main()
