"""Table I measured: the online cost per control step of CI, CII and RTI-MPC against the horizon nT.

Each controller runs alone for a few steps from the start of an offline plan with
the measured state held slightly off the plan (so that every QP has work to do
and CII / RTI prepare a new window every step); the cost of a step is the
``solve_time`` its update reports on the ``status`` port (the whole update:
feedback and preparation). The log-log slope of the median cost against nT is
fitted per controller; the paper's Table I says O(1) for CI, O(nT) for CII and
O(nT^3) for RTI.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
from pydrake.systems.analysis import Simulator
from tqdm.auto import tqdm

from cofc_drake.controllers import (
    ConstrainedFeedbackController,
    RealTimeIterationController,
    UpdatedConstrainedFeedbackController,
    status_columns,
)

PAPER_EXPONENTS = {"ci": 0.0, "cii": 1.0, "rti": 3.0}
CONTROLLERS = ("ci", "cii", "rti")


def make(name: str, problem, solution, horizon: int):
    if name == "ci":
        return ConstrainedFeedbackController(solution)
    if name == "cii":
        return UpdatedConstrainedFeedbackController(problem, solution, max_horizon_knots=horizon)
    if name == "rti":
        return RealTimeIterationController(problem, solution, horizon_knots=horizon)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")


def step_times(controller, x_measured: np.ndarray, steps: int) -> np.ndarray:
    """`solve_time` of `steps` consecutive updates from t = 0 at a fixed measured state [s]."""
    context = controller.CreateDefaultContext()
    controller.get_estimated_state_input_port().FixValue(context, x_measured)
    simulator = Simulator(controller, context)
    times = []
    h = controller.time_step
    for k in range(steps):
        simulator.AdvanceTo((k + 0.5) * h)
        times.append(controller.get_status_output_port().Eval(context)[2])
    return np.array(times)


def fit_slope(horizons, seconds) -> float:
    """The exponent p of seconds ~ c nT^p, least squares in log-log."""
    return float(np.polyfit(np.log(np.asarray(horizons, float)), np.log(np.asarray(seconds, float)), 1)[0])


def measure(problem, solution, horizons, *, steps: int = 5, offset: float = 1e-3,
            progress: bool = False, label: str = "") -> dict:
    """Median step cost of each controller at each nT, the fitted slopes and the RTI/CII ratios."""
    x_measured = solution.x[0] + offset * np.ones(problem.num_states)
    medians = {name: [] for name in CONTROLLERS}
    work = [(name, nt) for nt in horizons for name in CONTROLLERS]
    for name, nt in tqdm(work, desc=f"table1 {label}", disable=not progress, leave=False):
        controller = make(name, problem, solution, int(nt))
        medians[name].append(float(np.median(step_times(controller, x_measured, steps))))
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(results["cases"])
    fig, axes = plt.subplots(1, len(cases), figsize=(6 * len(cases), 4.5), constrained_layout=True,
                             squeeze=False)
    colors = {"ci": "0.1", "cii": "tab:red", "rti": "tab:purple"}
    for ax, case in zip(axes[0], cases, strict=True):
        entry = results["cases"][case]
        horizons = np.array(entry["horizons"], float)
        for name in CONTROLLERS:
            seconds = np.array(entry["seconds_per_step"][name])
            ax.loglog(horizons, seconds * 1e6, "o-", color=colors[name],
                      label=f"{name.upper()}: slope {entry['slopes'][name]:.2f} "
                            f"(paper {PAPER_EXPONENTS[name]:.0f})")
        ax.set_xlabel("horizon nT [knots]")
        ax.set_ylabel("online cost per step [us]")
        ax.set_title(f"{case} (n = {entry['num_states']}, m = {entry['num_inputs']})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def vsa_case(max_iterations: int | None = None):
    """(problem, solution) of the case study (Fig. 2's settings unless capped)."""
    from cofc_drake.diagrams.vsa_case_study import VsaCaseStudyConfig, solve_vsa

    config = VsaCaseStudyConfig()
    if max_iterations is not None:
        config = dataclasses.replace(config, max_iterations=max_iterations)
    return solve_vsa(config)


VSA_CLOSED_LOOP = ("feedforward", "ci", "cii", "rti", "riccati_cqp", "saturated_lqr")
UR10_CLOSED_LOOP = ("feedforward", "ci", "riccati_cqp", "saturated_lqr", "cii", "rti")
UR10_SLOW = ("cii", "rti")  # some 20x slower than real time: 3-5 minutes each


def closed_loop_vsa(problem, solution, *, progress: bool = False) -> dict:
    """Fig. 2's perturbed run with each controller: cost (23), normalised by the unperturbed
    feed-forward baseline, and the median update time, so speed and quality show together."""
    from cofc_drake.diagrams.vsa_case_study import VsaCaseStudyConfig, make_vsa_diagram, simulate_vsa

    config = VsaCaseStudyConfig()
    baseline = simulate_vsa(make_vsa_diagram(config, controller="feedforward", solution=solution,
                                             problem=problem, perturbed=False), config).cost
    out = {}
    for name in tqdm(VSA_CLOSED_LOOP, desc="closed loop vsa", disable=not progress, leave=False):
        log = simulate_vsa(make_vsa_diagram(config, controller=name, solution=solution,
                                            problem=problem), config)
        out[name] = {"cost": log.cost, "normalized": log.cost / baseline,
                     "update_seconds_median": float(np.median(status_columns(log.status).solve_time[1:])),
                     "fallbacks": int(np.sum(status_columns(log.status).fallback > 0))}
    if "rti" in out:
        out["rti"]["horizon_knots"] = config.rti_horizon_knots
    return out


def closed_loop_ur10(*, progress: bool = False, slow: bool = True) -> dict:
    """The three-cycle perturbed UR10 run of Fig. 3 with every controller (CII and RTI at
    nT = 50 unless `slow` is False): objective (26) summed over the sub-tasks and the median
    update time."""
    from cofc_drake.diagrams.ur10_experiment import (
        Ur10Config,
        make_schedule,
        simulate,
        solve_subtasks,
        summarize,
    )
    from cofc_drake.ur10_report import default_cache

    config = Ur10Config()
    schedule = make_schedule(config, solve_subtasks(config, cache=default_cache()))
    out = {}
    names = [n for n in UR10_CLOSED_LOOP if slow or n not in UR10_SLOW]
    for name in tqdm(names, desc="closed loop ur10", disable=not progress, leave=False):
        run = simulate(config, schedule, name, progress=progress)
        summary = summarize(run, config, schedule)
        out[name] = {"objective_sum": float(sum(summary["objective"])),
                     "terminal_errors": summary["terminal_errors"],
                     "update_seconds_median": float(np.median(status_columns(run.status).solve_time[1:]))}
    return out


def ur10_case():
    """(problem, solution) of the UR10's A -> B, from the shipped plan."""
    from cofc_drake.diagrams.ur10_experiment import Ur10Config, solve_subtasks
    from cofc_drake.ur10_report import default_cache

    solver, solution, _ = solve_subtasks(Ur10Config(), cache=default_cache())["AB"]
    return solver.problem, solution


def run(out_dir: pathlib.Path, *, cases=("vsa", "ur10"), steps: int = 5, progress: bool = True,
        horizons: dict | None = None, slow: bool = True) -> dict:
    """Measures, writes DIR/table1.json and table1.png, prints the slopes."""
    horizons = horizons or {"vsa": [5, 10, 20, 50, 100, 200, 500], "ur10": [5, 10, 20, 50, 100, 200]}
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {"cases": {}, "closed_loop": {}}
    for case in cases:
        problem, solution = vsa_case() if case == "vsa" else ur10_case()
        results["cases"][case] = measure(problem, solution, horizons[case], steps=steps,
                                         progress=progress, label=case)
        results["closed_loop"][case] = (closed_loop_vsa(problem, solution, progress=progress)
                                        if case == "vsa" else closed_loop_ur10(progress=progress,
                                                                               slow=slow))
    results["slopes"] = {case: entry["slopes"] for case, entry in results["cases"].items()}
    (out_dir / "table1.json").write_text(json.dumps(results, indent=2))
    plot(results, out_dir / "table1.png")
    for case, entry in results["cases"].items():
        slopes = ", ".join(f"{name.upper()} {value:.2f} (paper {PAPER_EXPONENTS[name]:.0f})"
                           for name, value in entry["slopes"].items())
        ratios = ", ".join(f"nT = {nt}: {value:.1f}x" for nt, value in entry["rti_over_cii"].items())
        tail = ", ".join(f"{name.upper()} {value:.2f}"
                         for name, value in entry["slopes_largest_three"].items())
        print(f"{case}: log-log slopes {slopes}; over the three largest nT: {tail}; RTI / CII {ratios}")
        for name, loop in results["closed_loop"][case].items():
            quality = (f"cost (23) / baseline {loop['normalized']:.3g}" if "normalized" in loop
                       else f"objective (26) summed {loop['objective_sum']:.4g}")
            print(f"  closed loop {name:<14} {quality}; update median "
                  f"{1e6 * loop['update_seconds_median']:.0f} us")
    print(f"wrote {out_dir}/table1.json, table1.png")
    return results
