"""Initial guesses for a multi-start solve, and inputs moved between time grids.

A nonconvex problem has several local optima, and a Gauss-Newton method ends in the
one whose basin it starts in. `SuccessiveApproximationSolver.solve` therefore solves
a set of starts on a coarse grid and refines the most promising on the problem's own
grid: every start is first screened (a few iterations; starts far above the best are
abandoned, starts on their way to the same optimum merged), the survivors are solved,
and the cheapest by their coarse-grid cost and by their cost rolled out on the
problem's grid are refined there; the cheapest refined plan is the solution.
A start is a constant input (m,), an input sequence (K, m) on any number K of equal
pieces of [0, T], or a policy ``policy(t, x) -> u`` rolled out from x0.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from cofc_drake._validation import pool_size
from cofc_drake.pools import process_pool
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.progress import Progress

STARTS = ("zero", "midpoint", "lower bound", "upper bound", "problem policy")
"""The named default starts (`default_starts`), in the order they are tried."""


@dataclasses.dataclass(frozen=True)
class Start:
    """One initial guess of a multi-start solve, with a name for progress and diagnostics."""

    name: str
    guess: object


def as_starts(guesses) -> list[Start]:
    """`Start`s from a list of guesses (each a `Start`, a constant, a sequence or a policy).

    Raises:
        ValueError: for an empty list.
    """
    starts = []
    for i, guess in enumerate(guesses):
        if isinstance(guess, Start):
            starts.append(guess)
        elif callable(guess):
            starts.append(Start(f"policy {i}", guess))
        else:
            starts.append(Start(f"guess {i}", guess))
    if not starts:
        raise ValueError("initial_guess is an empty list; give at least one start or None")
    return starts


def constant_starts(problem: OptimalControlProblem) -> dict[str, np.ndarray]:
    """The constant starts by name: zero (clipped into U), and the bounds' midpoint and ends
    when both bounds are finite."""
    constants = {"zero": problem.clip(np.zeros(problem.num_inputs))}
    if np.all(np.isfinite(problem.u_min) & np.isfinite(problem.u_max)):
        constants.update({"midpoint": 0.5 * (problem.u_min + problem.u_max),
                          "lower bound": problem.u_min, "upper bound": problem.u_max})
    return constants


def default_starts(problem: OptimalControlProblem, *, num_knots: int, names=STARTS,
                   random_starts: int = 3, seed: int = 0) -> list[Start]:
    """The default set: of `names`, zero, the bounds' midpoint and ends as constants and
    the problem's own policy if it has one, with `random_starts` seeded random sequences
    of `num_knots` inputs before the policy.

    Constants that coincide (zero is the lower bound of the case study) appear once;
    the bounds and the midpoint only when both bounds are finite.
    """
    finite = np.isfinite(problem.u_min) & np.isfinite(problem.u_max)
    constants = constant_starts(problem)
    starts: list[Start] = []
    for name in names:
        value = constants.get(name)
        if value is not None and not any(np.array_equal(value, s.guess) for s in starts):
            starts.append(Start(name, np.array(value, dtype=float)))
    rng = np.random.default_rng(seed)
    for i in range(random_starts):
        low = np.where(finite, problem.u_min, -1.0)
        high = np.where(finite, problem.u_max, 1.0)
        starts.append(Start(f"random {i}", problem.clip(rng.uniform(low, high, (num_knots, len(low))))))
    policy = getattr(problem, "initial_policy", None)
    if policy is not None and "problem policy" in names:
        starts.append(Start("problem policy", policy))
    return starts


def coinciding_starts(problem: OptimalControlProblem, names=STARTS) -> list[dict]:
    """The records of the named constant starts that `default_starts` leaves out because an
    earlier one is the same input (the lower bound is zero on the case study), each with
    its reason under "dropped" and the start it equals under "same_as"."""
    kept = {start.name: start.guess for start in default_starts(problem, num_knots=1, names=names,
                                                                  random_starts=0)}
    constants = constant_starts(problem)
    records = []
    for name in names:
        if name in constants and name not in kept:
            same = next(other for other, guess in kept.items() if np.array_equal(guess, constants[name]))
            records.append({"name": name, "same_as": same,
                            "dropped": f"not solved: the same constant input as the start {same!r}"})
    return records


def resample(u: np.ndarray, num_knots: int) -> np.ndarray:
    """u (K, m), held over K equal pieces of [0, T], sampled onto `num_knots` equal pieces
    (each new piece takes the value at its midpoint)."""
    u = np.asarray(u, dtype=float)
    midpoints = (np.arange(num_knots) + 0.5) / num_knots
    return u[np.minimum((midpoints * len(u)).astype(int), len(u) - 1)]


def inputs_for(problem: OptimalControlProblem, guess) -> np.ndarray:
    """The (N, m) inputs on `problem`'s grid that `guess` stands for, clipped into U.

    Raises:
        ValueError: naming the shape of a guess that is neither (m,) nor (K, m), or a
            non-finite entry.
    """
    num_knots, m = problem.num_knots, problem.num_inputs
    if callable(guess):
        return rollout_policy(problem, guess)
    try:
        values = np.asarray(guess, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"initial_guess must be numeric or a policy(t, x), got {guess!r}") from error
    if values.ndim == 0:  # one value for every input
        values = np.full(m, float(values))
    if values.shape == (m,):
        values = np.tile(values, (num_knots, 1))
    if values.ndim != 2 or values.shape[1] != m or len(values) == 0:
        raise ValueError(f"initial_guess must have shape ({m},) or (K, {m}) for K pieces of the "
                         f"horizon, got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError("initial_guess must be finite")
    if len(values) != num_knots:
        values = resample(values, num_knots)
    return problem.clip(values)


def rollout_policy(problem: OptimalControlProblem, policy: Callable) -> np.ndarray:
    """Inputs of ``policy(t, x)`` rolled out on the problem's discrete map from x0.

    Raises:
        ValueError: if the policy returns a non-finite value, naming the knot.
    """
    m = problem.num_inputs
    u = np.empty((problem.num_knots, m))
    x = problem.x0.copy()
    for k in range(problem.num_knots):
        value = np.asarray(policy(k * problem.time_step, x), dtype=float)
        if value.size != m:
            raise ValueError(f"the initial-guess policy returned {value.size} values at knot {k}, "
                             f"the problem has {m} inputs: {value.tolist()}")
        value = value.reshape(m)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"the initial-guess policy returned {value.tolist()} at knot {k}")
        u[k] = problem.clip(value)
        x = problem.dynamics.step(x, u[k], k * problem.time_step)
    return u


def coarse_knots(problem: OptimalControlProblem, factor: int, min_knots: int = 10) -> int | None:
    """About N / factor, the knots of the coarse grid, or None when that leaves fewer than
    `min_knots` knots (or factor is 1)."""
    num_knots = int(round(problem.num_knots / factor))
    return None if factor <= 1 or num_knots < min_knots else num_knots


def coarse_problem(problem: OptimalControlProblem, factor: int,
                   min_knots: int = 10) -> OptimalControlProblem | None:
    """The same problem on `coarse_knots` equal steps, or None (see there)."""
    num_knots = coarse_knots(problem, factor, min_knots)
    return None if num_knots is None else problem.with_time_step(problem.horizon / num_knots)


def first_nonfinite_knot(x: np.ndarray) -> int | None:
    """The first knot of a trajectory x (K+1, n) with a non-finite entry, or None."""
    bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
    return int(bad[0]) if bad.size else None


def _solve_one(solver, name: str, inputs: np.ndarray, resume=None):
    """(record, u, resume state) of one start iterated by `solver` on its own grid from
    `inputs` (resuming an earlier call's iterations when `resume` is given); u is None
    when the start is dropped because its roll-out is not finite or its solve raised, and
    the record says so."""
    clock = time.perf_counter()
    p = solver.problem
    # every value is checked below: numpy's overflow warnings say nothing more
    with np.errstate(all="ignore"):
        bad = first_nonfinite_knot(p.dynamics.rollout(p.x0, inputs))
        if bad is not None:
            reason = f"its roll-out from x0 is not finite from knot {bad} (t = {bad * p.time_step:.6g} s) on"
            return {"name": name, "dropped": reason, "seconds": time.perf_counter() - clock}, None, None
        try:
            # a start only seeds the refinement, which ends at the KKT point
            solution, state = solver.iterate(inputs, progress=False, resume=resume, polish=False)
        except (np.linalg.LinAlgError, ArithmeticError, RuntimeError, ValueError) as error:
            # e.g. a singular system met far from where the plant is meant to be; Drake's
            # own errors are RuntimeErrors. One start must not end the others.
            reason = f"its solve failed: {type(error).__name__}: {error}"
            return {"name": name, "dropped": reason, "seconds": time.perf_counter() - clock}, None, None
    record = {"name": name, "initial_cost": float(solution.cost_history[0]),
              "cost": float(solution.cost), "iterations": int(solution.iterations),
              "status": solution.status, "seconds": time.perf_counter() - clock}
    return record, solution.u, state


def auto_workers(num_jobs: int) -> int:
    """The processes `SolverOptions(start_workers=0)` solves `num_jobs` starts with: one
    per core up to num_jobs where forking is safe, else 1.

    Forking copies only the calling thread, so a lock another thread holds stays held
    in the child: with threads running (a Meshcat server, a controller's preparation
    worker) the starts run serially. tqdm's monitor thread (behind a terminal's
    progress bar) only wakes every few seconds to check stalled bars, and the workers
    draw none. A daemonic process (a multiprocessing pool's worker) may not have
    children. Only on Linux: Windows cannot fork, and on macOS a forked child may crash
    in the system's own libraries.
    """
    others = [t for t in threading.enumerate()
              if t is not threading.main_thread() and type(t).__name__ != "TMonitor"]
    if (num_jobs <= 1 or others or multiprocessing.current_process().daemon
            or not sys.platform.startswith("linux")):  # macOS's system libraries are not fork-safe
        return 1
    return max(1, min(len(os.sched_getaffinity(0)), num_jobs))  # the cores this process may use


_FORKED_TASK = None  # the function `forked_map` runs, inherited by its forked workers


def _run_forked(index: int):
    return _FORKED_TASK(index)


def forked_map(task: Callable[[int], object], count: int, *, workers: int = 1,
               starting: Callable[[int], None] | None = None,
               done: Callable[[int, object], None] | None = None) -> list:
    """[task(0), ..., task(count - 1)], in a pool of `workers` forked processes when
    workers > 1 (then `done(i, result)` is called as results arrive), else one after
    another here (`starting(i)` before each, `done` after).

    Drake systems do not pickle, so the workers inherit `task`, with the solver and the
    inputs it closes over, from the parent instead of receiving them; only the results
    travel back. The results are those of a serial run.
    """
    results: list = [None] * count
    if workers <= 1 or count <= 1:
        for i in range(count):
            if starting is not None:
                starting(i)
            results[i] = task(i)
            if done is not None:
                done(i, results[i])
        return results
    global _FORKED_TASK
    _FORKED_TASK = task
    try:
        context = multiprocessing.get_context("fork")
        with process_pool(workers, count, mp_context=context) as pool:
            futures = {pool.submit(_run_forked, i): i for i in range(count)}
            for future in concurrent.futures.as_completed(futures):
                i = futures[future]
                results[i] = future.result()
                if done is not None:
                    done(i, results[i])
    finally:
        _FORKED_TASK = None
    return results


def solve_starts(solver, jobs: list[tuple], *, workers: int = 1, progress: bool = False,
                 description: str = "start"):
    """Solves every job (name, inputs on the solver's grid[, resume state]) with `solver`;
    returns [(record, u, resume state)] in the order of `jobs` (see `_solve_one`), in
    `workers` forked processes when workers > 1 (`forked_map`)."""
    processes = pool_size(workers, len(jobs)) if workers > 1 and len(jobs) > 1 else 1
    plural = "s" if len(jobs) != 1 else ""
    title = f"{len(jobs)} {description}{plural} on {solver.problem.num_knots} knots" + (
        f", {processes} workers" if processes > 1 else "")
    bar = Progress(len(jobs), title=title, enabled=progress and bool(jobs), unit=description)
    best = np.inf
    start = time.perf_counter()

    def starting(index):
        bar.set_description(f"{description} {index + 1}/{len(jobs)} ({jobs[index][0]})")

    def done(index, result):
        nonlocal best
        if result[1] is not None:
            best = min(best, result[0]["cost"])
        bar.update(1)
        bar.set_postfix(best=f"{best:.6g}")

    try:
        return forked_map(lambda i: _solve_one(solver, *jobs[i]), len(jobs), workers=workers,
                          starting=starting, done=done)
    finally:
        bar.close(f"best cost {best:.6g} ({time.perf_counter() - start:.1f} s)")


def screen(records: list[dict], plans: list, *, abandon_ratio: float, iterations: int,
           same_cost: float = 1e-4, same_inputs: float = 1e-2, scale: np.ndarray | None = None) -> None:
    """Marks, in place, the screened starts that need not be solved further.

    After `iterations` iterations of every start: a start whose cost is more than
    `abandon_ratio` times the cheapest start's is abandoned, and one whose cost is within
    `same_cost` (relative) of an earlier surviving start's and whose inputs are within
    `same_inputs` of its (as a fraction of `scale`, the bounds' range) is merged into it:
    it is on its way to the same local optimum. Both get a reason under "dropped" and
    their plan set to None; the decision depends on the costs alone, never the clock.
    """
    alive = [i for i, u in enumerate(plans) if u is not None]
    if not alive:
        return
    best = min(records[i]["cost"] for i in alive)
    kept: list[int] = []
    for i in alive:
        cost = records[i]["cost"]
        if records[i]["status"] == "max_iterations" and cost > abandon_ratio * best:
            records[i]["dropped"] = (f"abandoned after {iterations} iterations: cost {cost:.6g}, more than "
                                     f"{abandon_ratio:g} times the cheapest start's {best:.6g}")
            plans[i] = None
            continue
        for j in kept:
            close = abs(cost - records[j]["cost"]) <= same_cost * abs(records[j]["cost"])
            if close and np.all(np.abs(plans[i] - plans[j]) <= same_inputs * scale):
                records[i]["dropped"] = (f"merged into {records[j]['name']!r} after {iterations} iterations: "
                                         "the same cost and inputs, on its way to the same optimum")
                plans[i] = None
                break
        else:
            kept.append(i)


def choose_candidates(records: list[dict], plans: list, count: int, *, distinct: float = 1e-6) -> list[int]:
    """The starts to refine on the problem's grid, best first: the cheapest on the coarse
    grid, the cheapest rolled out on the problem's grid ("fine_cost"), then by coarse cost,
    until `count` starts whose coarse costs differ by more than `distinct` (relative)."""
    alive = [i for i, u in enumerate(plans) if u is not None]
    by_coarse = sorted(alive, key=lambda i: records[i]["cost"])
    by_fine = sorted(alive, key=lambda i: (records[i]["fine_cost"] is None, records[i]["fine_cost"] or 0.0))
    chosen: list[int] = []
    for i in [*by_coarse[:1], *by_fine[:1], *by_coarse[1:]]:
        if len(chosen) == count:
            break
        cost = records[i]["cost"]
        if all(abs(cost - records[j]["cost"]) > distinct * abs(records[j]["cost"]) for j in chosen):
            chosen.append(i)
    return chosen


class SolveWarning(UserWarning):
    """A multi-start solve whose result a user should look at before using it."""


FAR_ABOVE = 2.0
"""A refined plan costing more than this many times the cheapest coarse-grid plan is
reported (`result_warnings`)."""

TERMINAL_SHARE = 0.9
"""A plan whose terminal cost is more than this share of its cost is reported when the
problem also has a running cost (`result_warnings`)."""


def result_warnings(problem: OptimalControlProblem, solution, records: list[dict]) -> list[str]:
    """What a user should know about a multi-start solve's result, one sentence each:
    a refined plan far above the cheapest coarse-grid plan (the coarse grid misled the
    choice or misrepresents the problem), and a terminal cost that dominates the cost
    (the plan ends far from where the terminal cost wants it)."""
    texts = []
    solved = [r for r in records if "dropped" not in r and "cost" in r]
    if solved:
        best = min(solved, key=lambda r: r["cost"])
        ratio = solution.cost / best["cost"] if best["cost"] > 0 else np.inf
        if ratio > FAR_ABOVE:
            texts.append(
                f"the refined plan costs {solution.cost:.6g}, {ratio:.3g} times "
                f"the cheapest coarse-grid plan (start {best['name']!r}: {best['cost']:.6g}); the "
                "coarse grid may misrepresent this problem: try SolverOptions(coarsening=1), more starts, "
                "or an initial_guess")
    if problem.running_cost is not None and problem.terminal_cost is not None and solution.cost > 0:
        terminal = float(problem.terminal_cost.value(solution.x[-1]))
        if terminal > TERMINAL_SHARE * solution.cost:
            texts.append(
                f"the terminal cost is {terminal / solution.cost:.0%} of the plan's cost ({terminal:.6g} of "
                f"{solution.cost:.6g}): the plan ends far from the terminal target; more starts "
                "(SolverOptions(random_starts=...)), an initial_guess, a longer horizon or wider bounds may "
                "find a better one")
    return texts
