"""The report of any `Experiment` (``cofc-drake vsa``, ``cofc-drake ur10``): solve, run, write.

In the output directory: ``results.json`` (``problem``: the scenario; ``solver``;
``plan``; ``responses``: every run's summary; ``realtime`` when asked), the
experiment's figure, ``scenario.yaml`` (the scenario that ran, loadable with
``--scenario``), the experiment's offline files (the joint's ``solution.npz``) and
``replay.html`` (a Meshcat recording of the runs side by side, the plan as a ghost).
Every file is written atomically (`cofc_drake.files`); the previous run's files go
first, so an interrupted run leaves only its own, and the results of another
configuration are kept unless ``overwrite``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib

import numpy as np

from cofc_drake.experiment import Experiment, RunLog, save_scenario, scenario_dict
from cofc_drake.files import write_text_atomically
from cofc_drake.visualization.playback import (
    FRAMES_PER_SECOND,
    legend_text,
    page_with_legend,
    record_playback,
)
from cofc_drake.visualization.vsa_meshcat import start_meshcat


def distribution(seconds) -> dict:
    """Median, 90th and 99th percentile and maximum of a list of durations [s]."""
    values = np.asarray(seconds, dtype=float)
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "median": float(np.median(values)),
            "p90": float(np.percentile(values, 90)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


def write_replay(experiment: Experiment, path: pathlib.Path, *, logs: dict[str, RunLog] | None = None,
                 meshcat=None) -> pathlib.Path:
    """Writes a self-contained Meshcat replay of the experiment's `replay_controllers` (those
    in `logs`, or simulated here when `logs` is None) side by side, with the plan as a
    ghost, the perturbations marked, a legend and a label over each model
    (`Experiment.make_playback`); a fresh Meshcat on 127.0.0.1 unless `meshcat` (a live
    one, whose legend is then printed: its page has no legend box). The page opens paused
    at a time its address names: ``replay.html#t=1.2``."""
    names = [n for n in experiment.case.replay_controllers if logs is None or n in logs] or (
        [next(iter(logs))] if logs else [experiment.case.replay_controllers[0]])
    live = meshcat is not None
    if not live:  # only to record the file: no live view, nothing to announce
        meshcat = start_meshcat(announce=False)
    if logs is None:
        logs = {name: experiment.simulate(name) for name in names}
    playback = experiment.case.make_playback(experiment, meshcat, {name: logs[name] for name in names})
    if playback is None:  # an experiment without one: re-run the first with its own drawing
        camera = experiment.case.replay_camera(experiment)
        if camera is not None:
            meshcat.SetCameraPose(*camera)
        meshcat.StartRecording(frames_per_second=FRAMES_PER_SECOND, set_visualizations_while_recording=False)
        experiment.simulate(names[0], meshcat=meshcat)
        meshcat.StopRecording()
        meshcat.PublishRecording()
        page = page_with_legend(meshcat.StaticHtml(), [])
    else:
        if live:
            print(f"Meshcat {meshcat.web_url()} replays {experiment.name}, {legend_text(playback.legend)}")
        record_playback(meshcat, playback)
        page = page_with_legend(meshcat.StaticHtml(), playback.legend, playback.labels)
    write_text_atomically(path, page)
    return path


def realtime_cii(experiment: Experiment, deterministic: dict | None, *, progress: bool = False) -> dict:
    """CII paced to wall-clock time, its preparation on worker threads with a deadline of
    one control period (a late preparation is a miss; the update then uses the previous
    plan), beside the deterministic CII run when there is one."""
    options = dataclasses.replace(experiment.run.controllers, cii_mode="realtime")
    paced = experiment.replace(controllers=options)
    log = paced.simulate("cii", realtime=True, progress=progress)
    return {"deadline_seconds": experiment.problem.time_step,
            "deadline_misses": int(log.fields.deadline_misses[-1]),
            "updates": int(len(log.status) - 1),
            "update_seconds": distribution(log.update_seconds),
            "preparation_seconds": distribution(log.preparation_seconds),
            "summary": paced.summary(log), "wall_seconds": log.wall_seconds,
            "real_time_factor": paced.duration / log.wall_seconds,
            "deterministic": deterministic}


def default_out_dir(experiment: Experiment, root: str | pathlib.Path = "out") -> pathlib.Path:
    """Where a report goes when no folder is named: ROOT/<case> for the case's default
    scenario, ROOT/<case>-<8 hex digits of the scenario> for any other, so that runs of
    different configurations never meet in one folder."""
    scenario = scenario_dict(experiment.scenario)
    if scenario == scenario_dict(experiment.case.scenario_type()):
        return pathlib.Path(root) / experiment.name
    digest = hashlib.sha256(json.dumps(scenario, sort_keys=True).encode()).hexdigest()[:8]
    return pathlib.Path(root) / f"{experiment.name}-{digest}"


