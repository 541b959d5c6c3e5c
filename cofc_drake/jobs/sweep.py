"""Monte Carlo robustness sweeps of any `Experiment`: every controller on the same seeded draws.

A sweep is `runs` independent runs. Run i draws, from ``numpy.random.default_rng(seed_i)``
(`run_seed`), what `Experiment.drawn` draws: the perturbation pulses of the scenario's
``sweep`` distribution and, for the UR10, the seed of the model error; every controller
then runs on that same draw. The experiment is solved once by the caller and shipped,
with its solutions, to the workers with each task.

Records are appended to ``DIR/runs.jsonl`` as runs finish, one JSON object a line with
``run`` and ``seed`` first. Starting the same sweep again reads the file, keeps what is
there and runs only the missing runs; a line that is not a valid record is an error
that names the file and line, and so is a run outside the sweep's range. Execution goes
through any ``concurrent.futures``-style executor: a local process pool by default (its
workers end with the sweep's process), one worker in this process, or a Dask cluster's
(``distributed.Client(address).get_executor()``).

``DIR/manifest.json`` records what defines the sweep (`manifest_of`); resuming with
another configuration is refused unless started afresh, and ``DIR/.lock`` keeps a second
sweep out of the same directory (`SweepLock`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import fcntl
import json
import os
import pathlib
import time

import numpy as np
from matplotlib.figure import Figure

from cofc_drake.experiment import Experiment, save_scenario, scenario_dict
from cofc_drake.files import open_for_appending, save_figure, write_text_atomically
from cofc_drake.jobs.report import write_replay
from cofc_drake.limits import require_work
from cofc_drake.pools import process_pool
from cofc_drake.progress import Progress
from cofc_drake.visualization.style import controller_color


class SerialExecutor(concurrent.futures.Executor):
    """Runs each task when it is submitted, in this process (one worker needs no pool, and
    an experiment defined in a script need not be importable by a worker)."""

    def submit(self, fn, /, *args, **kwargs):
        future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:  # delivered through the future, as a pool would
            future.set_exception(error)
        return future


def run_seed(seed: int, run: int) -> int:
    """The seed of run `run` of a sweep with `seed`, as recorded."""
    return int(np.random.SeedSequence([seed, run]).generate_state(1)[0])


_EXPERIMENTS: dict[str, Experiment] = {}  # per worker process: one unpickled copy per experiment


def check_controllers(experiment: Experiment, controllers) -> None:
    """ValueError naming the first of `controllers` the experiment does not have."""
    for name in controllers:
        if name not in experiment.controllers:
            raise ValueError(f"controller must be one of {experiment.controllers}, got {name!r}")


def make_tasks(experiment: Experiment, runs: int, seed: int, controllers) -> list[dict]:
    """One task per run of a solved `experiment` (ValueError naming an unknown controller)."""
    check_controllers(experiment, controllers)
    experiment.baseline_cost()  # computed once here, shipped with the experiment
    return [{"run": i, "seed": run_seed(seed, i), "experiment": experiment, "controllers": list(controllers)}
            for i in range(runs)]


def run_task(task: dict) -> dict:
    """One run (executed on a worker): the draw, then every controller on it.

    Drake systems do not pickle; the experiment ships as its scenario and solutions and
    builds its problems and plan once per worker process (kept by `Experiment.key`)."""
    start = time.perf_counter()
    experiment = _EXPERIMENTS.setdefault(task["experiment"].key(), task["experiment"])
    drawn, draws = experiment.drawn(np.random.default_rng(task["seed"]))
    results = {name: drawn.summary(drawn.simulate(name)) for name in task["controllers"]}
    return {"run": task["run"], "seed": task["seed"], "draws": draws, "controllers": results,
            "wall_seconds": time.perf_counter() - start}


RECORD_FIGURES = ("cost", "normalized", "task_error", "bound_violations", "fallbacks")
"""What each controller's entry in a record holds (`Experiment.summary`)."""


def read_records(path: pathlib.Path, *, runs: int | None = None, controllers=None) -> dict[int, dict]:
    """The records of `path` by run.

    Raises:
        ValueError: naming the file and line, for a line that is not a record, a repeated
            run, (with `runs`) a run outside range(runs), or (with `controllers`) a record
            that lacks one of them or one of its `RECORD_FIGURES`.
    """
    records: dict[int, dict] = {}
    if not path.exists():
        return records
    with path.open() as stream:
        for number, line in enumerate(stream, start=1):
            if not line.strip():
                continue
            where = f"{path}:{number}"
            try:
                record = json.loads(line)
                if not isinstance(record, dict):
                    raise TypeError(f"a {type(record).__name__}, not an object")
                run, seed = record["run"], record["seed"]
                if not (isinstance(run, int) and isinstance(seed, int)) or isinstance(run, bool):
                    raise TypeError(f"run and seed must be integers, got run={run!r}, seed={seed!r}")
            except (json.JSONDecodeError, KeyError, TypeError) as error:
                raise _incomplete(where, error) from error
            if runs is not None and not 0 <= run < runs:
                raise ValueError(f"{where} has run {run}, outside this sweep's range(0, {runs})")
            if run in records:
                raise ValueError(f"{where} repeats run {run}")
            if controllers is not None:
                try:
                    _check_complete(record, controllers)
                except (KeyError, TypeError, ValueError) as error:
                    raise _incomplete(where, error) from error
            records[run] = record
    return records


