"""One registry of the controllers: a name and the offline plan(s) in, a controller system out.

Every experiment builds its controllers here, so the paper's CI and CII and the
comparison controllers are made the same way for every plant. A plan is one or
more segments (problem, solution) played one after another (the UR10's composite
task (27)); for one segment the plain controllers are used, for several the
scheduled CII and RTI and the concatenated plan with its concatenated Riccati
coefficients.
"""

import dataclasses

import numpy as np

from cofc_drake._validation import check_field_types
from cofc_drake.controllers.base import WORKERS
from cofc_drake.controllers.offline import (
    ConstrainedFeedbackController,
    FeedforwardController,
    GatedLinearFeedbackController,
    SaturatedLinearFeedbackController,
)
from cofc_drake.controllers.riccati import (
    RiccatiCoefficients,
    RiccatiConstrainedFeedbackController,
    riccati_coefficients,
)
from cofc_drake.controllers.rti import RealTimeIterationController, ScheduledRealTimeIterationController
from cofc_drake.controllers.state_bounds import OneStepStateBounds
from cofc_drake.controllers.updated import ScheduledUpdatedController, UpdatedConstrainedFeedbackController
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution, concatenate_solutions
from cofc_drake.solvers.solver import SolverOptions

CONTROLLERS = ("feedforward", "offline_gated_feedback", "ci", "cii", "saturated_lqr", "riccati_cqp", "rti")
"""The names `make_controller` knows: the paper's CI (17)-(18) and CII (19)-(21), and the
comparisons: feed-forward, the gated offline feedback of [6], the saturated LQR (28), the
Riccati cQP (37) and RTI-MPC (29)."""


