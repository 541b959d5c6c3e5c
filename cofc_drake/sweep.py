"""Monte Carlo robustness sweeps: every controller on the same seeded random perturbations.

A sweep is `runs` independent runs. Run i draws, from ``numpy.random.default_rng([seed, i])``,
the perturbation pulses of the case study (start, duration and amplitude from the
distribution in the sweep configuration) and, for the UR10, the seed of the model
error; every controller then runs on that same draw. The offline solution is made (or
loaded) once by the caller and shipped to the workers with each task.

Records are appended to ``DIR/runs.jsonl`` as runs finish, one JSON object a line with
``run`` and ``seed`` first. Starting the same sweep again reads the file, keeps what is
there and runs only the missing runs; a line that is not a valid record is an error
that names the file and line. Execution goes through any ``concurrent.futures``-style
executor: a local process pool by default, or a Dask cluster's
(``distributed.Client(address).get_executor()``).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import pathlib
import time

import numpy as np
from tqdm.auto import tqdm

from cofc_drake.controllers import status_columns
from cofc_drake.perturbations import Pulse
from cofc_drake.solver import SuccessiveApproximationSolver


@dataclasses.dataclass(frozen=True)
class PulseDistribution:
    """Pulses drawn per run: `count` pulses, each with a uniform start in `start` [s],
    a uniform duration in `duration` [s] and a uniform amplitude in `amplitude`
    (per input of the perturbation port)."""

    count: int = 2
    start: tuple[float, float] = (0.5, 8.0)
    duration: tuple[float, float] = (0.2, 0.6)
    amplitude: tuple[float, float] = (-0.2, 0.2)
    scale: tuple[float, ...] | None = None  # per input, multiplies the drawn amplitude

    def draw(self, rng: np.random.Generator, size: int) -> list[Pulse]:
        scale = np.ones(size) if self.scale is None else np.asarray(self.scale, dtype=float)
        if scale.shape != (size,):
            raise ValueError(f"scale must have {size} entries, got {self.scale!r}")
        pulses = []
        for _ in range(self.count):
            start = float(rng.uniform(*self.start))
            amplitude = scale * rng.uniform(*self.amplitude, size)
            pulses.append(Pulse(start, start + float(rng.uniform(*self.duration)),
                                tuple(float(a) for a in amplitude)))
        return pulses

    @classmethod
    def from_dict(cls, data: dict) -> PulseDistribution:
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown keys in the pulse distribution: {sorted(unknown)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})


def run_seed(seed: int, run: int) -> int:
    """The seed of run `run` of a sweep with `seed`, as recorded."""
    return int(np.random.SeedSequence([seed, run]).generate_state(1)[0])


_PROBLEMS: dict[str, object] = {}  # per worker process: the problem of each configuration


def vsa_run(task: dict) -> dict:
    """One run of the joint's case study (executed on a worker).

    Drake systems do not pickle, so the task carries the configuration and the offline
    solution (arrays), and the worker builds the problem from the configuration once."""
    from cofc_drake.diagrams.vsa_case_study import make_vsa_diagram, simulate_vsa

    start = time.perf_counter()
    config, solution = task["config"], task["solution"]
    key = repr(config)
    if key not in _PROBLEMS:
        _PROBLEMS[key] = config.make_problem()[1]
    problem = _PROBLEMS[key]
    rng = np.random.default_rng(task["seed"])
    pulses = task["distribution"].draw(rng, 1)
    drawn = dataclasses.replace(config, perturbations=tuple(pulses))
    baseline = task["baseline"]
    results = {}
    for name in task["controllers"]:
        log = simulate_vsa(make_vsa_diagram(drawn, controller=name, solution=solution, problem=problem),
                           drawn)
        results[name] = {
            "cost": float(log.cost), "normalized": float(log.cost / baseline),
            "bound_violations": int(np.sum((log.u < config.u_min - 1e-12) | (log.u > config.u_max + 1e-12))),
            "fallbacks": int(np.sum(status_columns(log.status).fallback > 0)),
            "qp_failures": int(np.sum(status_columns(log.status).qp_status[1:] != 0)),
            "final_angle_error": float(abs(log.x[-1, 0])),
            "task_error": float(log.cost / baseline),  # cost (23) over the baseline
        }
    return {"run": task["run"], "seed": task["seed"],
            "draws": {"pulses": [dataclasses.asdict(p) for p in pulses]},
            "controllers": results, "wall_seconds": time.perf_counter() - start}


UR10_PULSES = PulseDistribution(count=2, start=(0.2, 12.0), duration=(0.1, 0.3),
                                amplitude=(-10.0, 10.0), scale=(1.0, 1.0, 1.0, 0.2, 0.2, 0.2))
"""The UR10's default draws: two pulses anywhere in the three cycles, up to the paper's
[10, 10, 10, 2, 2, 2] Nm in either direction."""
_SCHEDULES: dict[str, object] = {}


def ur10_run(task: dict) -> dict:
    """One run of the UR10 experiment: a drawn model error and drawn pulses (on a worker)."""
    from cofc_drake.diagrams.ur10_experiment import (
        SUBTASKS,
        U_MAX,
        make_schedule,
        simulate,
        subtask_problem,
        summarize,
    )

    start = time.perf_counter()
    config = task["config"]
    key = repr(config) + "".join(s.problem_fingerprint for s in task["solutions"].values())
    if key not in _SCHEDULES:
        solved = {}
        for name in SUBTASKS:
            solver = SuccessiveApproximationSolver(subtask_problem(name, config), config.solver_options())
            solved[name] = (solver, task["solutions"][name], True)
        _SCHEDULES[key] = make_schedule(config, solved)
    schedule = _SCHEDULES[key]
    rng = np.random.default_rng(task["seed"])
    pulses = task["distribution"].draw(rng, 6)
    error_seed = int(rng.integers(0, 2**31 - 1))
    drawn = dataclasses.replace(config, perturbations=tuple(pulses), model_error_seed=error_seed)
    baseline = task["baseline"]
    results = {}
    for name in task["controllers"]:
        run_log = simulate(drawn, schedule, name)
        summary = summarize(run_log, drawn, schedule)
        objective = float(sum(summary["objective"]))
        results[name] = {
            "cost": objective, "normalized": objective / baseline,
            "terminal_errors": summary["terminal_errors"],
            "task_error": float(max(summary["terminal_errors"])),
            "bound_violations": int(np.sum(np.abs(run_log.u) > U_MAX * (1 + 1e-12))),
            "fallbacks": summary["fallbacks"],
            "qp_failures": int(np.sum(status_columns(run_log.status).qp_status[1:] != 0)),
            "position_limit_trip": summary["position_limit_trip"],
        }
    return {"run": task["run"], "seed": task["seed"],
            "draws": {"pulses": [dataclasses.asdict(p) for p in pulses], "model_error_seed": error_seed},
            "controllers": results, "wall_seconds": time.perf_counter() - start}


def ur10_tasks(runs: int, seed: int, controllers, distribution: PulseDistribution = UR10_PULSES, *,
               config=None) -> list[dict]:
    """Loads (or solves) the sub-task plans once and makes one task per run."""
    from cofc_drake.diagrams.ur10_experiment import CONTROLLERS, Ur10Config, solve_subtasks
    from cofc_drake.ur10_report import default_cache

    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    config = config or Ur10Config()
    solved = solve_subtasks(config, cache=default_cache())
    solutions = {name: solution for name, (_, solution, _) in solved.items()}
    baseline = config.cycles * sum(s.cost for s in solutions.values())  # the plans' own (26)
    return [{"run": i, "seed": run_seed(seed, i), "config": config, "solutions": solutions,
             "baseline": baseline, "controllers": list(controllers), "distribution": distribution}
            for i in range(runs)]


def read_records(path: pathlib.Path) -> dict[int, dict]:
    """The records of `path` by run; ValueError naming the line for a corrupt one."""
    records: dict[int, dict] = {}
    if not path.exists():
        return records
    with path.open() as stream:
        for number, line in enumerate(stream, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                run = int(record["run"])
                int(record["seed"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
                raise ValueError(f"{path}:{number} is not a sweep record ({error}); "
                                 "remove or repair that line to resume") from error
            if run in records:
                raise ValueError(f"{path}:{number} repeats run {run}")
            records[run] = record
    return records


def run_sweep(tasks: list[dict], out_dir: pathlib.Path, *, executor=None, workers: int = 1,
              progress: bool = True, function=vsa_run, on_record=None) -> dict[int, dict]:
    """Runs the tasks missing from ``out_dir/runs.jsonl`` and appends their records.

    Args:
        tasks: One dict per run with at least ``run`` and ``seed`` (shipped to `function`).
        executor: A concurrent.futures-style executor; default a process pool of `workers`.
        on_record: Called with each record once it is written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "runs.jsonl"
    done = read_records(path)
    for task in tasks:
        if task["run"] in done and done[task["run"]]["seed"] != task["seed"]:
            raise ValueError(f"{path} has run {task['run']} with seed {done[task['run']]['seed']}, "
                             f"this sweep draws it with seed {task['seed']}: another sweep's file")
    todo = [task for task in tasks if task["run"] not in done]
    own = executor is None
    if own:
        executor = concurrent.futures.ProcessPoolExecutor(max_workers=workers)
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="sweep", disable=not progress)
    try:
        futures = {executor.submit(function, task): task["run"] for task in todo}
        with path.open("a") as stream:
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
    record's task error at most `success_threshold`: cost (23) over the baseline on the joint,
    the largest joint error at a sub-task end [rad] on the UR10) and the bound violations
    (must be 0)."""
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


def plot(records: dict[int, dict], path: pathlib.Path) -> pathlib.Path:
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
    ax.set_ylabel("cost (23) / unperturbed baseline")
    ax.set_title(f"{len(records)} runs, the same draws for every controller")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def vsa_tasks(runs: int, seed: int, controllers, distribution: PulseDistribution, *,
              config=None, progress: bool = False) -> list[dict]:
    """Solves the joint's problem once and makes one task per run."""
    from cofc_drake.diagrams.vsa_case_study import (
        CONTROLLERS,
        VsaCaseStudyConfig,
        make_vsa_diagram,
        simulate_vsa,
        solve_vsa,
    )

    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    config = config or VsaCaseStudyConfig()
    problem, solution = solve_vsa(config, progress=progress)
    baseline = simulate_vsa(make_vsa_diagram(config, controller="feedforward", solution=solution,
                                             problem=problem, perturbed=False), config).cost
    return [{"run": i, "seed": run_seed(seed, i), "config": config, "solution": solution,
             "baseline": baseline, "controllers": list(controllers), "distribution": distribution}
            for i in range(runs)]


