"""The ``cofc-drake ur10`` job: solve (or load) the sub-tasks, run the responses, write the results."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from cofc_drake.controllers import status_columns
from cofc_drake.diagrams.ur10_experiment import (
    CONTROLLERS,
    DEFAULT_CONTROLLERS,
    U_MAX,
    Schedule,
    Ur10Config,
    Ur10Run,
    first_limit_trip,
    joint_limits,
    make_schedule,
    shipped_plans_directory,
    simulate,
    solve_subtasks,
    summarize,
)
from cofc_drake.plan_cache import PlanCache
from cofc_drake.plants.ur10 import JOINT_NAMES

LABELS = {"feedforward": "feed-forward", "ci": "CI (17)-(18)",
          "saturated_lqr": "saturated LQR (28)", "cii": "CII (19)-(21), capped",
          "riccati_cqp": "Riccati cQP (37)", "rti": "RTI-MPC (29), nT = 50"}
COLORS = {"feedforward": "k", "ci": "tab:blue", "saturated_lqr": "tab:green", "cii": "tab:red",
          "riccati_cqp": "tab:orange", "rti": "tab:purple"}


def default_cache(directory=None) -> PlanCache:
    """The user's cache (default ``~/.cache/cofc-drake/plans``) with the shipped plans behind it."""
    directory = (pathlib.Path.home() / ".cache" / "cofc-drake" / "plans" if directory is None
                 else pathlib.Path(directory))
    return PlanCache(directory, fallbacks=[pathlib.Path(str(shipped_plans_directory()))])


def results_dict(config: Ur10Config, solved, summaries: dict, schedule: Schedule) -> dict:
    """The ``results.json`` content (the keys the README lists, and "plan")."""
    problem = {key: value for key, value in dataclasses.asdict(config).items()
               if key != "perturbations"}
    problem["perturbations"] = [dataclasses.asdict(p) for p in config.perturbations]
    return {
        "problem": problem,
        "responses": summaries,
        "plan": {"limit_trip": first_limit_trip(schedule.solution.t, schedule.solution.x),
                 "velocity_limit_exceeded_fraction": float(np.mean(np.any(
                     np.abs(schedule.solution.x[:, 6:]) > joint_limits()[2], axis=1))),
                 "max_abs_velocity": np.abs(schedule.solution.x[:, 6:]).max(axis=0).tolist()},
        "solver": {
            name: {"iterations": int(sol.iterations), "seconds": float(sol.seconds),
                   "cost": float(sol.cost), "status": sol.status, "from_cache": bool(cached),
                   "fingerprint": sol.problem_fingerprint}
            for name, (_solver, sol, cached) in solved.items()
        },
    }


def format_table(results: dict, config: Ur10Config) -> str:
    lines = []
    for name, entry in results["responses"].items():
        lines.append(f"{LABELS.get(name, name)}:")
        lines.append(f"  {'sub-task':<10}{'end [s]':>9}{'|q(T)-q*| [rad]':>18}{'objective (26)':>16}")
        for i, (task, end) in enumerate(zip(config.sequence, config.boundaries(), strict=True)):
            lines.append(f"  {task:<10}{end:>9.2f}{entry['terminal_errors'][i]:>18.4g}"
                         f"{entry['objective'][i]:>16.5g}")
        trip = entry["limit_trip"]
        trip_text = ("none" if trip is None else
                     f"{trip['kind']} limit at t = {trip['time']:.3f} s, joints "
                     + ", ".join(JOINT_NAMES[j] for j in trip["joints"]))
        position = entry["position_limit_trip"]
        position_text = "none" if position is None else f"t = {position['time']:.3f} s"
        lines.append(f"  saturated {100 * entry['saturated_fraction']:.1f} % of the time; "
                     f"max |u|/u_max {entry['max_abs_u_over_bound']:.3f}; "
                     f"{entry['real_time_factor']:.1f}x real time")
        lines.append(f"  first limit trip: {trip_text}; first position-limit trip: {position_text}; "
                     f"over a velocity limit {100 * entry['velocity_limit_exceeded_fraction']:.1f} % "
                     "of the time")
    return "\n".join(lines)


