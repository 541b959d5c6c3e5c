"""The Appendix's claim measured: which first control correction is locally optimal?

At a knot k of an optimal plan, the state is moved by dx = eps d (d a fixed unit
direction, eps decreasing), the whole remaining problem is re-solved from
x_k + dx to convergence, and the first input of that solution minus u_k is the
*true* correction. The corrections of (18) (the paper's cQP on the Lyapunov R of
(11)), of (37) (the cQP on the Riccati R_hat, r_hat of (35)-(36)) and of (28)
(clamp(u_k + K dx)) are compared with it. A locally optimal law has an error
o(eps) (fitted order above 1); a law that is only right to zeroth order has an
error O(eps) (order 1). Knots where the plan's input sits at a bound ("active")
are reported apart from the others.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
from matplotlib.figure import Figure
from pydrake.systems.primitives import LinearSystem

from cofc_drake.controllers import riccati_coefficients
from cofc_drake.controllers.state_bounds import OneStepStateBounds
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.experiment import Experiment
from cofc_drake.files import save_figure, write_text_atomically
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.progress import Progress
from cofc_drake.qp.box_qp import BoxQP
from cofc_drake.qp.state_bounded import StateBoundedQP
from cofc_drake.solvers.solver import SolverOptions, SuccessiveApproximationSolver

LAWS = ("18", "37", "28")


def corrections(problem, solution, riccati, k: int, dx: np.ndarray, bounds=None) -> dict[str, np.ndarray]:
    """The first corrections of (18), (37) and (28) at knot k for a state error dx; with
    `bounds` (`OneStepStateBounds` along the plan) also "18+rows", (18) keeping the next
    state within the state bounds (CI's and CII's ``feedback_state_bounds``)."""
    qp = BoxQP(problem.num_inputs)
    lower, upper = problem.u_min - solution.u[k], problem.u_max - solution.u[k]
    linear = solution.feedback_gain[k] @ dx + solution.gradient[k]
    d18 = qp.solve(solution.hessian[k], linear, lower, upper).x
    d37 = qp.solve(riccati.hessian[k], riccati.feedback_gain[k] @ dx + riccati.gradient[k],
                   lower, upper).x
    d28 = np.clip(solution.u[k] + riccati.gains[k] @ dx, problem.u_min, problem.u_max) - solution.u[k]
    found = {"18": d18, "37": d37, "28": d28}
    if bounds is not None:
        rows = StateBoundedQP(problem.num_inputs, max(bounds.num_rows, 1))
        found["18+rows"] = rows.solve(solution.hessian[k], linear, lower, upper, *bounds.rows_at(k, dx)).x
    return found


def true_correction(problem, solution, k: int, dx: np.ndarray, options) -> tuple[np.ndarray, str]:
    """Re-solves the tail from x_k + dx (warm-started by the plan's tail); (du_0, status)."""
    tail = problem.tail(k, solution.x[k] + dx)
    solved = SuccessiveApproximationSolver(tail, options=options).solve(solution.u[k:])
    return solved.u[0] - solution.u[k], solved.status


def measure(problem, solution, options, *, knots, epsilons=(1e-1, 3e-2, 1e-2, 3e-3, 1e-3),
            seed: int = 0, progress: bool = False, label: str = "") -> dict:
    """Errors of each law against the re-solved truth, per knot and eps, with fitted orders."""
    bad = [k for k in knots if not 0 <= int(k) < solution.num_knots]
    if bad:
        raise ValueError(f"knots must lie in [0, {solution.num_knots}), got {bad}")
    if not epsilons or not all(np.isfinite(e) and e > 0 for e in epsilons):
        raise ValueError(f"epsilons must be positive, got epsilons={tuple(epsilons)!r}")
    riccati = riccati_coefficients(problem, solution, min_eigenvalue=options.min_eigenvalue)
    bounds = (OneStepStateBounds.along(problem, solution.x, solution.u)
              if problem.has_state_bounds and solution.state_multipliers is not None else None)
    laws_measured = LAWS + (("18+rows",) if bounds is not None else ())
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=problem.num_states)
    direction /= np.linalg.norm(direction)
    out = []
    work = [(k, eps) for k in knots for eps in epsilons]
    rows = {}
    bar = Progress(len(work), title=f"appendix {label}: re-solves", enabled=progress, unit="re-solve")
    for k, eps in work:
        bar.update(1)
        dx = eps * direction
        truth, status = true_correction(problem, solution, k, dx, options)
        laws = corrections(problem, solution, riccati, k, dx, bounds)
        rows.setdefault(k, []).append({
            "eps": eps, "truth": truth.tolist(), "status": status,
            "errors": {name: float(np.linalg.norm(du - truth)) for name, du in laws.items()},
            "truth_norm": float(np.linalg.norm(truth))})
    bar.close()
    for k, entries in rows.items():
        u_k = solution.u[k]
        at_bound = bool(np.any(np.isclose(u_k, problem.u_min) | np.isclose(u_k, problem.u_max)))
        eps = np.array([e["eps"] for e in entries])
        orders = {}
        for name in laws_measured:
            errors = np.array([e["errors"][name] for e in entries])
            keep = errors > 1e-13  # exact to round-off: no order to fit
            orders[name] = (float(np.polyfit(np.log(eps[keep]), np.log(errors[keep]), 1)[0])
                            if keep.sum() >= 2 else None)
        ahead = None  # knots from k to the next state bound that holds the plan
        if solution.state_multipliers is not None:
            held = np.flatnonzero(np.any(solution.state_multipliers[k + 1:] != 0, axis=1))
            ahead = int(held[0]) + 1 if held.size else None
        out.append({"knot": int(k), "time": float(k * problem.time_step), "active": at_bound,
                    "state_bound_ahead": ahead, "orders": orders, "entries": entries})
    return {"direction": direction.tolist(), "epsilons": list(epsilons), "laws": list(laws_measured),
            "knots": out}


