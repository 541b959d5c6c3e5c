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
import ctypes
import json
import os
import pathlib
import signal
import sys
import time

import numpy as np
from tqdm.auto import tqdm

from cofc_drake._validation import pool_size
from cofc_drake.experiment import Experiment, save_scenario, scenario_dict
from cofc_drake.files import open_for_appending, save_figure, write_text_atomically
from cofc_drake.jobs.report import write_replay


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


def read_records(path: pathlib.Path, *, runs: int | None = None) -> dict[int, dict]:
    """The records of `path` by run; ValueError naming the line for a corrupt one, a repeated
    run or (with `runs`) a run outside range(runs)."""
    records: dict[int, dict] = {}
    if not path.exists():
        return records
    with path.open() as stream:
        for number, line in enumerate(stream, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                run, seed = record["run"], record["seed"]
                if not (isinstance(run, int) and isinstance(seed, int)) or isinstance(run, bool):
                    raise TypeError(f"run and seed must be integers, got run={run!r}, seed={seed!r}")
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
                raise ValueError(f"{path}:{number} is not a sweep record ({error}); "
                                 "remove or repair that line to resume") from error
            if runs is not None and not 0 <= run < runs:
                raise ValueError(f"{path}:{number} has run {run}, outside this sweep's range(0, {runs})")
            if run in records:
                raise ValueError(f"{path}:{number} repeats run {run}")
            records[run] = record
    return records


def _die_with_parent() -> None:
    """A pool worker's initializer: on Linux the kernel ends the worker when the sweep's process
    dies (else the workers of a killed sweep live on)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class SweepLock:
    """``DIR/.lock`` holding this process's id while a sweep writes DIR; a second sweep on the
    same directory is refused (a lock left by a dead process is taken over)."""

    def __init__(self, out_dir: pathlib.Path):
        self.path = pathlib.Path(out_dir) / ".lock"

    def __enter__(self):
        flags = os.O_CREAT | os.O_EXCL | os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0)
        for _ in range(2):
            try:
                descriptor = os.open(self.path, flags, 0o644)
            except FileExistsError:
                try:
                    owner = int(self.path.read_text().strip() or "0")
                except (OSError, ValueError):
                    owner = 0
                if owner and _alive(owner):
                    raise ValueError(f"{self.path.parent}: another sweep (process {owner}) is writing "
                                     "there; wait for it or choose another --out") from None
                self.path.unlink(missing_ok=True)  # left behind by a process that died
                continue
            with os.fdopen(descriptor, "w") as stream:
                stream.write(str(os.getpid()))
            return self
        raise ValueError(f"{self.path}: could not take the sweep's lock")

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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


def check_manifest(out_dir: pathlib.Path, manifest: dict, *, force_new: bool = False) -> None:
    """Writes ``DIR/manifest.json``, or checks the one there: resuming with another
    configuration is a ValueError naming the keys that differ, unless `force_new`, which
    moves the old records aside (``runs.jsonl.replaced``) and starts afresh."""
    path = out_dir / "manifest.json"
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
            records = out_dir / "runs.jsonl"
            if records.exists():
                records.replace(out_dir / "runs.jsonl.replaced")
    write_text_atomically(path, json.dumps(manifest, indent=2))


def run_sweep(tasks: list[dict], out_dir: pathlib.Path, *, executor=None, workers: int = 1,
              progress: bool = True, function=run_task, on_record=None) -> dict[int, dict]:
    """Runs the tasks missing from ``out_dir/runs.jsonl`` and appends their records.

    Args:
        tasks: One dict per run with at least ``run`` and ``seed`` (shipped to `function`).
        executor: A concurrent.futures-style executor; default a process pool of `workers`,
            no more than the runs to do and the cores (`pool_size`).
        on_record: Called with each record once it is written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "runs.jsonl"
    open_for_appending(path).close()  # refuses a symlink before any record is read or any run starts
    done = read_records(path, runs=max((task["run"] for task in tasks), default=-1) + 1)
    for task in tasks:
        if task["run"] in done and done[task["run"]]["seed"] != task["seed"]:
            raise ValueError(f"{path} has run {task['run']} with seed {done[task['run']]['seed']}, "
                             f"this sweep draws it with seed {task['seed']}: another sweep's file")
    todo = [task for task in tasks if task["run"] not in done]
    own = executor is None
    if own:
        executor = concurrent.futures.ProcessPoolExecutor(max_workers=pool_size(workers, len(todo)),
                                                          initializer=_die_with_parent)
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="sweep", disable=not progress)
    try:
        futures = {executor.submit(function, task): task["run"] for task in todo}
        with open_for_appending(path) as stream:
            for future in concurrent.futures.as_completed(futures):
                record = future.result()
                stream.write(json.dumps(record) + "\n")
                stream.flush()
                done[record["run"]] = record
                bar.update(1)
                if on_record is not None:
                    on_record(record)
    finally:
        bar.close()
        if own:
            executor.shutdown(cancel_futures=True)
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({name for r in records.values() for name in r["controllers"]})
    data = [[r["controllers"][n]["normalized"] for r in records.values() if n in r["controllers"]]
            for n in names]
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2, 4.5), constrained_layout=True)
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{len(records)} runs, the same draws for every controller")
    save_figure(fig, path)
    plt.close(fig)
    return path


def run(out_dir: pathlib.Path, experiment: Experiment, *, runs: int = 20, seed: int = 0, controllers=None,
        scheduler: str | None = None, workers: int = 2, progress: bool = True,
        force_new: bool = False, meshcat=None, security=None) -> dict:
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
        force_new: Start afresh in a directory that holds a sweep of another configuration
            (its records are kept as ``runs.jsonl.replaced``).
        meshcat: After the sweep, replay run 0 (its draw, the sweep's controllers) there,
            and write it as ``replay_run0.html``.

    The directory's lock, manifest and records are checked before any solve.
    """
    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise ValueError(f"runs must be an integer >= 1, got {runs!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got seed={seed!r}")
    if controllers is None:
        controllers = experiment.sweep_controllers or experiment.default_controllers
    controllers = tuple(controllers)
    check_controllers(experiment, controllers)  # before the directory is touched or a plan solved
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with SweepLock(out_dir):
        check_manifest(out_dir, manifest_of(experiment, runs=runs, seed=seed, controllers=controllers),
                       force_new=force_new)
        read_records(out_dir / "runs.jsonl", runs=runs)  # a corrupt file stops the sweep now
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
    summary = summarize(records, success_threshold=experiment.success_threshold)
    write_text_atomically(out_dir / "summary.json", json.dumps(summary, indent=2))
    plot(records, out_dir / "sweep.png", ylabel=experiment.cost_name)
    for name, entry in summary.items():
        print(f"{name:<24} median {entry['normalized_median']:.3g}, p90 {entry['normalized_p90']:.3g}, "
              f"success {100 * entry['success_rate']:.0f} %, bound violations {entry['bound_violations']}")
    print(f"wrote {out_dir}/runs.jsonl, summary.json, sweep.png, scenario.yaml")
    return summary
