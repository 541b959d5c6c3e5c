"""The iterative constrained optimal-control method of Section II, eqs. (5), (10)-(14).

Two ways to compute each iteration's update du around the nominal (the strategy classes
of `cofc_drake.solvers.strategies`, behind this one solver front), and a multi-start:

- ``subproblem="proximal"`` (the default, `cofc_drake.solvers.proximal`): the linear-quadratic
  subproblem (5) solved exactly over the whole horizon as one box QP, with a
  trust-region weight mu. It reaches the optimum that SNOPT reaches on the same
  discrete problem (benchmarks/bench_solver.py).
- ``subproblem="sweep"``: the paper's method (11)-(14), below, which CII runs online.
- `SuccessiveApproximationSolver.solve` without an initial guess solves several starts
  on a coarser grid and refines the cheapest (`cofc_drake.solvers.starts`): the problems are
  nonconvex, and the case study's local optima differ by 200x.

The sweep, in discrete-time form (the analogue of (11)-(14) for a zero-order-hold
input). Around a nominal (u*, x*), backwards from R_N = phi_xx, r_N = phi_x::

    R_k = l_xx + A_k' R_{k+1} A_k                      (11), a Lyapunov recursion
    r_k = l_x  + A_k' r_{k+1}                          (12) with du = 0, see below
    H_k = l_uu + B_k' R_{k+1} B_k,  G_k = l_ux + B_k' R_{k+1} A_k,  g_k = l_u + B_k' r_{k+1}

and forwards, on the nonlinear map, from x_0::

    du_k = argmin_{du in dU_k} 1/2 du' (H_k + mu I) du + du' (G_k dx_k + g_k)    (13)
    u_k <- u*_k + du_k (always inside U)                                         (14)

Treatment of the du term of (12): r is the exact discrete co-state of the
nominal trajectory (du = 0 in (12)), and the dependence of the update on dx is
closed through the forward pass, where dx_k = x_k - x*_k is measured on the
nonlinear rollout. At a fixed point du = 0, so r equals the co-state of the
Pontryagin conditions; the du term then vanishes, as (12) requires at convergence.
The first-order effect of the step on the co-state enters where a plan is handed
to a controller mid-iteration: `improve` returns the new plan with its gradient
shifted onto it (used by CII).

Convergence control (footnote 1): H_k has its smallest eigenvalue raised to at
least `min_eigenvalue` and mu >= 0 is raised by `regularization_factor` until
the cost decreases, and lowered after every accepted step.

The sweep's convergence is linear. Each forward pass chooses du_k knowing the updated
past (through dx and R) but the old future, like one Gauss-Seidel sweep; on a 40-knot
linear-quadratic problem it needs about 3000 iterations for 1e-5 accuracy
(tests/test_solver.py), where the proximal subproblem needs 2 or 3. Measured in issue
#9 before the proximal default: on the case study it stopped at 3.1e-4 after 1200
iterations (the optimum is 6.66e-5); on the issue's swing-ups of Drake's pendulum it
ended +0.8 % above SNOPT after 300 iterations, and on its acrobot at 793 after 1500
iterations against SNOPT's 0.45. `min_eigenvalue` is its main tuning knob when Luu = 0 (the case study uses
3e-5, also the floor of the cQP Hessian that CI uses).
"""

import dataclasses
import functools
import sys
import time
import warnings
from collections.abc import Callable

import numpy as np

from cofc_drake._validation import check_field_types, require_count
from cofc_drake.costs import QuadraticRunningCost, QuadraticTerminalCost
from cofc_drake.dynamics.linearization import CQPCoefficients, Linearization, Trajectory, linearize
from cofc_drake.kernels.compiler import as_contiguous, iteration_shapes
from cofc_drake.kernels.signals import new_signal, signal_seconds, signalled
from cofc_drake.limits import require_work
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.progress import Progress
from cofc_drake.qp.box_qp import BoxQP, raise_smallest_eigenvalue
from cofc_drake.solution import Solution
from cofc_drake.solvers.coarsening import faithful_coarse_problem
from cofc_drake.solvers.multipliers import plan_multipliers, with_multipliers
from cofc_drake.solvers.proximal import ProximalSubproblem, bound_excess
from cofc_drake.solvers.starts import (
    STARTS,
    SolveWarning,
    Start,
    as_starts,
    auto_workers,
    choose_candidates,
    coarse_knots,
    coinciding_starts,
    default_starts,
    first_nonfinite_knot,
    forked_map,
    inputs_for,
    result_warnings,
    screen,
    solve_starts,
)
from cofc_drake.solvers.strategies import STRATEGIES, BoundedProximalStrategy

STAGE_TOLERANCE = 1e-6
"""The relative cost decrease at which an intermediate stage of the continuation stops
(`_tightened_from_unbounded`): it only seeds the next stage, and the last stage is the problem
itself at the options' `relative_tolerance`. The UR10's A -> B, whose stages run, solved in
22 s instead of 28 s with the stages at the options' tolerance, to the same plan (to 6e-15)."""


