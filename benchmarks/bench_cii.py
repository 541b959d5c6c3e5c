"""CII in real time: how long a window keeps up with the control period. Prints and writes
JSON; not a test.

    python benchmarks/bench_cii.py [--out benchmarks/results/cii.json] [--quick] [--case vsa|ur10|both]
                                   [--fifo [PRIORITY]] [--runs N [--windows K ...]]
                                   [--beside-busy-core [--windows K ...]]
                                   [--period-parts [--windows K ...]]
                                   [--hand-over [--windows K ...]]

Real-time mode (`UpdatedConstrainedFeedbackController(mode="realtime")`): the simulator
is paced to the wall clock, the preparation runs on the controller's worker threads and
must finish within one control period, else the update uses the previous plan and
counts a deadline miss. Measured here:

1. The case study (Fig. 2, 10 ms, 1000 knots) at the full horizon and at capped windows:
   deadline misses, update and preparation p50/p99, and the run's cost beside the
   deterministic CII's (the cost of being late).
2. The UR10 (Fig. 3, 1 ms) A -> B -> A once, windows of growing length: the same figures,
   and the largest window with no miss.
3. Both with Jacobian reuse (``jacobian_reuse=5``, beyond the paper) beside exact CII:
   the preparation time it saves and its closed-loop cost against exact CII's in
   deterministic mode (the same run without a clock, so only the method differs).
4. Both preparation workers, a thread and a forked process (``cii_worker``).
5. With ``--runs N`` instead: the UR10's exact CII, N real-time runs per window and
   worker, the misses of every run and the largest window that misses at most 1
   deadline per 1000 steps in all of them (key ``ur10_runs``), with each run's start (UTC)
   and the machine's 1-minute load then.

6. With ``--beside-busy-core`` instead: the UR10's preparation (the compiled call alone, in
   this process pinned to one core) with the other cores idle, then with a busy loop on
   each of them, then idle again (key ``ur10_beside_busy_core``): whether the machine's
   cores slow each other down, as in a real-time run the simulation of the plant (on the
   other core for about half of every period) would the preparation. Then idle again with
   the core asleep for 0.5 and 2 ms before each call, as a worker thread sleeps between
   requests: what a core's sleep costs the next call.

7. With ``--period-parts`` instead: the UR10's exact CII in real time, per window, where
   each control period of the simulation's thread goes (key ``ur10_period_parts``): the
   feedback event (and within it collecting the preparation it uses: the wait for it and
   taking its plan), the preparation
   event (making the job and handing it to the worker), and the rest (the plant's
   simulation, Drake's own work, the pacing); the chain feedback -> preparation event ->
   worker -> next feedback has to fit one period for the run to keep real time.

8. With ``--hand-over`` instead: per window, what handing CII's compiled job to each
   compiled worker and taking its results back costs the thread that posts it, outside
   any simulation (key ``ur10_hand_over``; median of 200 jobs, [us]): `submit` (the
   process worker's copies its inputs into the shared mapping) and, once the job is done,
   `result` with building the plan (the process worker's copies the results out). Beside
   them, pickling the same request and its reply, both ways, as the process worker does
   for a job that is not compiled. The posting thread is pinned to the second core and
   the workers' first threads wait on the first, so that a worker's start does not
   preempt it.

Preparation times are also measured offline (the policy's `prepare` alone, median over
40 steps of the least of 3 runs), which is what the window can afford before the thread and the simulation
share the interpreter. In the runs, a preparation's time is its compiled call's (from
its signal, `cofc_drake.kernels.signals`) where it is one, else the worker's call of
`prepare`.

The real-time controllers' preparation threads run under SCHED_FIFO where the process may
ask for it (`cofc_drake.controllers.thread_worker`); each run's ``scheduler`` says what they
got. ``--fifo`` runs the whole process, the simulation too, under the real-time scheduling
policy SCHED_FIFO (what a controller on a real robot's computer runs under; it needs the
permission to), the preparation threads one priority above it; the
JSON keeps such a run beside the default one (keys ``vsa_fifo``, ``ur10_fifo``), and a run
whose threads could not get SCHED_FIFO (no permission) beside both (keys ending
``_default_policy_threads``). On the
project's shared VM the kernel's memory-access monitor (``kdamond``) holds one core or
the other for 1-4 ms every half second; the controller's two preparation threads, one
per core, keep that from delaying a preparation, and what misses remain follow the
machine's speed at the time of the run (see docs/comparisons.md).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import pathlib
import pickle
import statistics
import subprocess
import sys
import time

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.controllers.base import PolicyController
from cofc_drake.controllers.process_worker import ProcessPreparer
from cofc_drake.controllers.thread_worker import CompiledPreparer, ThreadPreparer, above_caller
from cofc_drake.controllers.updated import UpdatedConstrainedFeedbackPolicy
from cofc_drake.diagrams.ur10_experiment import Ur10Case, Ur10Scenario
from cofc_drake.diagrams.vsa_case_study import VsaCase, VsaScenario
from cofc_drake.experiment import Experiment


def preparation_ms(problem, solution, window, reuse, steps=40, repeats=3) -> float:
    """Wall time of one preparation [ms], the policy alone, off the plan by 1e-3: per step
    the least of `repeats` runs from the same memory (what the arithmetic costs, without
    the machine's hiccups), the median over `steps` steps."""
    policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=window,
                                              jacobian_reuse=reuse)
    memory, times = policy.initial_memory(), []
    for k in range(steps):
        local = k - memory.plan.start_knot
        state, applied = memory.plan.x[local] + 1e-3, memory.plan.u[local]
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            prepared = policy.prepare(k, state, applied, memory)
            best = min(best, time.perf_counter() - start)
        memory = prepared
        times.append(best)
    return 1e3 * statistics.median(times)


