"""Update times under fuzzed input: every controller, states near the plan mixed with extremes.

    python benchmarks/bench_fuzz.py [--sequences 40] [--steps 50]

For each controller of the registry on the case study (and feed-forward, CI, the
saturated LQR, CII and RTI on the UR10's composite task), `--sequences` seeded sequences
of `--steps` measured states: near the plan (|dx| <= 0.05) with probability 0.7, else an
extreme (NaN, +-inf, +-1e300 or 1e30 in one to four entries). RTI runs again on the joint
with states around its spring's singularity (z uniform in [1.2, 2.3], where the model
stops holding at 1.5 and diverges at 2) in place of a fifth of the good ones, and RTI on
both plants also in real-time mode (a budget of one period, its QP cap sized to it).

Printed and written to ``benchmarks/results/fuzz.json``: steps, bad outputs (non-finite
or out of bounds), updates over one control period, real-time budget overruns, missed
recoveries (a fallback at the first good state after a bad one) and the distributions
(median, p99, max) of the feedback time and of the whole update (feedback plus the
preparation for the next step).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import numpy as np
from _results import machine, write  # benchmarks/_results.py
from pydrake.systems.analysis import Simulator
from tqdm.auto import tqdm

from cofc_drake.controllers import CONTROLLERS, PolicyController, Status
from cofc_drake.diagrams.ur10_experiment import Ur10Case
from cofc_drake.diagrams.vsa_case_study import VsaCase
from cofc_drake.experiment import Experiment

BAD = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e30])


def fuzz(dut, solution, rng, *, sequences: int, steps: int, label: str, hostile=None) -> dict:
    """`hostile(k, rng)`, when given, replaces a fifth of the good states by a finite state
    of its own (which is not counted as good)."""
    h = solution.time_step
    feedback, update = [], []
    bad_outputs, over_period, missed_recoveries, overruns, fallbacks, total = 0, 0, 0, 0, 0, 0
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
            if good and hostile is not None and rng.random() < 0.2:
                x, good = hostile(k, rng), False
            elif good:
                x += rng.uniform(-0.05, 0.05, x.size)
            else:
                where = rng.choice(x.size, size=int(rng.integers(1, min(4, x.size) + 1)), replace=False)
                x[where] = rng.choice(BAD, size=where.size)
            port.FixValue(context, x)
            simulator.AdvanceTo((start + i + 0.5) * h)
            u = dut.get_actuation_output_port().Eval(context)
            status = Status(dut.get_status_output_port().Eval(context))
            total += 1
            feedback.append(status.solve_time)
            update.append(status.solve_time + status.preparation_time)
            bad_outputs += int(not (np.all(np.isfinite(u)) and np.all(u >= solution.u_min)
                                    and np.all(u <= solution.u_max)))
            over_period += int(update[-1] > h)
            fallbacks += int(status.fallback != 0.0)
            missed_recoveries += int(good and after_bad and status.fallback != 0.0)
            after_bad = not good
        overruns += int(Status(dut.get_status_output_port().Eval(context)).budget_overruns)
    if hasattr(dut, "close"):
        dut.close()

    def spread(times):
        times = np.array(times)
        return {"median": float(np.median(times)), "p99": float(np.percentile(times, 99)),
                "max": float(times.max())}

    return {"steps": total, "bad_outputs": bad_outputs, "updates_over_one_period": over_period,
            "period_seconds": h, "budget_overruns": overruns, "fallbacks": fallbacks,
            "missed_recoveries": missed_recoveries, "feedback_seconds": spread(feedback),
            "update_seconds": spread(update)}


def _near_the_singularity(solution):
    def hostile(k, rng):
        x = solution.x[k] + rng.uniform(-0.05, 0.05, 4)
        x[2] = rng.uniform(1.2, 2.3)
        return x

    return hostile


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=40)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--out", default=None, help="JSON (default results/fuzz.json)")
    args = parser.parse_args()
    rng = np.random.default_rng(20261213)
    vsa = Experiment(VsaCase(), dataclasses.replace(VsaCase.scenario_type(), horizon=3.0))
    vsa.solve(check=False)
    ur10 = Experiment(Ur10Case())
    ur10.solve()
    out = args.out or str(pathlib.Path(__file__).parent / "results" / "fuzz.json")
    cases = [(vsa, name, "deterministic", None) for name in (*CONTROLLERS, "analytic_law")]
    cases += [(vsa, "rti", "deterministic", "singularity"), (vsa, "rti", "realtime", None),
              (vsa, "rti", "realtime", "singularity")]
    cases += [(ur10, name, "deterministic", None)
              for name in ("feedforward", "ci", "saturated_lqr", "cii", "rti")]
    cases += [(ur10, "rti", "realtime", None)]
    results = {"machine": machine(), "sequences": args.sequences, "steps_per_sequence": args.steps,
               "controllers": {}}
    for experiment, name, mode, hostile in cases:
        solution = experiment.plan.solution if experiment is ur10 else experiment.solution
        dut = experiment.make_controller(name)
        if mode == "realtime":
            dut = PolicyController(dut.policy, mode="realtime")  # a budget of one period
        label = f"{experiment.name}/{name}" + ("" if mode == "deterministic" else f" {mode}") + \
            ("" if hostile is None else f" near the {hostile}")
        entry = fuzz(dut, solution, rng, sequences=args.sequences, steps=args.steps, label=label,
                     hostile=_near_the_singularity(solution) if hostile else None)
        entry["mode"] = mode
        results["controllers"][label] = entry
        f, t = entry["feedback_seconds"], entry["update_seconds"]
        print(f"{label:<40} {entry['steps']} steps: {entry['bad_outputs']} bad outputs, "
              f"{entry['updates_over_one_period']} over one period ({1e3 * solution.time_step:g} ms), "
              f"{entry['budget_overruns']} overruns, {entry['fallbacks']} fallbacks, "
              f"{entry['missed_recoveries']} missed recoveries; feedback median {1e6 * f['median']:.0f} us, "
              f"p99 {1e3 * f['p99']:.2f} ms, max {1e3 * f['max']:.2f} ms; "
              f"update p99 {1e3 * t['p99']:.2f} ms, max {1e3 * t['max']:.2f} ms", flush=True)
    totals = {key: sum(e[key] for e in results["controllers"].values())
              for key in ("steps", "bad_outputs", "updates_over_one_period", "budget_overruns",
                          "missed_recoveries")}
    results["totals"] = totals
    print("totals:", totals)
    write(results, out)


if __name__ == "__main__":
    main()
