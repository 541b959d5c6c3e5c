"""The ``cofc-drake`` command: every experiment's report, the sweep, Table I and the Appendix.

This is the one module that knows the experiments (`EXPERIMENTS`); the jobs it calls are
written against `cofc_drake.experiment.Experiment`. Every experiment gets the same
options (``--scenario FILE.yaml``, ``--controller``, ``--meshcat``, ...) plus its own
short-hands for scenario fields (``--horizon`` on the joint, ``--cycles`` on the UR10).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import cofc_drake
from cofc_drake.diagrams.ur10_experiment import Ur10Experiment, default_cache
from cofc_drake.diagrams.vsa_case_study import VsaExperiment
from cofc_drake.experiment import load_scenario, save_scenario
from cofc_drake.jobs import appendix, report, sweep, table1
from cofc_drake.visualization.vsa_meshcat import start_meshcat

EXPERIMENTS = {"vsa": VsaExperiment, "ur10": Ur10Experiment}
"""The experiments by command name."""

HELP = {"vsa": "the variable-stiffness case study (paper Fig. 2)",
        "ur10": "the UR10 experiment in simulation (paper Fig. 3)"}


def _int_at_least(least: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {least}, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be an integer >= {least}, got {text!r}")
        return value

    parse.__name__ = f"integer >= {least}"
    return parse


_positive_int = _int_at_least(1)
_non_negative_int = _int_at_least(0)


def _add_shorthands(parser: argparse.ArgumentParser, name: str) -> None:
    """Per-experiment short-hands for scenario fields (a --scenario file sets any field)."""
    parser.add_argument("--max-iterations", type=_positive_int, default=None,
                        help="offline solver iteration cap")
    parser.add_argument("--cii-horizon-knots", type=_positive_int, default=None,
                        help="cap CII's re-optimised horizon [knots]")
    parser.add_argument("--cii-jacobian-reuse", type=_positive_int, default=None,
                        help="CII evaluates the Jacobians every this many steps (beyond the paper; 1: CII)")
    if name == "vsa":
        parser.add_argument("--horizon", type=float, default=None,
                            help="override T [s] (default 10; shorter for a quick look)")
    if name == "ur10":
        parser.add_argument("--cycles", type=_positive_int, default=None,
                            help="A -> B -> A cycles (default 3)")
        parser.add_argument("--model-error-seed", type=_non_negative_int, default=None,
                            help="seed of the robot's model error (default 0)")
        parser.add_argument("--perfect-model", action="store_true", help="robot equal to the model")


def _scenario(cls, path):
    return cls.scenario_type() if path is None else load_scenario(cls.scenario_type, path)


def scenario_from_args(name: str, args) -> object:
    """The scenario of experiment `name`: the --scenario file (or the defaults) with the
    short-hand options applied."""
    cls = EXPERIMENTS[name]
    scenario = _scenario(cls, args.scenario)
    changes = {}
    if args.max_iterations is not None:
        changes["solver"] = dataclasses.replace(scenario.solver, max_iterations=args.max_iterations)
    controllers = {key: value for key, value in (("cii_horizon_knots", args.cii_horizon_knots),
                                                 ("cii_jacobian_reuse", args.cii_jacobian_reuse))
                   if value is not None}
    if controllers:
        changes["controllers"] = dataclasses.replace(scenario.controllers, **controllers)
    if getattr(args, "horizon", None) is not None:
        changes["horizon"] = args.horizon
    if getattr(args, "cycles", None) is not None:
        changes["cycles"] = args.cycles
    if getattr(args, "perfect_model", False):
        changes["model_error"] = dataclasses.replace(scenario.model_error, exact_model=True)
    elif getattr(args, "model_error_seed", None) is not None:
        changes["model_error"] = dataclasses.replace(scenario.model_error, seed=args.model_error_seed,
                                                     exact_model=False)
    return dataclasses.replace(scenario, **changes)


def _report(args) -> int:
    experiment = EXPERIMENTS[args.command](scenario_from_args(args.command, args))
    meshcat = _live_meshcat(args)
    results = report.run_and_report(
        experiment, out_dir=pathlib.Path(args.out), controllers=args.controller, check=args.reference,
        cache=default_cache(args.cache) if args.command == "ur10" else None,
        replay=not args.no_replay, meshcat=meshcat, progress=not args.quiet, realtime=args.realtime,
        overwrite=args.overwrite)
    _wait_for_the_viewer(meshcat)
    if args.command == "vsa" and not args.quiet:
        print(json.dumps({k: v for k, v in results["solver"].items() if k not in ("starts", "refinements")},
                         indent=2))
    return 0


def _live_meshcat(args):
    """A Meshcat on 127.0.0.1 when the job was asked for one (its URL printed), else None."""
    if not getattr(args, "meshcat", False):
        return None
    meshcat = start_meshcat()
    print(f"Meshcat listening at {meshcat.web_url()}")
    return meshcat


def _wait_for_the_viewer(meshcat) -> None:
    if meshcat is None:
        return
    try:
        input("the replay is in the Meshcat tab; press Enter to close it ")
    except (EOFError, OSError):  # not interactive: nothing to wait for
        pass


def _table1(args) -> int:
    experiments = [EXPERIMENTS[name]() for name in args.case]
    meshcat = _live_meshcat(args)
    table1.run(pathlib.Path(args.out), experiments, steps=args.steps, progress=not args.quiet,
               slow=not args.quick, meshcat=meshcat)
    _wait_for_the_viewer(meshcat)
    return 0


def _appendix(args) -> int:
    cases = {}
    for name in args.case:
        if name == "lq":
            cases[name] = appendix.lq_appendix_case()
        else:
            experiment = Ur10Experiment()
            experiment.solve(progress=not args.quiet)
            cases[name] = appendix.experiment_case(experiment, Ur10Experiment.appendix_knots)
            pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
            save_scenario(experiment.scenario, pathlib.Path(args.out) / f"scenario_{name}.yaml")
    appendix.run(pathlib.Path(args.out), cases, progress=not args.quiet)
    return 0


def _sweep(args) -> int:
    cls = EXPERIMENTS[args.case]
    scenario = _scenario(cls, args.scenario)
    controllers = None if args.controllers is None else tuple(args.controllers.split(","))
    if args.local_cluster and args.scheduler:
        raise ValueError("give --scheduler or --local-cluster, not both")
    if not args.local_cluster:
        return _sweep_on(args, cls(scenario), controllers, args.scheduler)
    import distributed  # optional: the "cluster" extra

    # A Dask scheduler runs whatever pickled task it is sent: scheduler, workers and dashboard
    # listen on the loopback interface only, and the cluster speaks TLS with credentials made
    # for this run (security=True), so another local process cannot connect to it either.
    with distributed.LocalCluster(n_workers=args.local_cluster, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                  security=True) as cluster:
        print(f"local Dask cluster: scheduler {cluster.scheduler_address} (TLS, this run's credentials), "
              f"dashboard {cluster.dashboard_link}")
        return _sweep_on(args, cls(scenario), controllers, cluster.scheduler_address,
                         security=cluster.security)


def _sweep_on(args, experiment, controllers, scheduler, *, security=None) -> int:
    meshcat = _live_meshcat(args)
    sweep.run(pathlib.Path(args.out), experiment, runs=args.runs, seed=args.seed, controllers=controllers,
              scheduler=scheduler, workers=args.workers, progress=not args.quiet, force_new=args.force_new,
              adopt_records=args.adopt_records, meshcat=meshcat, security=security)
    _wait_for_the_viewer(meshcat)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="cofc-drake", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"cofc-drake {cofc_drake.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, cls in EXPERIMENTS.items():
        job = sub.add_parser(name, help=HELP[name])
        job.add_argument("--out", default=f"out/{name}", help=f"output directory (default: out/{name})")
        job.add_argument("--scenario", default=None,
                         help=f"a YAML {cls.scenario_type.__name__} (every job writes the one it ran "
                              "as scenario.yaml); the options below override it")
        job.add_argument("--controller", nargs="+", choices=cls.controllers, default=None,
                         help="responses to run (default: " + " ".join(cls.default_controllers) + ")")
        _add_shorthands(job, name)
        job.add_argument("--reference", action=argparse.BooleanOptionalAction, default=True,
                         help="check the plan with an independent solver where the experiment has one "
                              "(the joint: SNOPT on the same discrete problem; default: on)")
        job.add_argument("--cache", default=None,
                         help="plan cache directory (UR10; default ~/.cache/cofc-drake/plans)")
        job.add_argument("--meshcat", action="store_true",
                         help="replay the runs in a live Meshcat session on 127.0.0.1 (prints its URL)")
        job.add_argument("--no-replay", action="store_true", help="skip the static HTML replay")
        job.add_argument("--realtime", action="store_true",
                         help="also run CII paced to wall-clock time, its preparation on a worker thread")
        job.add_argument("--overwrite", action="store_true",
                         help="replace the results of another configuration in --out")
        job.add_argument("--quiet", action="store_true", help="no progress bars")
        job.set_defaults(func=_report)

    table = sub.add_parser("table1", help="online cost per step of CI, CII and RTI against nT (Table I)")
    table.add_argument("--out", default="out/table1", help="output directory (default: out/table1)")
    table.add_argument("--case", nargs="+", choices=tuple(EXPERIMENTS), default=list(EXPERIMENTS),
                       help="experiments to measure (default: all)")
    table.add_argument("--steps", type=_positive_int, default=5, help="updates timed per point (default 5)")
    table.add_argument("--quick", action="store_true",
                       help="leave the slow closed loops (the UR10's CII and RTI) out and print their "
                            "estimated time (by default every closed loop runs)")
    table.add_argument("--quiet", action="store_true", help="no progress bars")
    table.add_argument("--meshcat", action="store_true",
                       help="replay the closed loops in a live Meshcat on 127.0.0.1 (prints its URL)")
    table.set_defaults(func=_table1)

    appendix_job = sub.add_parser("appendix", help="first corrections of (18), (37), (28) against a re-solve")
    appendix_job.add_argument("--out", default="out/appendix",
                              help="output directory (default: out/appendix)")
    appendix_job.add_argument("--case", nargs="+", choices=("lq", "ur10"), default=["lq", "ur10"],
                              help="problems (default: both; ur10 re-solves 1 ms plans, a few minutes)")
    appendix_job.add_argument("--quiet", action="store_true", help="no progress bars")
    appendix_job.set_defaults(func=_appendix)

    sweep_job = sub.add_parser(
        "sweep", help="Monte Carlo robustness sweep: seeded perturbations (and UR10 model errors)")
    sweep_job.add_argument("--case", choices=tuple(EXPERIMENTS), default="vsa")
    sweep_job.add_argument("--scenario", default=None,
                           help="a YAML scenario of the experiment; its 'sweep' section is the pulse "
                                "distribution, the UR10's 'model_error' the model error's spreads")
    sweep_job.add_argument("--runs", type=_positive_int, default=20)
    sweep_job.add_argument("--controllers", default=None,
                           help="comma-separated (default: the experiment's default responses)")
    sweep_job.add_argument("--seed", type=_non_negative_int, default=0)
    sweep_job.add_argument("--scheduler", default=None,
                           help="a Dask scheduler address (default: local processes)")
    sweep_job.add_argument("--local-cluster", type=_positive_int, default=None, metavar="N",
                           help="run on a Dask LocalCluster of N worker processes bound to 127.0.0.1")
    sweep_job.add_argument("--workers", type=_positive_int, default=2,
                           help="local worker processes (default 2)")
    sweep_job.add_argument("--out", default="out/sweep")
    sweep_job.add_argument("--force-new", action="store_true",
                           help="start afresh in an --out that holds a sweep of another configuration "
                                "(its records and manifest are kept as runs.jsonl.replaced.N, "
                                "manifest.json.replaced.N)")
    sweep_job.add_argument("--adopt-records", action="store_true",
                           help="resume from an --out whose runs.jsonl has no manifest.json")
    sweep_job.add_argument("--quiet", action="store_true")
    sweep_job.add_argument("--meshcat", action="store_true",
                           help="after the sweep, replay run 0 in a live Meshcat on 127.0.0.1 "
                                "(prints its URL)")
    sweep_job.set_defaults(func=_sweep)
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    args = parser.parse_args(argv)
    if hasattr(args, "out") and not str(args.out).strip():
        parser.error(f"--out must name a directory, got --out={args.out!r}")
    try:
        return args.func(args)
    except (ValueError, OSError, RuntimeError) as error:
        if args.debug:
            raise
        print(f"cofc-drake {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # pools and files have cleaned up on the way out
        if args.debug:
            raise
        print(f"cofc-drake {args.command}: interrupted; finished records and files are kept, "
              "the same command resumes where a job can", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