def run(experiment, window, reuse, *, realtime: bool, worker: str = "thread") -> dict:
    options = dataclasses.replace(experiment.run.controllers, cii_horizon_knots=window or 0,
                                  cii_jacobian_reuse=reuse, cii_worker=worker,
                                  cii_mode="realtime" if realtime else "deterministic")
    paced = experiment.replace(controllers=options)
    started, load = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()), os.getloadavg()[0]
    log = paced.simulate("cii", realtime=realtime)
    out = {"cost": float(paced.summary(log)["cost"]), "fallbacks": int(log.fallbacks),
           "started_utc": started, "load_1min": load}
    if realtime:
        updates = log.update_seconds * 1e3
        preparations = log.preparation_seconds[log.preparation_seconds > 0] * 1e3
        some = preparations.size > 0
        out.update({"deadline_misses": int(log.fields.deadline_misses[-1]), "updates": int(len(updates)),
                    "update_ms_p50": float(np.median(updates)),
                    "update_ms_p99": float(np.percentile(updates, 99)),
                    "preparation_ms_p50": float(np.median(preparations)) if some else None,
                    "preparation_ms_p99": float(np.percentile(preparations, 99)) if some else None,
                    "real_time_factor": paced.duration / log.wall_seconds})
    return out


def sweep(label, experiment, windows, period_ms, *, reuses=(1, 5), workers=("thread", "process")) -> dict:
    """Windows in increasing length; a (reuse, worker) pair stops after two windows in a
    row that lose the clock (more than 10 % of the deadlines missed, or below 0.95x real
    time): longer ones only lose it more."""
    problem, solution = experiment.problem, experiment.solution
    rows, largest, stopped, losing = [], {}, set(), {}
    for window in windows:
        knots = window or problem.num_knots
        for reuse in reuses:
            active = [w for w in workers if (reuse, w) not in stopped]
            if not active:
                continue
            row = {"window_knots": knots, "jacobian_reuse": reuse,
                   "preparation_ms_alone": preparation_ms(problem, solution, window, reuse),
                   "deterministic": run(experiment, window, reuse, realtime=False), "realtime": {}}
            for worker in active:
                rt = row["realtime"][worker] = run(experiment, window, reuse, realtime=True, worker=worker)
                print(f"[{label}] window {knots:5d}, reuse {reuse}, {worker:7s}: preparation alone "
                      f"{row['preparation_ms_alone']:.2f} ms (period {period_ms:g} ms); real time: "
                      f"{rt['deadline_misses']} misses of {rt['updates']}, "
                      f"update p99 {rt['update_ms_p99']:.2f} ms, {rt['real_time_factor']:.2f}x real time, "
                      f"cost {rt['cost']:.6g} (deterministic {row['deterministic']['cost']:.6g})", flush=True)
                key = f"reuse {reuse}, {worker}"
                if rt["deadline_misses"] == 0:
                    largest[key] = knots
                lost = rt["deadline_misses"] > 0.1 * rt["updates"] or rt["real_time_factor"] < 0.95
                losing[key] = losing.get(key, 0) + 1 if lost else 0
                if losing[key] >= 2:
                    stopped.add((reuse, worker))
            rows.append(row)
    return {"period_ms": period_ms, "rows": rows,
            "largest_window_without_misses": {k: largest.get(k, 0) for k in
                                              (f"reuse {r}, {w}" for r in reuses for w in workers)}}


