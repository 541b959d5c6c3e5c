"""Benchmark of the one-step-ahead state bounds in CI's and CII's cQP on the UR10's Fig. 3 runs.

    python benchmarks/bench_feedback_state_bounds.py [--cycles 3] [--seeds 0 1 2]
                                                     [--out benchmarks/results/feedback_state_bounds.json]

(about 2 minutes per model-error seed on the 2-core VM, deterministic mode).

The default UR10 scenario (plans within the URDF's limits, the default model error and
torque pulses), once per model-error seed; CI and CII each with and without
`ControllerOptions.feedback_state_bounds`, the saturated LQR and feed-forward as
references. Printed and written per run: the first limit trip (time, joints, kind), the
time over a velocity limit, the objective (26) summed over the sub-tasks and its ratio to
the plan's, the largest sub-task end error, how many feedbacks the bounds shaped or had to
relax, the feedback's wall time per step (median, 99th percentile, largest) with the
ratio of the bounded law's median to the paper's law's in the same run, and the median
step with CII's inline preparation.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import numpy as np
from _results import machine, write  # benchmarks/_results.py

from cofc_drake.diagrams.ur10_experiment import Ur10Case, Ur10Scenario, default_cache
from cofc_drake.experiment.experiment import Experiment

LAWS = (("feedforward", False), ("saturated_lqr", False), ("ci", False), ("ci", True), ("cii", False),
        ("cii", True))


def run(experiment: Experiment, name: str, bounded: bool) -> dict:
    options = dataclasses.replace(experiment.run.controllers, feedback_state_bounds=bounded)
    other = experiment.replace(controllers=options)
    log = other.simulate(name)
    summary = other.summary(log)
    seconds = log.update_seconds
    trip = summary["limit_trip"]
    return {"controller": name, "feedback_state_bounds": bounded,
            "first_trip": trip,
            "velocity_limit_exceeded_fraction": summary["velocity_limit_exceeded_fraction"],
            "objective": summary["cost"], "normalized": summary["normalized"],
            "task_error": summary["task_error"], "state_bound_steps": summary["state_bound_steps"],
            "fallbacks": summary["fallbacks"],
            "update_seconds": {"median": float(np.median(seconds)), "p99": float(np.percentile(seconds, 99)),
                               "max": float(seconds.max())},
            "step_seconds_median": float(np.median(log.step_seconds))}


def describe(row: dict) -> str:
    trip, steps, seconds = row["first_trip"], row["state_bound_steps"], row["update_seconds"]
    trip_text = "none" if trip is None else f"{trip['time']:.3f} s ({trip['kind']})"
    return (f"{row['controller']}{' + state bounds' if row['feedback_state_bounds'] else ''}: first trip "
            f"{trip_text}, over a velocity limit {100 * row['velocity_limit_exceeded_fraction']:.1f} %, "
            f"objective {row['objective']:.6g} ({row['normalized']:.4g} x the plan's), largest end error "
            f"{row['task_error']:.4g} rad, bounds active / relaxed {steps['active']} / {steps['relaxed']}, "
            f"feedback median {1e6 * seconds['median']:.0f} us, p99 {1e6 * seconds['p99']:.0f} us, "
            f"max {1e6 * seconds['max']:.0f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--out", default="benchmarks/results/feedback_state_bounds.json")
    args = parser.parse_args()
    results = {"machine": machine(), "cycles": args.cycles, "runs": []}
    for seed in args.seeds:
        base = Ur10Scenario(cycles=args.cycles)
        scenario = dataclasses.replace(base, model_error=dataclasses.replace(base.model_error, seed=seed))
        experiment = Experiment(Ur10Case(), scenario)
        experiment.solve(cache=default_cache(), check=False)
        rows = []
        for name, bounded in LAWS:
            row = run(experiment, name, bounded)
            row["model_error_seed"] = seed
            rows.append(row)
            print(f"seed {seed} {describe(row)}", flush=True)
        for name in ("ci", "cii"):
            paper, bounded = (next(r for r in rows if r["controller"] == name
                                   and r["feedback_state_bounds"] is b) for b in (False, True))
            ratio = bounded["update_seconds"]["median"] / paper["update_seconds"]["median"]
            bounded["median_update_over_paper_law"] = ratio
            print(f"seed {seed} {name}: bounded feedback's median update / the paper's law's = {ratio:.3f}")
        results["runs"].extend(rows)
        write(results, pathlib.Path(args.out))  # after each seed: a long run keeps what it measured


if __name__ == "__main__":
    main()
