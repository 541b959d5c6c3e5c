"""`Experiment`: one case under one scenario, solved, controlled, simulated and summarised.

The jobs (`cofc_drake.jobs`: the report, the Monte Carlo sweep, Table I, the
Appendix) take an `Experiment`; a `Case` says what the plant is, this class does
the rest the same way for every case: the offline solve (through a `PlanCache`
where asked), the plan with its Riccati coefficients, the controllers from the
registry, the closed-loop runs, their summaries and the sweep's draws.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Callable

import numpy as np

from cofc_drake.controllers import FeedbackPlan, make_controller, make_plan
from cofc_drake.experiment.case import Case
from cofc_drake.experiment.runs import RunLog, close_controllers, run_diagram
from cofc_drake.experiment.scenario import (
    RUN_FIELDS,
    RunOptions,
    picklable_scenario,
    unpickled_scenario,
    with_changes,
)
from cofc_drake.plan_cache import PlanCache
from cofc_drake.problem import OptimalControlProblem
from cofc_drake.solution import Solution
from cofc_drake.solvers.solver import SuccessiveApproximationSolver

UNPERTURBED_FIELDS = ("perturbations", "controllers", "sweep")
"""Run options that an unperturbed feed-forward run and the plan's cost do not read: a
change of only these keeps an experiment's baseline."""


def default_plan_cache(case: Case, directory=None) -> PlanCache:
    """The user's plan cache (default ``~/.cache/cofc-drake/plans``), with the case's
    shipped plans behind it."""
    directory = (pathlib.Path.home() / ".cache" / "cofc-drake" / "plans" if directory is None
                 else pathlib.Path(directory))
    shipped = case.shipped_plans()
    return PlanCache(directory, fallbacks=[] if shipped is None else [shipped])


