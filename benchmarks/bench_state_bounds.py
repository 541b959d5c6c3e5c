"""Benchmark of the default solve with state bounds against SNOPT on the same discrete problems.

    python benchmarks/bench_state_bounds.py [--cases pendulum two_link_arm ...]
                                            [--out benchmarks/results/state_bounds.json]

(about 20 minutes on the 2-core VM, the cart-pole's SNOPT starts most of it).

Every case is a problem of `bench_solver.CASES` whose unbounded optimum violates the bounds
set here: each case names the state entries it bounds and the fraction of the unbounded
optimum's largest |x_i| the bound allows (symmetric, |x_i| <= fraction * peak). For each:
our default solve (the proximal method as a sequential QP with the linearised bounds,
multi-start), timed after an untimed first solve; then SNOPT on the multiple-shooting
transcription with the same bounds (`solve_by_transcription`) from each of our default
starts, from the unbounded optimum and from our bounded plan. Printed and written: costs,
largest bound violations (absolute, and relative to the bound's scale), times, the best
SNOPT cost among the starts that keep the bounds, and our gap to it.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py
from bench_solver import CASES

from cofc_drake.solvers.proximal import bound_excess
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SuccessiveApproximationSolver, state_bound_scale
from cofc_drake.solvers.starts import first_nonfinite_knot, inputs_for

BOUNDS = {  # case: ({state entry: fraction of the unbounded optimum's peak |x_i|})
    "pendulum": {1: 0.9},  # the angular rate
    "pendulum_state_cost": {1: 0.9},
    "two_link_arm": {2: 0.8, 3: 0.8},  # both joint rates
    "cart_pole": {0: 0.7},  # the cart's position
    "acrobot": {2: 0.8},  # the shoulder's rate
}
FEASIBLE = 1e-6  # a SNOPT result counts when its relative violation is at most this


def bounded(problem, peaks: dict):
    problem.x_min = np.full(problem.num_states, -np.inf)
    problem.x_max = np.full(problem.num_states, np.inf)
    for i, limit in peaks.items():
        problem.x_min[i], problem.x_max[i] = -limit, limit
    return problem


def violation(problem, x) -> tuple[float, float]:
    excess = bound_excess(x, problem.x_min, problem.x_max)
    return float(excess.max()), float((excess / state_bound_scale(problem)).max())


def bench_case(name: str) -> dict:
    free = CASES[name]()
    unbounded = SuccessiveApproximationSolver(free).solve()
    peaks = {i: fraction * float(np.abs(unbounded.x[:, i]).max()) for i, fraction in BOUNDS[name].items()}
    problem = bounded(CASES[name](), peaks)
    solver = SuccessiveApproximationSolver(problem)
    solver.solve()  # loads the compiled kernels
    clock = time.perf_counter()
    ours = solver.solve()
    seconds = time.perf_counter() - clock
    ours_violation = violation(problem, ours.x)
    report = ours.diagnostics["state_bounds"]
    print(f"{name}: |x_i| <= {', '.join(f'{v:.4g} (x_{i})' for i, v in peaks.items())} "
          f"(unbounded optimum {unbounded.cost:.8g}, peaks "
          f"{', '.join(f'{v / BOUNDS[name][i]:.4g}' for i, v in peaks.items())}); "
          f"ours {ours.cost:.8g} ({ours.status}, {ours.iterations} iterations) in {seconds:.2f} s, "
          f"violation {ours_violation[0]:.2e} ({ours_violation[1]:.2e} relative), "
          f"{len(report.get('multipliers', []))} bounds held, largest multiplier "
          f"{report.get('largest_multiplier', 0):.4g}",
          flush=True)
    seeds = [(s.name, inputs_for(problem, s.guess)) for s in solver.default_starts()]
    seeds += [("unbounded optimum", unbounded.u), ("our bounded plan", ours.u)]
    rows = []
    for start, u in seeds:
        with np.errstate(all="ignore"):
            if first_nonfinite_knot(problem.dynamics.rollout(problem.x0, u)) is not None:
                print(f"  SNOPT from {start!r}: not run, its roll-out is not finite")
                continue
        ref = solve_by_transcription(problem, initial_inputs=u)
        excess, relative = violation(problem, ref.x)
        rows.append({"start": start, "cost": float(ref.cost), "success": bool(ref.success),
                     "seconds": ref.seconds, "violation": excess, "relative_violation": relative})
        print(f"  SNOPT from {start!r}: {ref.cost:.8g} ({'ok' if ref.success else 'not converged'}), "
              f"violation {excess:.2e} ({relative:.2e} relative), {ref.seconds:.1f} s", flush=True)
    kept = [r for r in rows if r["relative_violation"] <= FEASIBLE and np.isfinite(r["cost"])
            and r["start"] != "our bounded plan"]
    best = min(kept, key=lambda r: r["cost"]) if kept else None
    result = {"knots": problem.num_knots, "inputs": problem.num_inputs,
              "bounds": {str(i): v for i, v in peaks.items()},
              "unbounded_cost": unbounded.cost, "cost": ours.cost, "status": ours.status,
              "iterations": ours.iterations, "seconds": seconds, "violation": ours_violation[0],
              "relative_violation": ours_violation[1], "state_bounds": report, "snopt": rows}
    if best is not None:
        gap = (ours.cost - best["cost"]) / abs(best["cost"])
        total = sum(r["seconds"] for r in rows if r["start"] not in ("our bounded plan",))
        result.update(best_snopt_cost=best["cost"], best_snopt_start=best["start"], relative_gap=gap,
                      ratio_to_snopt_all_starts=seconds / total)
        print(f"  best SNOPT within the bounds {best['cost']:.8g} (from {best['start']!r}); ours "
              f"{100 * gap:+.4f} %; our time / SNOPT's over all its starts {seconds / total:.3f}", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(BOUNDS),
                        default=[name for name in BOUNDS if name != "acrobot"],
                        help="the acrobot is left out by default: SNOPT takes 3 to 9 minutes per start there")
    parser.add_argument("--out", type=pathlib.Path,
                        default=pathlib.Path("benchmarks/results/state_bounds.json"))
    args = parser.parse_args()
    results = {"machine": machine(), "cases": {}}
    for name in args.cases:  # written after every case: a long run keeps what it measured
        results["cases"][name] = bench_case(name)
        write(results, args.out)


if __name__ == "__main__":
    main()