def repeated(label, experiment, windows, runs: int, *, workers=("thread", "process")) -> dict:
    """Exact CII (no Jacobian reuse) in real time, `runs` runs per window and worker:
    the misses of every run, and per worker the largest window whose every run missed at
    most 1 deadline per 1000 steps. A worker stops after two windows in a row lose the
    clock in some run (more than 10 % missed)."""
    rows, largest, losing = [], {w: 0 for w in workers}, {w: 0 for w in workers}
    for window in windows:
        for worker in workers:
            if losing[worker] >= 2:
                continue
            outcomes = [run(experiment, window, 1, realtime=True, worker=worker) for _ in range(runs)]
            misses = [o["deadline_misses"] for o in outcomes]
            updates = outcomes[0]["updates"]
            row = {"window_knots": window, "worker": worker, "updates": updates, "misses": misses,
                   "worst_per_1000": 1e3 * max(misses) / updates,
                   "preparation_ms_p50": [o["preparation_ms_p50"] for o in outcomes],
                   "update_ms_p99": [o["update_ms_p99"] for o in outcomes],
                   "real_time_factors": [o["real_time_factor"] for o in outcomes],
                   "started_utc": [o["started_utc"] for o in outcomes],
                   "load_1min": [o["load_1min"] for o in outcomes]}
            rows.append(row)
            print(f"[{label}] window {window:4d}, {worker:7s}: misses per run {misses} of {updates} "
                  f"(worst {row['worst_per_1000']:.2f} per 1000), preparation p50 "
                  f"{statistics.median(row['preparation_ms_p50']):.2f} ms, load {min(row['load_1min']):.1f}-"
                  f"{max(row['load_1min']):.1f}", flush=True)
            if max(misses) <= updates / 1000:
                largest[worker] = max(largest[worker], window)
            losing[worker] = losing[worker] + 1 if max(misses) > 0.1 * updates else 0
    return {"runs": runs, "rows": rows, "largest_window_at_most_1_per_1000_in_every_run": largest}


AFTER_SLEEPS_MS = (0.5, 2.0)
"""How long `beside_busy_core` lets its core sleep before each call, in its last rows [ms]."""


def beside_busy_core(experiment, windows, *, steps: int = 2000) -> dict:
    """Per window the compiled preparation's wall time [ms] (p10, p50, p90 of `steps` calls,
    one knot's plan prepared again and again) in this process pinned to its first core: the
    other cores idle, each running a busy loop, then idle again; last, idle with the core
    asleep for each of `AFTER_SLEEPS_MS` before every call (a worker's wait for the next
    request)."""
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit("--beside-busy-core needs two cores")
    os.sched_setaffinity(0, {cores[0]})
    problem, solution = experiment.problem, experiment.solution
    rows = []
    try:
        for window in windows:
            policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=window)
            memory = policy.initial_memory()
            request = (policy, memory.plan.x[0] + 1e-3, memory.plan.u[0], memory)
            prepared_ms(*request, steps)  # warm
            row = {"window_knots": window, "idle": _quantiles(prepared_ms(*request, steps))}
            busy = "import os\nos.sched_setaffinity(0, {{{}}})\nwhile True:\n    pass"
            loops = [subprocess.Popen([sys.executable, "-c", busy.format(core)]) for core in cores[1:]]
            try:
                time.sleep(0.5)
                row["beside_busy_core"] = _quantiles(prepared_ms(*request, steps))
            finally:
                for loop in loops:
                    loop.kill()
                    loop.wait()
            time.sleep(0.5)
            row["idle_again"] = _quantiles(prepared_ms(*request, steps))
            row["slowdown_p50"] = row["beside_busy_core"]["p50"] / row["idle"]["p50"]
            for pause in AFTER_SLEEPS_MS:  # as a worker thread that waits for the next request
                times = prepared_ms(*request, steps, pause=1e-3 * pause)
                row[f"after_{pause:g}_ms_asleep"] = _quantiles(times)
            rows.append(row)
            asleep = ", ".join(f"{row[f'after_{pause:g}_ms_asleep']['p50']:.3f} ms after {pause:g} ms asleep"
                               for pause in AFTER_SLEEPS_MS)
            print(f"[ur10] window {window:4d}: preparation p50 idle {row['idle']['p50']:.3f} ms, beside a "
                  f"busy core {row['beside_busy_core']['p50']:.3f} ms ({row['slowdown_p50']:.2f}x), idle "
                  f"again {row['idle_again']['p50']:.3f} ms; {asleep}", flush=True)
    finally:  # the process may use every core again, whatever happened
        os.sched_setaffinity(0, set(cores))
    return {"steps": steps, "rows": rows}