class Experiment:
    """A `Case` under one scenario; once `solve` has run, with its offline solutions.

    It pickles as its case, scenario, solutions and baseline (Drake systems are rebuilt
    when needed), so a sweep ships it to worker processes. The scenario is never mutated:
    `replace` makes another experiment.
    """

    def __init__(self, case: Case, scenario=None, *, solutions: dict[str, Solution] | None = None):
        """
        Args:
            case: The plant side (a `Case` instance, or a `Case` subclass).
            scenario: An instance of the case's `scenario_type` (default: its defaults).
            solutions: Offline solutions by problem name, as `solutions` returns them
                (skips `solve`).

        Raises:
            TypeError: for a case that lacks what a case must say, or a scenario of
                another type.
        """
        if isinstance(case, type) and issubclass(case, Case):
            case = case()
        if not isinstance(case, Case):
            raise TypeError(f"case must be a cofc_drake Case, got case={case!r}")
        type(case).check()
        scenario = case.scenario_type() if scenario is None else scenario
        if not isinstance(scenario, case.scenario_type):
            raise TypeError(f"the {case.name} case needs a {case.scenario_type.__name__}, "
                            f"got scenario={scenario!r}")
        self.case = case
        self.scenario = scenario
        self._solutions = None if solutions is None else dict(solutions)
        self._baseline: float | None = None
        self._built: dict[str, object] = {}  # problems, plan: what the closed-loop fields leave alone
        self._runs: dict[str, RunLog] = {}  # runs the case keeps (an unperturbed baseline)

    def __getstate__(self):
        return {"case": self.case, "scenario": picklable_scenario(self.scenario),
                "_solutions": self._solutions, "_baseline": self._baseline}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.scenario = unpickled_scenario(self.scenario)
        self._built, self._runs = {}, {}

    def __repr__(self):
        return f"Experiment({type(self.case).__name__}(), {self.scenario!r})"

    @property
    def name(self) -> str:
        return self.case.name

    @property
    def run(self) -> RunOptions:
        """The scenario's run options."""
        return self.scenario.run

    def memo(self, key: str, make: Callable):
        """What `make()` returns, built once per experiment (not pickled); kept by
        `replace` where only the closed loop changes."""
        if key not in self._built:
            self._built[key] = make()
        return self._built[key]

    def kept_run(self, key: str, make: Callable[[], RunLog]) -> RunLog:
        """A run made once and kept while only the pulses, the controllers' options or the
        sweep change (e.g. an unperturbed feed-forward baseline)."""
        if key not in self._runs:
            self._runs[key] = make()
        return self._runs[key]

    def replace(self, **changes) -> Experiment:
        """The same experiment with scenario fields replaced, its offline solutions kept.

        A field of `RunOptions` may be named directly: ``replace(perturbations=...)``,
        ``replace(controllers=...)``.

        Raises:
            ValueError: for a change of a field that defines the problems once solved (the
                solutions would belong to another problem), or an unknown field.
        """
        scenario = with_changes(self.scenario, **changes)
        changed = {f.name for f in dataclasses.fields(scenario)
                   if getattr(scenario, f.name) != getattr(self.scenario, f.name)}
        run_changed = {name for name in RUN_FIELDS
                       if getattr(scenario.run, name) != getattr(self.scenario.run, name)}
        moved = sorted(changed - {"run", *self.case.closed_loop_fields})
        if moved and self._solutions is not None:
            raise ValueError(f"{', '.join(moved)} define the problems; make a new experiment for other "
                             "values")
        other = Experiment(self.case, scenario, solutions=self._solutions)
        if not moved and "solver" not in run_changed:
            other._built = dict(self._built)
        if changed <= {"run"} and run_changed <= set(UNPERTURBED_FIELDS):
            other._baseline, other._runs = self._baseline, dict(self._runs)
        return other

    def key(self) -> str:
        """Identifies the case, the scenario and the solutions (a worker's cache key)."""
        prints = "" if self._solutions is None else ",".join(
            f"{k}:{s.problem_fingerprint}:{s.cost!r}" for k, s in sorted(self._solutions.items()))
        case = type(self.case)
        return f"{case.__module__}.{case.__qualname__}({self.scenario!r})[{prints}]"

    # --- offline ------------------------------------------------------------------------------------

    def problems(self) -> dict[str, OptimalControlProblem]:
        """The case's problems by name (the first is the main one), built once."""
        return self.memo("problems", lambda: dict(self.case.problems(self.scenario)))

    @property
    def problem(self) -> OptimalControlProblem:
        """The main problem (Table I, the Appendix)."""
        return next(iter(self.problems().values()))

    def solve(self, *, progress: bool = False, check: bool = True, cache: PlanCache | None = None) -> dict:
        """Solves every problem with the scenario's solver options, or loads it from a plan
        cache: `cache`, else the user's (`default_plan_cache`) if the case keeps its plans
        in one; returns the figures of each solve by problem name for the report.

        Args:
            check: Add the case's independent check of each solution (`Case.check_solution`).
        """
        if cache is None and self.case.plan_cache:
            cache = default_plan_cache(self.case)
        solutions, figures = {}, {}
        for name, problem in self.problems().items():
            solver = SuccessiveApproximationSolver(problem, options=self.run.solver)
            start = time.perf_counter()
            if cache is None:
                solution, cached = solver.solve(progress=progress), False
            else:
                solution, cached = cache.get_or_solve(f"{self.name}_{name}", solver, progress=progress)
            solutions[name] = solution
            d = solution.diagnostics
            figures[name] = {"iterations": int(solution.iterations), "cost": float(solution.cost),
                             "seconds": time.perf_counter() - start, "status": solution.status,
                             "from_cache": bool(cached),
                             "cached_solve_seconds": float(solution.seconds) if cached else None,
                             "fingerprint": solution.problem_fingerprint,
                             "regularization": float(solution.regularization),
                             "starts": d.get("starts", []), "refinements": d.get("refinements", []),
                             "refined_start": d.get("refined"), "coarsening": d.get("coarsening"),
                             "continuation": d.get("continuation"),
                             "warnings": d.get("warnings", []),
                             "state_bounds": ({key: value for key, value in d["state_bounds"].items()
                                               if key != "multipliers"} if "state_bounds" in d else None)}
        if cache is not None:
            for path in cache.stale:
                print(f"note: ignored the stale cache entry {path}")
        self.use_solutions(solutions)
        if check:
            for name, problem in self.problems().items():
                figures[name].update(self.case.check_solution(self, name, problem, solutions[name]))
        return figures

    def use_solutions(self, solutions: dict[str, Solution]) -> None:
        """Makes `solutions` the offline solutions: everything built from earlier ones (the
        plan, the baseline and its runs) is dropped, the problems kept."""
        missing = sorted(set(self.problems()) - set(solutions))
        if missing:
            raise ValueError(f"no solution for the problems {missing}")
        self._solutions = dict(solutions)
        self._baseline = None
        self._runs = {}
        self._built = {key: value for key, value in self._built.items() if key == "problems"}

    @property
    def solved(self) -> bool:
        """Whether the offline solutions are there (from `solve` or the constructor)."""
        return self._solutions is not None

    @property
    def solutions(self) -> dict[str, Solution]:
        if self._solutions is None:
            raise RuntimeError(f"the {self.name} experiment: call solve() (or pass solutions=) first")
        return self._solutions

    @property
    def solution(self) -> Solution:
        """The main problem's solution."""
        return self.solutions[next(iter(self.problems()))]

    @property
    def plan(self) -> FeedbackPlan:
        """What the controllers follow: the solutions of `Case.plan_sequence`, joined, with
        their Riccati coefficients."""
        problems = self.problems()
        return self.memo("plan", lambda: make_plan(
            [(problems[name], self.solutions[name]) for name in self.case.plan_sequence(self.scenario)],
            solver=self.run.solver))

    @property
    def duration(self) -> float:
        """Simulated time of a closed-loop run [s]."""
        return self.case.duration(self.scenario)

    # --- closed loop --------------------------------------------------------------------------------

    @property
    def controllers(self) -> tuple[str, ...]:
        """Every controller name `make_controller` knows here."""
        return tuple(self.case.controllers) + tuple(
            name for name in self.case.extra_controllers(self.scenario) if name not in self.case.controllers)

    def make_controller(self, name: str):
        """The controller system `name`: the case's own, or the registry's on `plan` with
        the scenario's controller options.

        Raises:
            ValueError: for a name the case does not offer.
        """
        extra = self.case.extra_controllers(self.scenario)
        if name in extra:
            return extra[name]()
        if name not in self.controllers:
            raise ValueError(f"controller must be one of {self.controllers}, got controller={name!r}")
        return make_controller(name, self.plan, options=self.run.controllers)

    def make_diagram(self, *, controller: str, meshcat=None, perturbed: bool = True):
        """The case's closed loop with the controller `controller`."""
        diagram = self.case.make_diagram(self.scenario, controller=self.make_controller(controller),
                                         perturbed=perturbed, meshcat=meshcat)
        diagram.set_name(f"{self.name}_{controller}")
        return diagram

    def simulate(self, controller: str, *, meshcat=None, perturbed: bool = True, realtime: bool = False,
                 progress: bool = False) -> RunLog:
        """Runs `make_diagram(controller=...)` over `duration` from the case's initial state;
        then closes the diagram's controllers (`close_controllers`)."""
        diagram = self.make_diagram(controller=controller, meshcat=meshcat, perturbed=perturbed)
        try:
            log = run_diagram(diagram, controller=controller, duration=self.duration,
                              simulator_config=self.run.simulator,
                              set_initial_state=lambda context: self.case.set_initial_state(
                                  self.scenario, diagram, context),
                              realtime=realtime, progress=progress, signals=self.case.signals)
        finally:
            close_controllers(diagram)  # a real-time one's worker threads or process end now
        log.names = self.case.state_names(diagram)
        return log

    def baseline_cost(self) -> float:
        """What ``normalized`` divides by (`Case.baseline_cost`), computed once."""
        if self._baseline is None:
            self._baseline = float(self.case.baseline_cost(self))
        return self._baseline

    def summary(self, log: RunLog) -> dict:
        """The figures of one run: ``cost``, ``normalized`` (over `baseline_cost`),
        ``task_error``, ``bound_violations`` (samples outside the main problem's input
        box), ``fallbacks``, ``qp_failures`` and ``state_bound_steps`` (`RunLog.state_bound_steps`),
        then the case's own (`Case.figures`)."""
        cost = float(self.case.cost(self, log))
        problem = self.problem
        tolerance = 1e-12 * np.maximum(1.0, np.maximum(np.abs(problem.u_min), np.abs(problem.u_max)))
        figures = {"cost": cost, "normalized": cost / self.baseline_cost(),
                   "task_error": float(self.case.task_error(self, log)),
                   "bound_violations": log.bound_violations(problem.u_min, problem.u_max,
                                                            tolerance=tolerance),
                   "fallbacks": log.fallbacks, "qp_failures": log.qp_failures,
                   "state_bound_steps": log.state_bound_steps}
        figures.update(self.case.figures(self, log))
        return figures

    def drawn(self, rng: np.random.Generator) -> tuple[Experiment, dict]:
        """The experiment under one random draw of the scenario's sweep distribution (the
        pulses, then what the case draws besides, `Case.draw`), with the draws as JSON-able data."""
        pulses = self.run.sweep.draw(rng, self.problem.num_inputs)
        changes, record = self.case.draw(self.scenario, rng)
        return (self.replace(perturbations=pulses, **changes),
                {"pulses": [dataclasses.asdict(p) for p in pulses], **record})
