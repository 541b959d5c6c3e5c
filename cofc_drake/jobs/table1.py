"""Table I measured: the online cost per control step of CI, CII and RTI-MPC against the horizon nT.

Each controller runs alone for a few steps from the start of an offline plan with
the measured state held slightly off the plan (so that every QP has work to do
and CII / RTI prepare a new window every step); the cost of a step is the
``solve_time`` plus the ``preparation_time`` its controller reports on the
``status`` port (the feedback event and the preparation event). The log-log
slope of the median cost against nT is fitted per controller; the paper's Table I
says O(1) for CI, O(nT) for CII and O(nT^3) for RTI.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
from matplotlib.figure import Figure
from pydrake.systems.analysis import Simulator

from cofc_drake.controllers import ControllerOptions, Status, make_controller, make_plan
from cofc_drake.experiment import Experiment, save_scenario
from cofc_drake.files import save_figure, write_text_atomically
from cofc_drake.jobs.report import write_replay
from cofc_drake.limits import require_work
from cofc_drake.progress import Progress
from cofc_drake.solvers.solver import SolverOptions
from cofc_drake.visualization.style import controller_color

PAPER_EXPONENTS = {"ci": 0.0, "cii": 1.0, "rti": 3.0}
CONTROLLERS = ("ci", "cii", "rti")


def make(name: str, plan, horizon: int, *, options: ControllerOptions):
    """Controller `name` of `CONTROLLERS` from the registry, its window (CII, RTI) `horizon` knots."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    windowed = dataclasses.replace(options, cii_horizon_knots=horizon, rti_horizon_knots=horizon,
                                   cii_mode="deterministic")
    return make_controller(name, plan, options=windowed)


def step_times(controller, x_measured: np.ndarray, steps: int) -> np.ndarray:
    """Feedback plus preparation time of `steps` consecutive steps from t = 0 at a fixed
    measured state [s]."""
    context = controller.CreateDefaultContext()
    controller.get_estimated_state_input_port().FixValue(context, x_measured)
    simulator = Simulator(controller, context)
    times = []
    h = controller.time_step
    for k in range(steps):
        simulator.AdvanceTo((k + 0.5) * h)
        status = Status(controller.get_status_output_port().Eval(context))
        times.append(status.solve_time + status.preparation_time)  # the feedback and the preparation
    return np.array(times)


def fit_slope(horizons, seconds) -> float | None:
    """The exponent p of seconds ~ c nT^p, least squares in log-log (None from fewer than two
    distinct horizons: no slope to fit)."""
    horizons = np.asarray(horizons, float)
    if len(np.unique(horizons)) < 2:
        return None
    return float(np.polyfit(np.log(horizons), np.log(np.asarray(seconds, float)), 1)[0])