def _incomplete(where: str, error: Exception) -> ValueError:
    what = f"no {error}" if isinstance(error, KeyError) else str(error)
    return ValueError(f"{where} is not a complete sweep record ({what}); "
                      "remove or repair that line to resume")


def _check_complete(record: dict, controllers) -> None:
    results = record["controllers"]
    if not isinstance(results, dict):
        raise TypeError(f"controllers is a {type(results).__name__}, not an object")
    for name in controllers:
        if name not in results:
            raise ValueError(f"controller {name!r} is missing")
        entry = results[name]
        for figure in RECORD_FIGURES:
            value = entry.get(figure) if isinstance(entry, dict) else None
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name}.{figure} is {value!r}, not a number")


class SweepLock:
    """An exclusive lock on ``DIR/.lock`` while a sweep writes DIR: a second sweep on the same
    directory is refused, naming the process that holds it.

    The lock is the kernel's (``flock``), taken in one step on the file: a sweep that is
    paused or killed anywhere cannot leave a half-made lock, a dead process holds none, and a
    process id written there and since reused by another program cannot block a resume.
    The holder's id is written into the file only to name it in the refusal.
    """

    def __init__(self, out_dir: pathlib.Path):
        self.path = pathlib.Path(out_dir) / ".lock"
        self._descriptor: int | None = None

    def __enter__(self):
        for _ in range(8):
            descriptor = self._open()
            try:
                fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(descriptor, 64, 0).decode(errors="replace").strip() or "unknown"
                os.close(descriptor)
                raise ValueError(f"{self.path.parent}: another sweep (process {holder}) is writing "
                                 "there; wait for it or choose another --out") from None
            try:
                same_file = os.fstat(descriptor).st_ino == os.stat(self.path, follow_symlinks=False).st_ino
            except FileNotFoundError:
                same_file = False
            if not same_file:  # the previous holder removed the file after we opened it: again
                os.close(descriptor)
                continue
            os.ftruncate(descriptor, 0)
            os.pwrite(descriptor, str(os.getpid()).encode(), 0)
            self._descriptor = descriptor
            return self
        raise ValueError(f"{self.path}: could not take the sweep's lock (the file keeps being replaced)")

    def _open(self) -> int:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as error:
            if self.path.is_symlink():
                raise ValueError(f"{self.path} is a symbolic link, which a sweep does not lock "
                                 "through; remove it") from error
            raise OSError(f"cannot open the sweep's lock {self.path}: {error.strerror or error}") from error

    def __exit__(self, *exc):
        if self._descriptor is not None:
            self.path.unlink(missing_ok=True)  # while still held: the next sweep opens a new file
            os.close(self._descriptor)
            self._descriptor = None


def manifest_of(experiment: Experiment, *, runs: int, seed: int, controllers) -> dict:
    """What defines a sweep: the experiment, its scenario and problems, runs, seed, controllers."""
    return {"experiment": experiment.name, "scenario": scenario_dict(experiment.scenario),
            "fingerprints": {name: p.fingerprint() for name, p in experiment.problems().items()},
            "runs": int(runs), "seed": int(seed), "controllers": list(controllers)}