@contextlib.contextmanager
def timed_events(record: dict):
    """Appends the wall time [s] of every `PolicyController` feedback, preparation and
    wait for a pending preparation (`_collect`) to `record` ("feedback", "preparation",
    "wait": lists of (start, end)) while in the block; for controllers made inside it
    (their events are bound when they are declared)."""
    controller = PolicyController
    originals = {name: getattr(controller, name) for name in ("_feedback", "_preparation", "_collect")}

    def timed(name, key):
        original = originals[name]

        def wrapper(self, *args):
            start = time.perf_counter()
            try:
                return original(self, *args)
            finally:
                record[key].append((start, time.perf_counter()))
        return wrapper

    for name, key in (("_feedback", "feedback"), ("_preparation", "preparation"), ("_collect", "wait")):
        record[key] = []
        setattr(controller, name, timed(name, key))
    try:
        yield record
    finally:
        for name, original in originals.items():
            setattr(controller, name, original)


def period_parts(experiment, windows) -> dict:
    """Per window, one real-time run of exact CII: the quantiles (p10, p50, p90, p99) [ms]
    of the simulation thread's control period and of its parts, and their means."""
    rows = []
    for window in windows:
        options = dataclasses.replace(experiment.run.controllers, cii_horizon_knots=window,
                                      cii_mode="realtime")
        paced = experiment.replace(controllers=options)
        with timed_events({}) as record:
            log = paced.simulate("cii", realtime=True)
        feedback, preparation = np.array(record["feedback"]), np.array(record["preparation"])
        count = min(len(feedback), len(preparation)) - 1
        period = 1e3 * np.diff(feedback[:, 0])[:count]
        feedback_ms = 1e3 * (feedback[:, 1] - feedback[:, 0])[:count]
        preparation_ms = 1e3 * (preparation[:, 1] - preparation[:, 0])[:count]
        wait = np.array(record["wait"]) if record["wait"] else np.zeros((0, 2))
        parts = {"period": period, "feedback": feedback_ms, "preparation_event": preparation_ms,
                 "rest": period - feedback_ms - preparation_ms}
        row = {"window_knots": window, "periods": int(count),
               "deadline_misses": int(log.fields.deadline_misses[-1]),
               "real_time_factor": paced.duration / log.wall_seconds,
               "collect_ms_per_period": float(1e3 * np.sum(wait[:, 1] - wait[:, 0]) / count),
               **{name: {**{f"p{q}": float(np.percentile(values, q)) for q in (10, 50, 90, 99)},
                         "mean": float(np.mean(values))} for name, values in parts.items()}}
        rows.append(row)
        print(f"[ur10] window {window:4d}: period mean {row['period']['mean']:.3f} ms "
              f"({row['real_time_factor']:.2f}x real time, {row['deadline_misses']} misses); means: feedback "
              f"{row['feedback']['mean']:.3f} (collecting the preparation: its wait and its plan "
              f"{row['collect_ms_per_period']:.3f}), preparation event "
              f"{row['preparation_event']['mean']:.3f}, the rest {row['rest']['mean']:.3f} ms", flush=True)
    return {"rows": rows}