def _changed_keys(old, new, prefix: str = "") -> list[str]:
    """The dotted keys (``run.solver.max_iterations``) at which two nested mappings differ."""
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return [] if old == new else [prefix or "(all)"]
    return [changed for key in sorted(set(old) | set(new), key=str)
            for changed in _changed_keys(old.get(key), new.get(key), f"{prefix}{key}" if not prefix
                                         else f"{prefix}.{key}")]


def _differences(path: pathlib.Path, name: str, problem: dict) -> list[str]:
    """The scenario keys (dotted) in which the results at `path` differ from `problem`
    (["results.json"] when the file is not a report of experiment `name`)."""
    try:
        old = json.loads(path.read_text())
        old_problem = old["problem"] if old.get("experiment") == name else None
    except (OSError, ValueError, KeyError, AttributeError):
        old_problem = None
    if not isinstance(old_problem, dict):
        return [path.name]
    return _changed_keys(old_problem, problem)


def run_and_report(experiment: Experiment, *, out_dir: pathlib.Path, controllers=None,
                   check: bool = True, cache=None, replay: bool = True, meshcat=None,
                   progress: bool = True, realtime: bool = False, overwrite: bool = False) -> dict:
    """Solves (or loads), runs `controllers` (default: the experiment's), prints the table and
    writes DIR/results.json, the figure, scenario.yaml and the replay.

    Args:
        experiment: What to run.
        out_dir: The output directory (made if missing).
        controllers: Registry names of the responses (default `default_controllers`).
        check: Ask the experiment for its independent check of the offline solve.
        cache: A `PlanCache` for experiments that keep their plans in one.
        replay: Write ``replay.html`` (`write_replay`).
        meshcat: Replay in this live Meshcat instead of a fresh one.
        realtime: Also run CII paced to wall-clock time (``"realtime"`` in the results).
        overwrite: Replace the results of another configuration in `out_dir` (default:
            refuse, naming the scenario keys that differ).

    Raises:
        ValueError: naming an unknown controller or another configuration's results, before
            any work; OSError naming the path when `out_dir` cannot be written.
    """
    controllers = tuple(experiment.case.default_controllers if controllers is None else controllers)
    for name in controllers:
        if name not in experiment.controllers:
            raise ValueError(f"controller must be one of {experiment.controllers}, got {name!r}")
    # the problems first: a bad scenario value is reported before the directory is made
    problem = {**scenario_dict(experiment.scenario),
               "fingerprints": {name: p.fingerprint() for name, p in experiment.problems().items()}}
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    previous = out_dir / "results.json"
    if previous.exists():
        differing = _differences(previous, experiment.name, problem)
        if differing and not overwrite:
            raise ValueError(f"{out_dir} holds the results of another configuration ({', '.join(differing)} "
                             "differ); use another --out, or --overwrite")
    # a run interrupted at any point leaves only its own files: the previous run's go first
    for name in ("results.json", experiment.case.figure_name, "replay.html", *experiment.case.offline_files):
        (out_dir / name).unlink(missing_ok=True)
    save_scenario(experiment.scenario, out_dir / "scenario.yaml")
    solver = experiment.solve(progress=progress, check=check, cache=cache)
    written = ["scenario.yaml"]
    logs = {name: experiment.simulate(name, progress=progress) for name in controllers}
    logs.update(experiment.case.extra_responses(experiment, progress=progress))
    results = {"experiment": experiment.name, "task_error_measures": experiment.case.task_error_name,
               "problem": problem,
               "solver": solver, "plan": experiment.case.plan_summary(experiment),
               "responses": {name: {**experiment.summary(log), "wall_seconds": log.wall_seconds}
                             for name, log in logs.items()}}
    if realtime:
        results["realtime"] = {"cii": realtime_cii(experiment, results["responses"].get("cii"),
                                                   progress=progress)}
    write_text_atomically(out_dir / "results.json", json.dumps(results, indent=2))
    experiment.case.plot(experiment, logs, out_dir / experiment.case.figure_name)
    written += ["results.json", experiment.case.figure_name,
                *experiment.case.save_offline(experiment, out_dir)]
    if meshcat is not None or replay:
        write_replay(experiment, out_dir / "replay.html", logs=logs, meshcat=meshcat)
        written.append("replay.html")
    print(experiment.case.format_table(experiment, results))
    if realtime:
        rt = results["realtime"]["cii"]
        deterministic = rt["deterministic"]
        print(f"CII in real time ({1e3 * rt['deadline_seconds']:g} ms deadline): {rt['deadline_misses']} "
              f"misses in {rt['updates']} updates; preparation median "
              f"{1e3 * rt['preparation_seconds'].get('median', 0.0):.1f} ms, p99 "
              f"{1e3 * rt['preparation_seconds'].get('p99', 0.0):.1f} ms; cost / baseline "
              f"{rt['summary']['normalized']:.4g}"
              + ("" if deterministic is None else f" (deterministic {deterministic['normalized']:.4g})")
              + f"; {rt['real_time_factor']:.2f}x real time")
    description = experiment.case.describe_solve(experiment, solver)
    if description:
        print(description)
    print(f"wrote {out_dir}/" + ", ".join(written))
    return results