@dataclasses.dataclass
class SolverOptions:
    """Stopping rules and convergence control of `SuccessiveApproximationSolver`.

    Attributes:
        max_iterations: Iteration cap.
        relative_tolerance: Stop when an accepted step lowers the cost by less
            than this fraction of the cost (plus `absolute_tolerance`).
        absolute_tolerance: Absolute part of the cost-decrease test.
        input_tolerance: Stop when an accepted step moves no input by more than this.
        min_eigenvalue: Floor on the smallest eigenvalue of every cQP Hessian.
        initial_regularization: Starting mu.
        min_regularization: mu never drops below this.
        max_regularization: Give up ("no_descent") when mu would exceed this.
        regularization_factor: Multiplier applied to mu on a failed/accepted step.
        rounding_tolerance: The sweep's forward pass (`improve`) is accepted when its cost
            is below the nominal's plus this fraction of it. Beyond the paper's strict
            decrease: at an optimum (CII's first preparation from the plan) the change is
            at rounding level (measured 1e-16 to 2e-15 of the cost on the UR10), so the
            strict test accepts or raises mu by the last bits of the arithmetic (twelve
            raises once, none after a reordering of sums); with 1e-12 such a pass is
            accepted at the first mu whatever the last bits. 0 gives the strict test.
        extrapolation: After each accepted step du of (14), also try u + omega du
            (clipped into U) and keep it when it costs less; omega grows by 1.5 on
            success and halves (not below 1.5) on failure. An acceleration of our
            own, not in the paper: the fixed points are those of (14), since
            du = 0 there. Off gives the plain method.
        max_extrapolation: Upper limit of omega.
        coarsening: Starts of a multi-start solve are solved on a grid about this
            many times coarser (any N: inputs are resampled), when that grid keeps
            at least 10 knots; 1 solves them on the problem's grid. 5 by default:
            on the acrobot a 10x coarser grid (100 ms steps) misrepresents the
            swing-up so badly that its best start refines to twice the optimum. Where the
            coarse step lets a mode of the dynamics through that the flow damps (a stiff
            plant), the factor is halved until it does not, down to the problem's grid
            (`cofc_drake.solvers.coarsening`; diagnostics ``"coarsening"``).
        coarse_iterations: Iteration cap of each coarse-grid solve.
        screen_iterations: Every start is first iterated this many times on the coarse
            grid; then a start costing more than `abandon_ratio` times the cheapest is
            abandoned, and one within 1e-4 of an earlier start's cost and 1 % of the
            bounds' range of its inputs is merged into it (`starts.screen`). The others
            go on to convergence. 0 or >= coarse_iterations screens nothing.
        abandon_ratio: See `screen_iterations`.
        refined_starts: How many starts the multi-start refines on the problem's grid:
            the cheapest on the coarse grid, the cheapest rolled out on the problem's
            grid, then by coarse cost, skipping starts at the same coarse cost (to 1e-6)
            as one already chosen; the cheapest refined plan is kept. On several of our
            plants the coarse grid's ranking alone picks a start whose refinement is far
            from the best (its ranking of the starts is not the problem's).
        starts: The named starts a solve without an initial guess tries, among
            "zero", "midpoint", "lower bound", "upper bound" (constant inputs) and
            "problem policy" (`OptimalControlProblem.initial_policy`, when set).
        random_starts: Seeded random input sequences added to those starts.
        random_seed: Seed of those sequences.
        start_workers: Processes that solve the starts at once (forked; the results
            equal a serial run's, to the bit). 0, the default, takes one per core up to
            the number of starts where that is safe and can pay (`starts.auto_workers`:
            Linux, two cores or more, no other thread in this process but tqdm's
            monitor, not itself a daemonic worker), else 1. Measured on 2
            cores: 1.2x (pendulum) to 1.9x (two-link arm) faster, the cart-pole 1.04x
            (benchmarks/results/solver.json); on a busy machine no faster.
        subproblem: "proximal" (the default): the subproblem (5) solved exactly at
            every iteration as one box QP over the horizon with a trust-region term
            mu/2 |du|^2, mu controlled by the ratio of actual to predicted decrease
            (`cofc_drake.solvers.proximal`; condensed onto r = rank(phi_xx) dual variables
            when the running cost has no state terms, a sparse QP otherwise).
            "condensed": the same method (the name it had before it covered every
            problem). "sweep": the paper's method (11)-(14): r is the nominal
            co-state and the forward pass closes the cQP (13) knot by knot on the
            rollout, one Gauss-Seidel-like sweep of (5) per iteration; it converges
            linearly and slowly (measured in docs/comparisons.md), so it is the
            reference implementation of the paper, not the default.
        min_step: Smallest step length alpha of the proximal forward pass.
        state_tolerance: On a problem with state bounds, the largest excess over a bound
            accepted as within it, as a fraction of the bound's scale (its width, or its size
            for a one-sided bound: `state_bound_scale`). The proximal method keeps the bounds
            (a sequential QP, `BoundedProximalStrategy`) and does not stop as converged
            outside them; the sweep only reports them.
        tightening_stages: A solve with state bounds and no initial guess also solves the
            problem without them and tightens the bounds from that optimum's state envelope
            to the problem's in this many stages (`_tightened_from_unbounded`), besides the
            default starts; the cheapest plan within the bounds is kept. 1 goes to the
            bounds in one step.
        continuation_gap: The stages are skipped when the default starts' best plan within
            the bounds costs at most this fraction more than the unbounded optimum: tightening
            from that optimum ends at or above its cost, so it could save no more than that
            (the UR10's B -> A: 0.13 % above, 28 s instead of 96 s to the same plan,
            benchmarks/bench_ur10_cold_solve.py;
            on every problem of benchmarks/bench_state_bounds.py the gap is 0.6 % or more and
            the stages run). 0 runs them unless a start already reaches the unbounded cost.
    """

    max_iterations: int = 300
    relative_tolerance: float = 1e-9
    absolute_tolerance: float = 1e-14
    input_tolerance: float = 1e-9
    min_eigenvalue: float = 1e-9
    initial_regularization: float = 1e-6
    min_regularization: float = 1e-9
    max_regularization: float = 1e12
    regularization_factor: float = 4.0
    rounding_tolerance: float = 1e-12
    extrapolation: bool = True
    max_extrapolation: float = 50.0
    coarsening: int = 5
    coarse_iterations: int = 300
    screen_iterations: int = 20
    abandon_ratio: float = 10.0
    refined_starts: int = 2
    starts: list[str] = dataclasses.field(default_factory=lambda: list(STARTS))
    random_starts: int = 3
    random_seed: int = 0
    start_workers: int = 0
    subproblem: str = "proximal"
    min_step: float = 1e-3
    state_tolerance: float = 1e-6
    tightening_stages: int = 4
    continuation_gap: float = 5e-3

    def __post_init__(self):
        check_field_types(self)
        for name, least in (("max_iterations", 0), ("coarsening", 1), ("coarse_iterations", 0),
                            ("random_starts", 0), ("random_seed", 0), ("start_workers", 0),
                            ("screen_iterations", 0), ("refined_starts", 1), ("tightening_stages", 1)):
            require_count(name, getattr(self, name), least=least)
        if not (np.isfinite(self.abandon_ratio) and self.abandon_ratio > 1):
            raise ValueError("abandon_ratio must be finite and > 1, "
                             f"got abandon_ratio={self.abandon_ratio!r}")
        if not self.max_extrapolation >= 1:
            raise ValueError(f"max_extrapolation must be >= 1, got {self.max_extrapolation!r}")
        if self.max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {self.max_iterations!r}")
        if self.subproblem not in ("proximal", "condensed", "sweep"):
            raise ValueError("subproblem must be 'proximal', 'condensed' or 'sweep', "
                             f"got subproblem={self.subproblem!r}")
        unknown = [name for name in self.starts if name not in STARTS]
        if unknown or not (self.starts or self.random_starts):
            raise ValueError(f"starts must be a non-empty selection of {STARTS} (or random_starts > 0), "
                             f"got starts={self.starts!r}")
        if self.random_starts < 0:
            raise ValueError(f"random_starts must be >= 0, got {self.random_starts!r}")
        require_work("random_starts", self.random_starts)
        if not 0 < self.min_step <= 1:
            raise ValueError(f"min_step must be in (0, 1], got {self.min_step!r}")
        if self.coarsening < 1 or self.coarse_iterations < 0:
            raise ValueError(f"coarsening must be >= 1 and coarse_iterations >= 0, got "
                             f"coarsening={self.coarsening!r}, coarse_iterations={self.coarse_iterations!r}")
        for name in ("relative_tolerance", "absolute_tolerance", "input_tolerance",
                     "min_eigenvalue", "initial_regularization", "min_regularization",
                     "max_regularization", "rounding_tolerance", "state_tolerance", "continuation_gap"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {name}={value!r}")
        if not self.min_eigenvalue > 0:
            raise ValueError(f"min_eigenvalue must be > 0 (the cQP Hessians must stay positive definite), "
                             f"got min_eigenvalue={self.min_eigenvalue!r}")
        for name in ("initial_regularization", "min_regularization"):
            if getattr(self, name) > self.max_regularization:
                raise ValueError(f"{name}={getattr(self, name)!r} exceeds "
                                 f"max_regularization={self.max_regularization!r}")
        if not self.regularization_factor > 1:
            raise ValueError(
                f"regularization_factor must be > 1, got {self.regularization_factor!r}")


@dataclasses.dataclass
class Iterate(Trajectory):
    """The solver's iterate: a nominal trajectory on knots [start_knot, N] with its cQP coefficients.

    An iterate returned by `improve` has its `gradient` moved to the new plan,
    g_k + G_k (x_k - x*_k) + (H_k + mu I)(u_k - u*_k), so that the cQP around
    the new plan returns du = 0 at dx = 0 (CII's (20) with the updated r). One made by
    `linearize(..., coefficients=False)` carries its model alone: R, r and the cQP are None
    until `with_coefficients`. On a problem with state bounds, `state_multipliers` (its
    knots' nu, (K+1, n)) enter r as in (12') (`cofc_drake.solvers.multipliers`).
    """

    start_knot: int
    terminal_cost: object = None  # replaces the problem's phi at the plan's end when set
    model: Linearization | None = None  # the model (5) the coefficients were computed from
    state_multipliers: np.ndarray | None = None  # nu_k of the state bounds on the plan's knots

    def __post_init__(self):
        if self.hessian is not None:  # a plan of the model (5) alone has none yet (`with_coefficients`)
            super().__post_init__()

    @functools.cached_property
    def cqp(self) -> CQPCoefficients:
        """The cQP (13) along the plan (CII's (19)-(21)), made once (an iterate is not changed)."""
        return CQPCoefficients(self.hessian, self.feedback_gain, self.gradient)


class CompiledIteration:
    """One iteration of (14) from a measured state as one compiled call, made ready to run on
    another thread (`SuccessiveApproximationSolver.iteration_job`).

    `run` (any thread) writes the result into arrays made here and raises a signal from
    the compiled code (`cofc_drake.kernels.signals`); `done` reads it, so the thread that
    made the job sees the result without waiting for `run` to return to the interpreter;
    `result` builds the plan from the arrays.
    """

    SERVED_INPUTS = 12
    """How many of `served`'s arrays are inputs; the outputs and the signal follow them."""

    def __init__(self, solver: "SuccessiveApproximationSolver", start_knot: int, terminal_cost, args: tuple):
        p = solver.problem
        self._solver = solver
        self._start_knot = start_knot
        self._terminal_cost = terminal_cost
        self._args = args
        self._mu = args[13]
        self._outputs = tuple(np.empty(shape) for shape in iteration_shapes(len(args[2]), p.num_states,
                                                                            p.num_inputs))
        self._signal = new_signal()

    def run(self) -> int:
        """The compiled iteration; returns its status: 1 a descent, 0 none, -1 declined (a
        value that is not finite, or a cQP that is not positive definite)."""
        return int(self._solver.problem.dynamics.loops.sweep_iteration_into(*self._args, self._outputs,
                                                                             self._signal))

    @property
    def loops(self):
        """The compiled loops the job runs on (its problem's)."""
        return self._solver.problem.dynamics.loops

    def served(self) -> tuple:
        """(arrays, values, sizes) of this job for `cofc_drake.kernels.loops.serve_iterations`:
        its inputs and outputs in that call's order (C-contiguous float64), then its signal;
        [t0, h, floor, mu, factor, mu_min, mu_max, rounding]; [num, n, m]. The arrays must
        stay alive while the worker runs the job."""
        a = self._args
        inputs = [as_contiguous(a[i]) for i in (0, 1, 2, 5, 6, 7, 8, 9, 10, 11, 18, 19)]  # SERVED_INPUTS
        values = [float(a[i]) for i in (3, 4, 12, 13, 14, 15, 16, 17)]
        p = self._solver.problem
        return (*inputs, *self._outputs, self._signal), values, (len(a[2]), p.num_states, p.num_inputs)

    def done(self) -> bool:
        """Whether the result is written (a declined iteration never is)."""
        return bool(signalled(self._signal))

    @property
    def seconds(self) -> float:
        """Wall time of the compiled call [s], once `done`."""
        return signal_seconds(self._signal)

    def result(self):
        """(plan, next mu) once `done` (see `SuccessiveApproximationSolver.compiled_iteration`),
        None when the iteration was declined or has not finished."""
        if not self.done():
            return None
        solver = self._solver
        _, x_new, u_new, hess, gain, grad, R, r, scalars, a, b, lx, lu, phi_x = self._outputs
        status, cost, next_mu = int(scalars[0]), float(scalars[1]), float(scalars[2])
        big_r = self._args[9]
        # the model is taken along the roll-out x_lin; the plan is the moved one
        model = Linearization(a, b, lx, lu, *solver._constant_hessians(len(u_new)), phi_x,
                              0.5 * (big_r + big_r.T))
        plan = Iterate(hessian=hess, feedback_gain=gain, gradient=grad, start_knot=self._start_knot, u=u_new,
                       x=x_new, R=R, r=r, cost=cost, terminal_cost=self._terminal_cost, model=model)
        return plan, (next_mu if status == 1 else self._mu)


class SuccessiveApproximationSolver:
    """Solves an `OptimalControlProblem` by the successive approximation of Section II.

    Args:
        problem: The problem.
        options: Stopping rules and convergence control.
    """

    def __init__(self, problem: OptimalControlProblem, *, options: SolverOptions | None = None):
        if not isinstance(problem, OptimalControlProblem):
            raise ValueError(f"problem must be an OptimalControlProblem, got {type(problem).__name__}")
        if options is not None and not isinstance(options, SolverOptions):
            raise ValueError(f"options must be SolverOptions, got options={options!r}")
        self.problem = problem
        self.options = options or SolverOptions()
        self._qp = BoxQP(problem.num_inputs)
        self._iteration_costs = None  # `_compiled_costs`, found once
        self._hessians_by_length = {}  # `_constant_hessians`
        self.timings: dict[str, float] = {}
        """Seconds spent per phase since the last `solve` started: "derivatives" (the
        Jacobians and cost derivatives), "backward" (the recursions (11)-(12) and the
        cQP or condensed subproblem), "forward" (rollouts of the forward passes), and
        "initial_guess" (making the initial guess, e.g. the coarse-grid solve)."""

    def record_time(self, phase: str, since: float) -> float:
        """Adds the seconds since `since` (a `time.perf_counter` reading) to `timings[phase]`;
        returns the reading now (the strategies time their phases with it)."""
        now = time.perf_counter()
        self.timings[phase] = self.timings.get(phase, 0.0) + now - since
        return now

    # -- initial guesses ------------------------------------------------------------------
    def initial_inputs(self, initial_guess=None) -> np.ndarray:
        """The (N, m) inputs an initial guess stands for, clipped into U.

        Args:
            initial_guess: None (the inputs of the first start the default multi-start
                refines, see `solve`), a constant (m,), an input sequence (K, m)
                on K equal pieces of the horizon (resampled when K != N), or a policy
                ``policy(t, x) -> u`` rolled out from x0.
        """
        if initial_guess is None:
            return self._multi_start(self.default_starts(), progress=False)[0][0][1]
        return inputs_for(self.problem, initial_guess)

    def default_starts(self) -> list[Start]:
        """The starts a solve without an initial guess tries (`starts.default_starts`)."""
        opts = self.options
        grid = coarse_knots(self.problem, opts.coarsening) or self.problem.num_knots
        return default_starts(self.problem, num_knots=grid, names=opts.starts,
                              random_starts=opts.random_starts, seed=opts.random_seed)

    def _multi_start(self, starts: list[Start], *, progress: bool):
        """Screens and solves every start on the coarse grid; returns ([(name, inputs on the
        problem's grid)] of the starts to refine, best first, diagnostics). Without a coarse
        grid the starts are solved on the problem's grid and the best is returned as it is.

        Raises:
            ValueError: when no start survives, naming every start's reason.
        """
        p, opts = self.problem, self.options
        coarse, coarsening = faithful_coarse_problem(p, opts.coarsening)
        target = coarse if coarse is not None else p
        factor = p.num_knots / target.num_knots
        full = opts.coarse_iterations if coarse is not None else opts.max_iterations
        target_options = dataclasses.replace(
            opts, max_iterations=full, coarsening=1,
            # the sweep's floor stands for h * Luu, so it scales with the step
            min_eigenvalue=opts.min_eigenvalue * factor)
        screening = min(opts.screen_iterations or full, full) if len(starts) > 1 else full
        target_solver = SuccessiveApproximationSolver(
            target, options=dataclasses.replace(target_options, max_iterations=screening))
        with np.errstate(all="ignore"):  # a policy's roll-out may overflow: checked per start
            jobs = [(start.name, inputs_for(target, start.guess)) for start in starts]
        workers = opts.start_workers or auto_workers(len(jobs))
        results = solve_starts(target_solver, jobs, workers=workers, progress=progress, description="start")
        records = [record for record, _, _ in results]
        plans = [u for _, u, _ in results]
        resumes = [state for _, _, state in results]
        if screening < full:
            scale = np.where(np.isfinite(p.u_max - p.u_min), p.u_max - p.u_min, 1.0)
            screen(records, plans, abandon_ratio=opts.abandon_ratio, iterations=screening, scale=scale)
            target_solver.options = dataclasses.replace(target_options, max_iterations=full - screening)
            going = [i for i, u in enumerate(plans)
                     if u is not None and records[i]["status"] == "max_iterations"]
            more = solve_starts(target_solver, [(records[i]["name"], plans[i], resumes[i]) for i in going],
                                workers=min(workers, max(len(going), 1)), progress=progress,
                                description="survivor")
            for i, (record, u, _) in zip(going, more, strict=True):
                records[i].update(cost=record["cost"], status=record["status"],
                                  iterations=records[i]["iterations"] + record["iterations"],
                                  seconds=records[i]["seconds"] + record["seconds"])
                plans[i] = u
        alive = [i for i, u in enumerate(plans) if u is not None]
        if not alive:
            reasons = "; ".join(f"{r['name']!r}: {r['dropped']}" for r in records)
            raise ValueError(f"no start of the multi-start solve could be used ({reasons}); "
                             "give an initial_guess whose roll-out from x0 stays finite")
        fine = {}
        with np.errstate(all="ignore"):  # an overflow is a non-finite cost, checked here
            for i in alive:
                fine[i] = inputs_for(p, plans[i])
                cost = p.cost_of_inputs(fine[i]) if coarse is not None else records[i]["cost"]
                records[i]["fine_cost"] = float(cost) if np.isfinite(cost) else None
        count = opts.refined_starts if coarse is not None else 1
        chosen = choose_candidates(records, plans, count)
        for rank, i in enumerate(sorted(alive, key=lambda i: records[i]["cost"])):
            records[i]["rank"] = rank
            records[i]["ranked_by"] = "cost on the coarse grid" if coarse is not None else "cost"
        diagnostics = {"grid_knots": target.num_knots, "fine_knots": p.num_knots, "coarsening": coarsening,
                       "workers": workers,
                       "starts": records,
                       "survivors": [records[i]["name"] for i in alive],
                       "candidates": [records[i]["name"] for i in chosen]}
        return [(records[i]["name"], fine[i]) for i in chosen], diagnostics

    # -- the method -----------------------------------------------------------------------
    def solve(self, initial_guess=None, *, progress: bool = False,
              callback: Callable[[int, float], None] | None = None) -> Solution:
        """Solves the problem from one initial guess or the best of several.

        Args:
            initial_guess: None (the default multi-start: the starts of
                `default_starts`, each screened and solved on a grid
                `options.coarsening` times coarser, the most promising refined on the
                problem's grid, see `cofc_drake.solvers.starts`), a list of guesses
                (the same with these starts; a Python list always means several
                starts, give a single constant vector as an array or tuple), or one
                guess (see `initial_inputs`), iterated on the problem's grid directly.
            progress: Show the progress of each stage (the starts, the screening, the refinements;
                a bar on a terminal, one closing line per stage anywhere, `cofc_drake.progress`).
            callback: Called as ``callback(iteration, cost)`` after each iteration of
                each refinement on the problem's grid.

        Returns:
            The `Solution`; for a multi-start its ``diagnostics`` say, per start
            (``"starts"``), its cost on the grid it was solved on (``"cost"``; the coarse
            grid's), its plan's cost rolled out on the problem's grid (``"fine_cost"``),
            its rank by the first and what ranked it (``"rank"``, ``"ranked_by"``), or why
            it was dropped (``"dropped"``; a default constant start equal to an earlier one
            is listed last, not solved, with the start it equals as ``"same_as"``); which
            starts survived (``"survivors"``) and
            were refined, with what each refinement reached (``"refinements"``), the one
            kept (``"refined"``), the processes the starts and the refinements ran in
            (``"workers"``, ``"refinement_workers"``), and any warning about the result (``"warnings"``, also
            issued as a `SolveWarning`). ``seconds`` counts all starts.

        Raises:
            ValueError: when a single initial guess rolls out to a non-finite state, or
                no start of a multi-start can be used, naming the knot or the reasons.
        """
        start = time.perf_counter()
        diagnostics = {}
        with np.errstate(all="ignore"):  # non-finite values are checked, not warned about
            if initial_guess is None or isinstance(initial_guess, list):
                starts = self.default_starts() if initial_guess is None else as_starts(initial_guess)
                candidates, diagnostics = self._multi_start(starts, progress=progress)
                if initial_guess is None:
                    diagnostics["starts"] += coinciding_starts(self.problem, self.options.starts)
            else:
                u = inputs_for(self.problem, initial_guess)
                bad = first_nonfinite_knot(self.problem.dynamics.rollout(self.problem.x0, u))
                if bad is not None:
                    raise ValueError(f"the initial guess rolls out from x0 to a non-finite state at knot "
                                     f"{bad} (t = {bad * self.problem.time_step:.6g} s); give one that "
                                     "keeps the state finite")
                candidates = [(None, u)]
            guess_seconds = time.perf_counter() - start
            refined, timings, workers = self._refine(candidates, progress=progress, callback=callback)
            if initial_guess is None and self._keeps_state_bounds():
                within = [r.cost for r in refined if not _leaves_state_bounds(r)]
                name, tightened, free_cost = self._tightened_from_unbounded(
                    progress=progress, direct_cost=min(within, default=np.inf))
                diagnostics["continuation"] = {"unbounded_cost": free_cost, "ran": tightened is not None}
                if tightened is not None:
                    candidates.append((name, tightened.u))
                    refined.append(tightened)
        # the cheapest within the state bounds (if any is), the first of equals
        kept = min(range(len(refined)), key=lambda i: (_leaves_state_bounds(refined[i]), refined[i].cost))
        refinements = [{"name": name, "initial_cost": float(r.cost_history[0]), "cost": float(r.cost),
                        "iterations": int(r.iterations), "status": r.status, "seconds": r.seconds}
                       for (name, _), r in zip(candidates, refined, strict=True)]
        solution = refined[kept]
        self.timings = {**timings, "initial_guess": guess_seconds}
        solution.seconds = time.perf_counter() - start
        bounds = solution.diagnostics.get("state_bounds")
        solution.diagnostics = {**diagnostics, "initial_guess_seconds": guess_seconds}
        if diagnostics:
            solution.diagnostics.update(refinements=refinements, refinement_workers=workers,
                                        refined=candidates[kept][0])
            solution.diagnostics["warnings"] = result_warnings(self.problem, solution, diagnostics["starts"])
        if bounds is not None:
            solution.diagnostics["state_bounds"] = bounds
            if not bounds["within_tolerance"]:
                at = bounds["knot"] * self.problem.time_step
                why = ("the sweep keeps the input bounds only (the default subproblem, or "
                       "solve_by_transcription, keeps both)" if not bounds["enforced"] else
                       "no input inside the box meets them there (the problem may be infeasible)"
                       if not bounds["feasible"] else f"the solve ended as {solution.status!r}")
                solution.diagnostics.setdefault("warnings", []).append(
                    f"the plan leaves its state bounds: state {bounds['state']} at knot {bounds['knot']} "
                    f"(t = {at:.6g} s) by {bounds['largest_violation']:.6g}; {why}")
        if solution.diagnostics.get("warnings"):
            for text in solution.diagnostics["warnings"]:
                if progress:
                    print(f"warning: {text}", file=sys.stderr)
                warnings.warn(text, SolveWarning, stacklevel=2)
        return solution

    def _keeps_state_bounds(self) -> bool:
        return self.problem.has_state_bounds and self.options.subproblem != "sweep"

    def _tightened_from_unbounded(self, *, progress: bool, direct_cost: float = np.inf):
        """(name, Solution or None, the unbounded optimum's cost) of the continuation start of
        a problem with state bounds: the problem solved without them (the default
        multi-start), then from that optimum with the bounds tightened from its own state
        envelope to the problem's in `options.tightening_stages` equal stages, each solved
        from the last; None, without the stages, when `direct_cost` (the default starts'
        best within the bounds) is within `options.continuation_gap` of the unbounded cost.

        Beyond the default starts because the unbounded optimum is usually the best guess
        and a single step to the bounds from it lands in a worse optimum: on the two-link
        arm with both rates at 80 % of their unbounded peaks, one step from it reached 0.2499,
        four stages reach SNOPT's best 0.2260 (benchmarks/bench_state_bounds.py).
        """
        p, opts = self.problem, self.options
        stages = opts.tightening_stages
        free = SuccessiveApproximationSolver(p.with_state_bounds(), options=opts).solve(progress=progress)
        name = f"unbounded optimum, bounds tightened in {stages} stages"
        if direct_cost <= free.cost + opts.continuation_gap * abs(free.cost):
            return name, None, float(free.cost)
        above = np.where(np.isfinite(p.x_max), np.maximum(free.x.max(axis=0) - p.x_max, 0.0), 0.0)
        below = np.where(np.isfinite(p.x_min), np.maximum(p.x_min - free.x.min(axis=0), 0.0), 0.0)
        u = free.u
        for stage in range(1, stages):
            keep = 1.0 - stage / stages  # the fraction of the envelope's excess left
            looser = p.with_state_bounds(p.x_min - keep * below, p.x_max + keep * above)
            stage_solver = SuccessiveApproximationSolver(looser, options=dataclasses.replace(
                opts, relative_tolerance=max(opts.relative_tolerance, STAGE_TOLERANCE)))
            u = stage_solver.iterate(u, progress=progress, polish=False)[0].u
        solution, _ = self.iterate(u, progress=progress)
        return name, solution, float(free.cost)

    def _refine(self, candidates: list[tuple], *, progress: bool, callback):
        """([Solution] of each candidate (name, inputs) iterated to convergence, the phase
        timings summed, the processes used), the candidates in forked processes where
        `start_workers` allows
        (the same solutions as one after another; `callback` then hears each refinement's
        iterations after it ends)."""
        opts = self.options
        workers = (opts.start_workers or auto_workers(len(candidates))) if len(candidates) > 1 else 1
        here = workers <= 1

        def refine(i):
            solution, _ = self.iterate(candidates[i][1], progress=progress and here,
                                        callback=callback if here else None)
            return solution, dict(self.timings)

        bar = Progress(len(candidates), title=f"refining {len(candidates)} starts on "
                       f"{self.problem.num_knots} knots, {workers} workers", enabled=progress and not here,
                       unit="start")
        with bar:
            results = forked_map(refine, len(candidates), workers=workers, done=lambda i, r: bar.update(1))
            bar.close("costs " + ", ".join(f"{solution.cost:.6g} ({solution.status.replace('_', ' ')})"
                                           for solution, _ in results))
        timings: dict[str, float] = {}
        for solution, phases in results:
            for phase, seconds in phases.items():
                timings[phase] = timings.get(phase, 0.0) + seconds
            if callback is not None and not here:
                for iteration, cost in enumerate(solution.cost_history[1:], start=1):
                    callback(iteration, float(cost))
        return [solution for solution, _ in results], timings, workers

    def iterate(self, u: np.ndarray, *, progress: bool = False,
                 callback: Callable[[int, float], None] | None = None, resume=None, polish: bool = True):
        """Iterates the chosen subproblem from the inputs u (N, m) to convergence.

        Returns (Solution, resume state): the state (mu and the strategy's) given back as
        `resume` makes two calls of n and k iterations the same iterates as one of n + k.
        With state bounds a converged solve ends at its KKT point
        (`BoundedProximalStrategy.polish`) unless `polish` is False (a start or a stage that
        only seeds another solve).
        """
        start = time.perf_counter()
        p, opts = self.problem, self.options
        self.timings = {"derivatives": 0.0, "backward": 0.0, "forward": 0.0}
        x = p.dynamics.rollout(p.x0, u)
        cost = p.trajectory_cost(x, u)
        history = [cost]
        mu = opts.initial_regularization if resume is None else resume["regularization"]
        status = "max_iterations"
        iterations = 0
        bar = Progress(opts.max_iterations, title=f"solve on {p.num_knots} knots", enabled=progress,
                       unit="iteration")
        bounded = self._keeps_state_bounds()
        strategy = (BoundedProximalStrategy if bounded else STRATEGIES[opts.subproblem])(self)
        if resume is not None:
            strategy.restore(resume["strategy"])
        plan = None
        try:
            for iterations in range(1, opts.max_iterations + 1):
                plan = self.linearize(0, x, u, coefficients=strategy.needs_coefficients)
                accepted = strategy.iterate(plan, mu)
                if accepted is None:
                    size = (strategy.stationarity if bounded
                            else self.stationarity(self.with_coefficients(plan)))
                    status = "converged" if size <= opts.input_tolerance ** 0.5 else "no_descent"
                    break
                x, u, cost, mu = accepted.x, accepted.u, accepted.cost, accepted.regularization
                history.append(cost)
                bar.update(1)
                bar.set_postfix(cost=f"{cost:.6g}", mu=f"{mu:.1e}")
                if callback is not None:
                    callback(iterations, cost)
                if ((accepted.decrease <= opts.relative_tolerance * abs(cost) + opts.absolute_tolerance
                     or accepted.step <= opts.input_tolerance)
                        and not (bounded and self._outside_state_bounds(x))):
                    status = "converged"
                    break
        finally:
            bar.close(f"{status.replace('_', ' ')} after {iterations} iterations, cost {cost:.6g} "
                      f"({time.perf_counter() - start:.1f} s)")
        if bounded and not strategy.feasible and self._outside_state_bounds(x) and status != "max_iterations":
            status = "infeasible"  # the linearised bounds admitted no input in the box
        polished = 0
        if polish and bounded and status in ("converged", "no_descent") and not self._outside_state_bounds(x):
            x, u, cost, polished = strategy.polish(x, u, cost)
            if polished:
                history.append(cost)
        shift = mu if strategy.regularization_in_cqp else 0.0
        solution = self.solution_from_inputs(u, cost_history=history, iterations=iterations,
                                             status=status, regularization=shift,
                                             seconds=time.perf_counter() - start)
        if p.has_state_bounds:
            stationarity = solution.diagnostics.get("state_bounds", {}).get("stationarity")
            solution.diagnostics["state_bounds"] = state_bound_report(
                p, solution.x, multipliers=solution.state_multipliers if bounded else None,
                feasible=strategy.feasible if bounded else None, tolerance=opts.state_tolerance)
            if stationarity is not None:
                solution.diagnostics["state_bounds"]["stationarity"] = stationarity
            if bounded:
                solution.diagnostics["state_bounds"]["polish_steps"] = polished
        return solution, {"regularization": mu, "strategy": strategy.state()}

    def _outside_state_bounds(self, x: np.ndarray) -> bool:
        """Whether states x leave the state bounds by more than the options' `state_tolerance`
        of each bound's scale (`state_bound_scale`)."""
        p = self.problem
        excess = bound_excess(x, p.x_min, p.x_max)
        return bool(np.any(excess > self.options.state_tolerance * state_bound_scale(p)))

    def solution_from_inputs(self, u: np.ndarray, *, cost_history=(), iterations: int = 0,
                             status: str = "max_iterations", regularization: float = 0.0,
                             seconds: float = 0.0) -> Solution:
        """The `Solution` of the plan u: its rollout, cost and cQP coefficients (13).

        Everything but u is a deterministic function of the problem and u, so a
        stored u (`cofc_drake.plan_cache`) is enough to rebuild a solution. On a problem
        whose state bounds the solve keeps, that includes the bounds' multipliers at the
        plan (`multipliers_at`), which enter r and g: the cQP of the bounded problem's
        Lagrangian, whose du at dx = 0 is zero at a bounded optimum.
        """
        p = self.problem
        u = self.initial_inputs(u)
        x = p.dynamics.rollout(p.x0, u)
        final = self.linearize(0, x, u, coefficients=False)
        multipliers = None
        if self._keeps_state_bounds():
            found = self.multipliers_at(final)
            multipliers = found.values
            final = dataclasses.replace(final, state_multipliers=multipliers)
        final = self.with_coefficients(final)
        diagnostics = {}
        if p.has_state_bounds:
            # a plan rebuilt from its inputs (a cached one) says how it lies against the bounds;
            # whether they were enforced is the solve's to say (None here)
            report = state_bound_report(p, x, tolerance=self.options.state_tolerance)
            diagnostics = {"state_bounds": {**report, "enforced": None}}
            if multipliers is not None:
                diagnostics["state_bounds"]["stationarity"] = found.residual
        return Solution(
            t=p.knot_times, u=u, x=x,
            hessian=final.hessian + regularization * np.eye(p.num_inputs),
            feedback_gain=final.feedback_gain, gradient=final.gradient, R=final.R, r=final.r,
            u_min=p.u_min.copy(), u_max=p.u_max.copy(), cost=final.cost,
            cost_history=np.asarray(cost_history, dtype=float), iterations=iterations,
            status=status, regularization=regularization, seconds=seconds,
            problem_fingerprint=p.fingerprint(), diagnostics=diagnostics, state_multipliers=multipliers,
        )

    def multipliers_at(self, plan: Iterate):
        """The state bounds' multipliers at `plan` (an iterate with its model, coefficients or
        not; `cofc_drake.solvers.multipliers`): those of the bounded subproblem (5) at the plan,
        with the proximal weight of the options' `min_regularization` (raised where l_uu is
        singular)."""
        p = self.problem
        lower, upper = p.u_min - plan.u, p.u_max - plan.u
        mu = ProximalSubproblem(plan.model, lower=lower, upper=upper, state_lower=p.x_min - plan.x,
                                state_upper=p.x_max - plan.x).smallest_mu(self.options.min_regularization)
        return plan_multipliers(plan.model, plan.x, plan.u, u_min=p.u_min, u_max=p.u_max, x_min=p.x_min,
                                x_max=p.x_max, mu=mu)

    def _compiled_costs(self):
        """(Q, x_ref, W, u_ref) of the running cost when an iteration can run as one compiled
        call (compiled Jacobians of semi-implicit Euler, quadratic costs), else None."""
        if self._iteration_costs is None:
            p = self.problem
            n, m = p.num_states, p.num_inputs
            cost = p.running_cost
            costs = False
            if (p.dynamics.loops.has_iteration and p.dynamics.integrator == "semi_implicit_euler"
                    and isinstance(p.terminal_cost, (QuadraticTerminalCost, type(None)))):
                if cost is None:
                    costs = np.zeros((n, n)), np.zeros(n), np.zeros((m, m)), np.zeros(m)
                elif isinstance(cost, QuadraticRunningCost):
                    costs = cost.state_weight, cost.state_reference, cost.input_weight, cost.input_reference
            self._iteration_costs = costs
        return self._iteration_costs or None

    def compiled_iteration(self, start_knot: int, x_measured: np.ndarray, u_measured: np.ndarray,
                           u: np.ndarray, terminal_cost, mu: float):
        """One iteration of (14) from a measured state as one compiled call: the step of
        the map from (x_measured, u_measured) at knot start_knot - 1, the roll-out under u,
        `linearize` and `improve` (`CompiledLoops.sweep_iteration`, equal to them to
        rounding). Returns (plan, next mu), the linearised plan and mu itself when no mu
        gives a descent; None when it cannot run compiled (no compiled Jacobians, costs
        that are not quadratic, a QP the compiled box QP could not settle). The same as
        `iteration_job` run here."""
        job = self.iteration_job(start_knot, x_measured, u_measured, u, terminal_cost, mu)
        if job is None:
            return None
        job.run()
        return job.result()

    def iteration_loops(self):
        """The compiled loops the jobs of `iteration_job` run on; None when it makes none."""
        return self.problem.dynamics.loops if self._compiled_costs() is not None else None

    def iteration_job(self, start_knot: int, x_measured: np.ndarray, u_measured: np.ndarray,
                      u: np.ndarray, terminal_cost, mu: float) -> "CompiledIteration | None":
        """`compiled_iteration` as a job for another thread (`CompiledIteration`), its
        arguments and result arrays made here; None when it cannot run compiled."""
        costs = self._compiled_costs()
        if costs is None:
            return None
        p, opts = self.problem, self.options
        h, n = p.time_step, p.num_states
        if terminal_cost is not None:  # a QuadraticCostToGo
            big_r, small_r, x_bar = terminal_cost.R, terminal_cost.r, terminal_cost.x_bar
        elif p.terminal_cost is not None:
            big_r, small_r, x_bar = p.terminal_cost.weight, np.zeros(n), p.terminal_cost.target
        else:
            big_r, small_r, x_bar = np.zeros((n, n)), np.zeros(n), np.zeros(n)
        q, x_ref, w, u_ref = costs
        args = (x_measured, u_measured, u, start_knot * h, h, q, x_ref, w, u_ref, big_r, small_r, x_bar,
                opts.min_eigenvalue, mu, opts.regularization_factor, opts.min_regularization,
                opts.max_regularization, opts.rounding_tolerance, p.u_min, p.u_max)
        return CompiledIteration(self, start_knot, terminal_cost, args)

    def _constant_hessians(self, num: int) -> tuple:
        """(l_xx, l_ux, l_uu) of the quadratic costs over `num` knots, read-only broadcasts
        of h Q, 0, h W made once per length (CII asks for the same window at every step)."""
        cache = self._hessians_by_length
        if num not in cache:
            q, _, w, _ = self._compiled_costs()
            h, n, m = self.problem.time_step, self.problem.num_states, self.problem.num_inputs
            cache[num] = (np.broadcast_to(h * q, (num, n, n)), np.broadcast_to(np.zeros((m, n)), (num, m, n)),
                          np.broadcast_to(h * w, (num, m, m)))
        return cache[num]

    def linearize(self, start_knot: int, x: np.ndarray, u: np.ndarray, terminal_cost=None, *,
                  jacobians=None, coefficients: bool = True, state_multipliers=None) -> Iterate:
        """Derivatives along (x, u) on knots [start_knot, start_knot + len(u)] and the
        backward pass (11)-(12); `terminal_cost` replaces phi at the end (capped horizons);
        `jacobians` are used for the first knots instead of the map's (see `linearize`);
        `state_multipliers` (len(u) + 1, n) enter r as in (12'). Without `coefficients` the
        plan carries the model (5) alone (R, r and the cQP (13) None, `with_coefficients`
        adds them): the proximal subproblem needs no more."""
        p = self.problem
        clock = time.perf_counter()
        model = linearize(p, x, u, start_knot=start_knot, terminal_cost=terminal_cost, jacobians=jacobians)
        self.record_time("derivatives", clock)
        cost = p.trajectory_cost(x, u, start_knot, terminal_cost)
        plan = Iterate(hessian=None, feedback_gain=None, gradient=None, start_knot=start_knot, u=u, x=x,
                       R=None, r=None, cost=cost, terminal_cost=terminal_cost, model=model,
                       state_multipliers=state_multipliers)
        return self.with_coefficients(plan) if coefficients else plan

    def with_coefficients(self, plan: Iterate) -> Iterate:
        """`plan` with R, r of (11)-(12) and the cQP (13) of its model (itself if it has them);
        r with the plan's state multipliers, (12'), when it has them."""
        if plan.hessian is not None:
            return plan
        p, model = self.problem, plan.model
        clock = time.perf_counter()
        a, b, lu, lux, luu, phi_xx = model.a, model.b, model.lu, model.lux, model.luu, model.phi_xx
        lx, phi_x = with_multipliers(model, plan.state_multipliers)
        R, r = p.dynamics.loops.value_recursion(a, model.lxx, lx, 0.5 * (phi_xx + phi_xx.T), phi_x)
        # The cQP (13) at every knot, from R_{k+1} and r_{k+1}, all knots at once (stacked
        # matmul: ten times einsum's speed on these small matrices)
        b_t = np.swapaxes(b, 1, 2)
        rb = R[1:] @ b
        hess = luu + b_t @ rb
        gain = lux + np.swapaxes(rb, 1, 2) @ a
        grad = lu + (b_t @ r[1:, :, None])[:, :, 0]
        hess = raise_smallest_eigenvalue(hess, self.options.min_eigenvalue)
        self.record_time("backward", clock)
        return dataclasses.replace(plan, hessian=hess, feedback_gain=gain, gradient=grad, R=R, r=r)

    def forward(self, plan: Iterate, mu: float):
        """The forward pass (13)-(14) with shift mu; returns (x, u, cost, max |du|).

        Each knot's cQP min 1/2 du' (H + mu I) du + du' (G dx + g) over the box is solved
        exactly. Its unconstrained minimiser du = -(H + mu I)^-1 (G dx + g) is affine in dx,
        so its two terms are computed for all knots at once before the sequential loop;
        the box QP runs only at the knots where that minimiser leaves the box.
        """
        p = self.problem
        m = p.num_inputs
        h0 = plan.start_knot * p.time_step
        clock = time.perf_counter()
        lower = p.u_min - plan.u
        upper = p.u_max - plan.u
        loops = p.dynamics.loops
        if m == 1:  # the box QP in closed form
            x_new, u_new, step, finite = loops.sweep_forward_single_input(
                plan.x, plan.u, plan.feedback_gain[:, 0, :], plan.gradient[:, 0], plan.hessian[:, 0, 0] + mu,
                lower[:, 0], upper[:, 0], p.u_min[0], p.u_max[0], h0, p.time_step)
        else:
            shifted = plan.hessian + mu * np.eye(m)
            try:
                inverse = np.linalg.inv(shifted)
            except np.linalg.LinAlgError:
                return plan.x.copy(), plan.u.copy(), np.inf, np.inf
            open_loop = -(inverse @ plan.gradient[:, :, None])[:, :, 0]
            closed_loop = -inverse @ plan.feedback_gain
            x_new, u_new, step, finite = loops.sweep_forward(
                plan.x, plan.u, open_loop, closed_loop, shifted, plan.feedback_gain, plan.gradient,
                lower, upper, p.u_min, p.u_max, h0, p.time_step, qp=self._qp)
        if not finite:
            return x_new, u_new, np.inf, np.inf
        cost = p.trajectory_cost(x_new, u_new, plan.start_knot, plan.terminal_cost)
        self.record_time("forward", clock)
        return x_new, u_new, cost, step

    def stationarity(self, plan: Iterate) -> float:
        """max |du| of the cQP (13) at dx = 0 without regularisation: zero at a KKT point."""
        p = self.problem
        m = p.num_inputs
        worst = 0.0
        for k in range(len(plan.u)):
            lower, upper = p.u_min - plan.u[k], p.u_max - plan.u[k]
            if m == 1:
                du = np.clip(-plan.gradient[k] / plan.hessian[k, 0, 0], lower, upper)
            else:
                du = self._qp.solve(plan.hessian[k], plan.gradient[k], lower, upper).x
            worst = max(worst, float(np.max(np.abs(du))))
        return worst

    def improve(self, plan: Iterate, mu: float):
        """Raises mu until the forward pass lowers the cost (to within the options'
        `rounding_tolerance` of it).

        Returns (new plan with shifted gradient, next mu, max |du|), or None when
        no mu up to `max_regularization` gives a decrease.
        """
        opts = self.options
        eye = np.eye(self.problem.num_inputs)
        bound = plan.cost + opts.rounding_tolerance * abs(plan.cost)
        while mu <= opts.max_regularization:
            x_new, u_new, cost, step = self.forward(plan, mu)
            if np.isfinite(cost) and cost < bound:
                shifted = (plan.gradient
                           + (plan.feedback_gain @ (x_new[:-1] - plan.x[:-1])[:, :, None])[:, :, 0]
                           + ((plan.hessian + mu * eye) @ (u_new - plan.u)[:, :, None])[:, :, 0])
                new_plan = dataclasses.replace(
                    plan, u=u_new, x=x_new, gradient=shifted, cost=cost,
                    hessian=plan.hessian + mu * eye)
                next_mu = max(mu / opts.regularization_factor, opts.min_regularization)
                return new_plan, next_mu, step
            mu = max(mu * opts.regularization_factor, opts.min_regularization)
        return None


def _leaves_state_bounds(solution: Solution) -> bool:
    """Whether a solution's own report says it leaves its state bounds (False without any)."""
    return not solution.diagnostics.get("state_bounds", {}).get("within_tolerance", True)


def state_bound_scale(problem: OptimalControlProblem) -> np.ndarray:
    """The scale (n,) against which a state bound's violation is measured: the width
    x_max - x_min of an entry bounded on both sides, else max(|bound|, 1) (1 when free)."""
    low, high = problem.x_min, problem.x_max
    width = high - low
    side = np.where(np.isfinite(low), low, np.where(np.isfinite(high), high, 1.0))
    one_sided = np.maximum(np.abs(side), 1.0)
    return np.where(np.isfinite(width) & (width > 0), width, one_sided)


def state_bound_report(problem: OptimalControlProblem, x: np.ndarray, *, multipliers=None,
                       feasible=None, tolerance: float = 1e-6) -> dict:
    """How far states x (N+1, n) leave the problem's state bounds, JSON-friendly.

    Keys: ``"enforced"`` (whether the solve kept the bounds: it did when it has their
    multipliers), ``"largest_violation"`` (the largest excess over x_1..x_N, in the state's
    unit), its ``"knot"`` and ``"state"`` entry (both 0 inside), ``"relative_violation"``
    (the largest excess over its bound's scale, `state_bound_scale`), ``"tolerance"`` (the
    relative excess accepted) and ``"within_tolerance"``; when enforced, ``"feasible"``
    (whether the last subproblem could meet the linearised bounds inside the input box),
    ``"largest_multiplier"`` and ``"multipliers"``: [knot, state, value] for every bound
    that holds the plan (value > 0 an upper bound, < 0 a lower one), in the cost's unit per
    state unit.
    """
    excess = bound_excess(x, problem.x_min, problem.x_max)
    relative = excess / state_bound_scale(problem)
    knot, state = np.unravel_index(int(np.argmax(relative)), excess.shape)
    report = {"enforced": multipliers is not None, "largest_violation": float(excess[knot, state]),
              "knot": int(knot), "state": int(state), "relative_violation": float(relative[knot, state]),
              "tolerance": float(tolerance), "within_tolerance": bool(relative[knot, state] <= tolerance)}
    if multipliers is not None:
        multipliers = np.asarray(multipliers, dtype=float)
        largest = float(np.max(np.abs(multipliers), initial=0.0))
        held = np.argwhere(np.abs(multipliers) > 1e-9 * max(largest, 1e-300))
        report.update(feasible=bool(feasible), largest_multiplier=largest,
                      multipliers=[[int(k), int(i), float(multipliers[k, i])] for k, i in held])
    return report


def solve(problem: OptimalControlProblem, initial_guess=None, *,
          options: SolverOptions | None = None, progress: bool = False) -> Solution:
    """Convenience wrapper: `SuccessiveApproximationSolver(problem, options=options).solve(...)`."""
    return SuccessiveApproximationSolver(problem, options=options).solve(initial_guess, progress=progress)
