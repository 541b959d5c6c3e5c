"""Sweep throughput. Prints and writes JSON; not a test.

    python benchmarks/bench_sweep.py [--runs 24] [--out benchmarks/results/sweep.json]

The same sweep of the joint's case study (feed-forward, gated feedback and CI on every
draw) with a process pool of 1 and of 2 workers and on a 2-worker Dask LocalCluster on
127.0.0.1, in the same run: runs per second, the 1 -> 2 worker speed-up (target >= 1.8x)
and Dask's overhead against the pool.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

from _results import machine, write  # benchmarks/_results.py

from cofc_drake.diagrams.vsa_case_study import VsaCase
from cofc_drake.experiment import Experiment
from cofc_drake.jobs import sweep


def timed(tasks, out, **kwargs) -> float:
    start = time.perf_counter()
    records = sweep.run_sweep(tasks, out, progress=False, **kwargs)
    assert len(records) == len(tasks)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=24)
    parser.add_argument("--out", default="benchmarks/results/sweep.json")
    args = parser.parse_args()
    experiment = Experiment(VsaCase())
    experiment.solve(check=False)
    tasks = sweep.make_tasks(experiment, args.runs, 0, VsaCase.sweep_controllers)
    results = {"machine": machine(),
               "runs": args.runs}
    with tempfile.TemporaryDirectory() as scratch:
        root = pathlib.Path(scratch)
        for workers in (1, 2):
            seconds = timed(tasks, root / f"pool{workers}", workers=workers)
            results[f"pool_{workers}"] = {"seconds": seconds, "runs_per_second": args.runs / seconds}
        import distributed

        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address="127.0.0.1:0") as cluster, \
                distributed.Client(cluster) as client:
            seconds = timed(tasks, root / "dask", executor=client.get_executor())
        results["dask_2"] = {"seconds": seconds, "runs_per_second": args.runs / seconds}
    results["speedup_1_to_2_workers"] = results["pool_1"]["seconds"] / results["pool_2"]["seconds"]
    results["dask_overhead"] = results["dask_2"]["seconds"] / results["pool_2"]["seconds"] - 1
    for key in ("pool_1", "pool_2", "dask_2"):
        print(f"{key}: {results[key]['runs_per_second']:.2f} runs/s ({results[key]['seconds']:.1f} s)")
    print(f"1 -> 2 workers: {results['speedup_1_to_2_workers']:.2f}x (target >= 1.8x); "
          f"Dask against the pool: {100 * results['dask_overhead']:+.0f} %")
    write(results, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