def plot_fig3(config: Ur10Config, schedule: Schedule, runs: dict[str, Ur10Run],
              path: pathlib.Path) -> pathlib.Path:
    """Fig. 3-style: joint angles (with the plan) and controls u (with bounds) of every response."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(6, 2, figsize=(13, 12), sharex=True, constrained_layout=True)
    plan = schedule.solution
    lower, upper, _ = joint_limits()
    for j in range(6):
        ax_q, ax_u = axes[j]
        ax_q.plot(plan.t, plan.x[:, j], color="0.6", lw=2.5, label="plan (offline optimum)")
        for name, run in runs.items():
            ax_q.plot(run.t, run.x[:, j], color=COLORS.get(name), lw=1.0, label=LABELS.get(name, name))
            # the logger samples u at t_k before the update at t_k: sample k holds u_{k-1}
            ax_u.step(run.t, run.u[:, j], where="pre", color=COLORS.get(name), lw=0.8)
        ax_u.axhline(U_MAX[j], color="tab:red", ls="--", lw=0.8)
        ax_u.axhline(-U_MAX[j], color="tab:red", ls="--", lw=0.8)
        span = np.ptp(plan.x[:, j])
        low, high = plan.x[:, j].min() - 0.5 * span - 0.1, plan.x[:, j].max() + 0.5 * span + 0.1
        ax_q.set_ylim(max(low, lower[j]), min(high, upper[j]))
        ax_q.set_ylabel(f"q{j + 1} [rad]")
        ax_u.set_ylabel(f"u{j + 1} [Nm]")
        for pulse in config.perturbations:
            for ax in (ax_q, ax_u):
                ax.axvspan(pulse.start, pulse.stop, color="tab:red", alpha=0.12, lw=0)
        for end in config.boundaries()[:-1]:
            for ax in (ax_q, ax_u):
                ax.axvline(end, color="0.8", lw=0.6)
    axes[0, 0].legend(fontsize=7, ncol=2, loc="upper right")
    axes[0, 0].set_title("joint angles (grey: plan; shaded: perturbation; lines: sub-task ends)")
    axes[0, 1].set_title("computed-torque control u (dashed: bounds)")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_replay(config: Ur10Config, schedule: Schedule, path: pathlib.Path, *,
                 controller: str = "ci", meshcat=None) -> pathlib.Path:
    """Runs `controller` with a Meshcat visualiser and saves the recording as static HTML."""
    from cofc_drake.visualization.vsa_meshcat import start_meshcat

    if meshcat is None:
        meshcat = start_meshcat()
        meshcat.SetCameraPose([2.0, -2.4, 1.4], [0.0, 0.0, 0.5])
    meshcat.StartRecording(frames_per_second=32.0, set_visualizations_while_recording=False)
    simulate(config, schedule, controller, meshcat=meshcat)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    path.write_text(meshcat.StaticHtml())
    return path


def realtime_cii(config: Ur10Config, schedule: Schedule, deterministic: dict | None,
                 *, progress: bool = False) -> dict:
    """CII paced to wall-clock time, its preparation on a worker thread with a deadline of one
    control period, beside the deterministic CII run when there is one."""
    from cofc_drake.vsa_report import distribution

    realtime_config = dataclasses.replace(config, cii_mode="realtime")
    run = simulate(realtime_config, schedule, "cii", progress=progress, realtime=True)
    summary = summarize(run, realtime_config, schedule)
    status = status_columns(run.status)
    return {"deadline_seconds": config.time_step, "deadline_misses": int(status.deadline_misses[-1]),
            "updates": int(len(run.status) - 1), "update_seconds": distribution(status.solve_time[1:]),
            "preparation_seconds": distribution(run.preparation_seconds),
            "objective": summary["objective"], "terminal_errors": summary["terminal_errors"],
            "wall_seconds": run.wall_seconds, "real_time_factor": config.duration / run.wall_seconds,
            "deterministic": None if deterministic is None else {
                "objective": deterministic["objective"],
                "terminal_errors": deterministic["terminal_errors"]}}


def run_and_report(config: Ur10Config, *, out_dir: pathlib.Path, controllers=DEFAULT_CONTROLLERS,
                   cache: PlanCache | None = None, replay: bool = True, meshcat=None,
                   progress: bool = True, realtime: bool = False) -> dict:
    """Solves or loads the sub-tasks, runs `controllers`, writes DIR/results.json, fig3.png, replay."""
    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = default_cache() if cache is None else cache
    solved = solve_subtasks(config, cache=cache, progress=progress)
    for path in cache.stale:
        print(f"note: ignored the stale cache entry {path}")
    schedule = make_schedule(config, solved)
    runs, summaries = {}, {}
    for name in controllers:
        runs[name] = simulate(config, schedule, name, progress=progress)
        summaries[name] = summarize(runs[name], config, schedule)
    results = results_dict(config, solved, summaries, schedule)
    if realtime:
        results["realtime"] = {"cii": realtime_cii(config, schedule, summaries.get("cii"),
                                                   progress=progress)}
    (out_dir / "results.json").write_text(json.dumps(results, indent=2))
    plot_fig3(config, schedule, runs, out_dir / "fig3.png")
    written = ["results.json", "fig3.png"]
    if meshcat is not None:
        print(f"Meshcat: {meshcat.web_url()} (replaying the CI run there)")
        write_replay(config, schedule, out_dir / "ci_replay.html", meshcat=meshcat)
        written.append("ci_replay.html")
    elif replay:
        write_replay(config, schedule, out_dir / "ci_replay.html")
        written.append("ci_replay.html")
    print(format_table(results, config))
    if realtime:
        rt = results["realtime"]["cii"]
        print(f"CII in real time (1 ms deadline): {rt['deadline_misses']} misses in {rt['updates']} "
              f"updates; preparation median {1e3 * rt['preparation_seconds'].get('median', 0):.1f} ms; "
              f"objective (26) summed {sum(rt['objective']):.4g}; {rt['real_time_factor']:.2f}x real time"
              + ("" if rt["deterministic"] is None else
                 f" (deterministic {sum(rt['deterministic']['objective']):.4g})"))
    trip = results["plan"]["limit_trip"]
    if trip is not None:
        print(f"note: the offline plan itself exceeds the {trip['kind']} limit at t = {trip['time']:.3f} s "
              f"(joints {', '.join(JOINT_NAMES[j] for j in trip['joints'])}), so every response trips it")
    for name, entry in results["solver"].items():
        source = "cache" if entry["from_cache"] else "solved"
        print(f"solver {name}: {entry['status']}, {entry['iterations']} iterations, cost "
              f"{entry['cost']:.6g}, {entry['seconds']:.1f} s ({source})")
    print(f"wrote {out_dir}/" + ", ".join(written))
    return results