def plot(results: dict, path: pathlib.Path) -> pathlib.Path:
    cases = list(results["cases"])
    fig = Figure(figsize=(6 * len(cases), 4.5), constrained_layout=True)  # no pyplot: no global state
    axes = fig.subplots(1, len(cases), squeeze=False)
    styles = {"18": ("tab:blue", "o"), "37": ("tab:orange", "s"), "28": ("tab:green", "^"),
              "18+rows": ("tab:purple", "D")}
    for ax, case in zip(axes[0], cases, strict=True):
        for entry in results["cases"][case]["knots"]:
            eps = [e["eps"] for e in entry["entries"]]
            for name in results["cases"][case].get("laws", LAWS):
                color, marker = styles[name]
                errors = [max(e["errors"][name], 1e-16) for e in entry["entries"]]
                ax.loglog(eps, errors, marker=marker, color=color, ls="-" if entry["active"] else ":",
                          lw=0.9, ms=4, label=f"({name})" if entry is results["cases"][case]["knots"][0]
                          else None)
        ax.set_xlabel("|dx|")
        ax.set_ylabel("|du - du_true|")
        ax.set_title(f"{case}: solid = input at a bound, dotted = free")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, path)
    return path


def lq_case():
    """A double integrator with a box that is active on the first part of the optimum; the
    re-solve is exact there (the sweep's fixed point of a linear-quadratic problem)."""
    system = LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                          np.eye(2), np.zeros((2, 1)))
    problem = OptimalControlProblem(
        system, x0=[1.0, 0.0], horizon=2.0, time_step=0.05, u_min=[-0.8], u_max=[0.8],
        terminal_cost=QuadraticTerminalCost(weight=np.diag([100.0, 10.0])),
        running_cost=QuadraticRunningCost(num_states=2, num_inputs=1, state_weight=np.diag([1.0, 0.1]),
                                          input_weight=[[0.5]]))
    options = SolverOptions(max_iterations=50, coarsening=1, relative_tolerance=1e-14,
                            absolute_tolerance=1e-15, input_tolerance=1e-12)
    solution = SuccessiveApproximationSolver(problem, options=options).solve(0.0)
    return problem, solution, options


def experiment_case(experiment: Experiment, knots, epsilons=(1e-1, 1e-2, 1e-3)) -> dict:
    """A case of `run` from a solved experiment's main problem; the re-solves use its solver
    options on the fine grid, tightened (60 iterations, relative tolerance 1e-13)."""
    options = dataclasses.replace(experiment.run.solver, coarsening=1, max_iterations=60,
                                  relative_tolerance=1e-13)
    return {"problem": experiment.problem, "solution": experiment.solution, "options": options,
            "knots": tuple(knots), "epsilons": tuple(epsilons)}


def bounded_lq_case():
    """`lq_case` with its velocity held to 80 % of the unbounded optimum's peak (an upper
    bound active over a stretch of the plan); solved to the bounds' KKT point."""
    problem, free, options = lq_case()
    peak = float(np.abs(free.x[:, 1]).max())
    bounded = problem.with_state_bounds([np.nan, -0.8 * peak], [np.nan, 0.8 * peak])
    solution = SuccessiveApproximationSolver(bounded, options=options).solve(free.u)
    return bounded, solution, options


def bounded_appendix_case() -> dict:
    """`bounded_lq_case` as a case of `run`: knots before, entering, inside (17-29 ride the bound)
    and after its bounded stretch."""
    problem, solution, options = bounded_lq_case()
    return {"problem": problem, "solution": solution, "options": options, "knots": (5, 16, 20, 26, 29, 35),
            "epsilons": (1e-1, 3e-2, 1e-2, 3e-3, 1e-3)}


def lq_appendix_case() -> dict:
    """`lq_case` as a case of `run`."""
    problem, solution, options = lq_case()
    return {"problem": problem, "solution": solution, "options": options, "knots": (0, 5, 20, 35),
            "epsilons": (1e-1, 3e-2, 1e-2, 3e-3, 1e-3)}


def run(out_dir: pathlib.Path, cases: dict[str, dict], *, progress: bool = True) -> dict:
    """Measures every case ({name: `lq_appendix_case()` or `experiment_case(...)`}), writes
    DIR/appendix.json and appendix.png, prints the fitted orders."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {"cases": {}}
    for name, case in cases.items():
        results["cases"][name] = measure(case["problem"], case["solution"], case["options"],
                                         knots=case["knots"], epsilons=case["epsilons"],
                                         progress=progress, label=name)
    write_text_atomically(out_dir / "appendix.json", json.dumps(results, indent=2))
    plot(results, out_dir / "appendix.png")
    for case, entry in results["cases"].items():
        for knot in entry["knots"]:
            orders = ", ".join(f"({name}) {'exact' if value is None else f'{value:.2f}'}"
                               for name, value in knot["orders"].items())
            small = knot["entries"][-1]
            errors = ", ".join(f"({name}) {small['errors'][name]:.2e}" for name in entry.get("laws", LAWS))
            ahead = knot.get("state_bound_ahead")
            held = "" if ahead is None else f", a state bound {ahead} knots ahead"
            print(f"{case} t = {knot['time']:.2f} s ({'active' if knot['active'] else 'free'}{held}): "
                  f"orders {orders}; at |dx| = {small['eps']:g}: errors {errors}, |du_true| "
                  f"{small['truth_norm']:.2e}")
    print(f"wrote {out_dir}/appendix.json, appendix.png")
    return results
