"""The ``cofc-drake vsa`` job: solve, run the six Fig. 2 responses, write the results."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import numpy as np

from cofc_drake.controllers import status_columns
from cofc_drake.diagrams.vsa_case_study import (
    RESPONSES,
    CaseStudyResult,
    VsaCaseStudyConfig,
    make_vsa_diagram,
    run_vsa_case_study,
    simulate_vsa,
    solve_vsa,
)
from cofc_drake.reference import solve_by_transcription

LABELS = {
    "feedforward": "1 feed-forward",
    "offline_gated_feedback": "2 gated offline FB [6]",
    "analytic_law": "3 analytic law (24)",
    "ci": "4 CI (17)-(18)",
    "cii": "5 CII (19)-(21)",
    "baseline_unperturbed": "6 unperturbed FF",
}


def plan_shape(solution, u_min: float, u_max: float, *, tolerance: float = 1e-6) -> dict:
    """How bang-bang a plan is: the fraction of knots at a bound and the switches between
    the bounds (a run of interior knots between two opposite bounds is one switch)."""
    u = solution.u[:, 0]
    at_lower, at_upper = u <= u_min + tolerance, u >= u_max - tolerance
    sides = np.where(at_upper, 1, np.where(at_lower, -1, 0))
    sides = sides[sides != 0]
    return {"bound_fraction": float(np.mean(at_lower | at_upper)),
            "switches": int(np.sum(sides[1:] != sides[:-1])),
            "interior_knots": int(np.sum(~(at_lower | at_upper)))}


def results_dict(config: VsaCaseStudyConfig, result: CaseStudyResult, *,
                 reference_cost: float | None, reference_seconds: float | None) -> dict:
    """The ``results.json`` content (the keys the README lists)."""
    normalized = result.normalized_costs()
    sol = result.solution
    return {
        "problem": {**_config_dict(config), "fingerprint": result.problem.fingerprint()},
        "solver": {"iterations": int(sol.iterations), "cost": float(sol.cost),
                   "seconds": float(sol.seconds), "status": sol.status,
                   "reference_cost": reference_cost, "reference_seconds": reference_seconds,
                   "reference": "SNOPT on the transcription of the same discrete problem, "
                                "started from our plan",
                   "regularization": float(sol.regularization),
                   "starts": sol.diagnostics.get("starts", []),
                   "refined_start": sol.diagnostics.get("refined")},
        "plan": plan_shape(sol, config.u_min, config.u_max),
        "responses": {
            name: {"cost": float(log.cost), "normalized": float(normalized[name]),
                   "fallbacks": int(np.sum(status_columns(log.status).fallback > 0)),
                   "wall_time": float(log.wall_time)}
            for name, log in result.responses.items()
        },
    }


def _config_dict(config: VsaCaseStudyConfig) -> dict:
    out = dataclasses.asdict(config)
    out["perturbations"] = [dataclasses.asdict(p) for p in config.perturbations]
    return out


def format_table(results: dict) -> str:
    rows = [f"{'response':<26}{'cost (23)':>14}{'normalised':>12}"]
    for name, entry in results["responses"].items():
        rows.append(f"{LABELS.get(name, name):<26}{entry['cost']:>14.6g}{entry['normalized']:>12.3f}")
    return "\n".join(rows)


def plot_fig2(result: CaseStudyResult, path: pathlib.Path) -> pathlib.Path:
    """A Fig. 2-style figure: bar chart of normalised costs, u(t) and q(t) of every response."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    normalized = result.normalized_costs()
    names = [n for n in RESPONSES if n in result.responses]
    colors = {"feedforward": "k", "offline_gated_feedback": "tab:green", "analytic_law": "tab:blue",
              "ci": "0.1", "cii": "tab:red", "baseline_unperturbed": "0.6"}
    styles = {"feedforward": "--", "analytic_law": "--", "cii": ":"}
    fig = plt.figure(figsize=(11, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=[1, 2.2])
    ax_bar = fig.add_subplot(grid[:, 0])
    ax_bar.bar(range(len(names)), [normalized[n] for n in names], color=[colors[n] for n in names])
    ax_bar.set_xticks(range(len(names)), [LABELS[n] for n in names], rotation=60, ha="right")
    ax_bar.set_yscale("log")
    ax_bar.set_ylabel("cost (23) / unperturbed baseline")
    ax_bar.set_title("(a) normalised cost")
    ax_u = fig.add_subplot(grid[0, 1])
    ax_q = fig.add_subplot(grid[1, 1], sharex=ax_u)
    for name in names:
        log = result.responses[name]
        # The logger samples u at t_k before the update at t_k: sample k holds u_{k-1}.
        ax_u.step(log.t, log.u[:, 0], where="pre", color=colors[name], ls=styles.get(name, "-"),
                  lw=1.0, label=LABELS[name])
        ax_q.plot(log.t, log.x[:, 0], color=colors[name], ls=styles.get(name, "-"), lw=1.0)
    for pulse in result.config_perturbations:
        for ax in (ax_u, ax_q):
            ax.axvspan(pulse.start, pulse.stop, color="tab:red", alpha=0.12, lw=0)
    ax_u.set_ylabel("u (actuator position)")
    ax_u.set_title("(b) input")
    ax_u.legend(fontsize=7, ncol=3, loc="upper right")
    ax_q.set_ylabel("q [rad]")
    ax_q.set_xlabel("t [s]")
    ax_q.set_title("(c) joint angle")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_replay(config: VsaCaseStudyConfig, result: CaseStudyResult, path: pathlib.Path) -> pathlib.Path:
    """Re-runs CI with a Meshcat visualiser and saves the recording as static HTML."""
    from cofc_drake.visualization.vsa_meshcat import start_meshcat

    meshcat = start_meshcat()
    diagram = make_vsa_diagram(config, controller="ci", solution=result.solution,
                               problem=result.problem, meshcat=meshcat)
    meshcat.StartRecording(frames_per_second=32.0, set_visualizations_while_recording=False)
    simulate_vsa(diagram, config)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    path.write_text(meshcat.StaticHtml())
    return path


def distribution(seconds) -> dict:
    """Median, 90th and 99th percentile and maximum of a list of durations [s]."""
    values = np.asarray(seconds, dtype=float)
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "median": float(np.median(values)),
            "p90": float(np.percentile(values, 90)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


def realtime_cii(config: VsaCaseStudyConfig, result: CaseStudyResult) -> dict:
    """CII in real-time mode, paced to wall-clock time, beside the deterministic CII run.

    The preparation runs on CII's worker thread with a deadline of one control period;
    a late preparation is a miss, and the update then uses the previous plan."""
    realtime_config = dataclasses.replace(config, cii_mode="realtime")
    diagram = make_vsa_diagram(realtime_config, controller="cii", solution=result.solution,
                               problem=result.problem)
    log = simulate_vsa(diagram, realtime_config, realtime=True)
    controller = diagram.GetSubsystemByName("controller")
    base = result.responses["baseline_unperturbed"].cost
    deterministic = result.responses.get("cii")
    return {
        "deadline_seconds": config.time_step,
        "deadline_misses": int(status_columns(log.status).deadline_misses[-1]),
        "updates": int(len(log.status) - 1),
        "update_seconds": distribution(status_columns(log.status).solve_time[1:]),
        "preparation_seconds": distribution(controller.preparation_seconds),
        "cost": log.cost, "normalized": log.cost / base, "wall_time": log.wall_time,
        "real_time_factor": config.horizon / log.wall_time,
        "deterministic": None if deterministic is None else {
            "cost": deterministic.cost, "normalized": deterministic.cost / base,
            "update_seconds": distribution(status_columns(deterministic.status).solve_time[1:])},
    }


def run_and_report(config: VsaCaseStudyConfig, *, out_dir: pathlib.Path, reference: bool = True,
                   replay: bool = True, progress: bool = True, realtime: bool = False) -> dict:
    """Solves, runs the six responses, prints the table and writes DIR/results.json, fig2.png, replay."""
    out_dir.mkdir(parents=True, exist_ok=True)
    problem, solution = solve_vsa(config, progress=progress)
    solution.save(out_dir / "solution.npz")
    result = run_vsa_case_study(config, solution=solution, progress=progress)
    reference_cost = reference_seconds = None
    if reference:
        # a local-optimality check by an independent solver on the same discrete problem;
        # the multi-start comparison with SNOPT is benchmarks/bench_solver.py (minutes)
        start = time.perf_counter()
        ref = solve_by_transcription(problem, initial_inputs=solution.u)
        reference_cost, reference_seconds = float(ref.cost), time.perf_counter() - start
    results = results_dict(config, result, reference_cost=reference_cost,
                           reference_seconds=reference_seconds)
    if realtime:
        results["realtime"] = {"cii": realtime_cii(config, result)}
    (out_dir / "results.json").write_text(json.dumps(results, indent=2))
    plot_fig2(result, out_dir / "fig2.png")
    if replay:
        write_replay(config, result, out_dir / "ci_replay.html")
    print(format_table(results))
    if realtime:
        rt = results["realtime"]["cii"]
        print(f"CII in real time ({1e3 * rt['deadline_seconds']:.0f} ms deadline): "
              f"{rt['deadline_misses']} misses in {rt['updates']} updates; preparation median "
              f"{1e3 * rt['preparation_seconds']['median']:.1f} ms, p99 "
              f"{1e3 * rt['preparation_seconds']['p99']:.1f} ms; cost / baseline "
              f"{rt['normalized']:.3g} (deterministic {rt['deterministic']['normalized']:.3g}); "
              f"{rt['real_time_factor']:.2f}x real time")
    starts = solution.diagnostics.get("starts", [])
    print(f"solver: {len(starts)} starts on {solution.diagnostics.get('grid_knots')} knots, best "
          f"{solution.diagnostics.get('refined')!r}; {solution.status} after {solution.iterations} "
          f"iterations on {solution.num_knots} knots, cost {solution.cost:.6g} in {solution.seconds:.1f} s"
          + (f"; SNOPT started from our plan: {reference_cost:.6g}" if reference else ""))
    shape = results["plan"]
    print(f"plan: at a bound at {100 * shape['bound_fraction']:.1f} % of the knots, "
          f"{shape['switches']} switches")
    print(f"wrote {out_dir}/results.json, fig2.png" + (", ci_replay.html" if replay else ""))
    return results