def hand_over(experiment, windows, *, jobs: int = 200) -> dict:
    """Per window the medians [us] of `submit` and of taking the results of CII's compiled
    job on each compiled worker, and of pickling its request and reply (item 8 above)."""
    problem, solution = experiment.problem, experiment.solution
    rows, cores = [], sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise SystemExit("--hand-over needs two cores")
    for window in windows:
        policy = UpdatedConstrainedFeedbackPolicy(problem, solution=solution, max_horizon_knots=window)
        memory = policy.prepare(0, solution.x[0] + 1e-3, solution.u[0], policy.initial_memory())
        x, u = memory.plan.x[0] + 1e-4, memory.plan.u[0]
        workers = {"thread": CompiledPreparer(problem.dynamics.loops, threads=1),
                   "process": ProcessPreparer(policy.prepare, loops=policy.preparation_loops(),
                                              backup_delay=1.0)}
        times = {f"{name}_{part}": [] for name in workers for part in ("submit", "take")}
        times["pickled_both_ways"] = []
        os.sched_setaffinity(0, cores[1:])  # after the workers took their cores
        try:
            for _ in range(jobs):
                for name, worker in workers.items():
                    job = policy.preparation(1, x, u, memory)
                    start = time.perf_counter()
                    future = (worker.submit_compiled if name == "process" else worker.submit)(job.compiled())
                    posted = time.perf_counter()
                    while not future.done():
                        pass
                    done = time.perf_counter()
                    future.result(timeout=10.0)
                    job.memory()
                    times[f"{name}_submit"].append(posted - start)
                    times[f"{name}_take"].append(time.perf_counter() - done)
                start = time.perf_counter()
                pickle.loads(pickle.dumps((1, x, u, memory), protocol=5))
                pickle.loads(pickle.dumps((job.memory(), 0.0), protocol=5))
                times["pickled_both_ways"].append(time.perf_counter() - start)
        finally:
            os.sched_setaffinity(0, cores)
            for worker in workers.values():
                worker.shutdown()
        row = {"window_knots": window, "jobs": jobs,
               **{f"{key}_us_p50": 1e6 * statistics.median(values) for key, values in times.items()}}
        rows.append(row)
        print(f"[ur10] window {window:4d}: " + ", ".join(f"{key} {1e6 * statistics.median(values):.1f} us"
                                                        for key, values in times.items()), flush=True)
    return {"rows": rows}


def prepared_ms(policy, state, applied, memory, steps: int, *, pause: float = 0.0) -> list[float]:
    """Milliseconds of `steps` compiled preparations at knot 0 (their signals' time stamps),
    `pause` seconds asleep before each."""
    times = []
    for _ in range(steps):
        job = policy.preparation(0, state, applied, memory)
        if job is None:
            raise SystemExit("this preparation is not one compiled call")
        if pause:
            time.sleep(pause)
        job.run()
        times.append(1e3 * job.seconds)
    return times


