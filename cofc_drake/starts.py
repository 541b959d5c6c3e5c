"""Initial guesses for a multi-start solve, and inputs moved between time grids.

A nonconvex problem has several local optima, and a Gauss-Newton method ends in the
one whose basin it starts in. `SuccessiveApproximationSolver.solve` therefore solves
a set of starts on a coarse grid and refines the best on the problem's own grid.
A start is a constant input (m,), an input sequence (K, m) on any number K of equal
pieces of [0, T], or a policy ``policy(t, x) -> u`` rolled out from x0.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import time
from collections.abc import Callable

import numpy as np
from tqdm.auto import tqdm

from cofc_drake.problem import OptimalControlProblem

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


def default_starts(problem: OptimalControlProblem, *, num_knots: int, names=STARTS,
                   random_starts: int = 3, seed: int = 0) -> list[Start]:
    """The default set: of `names`, zero, the bounds' midpoint and ends as constants and
    the problem's own policy if it has one, with `random_starts` seeded random sequences
    of `num_knots` inputs before the policy.

    Constants that coincide (zero is the lower bound of the case study) appear once;
    the bounds and the midpoint only when both bounds are finite.
    """
    finite = np.isfinite(problem.u_min) & np.isfinite(problem.u_max)
    constants = {"zero": problem.clip(np.zeros(problem.num_inputs))}
    if np.all(finite):
        constants.update({"midpoint": 0.5 * (problem.u_min + problem.u_max),
                          "lower bound": problem.u_min, "upper bound": problem.u_max})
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


def _solve_one(solver, start: Start):
    """(record, u) of one start solved by `solver` from its own grid's inputs."""
    clock = time.perf_counter()
    solution = solver._iterate(inputs_for(solver.problem, start.guess), progress=False)
    record = {"name": start.name, "initial_cost": float(solution.cost_history[0]),
              "cost": float(solution.cost), "iterations": int(solution.iterations),
              "status": solution.status, "seconds": time.perf_counter() - clock}
    return record, solution.u


_FORKED_JOB = None  # (solver, starts), inherited by the forked workers of `solve_starts`


def _solve_forked(index: int):
    solver, starts = _FORKED_JOB
    return _solve_one(solver, starts[index])


def solve_starts(solver, starts: list[Start], *, workers: int = 1, progress: bool = False):
    """Solves every start with `solver`; returns [(record, u)] in the order of `starts`.

    With workers > 1 the starts run in a pool of forked processes: Drake systems do not
    pickle, so the workers inherit the solver and the starts (policies included) from
    the parent instead of receiving them. The results are those of a serial run.
    """
    bar = tqdm(total=len(starts), disable=not progress, leave=False, unit="start")
    results: list = [None] * len(starts)
    best = np.inf

    def done(index, result):
        nonlocal best
        results[index] = result
        best = min(best, result[0]["cost"])
        bar.update(1)
        bar.set_postfix(best=f"{best:.6g}")

    try:
        if workers <= 1 or len(starts) <= 1:
            for i, start in enumerate(starts):
                bar.set_description(f"start {i + 1}/{len(starts)} ({start.name})")
                done(i, _solve_one(solver, start))
        else:
            global _FORKED_JOB
            _FORKED_JOB = (solver, starts)
            bar.set_description(f"{len(starts)} starts on {workers} workers")
            try:
                context = multiprocessing.get_context("fork")
                with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
                    futures = {pool.submit(_solve_forked, i): i for i in range(len(starts))}
                    for future in concurrent.futures.as_completed(futures):
                        done(futures[future], future.result())
            finally:
                _FORKED_JOB = None
    finally:
        bar.close()
    return results