def _slope_text(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def measure(problem, solution, horizons, *, steps: int = 5, offset: float = 1e-3,
            options: ControllerOptions | None = None, solver: SolverOptions | None = None,
            progress: bool = False, label: str = "") -> dict:
    """Median step cost of each controller at each nT, the fitted slopes and the RTI/CII ratios.

    Args:
        problem, solution: The plan the controllers follow.
        horizons: The windows nT [knots].
        steps: Updates timed per point.
        offset: The measured state is the plan's x_0 plus this in every entry.
        options, solver: The experiment's controller and solver options (defaults: the
            classes' defaults); the windows are replaced by each nT.
    """
    horizons = [int(h) for h in horizons]
    if not horizons or min(horizons) < 1:
        raise ValueError(f"horizons must be knot counts >= 1, got horizons={horizons!r}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got steps={steps!r}")
    require_work("steps", steps)
    options = ControllerOptions() if options is None else options
    solver = SolverOptions() if solver is None else solver
    plan = make_plan([(problem, solution)], solver=solver)
    x_measured = solution.x[0] + offset * np.ones(problem.num_states)
    medians = {name: [] for name in CONTROLLERS}
    work = [(name, nt) for nt in horizons for name in CONTROLLERS]
    with Progress(len(work), title=f"table1 {label}: step times", enabled=progress, unit="timing") as bar:
        for name, nt in work:
            bar.set_description(f"table1 {label}: {name} at nT = {nt}")
            controller = make(name, plan, int(nt), options=options)
            medians[name].append(float(np.median(step_times(controller, x_measured, steps))))
            bar.update(1)
    slopes = {name: fit_slope(horizons, values) for name, values in medians.items()}
    # the fixed per-step overhead (Python, the systems framework) flattens the small horizons:
    # the slope over the three largest is the closer to the asymptotic exponent
    tail_slopes = {name: fit_slope(list(horizons)[-3:], values[-3:]) for name, values in medians.items()}
    ratios = {}
    for nt in (10, 50, 100):
        if nt in horizons:
            i = list(horizons).index(nt)
            ratios[str(nt)] = medians["rti"][i] / medians["cii"][i]
    return {"horizons": [int(h) for h in horizons], "seconds_per_step": medians, "slopes": slopes,
            "slopes_largest_three": tail_slopes,
            "rti_over_cii": ratios, "steps": steps, "paper_exponents": PAPER_EXPONENTS,
            "num_states": problem.num_states, "num_inputs": problem.num_inputs}


def plot(results: dict, path: pathlib.Path) -> pathlib.Path:
    cases = list(results["cases"])
    fig = Figure(figsize=(6 * len(cases), 4.5), constrained_layout=True)  # no pyplot: no global state
    axes = fig.subplots(1, len(cases), squeeze=False)
    for ax, case in zip(axes[0], cases, strict=True):
        entry = results["cases"][case]
        horizons = np.array(entry["horizons"], float)
        for name in CONTROLLERS:
            seconds = np.array(entry["seconds_per_step"][name])
            ax.loglog(horizons, seconds * 1e6, "o-", color=controller_color(name),
                      label=f"{name.upper()}: slope {_slope_text(entry['slopes'][name])} "
                            f"(paper {PAPER_EXPONENTS[name]:.0f})")
        ax.set_xlabel("horizon nT [knots]")
        ax.set_ylabel("online cost per step [us]")
        ax.set_title(f"{case} (n = {entry['num_states']}, m = {entry['num_inputs']})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, path)
    return path


def closed_loop(experiment: Experiment, *, slow: bool = False, progress: bool = False,
                names=None, logs: dict | None = None) -> dict:
    """The experiment's perturbed run with each of `names` (default: its
    `closed_loop_controllers`, without its `slow_controllers` unless `slow`): cost and
    normalised cost, the median update time and the fallbacks, so that speed and quality
    show together. The runs' `RunLog`s go into `logs` when it is given."""
    if names is None:
        names = [n for n in experiment.case.closed_loop_controllers
                 if slow or n not in experiment.case.slow_controllers]
    out = {}
    for name in names:
        log = experiment.simulate(name, progress=progress)
        if logs is not None:
            logs[name] = log
        summary = experiment.summary(log)
        out[name] = {"cost": summary["cost"], "normalized": summary["normalized"],
                     "update_seconds_median": float(np.median(log.step_seconds)),
                     "fallbacks": summary["fallbacks"], "wall_seconds": float(log.wall_seconds)}
        if "terminal_errors" in summary:
            out[name]["terminal_errors"] = summary["terminal_errors"]
    if "rti" in out:
        out["rti"]["horizon_knots"] = experiment.run.controllers.rti_horizon_knots
    return out


def estimated_seconds(experiment: Experiment, name: str, measured: dict, loops: dict) -> float:
    """The wall time a closed loop of the slow controller `name` would take [s]: its step cost
    at its window (the nearest measured nT) times the steps of the run, plus the measured
    closed loop of the fastest controller (the simulation around the controller)."""
    options = experiment.run.controllers
    window = options.cii_horizon_knots if name == "cii" else options.rti_horizon_knots
    window = window or max(measured["horizons"])
    nearest = int(np.argmin([abs(h - window) for h in measured["horizons"]]))
    steps = experiment.duration / experiment.problem.time_step
    simulation = min((loop["wall_seconds"] for loop in loops.values()), default=0.0)
    return float(steps * measured["seconds_per_step"][name][nearest] + simulation)


def run(out_dir: pathlib.Path, experiments, *, steps: int = 5, progress: bool = True,
        horizons: dict | None = None, slow: bool = True, meshcat=None) -> dict:
    """Measures each experiment, writes DIR/table1.json and table1.png, prints the slopes.

    The closed loops are the same on any machine: every experiment's controllers, its
    `slow_controllers` (the UR10's CII and RTI) included unless `slow` is False
    (``cofc-drake table1 --quick``); the ones left out get their estimated time (from
    the grid's step cost) in ``"skipped"``. The step costs themselves are wall times.

    Args:
        experiments: `Experiment` objects (solved here).
        horizons: nT per experiment name (default: each experiment's `table1_horizons`).
        slow: Include the experiments' slow controllers in the closed loops.
        meshcat: Also replay each experiment's closed loops (its `replay_controllers`)
            there, and write them as ``replay_<name>.html``.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got steps={steps!r}")
    require_work("steps", steps)  # before any solve
    horizons = horizons or {}
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {"cases": {}, "closed_loop": {}, "skipped": {}}
    for experiment in experiments:
        if not experiment.solved:
            experiment.solve(progress=progress, check=False)
        save_scenario(experiment.scenario, out_dir / f"scenario_{experiment.name}.yaml")
        case = experiment.name
        results["cases"][case] = measure(
            experiment.problem, experiment.solution, horizons.get(case, experiment.case.table1_horizons),
            steps=steps, options=experiment.run.controllers, solver=experiment.run.solver,
            progress=progress, label=case)
        logs = {} if meshcat is not None else None
        results["closed_loop"][case] = loops = closed_loop(experiment, slow=slow, progress=progress,
                                                           logs=logs)
        if not slow and experiment.case.slow_controllers:
            results["skipped"][case] = {
                name: estimated_seconds(experiment, name, results["cases"][case], loops)
                for name in experiment.case.slow_controllers
                if name in experiment.case.closed_loop_controllers and name in CONTROLLERS}
        if meshcat is not None:
            write_replay(experiment, out_dir / f"replay_{case}.html", logs=logs, meshcat=meshcat)
    results["slopes"] = {case: entry["slopes"] for case, entry in results["cases"].items()}
    write_text_atomically(out_dir / "table1.json", json.dumps(results, indent=2))
    plot(results, out_dir / "table1.png")
    for case, entry in results["cases"].items():
        slopes = ", ".join(f"{name.upper()} {_slope_text(value)} (paper {PAPER_EXPONENTS[name]:.0f})"
                           for name, value in entry["slopes"].items())
        ratios = ", ".join(f"nT = {nt}: {value:.1f}x" for nt, value in entry["rti_over_cii"].items())
        tail = ", ".join(f"{name.upper()} {_slope_text(value)}"
                         for name, value in entry["slopes_largest_three"].items())
        print(f"{case}: log-log slopes {slopes}; over the three largest nT: {tail}; RTI / CII {ratios}")
        for name, loop in results["closed_loop"][case].items():
            print(f"  closed loop {name:<14} cost / baseline {loop['normalized']:.4g}; update median "
                  f"{1e6 * loop['update_seconds_median']:.0f} us")
    for case, skipped in results["skipped"].items():
        if skipped:
            listed = ", ".join(f"{name} (about {seconds / 60:.0f} min)" for name, seconds in skipped.items())
            print(f"left out of the {case} closed loop (--quick): {listed}; without --quick they run, about "
                  f"{sum(skipped.values()) / 60:.0f} min more")
    print(f"wrote {out_dir}/table1.json, table1.png")
    return results
