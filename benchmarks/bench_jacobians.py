"""A, B of a symbolic plant's RK4 map in machine code against numpy's chain of the same
Jacobian, and what it does to the default solve and to SNOPT's reference. Prints and
writes JSON; not a test.

    python benchmarks/bench_jacobians.py [--cases pendulum acrobot ...] [--repeats 3]
                                         [--out benchmarks/results/jacobians.json]

Per case, alternated in one run (compiled, numpy, compiled, ...), medians over `repeats`:

1. ``steps_and_jacobians`` over the whole horizon (one call, every knot): what every
   linearisation of our solver and every defect evaluation of `solve_by_transcription`
   costs.
2. The default solve (`SuccessiveApproximationSolver.solve`), and its cost: the two give
   the same Jacobians to rounding, but a multi-start's ranking can turn on a near-tie.
3. SNOPT from the start given in `SNOPT_START` (once per mode): its time and the part
   of it spent in our defect evaluations.

"numpy" is the path a symbolic plant took before its Jacobian was compiled: the compiled
loops with `CompiledLoops.has_jacobians` reporting False (set here for the measurement).
"""

from __future__ import annotations

import argparse
import contextlib
import pathlib
import statistics
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.kernels.compiler import CompiledLoops
from cofc_drake.plants.drake_examples import (
    make_acrobot_swing_up_problem,
    make_pendulum_swing_up_problem,
    make_quadrotor_problem,
)
from cofc_drake.plants.multi_input import make_planar_quadrotor_problem, make_two_link_arm_problem
from cofc_drake.solvers.reference import solve_by_transcription
from cofc_drake.solvers.solver import SuccessiveApproximationSolver
from cofc_drake.solvers.starts import inputs_for

CASES = {
    "pendulum": make_pendulum_swing_up_problem,
    "acrobot": make_acrobot_swing_up_problem,
    "planar_quadrotor": make_planar_quadrotor_problem,
    "two_link_arm": lambda: make_two_link_arm_problem(time_step=0.02),  # as tests/test_multi_input_plants.py
    "quadrotor": make_quadrotor_problem,  # Drake's, 4 inputs; 105,000 characters of Jacobian
}
SNOPT_START = {"two_link_arm": "upper bound", "quadrotor": "hover"}
"""The start SNOPT is timed from (the one that reaches the best optimum in the tests)."""


@contextlib.contextmanager
def numpy_jacobians(enabled: bool):
    """The compiled loops without their compiled A, B while `enabled`."""
    if not enabled:
        yield
        return
    original = CompiledLoops.has_jacobians
    CompiledLoops.has_jacobians = property(lambda self: False)
    try:
        yield
    finally:
        CompiledLoops.has_jacobians = original


def snopt_start(problem, name: str) -> np.ndarray:
    if name == "hover":
        return inputs_for(problem, np.full(problem.num_inputs, problem.system.m() * problem.system.g() / 4))
    start = next(s for s in SuccessiveApproximationSolver(problem).default_starts() if s.name == name)
    return inputs_for(problem, start.guess)


def bench_case(name: str, repeats: int) -> dict:
    problem = CASES[name]()
    assert problem.dynamics.compile() and problem.dynamics.loops.has_jacobians, name
    rng = np.random.default_rng(0)
    x = problem.x0 + 0.1 * rng.standard_normal((problem.num_knots, problem.num_states))
    middle = 0.5 * (problem.u_min + problem.u_max)
    u = middle + 0.1 * rng.standard_normal((problem.num_knots, problem.num_inputs))
    t = problem.time_step * np.arange(problem.num_knots)
    out = {"knots": problem.num_knots, "states": problem.num_states, "inputs": problem.num_inputs}
    samples = {mode: {"jacobians_ms": [], "solve_s": [], "cost": []} for mode in ("compiled", "numpy")}
    for _ in range(repeats):
        for mode in ("compiled", "numpy"):
            with numpy_jacobians(mode == "numpy"):
                problem.dynamics.steps_and_jacobians(x, u, t)  # warm
                calls = 20 if mode == "compiled" else 3
                start = time.perf_counter()
                for _ in range(calls):
                    problem.dynamics.steps_and_jacobians(x, u, t)
                samples[mode]["jacobians_ms"].append(1e3 * (time.perf_counter() - start) / calls)
                start = time.perf_counter()
                solution = SuccessiveApproximationSolver(problem).solve()
                samples[mode]["solve_s"].append(time.perf_counter() - start)
                samples[mode]["cost"].append(float(solution.cost))
    for mode, values in samples.items():
        out[mode] = {"jacobians_ms": statistics.median(values["jacobians_ms"]),
                     "solve_s": statistics.median(values["solve_s"]), "costs": values["cost"]}
    if name in SNOPT_START:
        guess = snopt_start(problem, SNOPT_START[name])
        for mode in ("compiled", "numpy"):
            with numpy_jacobians(mode == "numpy"):
                reference = solve_by_transcription(problem, initial_inputs=guess)
            out[mode]["snopt"] = {"start": SNOPT_START[name], "seconds": reference.seconds,
                                  "evaluation_seconds": reference.evaluation_seconds,
                                  "cost": float(reference.cost), "success": bool(reference.success)}
    out["jacobians_speedup"] = out["numpy"]["jacobians_ms"] / out["compiled"]["jacobians_ms"]
    out["solve_speedup"] = out["numpy"]["solve_s"] / out["compiled"]["solve_s"]
    snopt = (f", SNOPT from {SNOPT_START[name]} {out['numpy']['snopt']['seconds']:.1f} -> "
             f"{out['compiled']['snopt']['seconds']:.1f} s") if name in SNOPT_START else ""
    print(f"{name}: A, B over {problem.num_knots} knots {out['numpy']['jacobians_ms']:.2f} -> "
          f"{out['compiled']['jacobians_ms']:.3f} ms ({out['jacobians_speedup']:.0f}x); default solve "
          f"{out['numpy']['solve_s']:.2f} -> {out['compiled']['solve_s']:.2f} s, costs "
          f"{out['numpy']['costs'][0]:.6g} / {out['compiled']['costs'][0]:.6g}{snopt}", flush=True)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "jacobians.json"))
    args = parser.parse_args()
    results = {"machine": machine(), "repeats": args.repeats, "cases": {}}
    for name in args.cases:
        results["cases"][name] = bench_case(name, args.repeats)
        write(results, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