def load_config(path, case: str) -> tuple[PulseDistribution, dict]:
    """The sweep's configuration file (JSON): the pulse distribution and, for the UR10, the
    model error's distribution (keyword arguments of `ModelError.draw`). Defaults when
    `path` is None; ValueError naming the file for unknown sections or keys."""
    distribution = PulseDistribution() if case == "vsa" else UR10_PULSES
    if path is None:
        return distribution, {}
    data = json.loads(pathlib.Path(path).read_text())
    unknown = set(data) - {"pulses", "model_error"}
    if unknown:
        raise ValueError(f"{path}: unknown sections {sorted(unknown)}; "
                         "expected 'pulses' and (UR10) 'model_error'")
    if "pulses" in data:
        distribution = PulseDistribution.from_dict(data["pulses"])
    model_error = dict(data.get("model_error", {}))
    allowed = {"mass_spread", "payload_mass", "known_friction_fraction"}
    if set(model_error) - allowed:
        raise ValueError(f"{path}: unknown model_error keys {sorted(set(model_error) - allowed)}; "
                         f"expected {sorted(allowed)}")
    if model_error and case != "ur10":
        raise ValueError(f"{path}: a model_error section applies to the UR10 only")
    return distribution, model_error


def run(out_dir: pathlib.Path, *, case: str = "vsa", runs: int = 20, seed: int = 0,
        controllers=("feedforward", "offline_gated_feedback", "ci"), config_file=None,
        scheduler: str | None = None, workers: int = 2, progress: bool = True) -> dict:
    """The ``cofc-drake sweep`` job: tasks, execution (process pool or Dask), summary, plot."""
    if case not in ("vsa", "ur10"):
        raise ValueError(f"case must be 'vsa' or 'ur10', got {case!r}")
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs!r}")
    distribution, model_error = load_config(config_file, case)
    if case == "vsa":
        tasks, function, threshold = vsa_tasks(runs, seed, controllers, distribution,
                                               progress=progress), vsa_run, 5.0
    else:
        from cofc_drake.diagrams.ur10_experiment import Ur10Config

        config = dataclasses.replace(Ur10Config(), **model_error)
        tasks, function, threshold = (ur10_tasks(runs, seed, controllers, distribution, config=config),
                                      ur10_run, 0.1)
    executor = None
    if scheduler is not None:
        from distributed import Client

        executor = Client(scheduler).get_executor()
    records = run_sweep(tasks, out_dir, executor=executor, workers=workers, progress=progress,
                        function=function)
    summary = summarize(records, success_threshold=threshold)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot(records, out_dir / "sweep.png")
    for name, entry in summary.items():
        print(f"{name:<24} median {entry['normalized_median']:.3g}, p90 {entry['normalized_p90']:.3g}, "
              f"success {100 * entry['success_rate']:.0f} %, bound violations {entry['bound_violations']}")
    print(f"wrote {out_dir}/runs.jsonl, summary.json, sweep.png")
    return summary