def _differences(old, new, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        keys = sorted(set(old) | set(new))
        return [d for key in keys for d in _differences(old.get(key), new.get(key), f"{prefix}{key}.")]
    return [] if old == new else [prefix.rstrip(".")]


def check_manifest(out_dir: pathlib.Path, manifest: dict, *, force_new: bool = False,
                   adopt: bool = False) -> None:
    """Writes ``DIR/manifest.json``, or checks the one there.

    Resuming with another configuration is a ValueError naming the keys that differ, and
    records without a manifest (whose configuration nothing records) are refused too,
    unless `adopt` says they are this sweep's. `force_new` starts afresh instead: the old
    records and manifest are kept as the next free generation, ``runs.jsonl.replaced.N`` and
    ``manifest.json.replaced.N`` (N = 1, 2, ...), so no earlier set is ever overwritten.
    """
    path = out_dir / "manifest.json"
    records = out_dir / "runs.jsonl"
    has_records = records.exists() and records.stat().st_size > 0
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not a sweep manifest ({error})") from error
        differing = _differences(old, manifest)
        if differing and not force_new:
            raise ValueError(f"{out_dir} holds a sweep of another configuration ({', '.join(differing)} "
                             "differ); use another --out, or --force-new to start it afresh")
        if differing:
            keep_generation(out_dir)
    elif has_records and force_new:
        keep_generation(out_dir)
    elif has_records and not adopt:
        raise ValueError(f"{records} has records but {out_dir} has no manifest.json to say which sweep "
                         "made them; use another --out, --force-new to start afresh (keeping them), or "
                         "--adopt-records if they are this sweep's")
    write_text_atomically(path, json.dumps(manifest, indent=2))


def keep_generation(out_dir: pathlib.Path) -> int:
    """Moves ``runs.jsonl`` and ``manifest.json`` of `out_dir` to the first generation N free
    for both (``*.replaced.N``) and returns N."""
    names = ("runs.jsonl", "manifest.json")
    generation = 1
    while any((out_dir / f"{name}.replaced.{generation}").exists() for name in names):
        generation += 1
    for name in names:
        if (out_dir / name).exists():
            (out_dir / name).replace(out_dir / f"{name}.replaced.{generation}")
    return generation


def run_sweep(tasks: list[dict], out_dir: pathlib.Path, *, executor=None, workers: int = 1,
              progress: bool = True, function=run_task, on_record=None) -> dict[int, dict]:
    """Runs the tasks missing from ``out_dir/runs.jsonl`` and appends their records.

    Args:
        tasks: One dict per run with at least ``run`` and ``seed`` (shipped to `function`).
        executor: A concurrent.futures-style executor; default a `process_pool` of `workers`,
            no more than the runs to do and the cores, which a Ctrl-C ends at once.
        on_record: Called with each record once it is written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "runs.jsonl"
    open_for_appending(path).close()  # refuses a symlink before any record is read or any run starts
    wanted = tasks[0].get("controllers") if tasks else None
    done = read_records(path, runs=max((task["run"] for task in tasks), default=-1) + 1, controllers=wanted)
    for task in tasks:
        if task["run"] in done and done[task["run"]]["seed"] != task["seed"]:
            raise ValueError(f"{path} has run {task['run']} with seed {done[task['run']]['seed']}, "
                             f"this sweep draws it with seed {task['seed']}: another sweep's file")
    todo = [task for task in tasks if task["run"] not in done]
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(process_pool(workers, len(todo)))  # ended at once by Ctrl-C
        bar = stack.enter_context(Progress(len(tasks), initial=len(tasks) - len(todo), title="sweep",
                                           enabled=progress, unit="run"))
        futures = {executor.submit(function, task): task["run"] for task in todo}
        stream = stack.enter_context(open_for_appending(path))
        for future in concurrent.futures.as_completed(futures):
            record = future.result()
            stream.write(json.dumps(record) + "\n")
            stream.flush()
            done[record["run"]] = record
            bar.update(1)
            if on_record is not None:
                on_record(record)
    return done


def summarize(records: dict[int, dict], *, success_threshold: float = 5.0) -> dict:
    """Per controller: median and 90th percentile of the normalised cost, success rate (the
    record's task error at most `success_threshold`; the experiment says what its task
    error is, e.g. cost (23) over the baseline on the joint, the largest joint error at a
    sub-task end [rad] on the UR10) and the bound violations (must be 0)."""
    names = sorted({name for r in records.values() for name in r["controllers"]})
    summary = {}
    for name in names:
        entries = [r["controllers"][name] for r in records.values() if name in r["controllers"]]
        normalized = np.array([e["normalized"] for e in entries])
        summary[name] = {
            "runs": len(entries),
            "normalized_median": float(np.median(normalized)),
            "normalized_p90": float(np.percentile(normalized, 90)),
            "success_rate": float(np.mean([e["task_error"] <= success_threshold for e in entries])),
            "success_threshold": success_threshold,
            "bound_violations": int(sum(e["bound_violations"] for e in entries)),
            "fallbacks": int(sum(e["fallbacks"] for e in entries)),
        }
    return summary


def plot(records: dict[int, dict], path: pathlib.Path, *, ylabel: str = "normalised cost") -> pathlib.Path:
    names = sorted({name for r in records.values() for name in r["controllers"]})
    data = [[r["controllers"][n]["normalized"] for r in records.values() if n in r["controllers"]]
            for n in names]
    fig = Figure(figsize=(1.6 * len(names) + 2, 4.5), constrained_layout=True)  # no pyplot: no global state
    ax = fig.subplots()
    boxes = ax.boxplot(data, showfliers=True, patch_artist=True)
    for i, (name, box) in enumerate(zip(names, boxes["boxes"], strict=True)):  # the replay's colours
        box.set_facecolor((*controller_color(name, i), 0.5))
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{len(records)} runs, the same draws for every controller")
    save_figure(fig, path)
    return path


def run(out_dir: pathlib.Path, experiment: Experiment, *, runs: int = 20, seed: int = 0, controllers=None,
        scheduler: str | None = None, workers: int = 2, progress: bool = True,
        force_new: bool = False, adopt_records: bool = False, meshcat=None, security=None) -> dict:
    """The ``cofc-drake sweep`` job: solve, tasks, execution (process pool or Dask), summary, plot.

    Args:
        out_dir: Where ``runs.jsonl``, ``summary.json``, ``sweep.png`` and ``scenario.yaml`` go.
        experiment: What to sweep (its scenario's ``sweep`` distribution is drawn from).
        runs: Number of runs (>= 1).
        seed: The sweep's seed; run i uses `run_seed(seed, i)`.
        controllers: Registry names (default: the experiment's `sweep_controllers`).
        scheduler: A Dask scheduler address (default: a local process pool of `workers`;
            one worker runs the tasks in this process).
        security: The Dask `distributed.Security` to connect to `scheduler` with (e.g. a
            TLS `LocalCluster`'s own ``cluster.security``); the client is closed at the end.
        force_new: Start afresh in a directory that holds a sweep of another configuration,
            or records without a manifest (they are kept as the next generation,
            ``runs.jsonl.replaced.N``, see `check_manifest`).
        adopt_records: Resume from records that have no ``manifest.json`` (they must still be
            complete and drawn with this sweep's seeds).
        meshcat: After the sweep, replay run 0 (its draw, the sweep's controllers) there,
            and write it as ``replay_run0.html``.

    The directory's lock, manifest and records are checked before any solve.
    """
    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise ValueError(f"runs must be an integer >= 1, got {runs!r}")
    require_work("runs", runs)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got seed={seed!r}")
    if controllers is None:
        controllers = experiment.case.sweep_controllers or experiment.case.default_controllers
    controllers = tuple(controllers)
    check_controllers(experiment, controllers)  # before the directory is touched or a plan solved
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with SweepLock(out_dir):
        manifest = manifest_of(experiment, runs=runs, seed=seed, controllers=controllers)
        known = (out_dir / "manifest.json").exists()
        if known or force_new:  # another configuration is named first (or kept aside)
            check_manifest(out_dir, manifest, force_new=force_new)
        read_records(out_dir / "runs.jsonl", runs=runs, controllers=controllers)  # corrupt: stop now
        if not (known or force_new):  # records nothing describes are refused unless adopted
            check_manifest(out_dir, manifest, adopt=adopt_records)
        save_scenario(experiment.scenario, out_dir / "scenario.yaml")
        summary = _run_locked(out_dir, experiment, runs=runs, seed=seed, controllers=controllers,
                              scheduler=scheduler, workers=workers, progress=progress, security=security)
        if meshcat is not None:
            drawn, _ = experiment.drawn(np.random.default_rng(run_seed(seed, 0)))
            logs = {name: drawn.simulate(name) for name in controllers}
            write_replay(drawn, out_dir / "replay_run0.html", logs=logs, meshcat=meshcat)
        return summary


def _run_locked(out_dir, experiment, *, runs, seed, controllers, scheduler, workers, progress,
                security=None) -> dict:
    if not experiment.solved:
        experiment.solve(progress=progress, check=False)
    tasks = make_tasks(experiment, runs, seed, controllers)
    if scheduler is None:
        records = run_sweep(tasks, out_dir, executor=SerialExecutor() if workers == 1 else None,
                            workers=workers, progress=progress)
    else:
        from distributed import Client  # optional: the "cluster" extra

        with Client(scheduler, security=security) as client:  # closed with the sweep
            records = run_sweep(tasks, out_dir, executor=client.get_executor(), progress=progress)
    summary = summarize(records, success_threshold=experiment.case.success_threshold)
    write_text_atomically(out_dir / "summary.json", json.dumps(summary, indent=2))
    plot(records, out_dir / "sweep.png", ylabel=experiment.case.cost_name)
    for name, entry in summary.items():
        print(f"{name:<24} median {entry['normalized_median']:.3g}, p90 {entry['normalized_p90']:.3g}, "
              f"success {100 * entry['success_rate']:.0f} %, bound violations {entry['bound_violations']}")
    print(f"wrote {out_dir}/runs.jsonl, summary.json, sweep.png, scenario.yaml")
    return summary