@dataclasses.dataclass
class ControllerOptions:
    """Options of the online controllers, the same fields for every experiment.

    No field is optional (None): Drake's YAML writer leaves None out, so a scenario
    file could not say it.

    Attributes:
        cii_iterations: CII's solver iterations per step (the paper's sweep (14)).
        cii_horizon_knots: CII's cap on the re-optimised horizon [knots]; 0 for the
            whole remaining horizon. The cap's end is costed by the cost-to-go (10).
        cii_jacobian_reuse: CII evaluates the map's Jacobians at every this many steps and
            reuses the previous plan's in between (beyond the paper); 1 is CII.
        cii_worker: Where real-time CII prepares: "thread" or "process" (a forked
            process); see `PolicyController`.
        cii_mode: "deterministic" (the preparation inline) or "realtime" (on a worker
            thread with a deadline of one control period).
        cii_bounded_preparation: On a plan its state bounds hold, CII prepares within them
            (a bounded proximal step over its window, in Python); False: the paper's sweep
            (compiled where it can be), whose plan leaves the bounds.
        rti_horizon_knots: RTI-MPC's window nT [knots] (0: to the horizon).
        rti_regularization: Added to RTI's condensed Hessian's diagonal (footnote 1).
        gate_tolerance: How far inside a bound an input counts as free for the gated
            offline feedback [input units].
        budget_periods: Wall-clock budget of one update of real-time CII, in control
            periods; see `PolicyController`. The other controllers, and CII in
            deterministic mode, have no wall-clock budget: their work is bounded by
            their QP's iteration cap, so a run gives the same result on any machine.
        feedback_state_bounds: CI and CII also keep the problems' state bounds one step
            ahead in their cQP where the input box allows (beyond the paper;
            `cofc_drake.controllers.state_bounds`). "auto", the default, turns them on for
            a plan whose state bounds hold it (a solution with nonzero `state_multipliers`)
            and off otherwise: there (18) alone is first-order wrong at the knots that ride
            a bound and (18) with the rows exact (`cofc-drake appendix --case lq-bounded`),
            and in closed loop the rows keep the bounds 3-45 times closer
            (`python benchmarks/bench_bounded_feedback.py`, docs/comparisons.md). True needs
            problems with state bounds; False is the paper's CI and CII.
    """

    cii_iterations: int = 1
    cii_horizon_knots: int = 0
    cii_jacobian_reuse: int = 1
    cii_mode: str = "deterministic"
    cii_worker: str = "thread"
    cii_bounded_preparation: bool = True
    rti_horizon_knots: int = 50
    rti_regularization: float = 1e-9
    gate_tolerance: float = 1e-6
    budget_periods: float = 1.0
    feedback_state_bounds: bool | str = "auto"

    def __post_init__(self):
        check_field_types(self)
        rows = self.feedback_state_bounds
        if not (isinstance(rows, (bool, np.bool_)) or (isinstance(rows, str) and rows == "auto")):
            raise ValueError("feedback_state_bounds must be True, False or 'auto', "
                             f"got feedback_state_bounds={self.feedback_state_bounds!r}")
        if self.cii_mode not in ("deterministic", "realtime"):
            raise ValueError("cii_mode must be 'deterministic' or 'realtime', "
                             f"got cii_mode={self.cii_mode!r}")
        if self.cii_worker not in WORKERS:
            raise ValueError(f"cii_worker must be one of {WORKERS}, got cii_worker={self.cii_worker!r}")
        for name, least in (("cii_iterations", 1), ("cii_horizon_knots", 0), ("cii_jacobian_reuse", 1),
                            ("rti_horizon_knots", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {name}={value!r}")
        for name in ("rti_regularization", "gate_tolerance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {name}={value!r}")
        if not (np.isfinite(self.budget_periods) and self.budget_periods > 0):
            raise ValueError(f"budget_periods must be finite and > 0, got {self.budget_periods!r}")

    def budget(self, time_step: float) -> float:
        """The real-time budget of one update [s] for a control period [s]."""
        return self.budget_periods * time_step


def feedback_rows(plan: "FeedbackPlan", options: ControllerOptions) -> bool:
    """Whether CI and CII keep the state bounds one step ahead on `plan`: the options' True or
    False, or for "auto" whether some segment's state bounds hold its plan."""
    if options.feedback_state_bounds != "auto":
        return bool(options.feedback_state_bounds)
    return any(problem.has_state_bounds and solution.state_multipliers is not None
               and bool(np.any(solution.state_multipliers)) for problem, solution in plan.segments)


@dataclasses.dataclass
class FeedbackPlan:
    """What the registry's controllers follow: the offline segments, joined, and the solver
    options they were planned with (the one source of the controllers' solver options).

    Attributes:
        segments: (problem, solution) per segment, in the order they run.
        solution: The segments' solutions as one (`concatenate_solutions`), or the only one.
        riccati: The Riccati coefficients (35)-(37) and gains of (28) along `solution`.
        solver: The solver options: CII re-optimises with them, and their ``min_eigenvalue``
            floors every QP's Hessian (footnote 1).
    """

    segments: list[tuple[OptimalControlProblem, Solution]]
    solution: Solution
    riccati: RiccatiCoefficients
    solver: SolverOptions


def make_plan(segments, *, solver: SolverOptions) -> FeedbackPlan:
    """The `FeedbackPlan` of `segments` [(problem, solution), ...], with the Riccati
    coefficients computed once per distinct problem (Q_uu floored at the solver's
    ``min_eigenvalue``)."""
    segments = list(segments)
    if not segments:
        raise ValueError("segments must list at least one (problem, solution)")
    if not isinstance(solver, SolverOptions):
        raise ValueError(f"solver must be SolverOptions, got solver={solver!r}")
    min_eigenvalue = solver.min_eigenvalue
    coefficients, parts = {}, []
    for problem, solution in segments:
        key = (problem.fingerprint(), id(solution))
        if key not in coefficients:
            coefficients[key] = riccati_coefficients(problem, solution, min_eigenvalue=min_eigenvalue)
        parts.append(coefficients[key])
    if len(segments) == 1:
        return FeedbackPlan(segments, segments[0][1], parts[0], solver)
    last = len(parts) - 1
    joined = RiccatiCoefficients(
        R_hat=np.concatenate([c.R_hat[:-1] if i < last else c.R_hat for i, c in enumerate(parts)]),
        r_hat=np.concatenate([c.r_hat[:-1] if i < last else c.r_hat for i, c in enumerate(parts)]),
        **{key: np.concatenate([getattr(c, key) for c in parts])
           for key in ("hessian", "feedback_gain", "gradient", "gains")})
    return FeedbackPlan(segments, concatenate_solutions([s for _, s in segments]), joined, solver)


def make_controller(name: str, plan: FeedbackPlan, *, options: ControllerOptions):
    """The controller system `name` (one of `CONTROLLERS`) following `plan`.

    Args:
        name: The registry name.
        plan: The offline plan (`make_plan`); CII re-optimises with its solver options.
        options: The online controllers' options.

    Raises:
        ValueError: for an unknown name.
    """
    solution, scheduled = plan.solution, len(plan.segments) > 1
    if name == "feedforward":
        return FeedforwardController(solution)
    if name == "offline_gated_feedback":
        return GatedLinearFeedbackController(solution, tolerance=options.gate_tolerance)
    rows = feedback_rows(plan, options)
    if name == "ci":
        bounds = OneStepStateBounds.of_segments(plan.segments) if rows else None
        return ConstrainedFeedbackController(solution, state_bounds=bounds)
    if name == "saturated_lqr":
        return SaturatedLinearFeedbackController(solution, gains=plan.riccati.gains)
    if name == "riccati_cqp":
        return RiccatiConstrainedFeedbackController(solution, coefficients=plan.riccati)
    if name == "cii":
        kwargs = dict(iterations=options.cii_iterations, options=plan.solver,
                      max_horizon_knots=options.cii_horizon_knots or None,
                      jacobian_reuse=options.cii_jacobian_reuse, state_bounds=rows,
                      bounded_preparation=options.cii_bounded_preparation,
                      mode=options.cii_mode,
                      worker=options.cii_worker,
                      budget=options.budget(solution.time_step) if options.cii_mode == "realtime" else None)
        if scheduled:
            return ScheduledUpdatedController(plan.segments, **kwargs)
        problem, solution = plan.segments[0]
        return UpdatedConstrainedFeedbackController(problem, solution=solution, **kwargs)
    if name == "rti":
        kwargs = dict(horizon_knots=options.rti_horizon_knots or None,
                      regularization=options.rti_regularization)
        if scheduled:
            return ScheduledRealTimeIterationController(plan.segments, **kwargs)
        problem, solution = plan.segments[0]
        return RealTimeIterationController(problem, solution=solution, **kwargs)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got controller={name!r}")
