"""Update times under fuzzed input: every controller, states near the plan mixed with extremes.

    python benchmarks/bench_fuzz.py [--sequences 40] [--steps 50]

For each controller of the registry on the case study (and feed-forward, CI and the
saturated LQR on the UR10's composite task), `--sequences` seeded sequences of
`--steps` measured states: near the plan (|dx| <= 0.05) with probability 0.7, else
an extreme (NaN, +-inf, +-1e300 or 1e30 in one to four entries). Printed and written
to ``benchmarks/results/fuzz.json``: steps, bad outputs (non-finite or out of bounds),
updates over one control period (the real-time budget; the controllers here run in
deterministic mode, which has none), missed recoveries (a fallback at the first good
state after a bad one) and the distribution of the feedback time (median, p99, max).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import numpy as np
from _results import machine, write  # benchmarks/_results.py
from pydrake.systems.analysis import Simulator
from tqdm.auto import tqdm

from cofc_drake.controllers import CONTROLLERS, Status
from cofc_drake.diagrams.ur10_experiment import Ur10Experiment
from cofc_drake.diagrams.vsa_case_study import VsaExperiment

BAD = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e30])


def fuzz(dut, solution, rng, *, sequences: int, steps: int, label: str) -> dict:
    h = solution.time_step
    times, bad_outputs, over_period, missed_recoveries, total = [], 0, 0, 0, 0
    for _ in tqdm(range(sequences), desc=label, leave=False):
        start = int(rng.integers(0, max(solution.num_knots - steps, 1)))
        context = dut.CreateDefaultContext()
        context.SetTime(start * h)
        simulator = Simulator(dut, context)
        port = dut.get_estimated_state_input_port()
        after_bad = False
        for i in range(steps):
            k = min(start + i, solution.num_knots - 1)
            x = solution.x[k].copy()
            good = rng.random() < 0.7
            if good:
                x += rng.uniform(-0.05, 0.05, x.size)
            else:
                where = rng.choice(x.size, size=int(rng.integers(1, min(4, x.size) + 1)), replace=False)
                x[where] = rng.choice(BAD, size=where.size)
            port.FixValue(context, x)
            simulator.AdvanceTo((start + i + 0.5) * h)
            u = dut.get_actuation_output_port().Eval(context)
            status = Status(dut.get_status_output_port().Eval(context))
            total += 1
            times.append(status.solve_time)
            bad_outputs += int(not (np.all(np.isfinite(u)) and np.all(u >= solution.u_min)
                                    and np.all(u <= solution.u_max)))
            over_period += int(status.solve_time > h)
            missed_recoveries += int(good and after_bad and status.fallback != 0.0)
            after_bad = not good
    times = np.array(times)
    return {"steps": total, "bad_outputs": bad_outputs,
            "updates_over_one_period": over_period, "period_seconds": h,
            "missed_recoveries": missed_recoveries,
            "feedback_seconds": {"median": float(np.median(times)), "p99": float(np.percentile(times, 99)),
                                 "max": float(times.max())}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=40)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--out", default=None, help="JSON (default results/fuzz.json)")
    args = parser.parse_args()
    rng = np.random.default_rng(20261213)
    vsa = VsaExperiment(dataclasses.replace(VsaExperiment.scenario_type(), horizon=3.0))
    vsa.solve(check=False)
    ur10 = Ur10Experiment()
    ur10.solve()
    out = args.out or str(pathlib.Path(__file__).parent / "results" / "fuzz.json")
    cases = [(vsa, name) for name in (*CONTROLLERS, "analytic_law")]
    cases += [(ur10, name) for name in ("feedforward", "ci", "saturated_lqr")]
    results = {"machine": machine(), "sequences": args.sequences, "steps_per_sequence": args.steps,
               "controllers": {}}
    for experiment, name in cases:
        solution = experiment.plan.solution if experiment is ur10 else experiment.solution
        entry = fuzz(experiment.make_controller(name), solution, rng, sequences=args.sequences,
                     steps=args.steps, label=f"{experiment.name} {name}")
        results["controllers"][f"{experiment.name}/{name}"] = entry
        t = entry["feedback_seconds"]
        print(f"{experiment.name}/{name:<24} {entry['steps']} steps: {entry['bad_outputs']} bad outputs, "
              f"{entry['updates_over_one_period']} over one period, "
              f"{entry['missed_recoveries']} missed recoveries; feedback median {1e6 * t['median']:.0f} us, "
              f"p99 {1e6 * t['p99']:.0f} us, max {1e3 * t['max']:.2f} ms", flush=True)
    totals = {key: sum(e[key] for e in results["controllers"].values())
              for key in ("steps", "bad_outputs", "updates_over_one_period", "missed_recoveries")}
    results["totals"] = totals
    print("totals:", totals)
    write(results, out)


if __name__ == "__main__":
    main()