def _quantiles(values) -> dict:
    return {f"p{q}": float(np.percentile(values, q)) for q in (10, 50, 90)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/cii.json")
    parser.add_argument("--quick", action="store_true", help="fewer windows (a smoke run)")
    parser.add_argument("--case", choices=("vsa", "ur10", "both"), default="both")
    parser.add_argument("--fifo", type=int, nargs="?", const=50, default=None, metavar="PRIORITY",
                        help="run under SCHED_FIFO at this priority (default 50)")
    parser.add_argument("--runs", type=int, default=0,
                        help="instead of the sweep: this many real-time runs of exact CII per window "
                             "(UR10 only), the misses of each")
    parser.add_argument("--beside-busy-core", action="store_true",
                        help="instead of the sweep: the UR10's preparation with the other cores idle "
                             "and busy (item 6 above)")
    parser.add_argument("--period-parts", action="store_true",
                        help="instead of the sweep: where each control period of the UR10's real-time "
                             "CII goes (item 7 above)")
    parser.add_argument("--hand-over", action="store_true",
                        help="instead of the sweep: what handing CII's compiled job to a worker costs "
                             "(item 8 above)")
    parser.add_argument("--workers", nargs="+", choices=("thread", "process"), default=["thread", "process"],
                        help="the preparation workers of --runs (default both)")
    parser.add_argument("--windows", type=int, nargs="+", default=None,
                        help="the windows of --runs (default 10 20 30 50 75 100 150 200), "
                             "--beside-busy-core (default 20 50), --period-parts (default 10 30 50 75) "
                             "or --hand-over (default 10 50 100) [knots]")
    args = parser.parse_args()
    scheduler = "SCHED_OTHER"
    if args.fifo is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
        except (OSError, AttributeError) as error:
            parser.error(f"--fifo {args.fifo}: cannot switch to SCHED_FIFO ({error})")
        scheduler = f"SCHED_FIFO {args.fifo}"
    probe = ThreadPreparer(lambda: None, threads=1, priority=above_caller())  # what the controllers get
    threads = "default policy" if probe.priority is None else f"SCHED_FIFO {probe.priority}"
    probe.shutdown()
    scheduler = f"{scheduler}; preparation threads: {threads}"
    print(f"simulation: {scheduler}", flush=True)
    results = {"machine": machine()}

    def key(case: str) -> str:  # a SCHED_FIFO run, or one without real-time threads, beside the default one
        return case + ("" if args.fifo is None else "_fifo") + ("" if probe.priority is not None else
                                                               "_default_policy_threads")

    if args.hand_over:
        ur10 = Experiment(Ur10Case(), dataclasses.replace(Ur10Scenario(), cycles=1))
        ur10.solve()
        ur10.problem.dynamics.compile()
        results["ur10_hand_over"] = hand_over(ur10, args.windows or [10, 50, 100])
        if pathlib.Path(args.out).exists():
            results = {**json.loads(pathlib.Path(args.out).read_text()), **results}
        write(results, args.out)
        return 0
    if args.beside_busy_core or args.period_parts:
        ur10 = Experiment(Ur10Case(), dataclasses.replace(Ur10Scenario(), cycles=1))
        ur10.solve()
        ur10.problem.dynamics.compile()
        if args.beside_busy_core:
            results["ur10_beside_busy_core"] = beside_busy_core(ur10, args.windows or [20, 50])
        else:
            results[key("ur10_period_parts")] = period_parts(ur10, args.windows or [10, 30, 50, 75])
            results[key("ur10_period_parts")]["scheduler"] = scheduler
        if pathlib.Path(args.out).exists():
            results = {**json.loads(pathlib.Path(args.out).read_text()), **results}
        write(results, args.out)
        return 0
    if args.runs:
        scenario = dataclasses.replace(Ur10Scenario(), cycles=1)
        ur10 = Experiment(Ur10Case(), scenario)
        ur10.solve()
        ur10.problem.dynamics.compile()
        label = key("ur10_runs")
        results[label] = repeated("ur10", ur10, args.windows or [10, 20, 30, 50, 75, 100, 150, 200],
                                  args.runs, workers=tuple(args.workers))
        results[label]["scheduler"] = scheduler
        if pathlib.Path(args.out).exists():
            results = {**json.loads(pathlib.Path(args.out).read_text()), **results}
        print(f"[ur10] largest window with at most 1 miss per 1000 in all {args.runs} runs ({scheduler}): "
              f"{results[label]['largest_window_at_most_1_per_1000_in_every_run']}")
        write(results, args.out)
        return 0
    cases = ("vsa", "ur10") if args.case == "both" else (args.case,)
    if "vsa" in cases:
        vsa = Experiment(VsaCase(), VsaScenario())
        vsa.solve()
        windows = [50, 100, 200, 300, 400, None] if not args.quick else [50, None]
        results[key("vsa")] = sweep("vsa", vsa, windows, 1e3 * vsa.problem.time_step)
        results[key("vsa")]["scheduler"] = scheduler
    if "ur10" in cases:
        scenario = dataclasses.replace(Ur10Scenario(), cycles=1)
        ur10 = Experiment(Ur10Case(), scenario)
        ur10.solve()
        ur10.problem.dynamics.compile()
        windows = [2, 5, 10, 20, 30, 50, 75, 100] if not args.quick else [5, 20]
        results[key("ur10")] = sweep("ur10", ur10, windows, 1e3 * scenario.time_step)
        results[key("ur10")]["scheduler"] = scheduler
    if args.case != "both" and pathlib.Path(args.out).exists():  # keep the other case's figures
        results = {**json.loads(pathlib.Path(args.out).read_text()), **results}
    for label in cases:
        print(f"[{label}] largest window without misses ({scheduler}): "
              f"{results[key(label)]['largest_window_without_misses']}")
    write(results, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
