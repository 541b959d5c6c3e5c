"""The cofc-drake command: a report per registered case, the sweep, Table I and the Appendix.

The cases come from the registry (`cofc_drake.experiment.cases`: the project's own and
any installed package's ``cofc_drake.cases`` entry points); this module knows none by
name. Every case's report takes the same options (``--scenario FILE.yaml``,
``--scenario-text YAML``, ``--controllers``, ``--meshcat``, ...) plus the case's own
short-hands for scenario fields (`cofc_drake.experiment.Shorthand`).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from cofc_drake._version import __version__
from cofc_drake.experiment import (
    Case,
    Experiment,
    Shorthand,
    case_named,
    cases,
    default_plan_cache,
    load_scenario,
    override_scenario,
    save_scenario,
)
from cofc_drake.experiment.scenario import with_field
from cofc_drake.jobs import appendix, report, sweep, table1
from cofc_drake.visualization.vsa_meshcat import start_meshcat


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

GENERIC_SHORTHANDS = (
    Shorthand("max-iterations", "run.solver.max_iterations", _positive_int,
              "the offline solver's iteration cap"),
    Shorthand("cii-horizon-knots", "run.controllers.cii_horizon_knots", _non_negative_int,
              "cap on CII's re-optimised horizon [knots] (0: the whole remaining horizon)"),
    Shorthand("cii-jacobian-reuse", "run.controllers.cii_jacobian_reuse", _positive_int,
              "CII evaluates the Jacobians every this many steps (beyond the paper; 1: CII)"),
)
"""Short-hands every case has."""


def _first_line(text: str | None) -> str:
    return (text or "").strip().splitlines()[0] if (text or "").strip() else ""


def _add_scenario_options(parser: argparse.ArgumentParser, case: Case | None) -> None:
    """--scenario, --scenario-text and the short-hands (the generic ones; the case's own
    when `case` is given)."""
    schema = "the case's scenario" if case is None else f"a {case.scenario_type.__name__}"
    parser.add_argument("--scenario", default=None, metavar="FILE.yaml",
                        help=f"a YAML file of {schema} (every job writes the one it ran as scenario.yaml)")
    parser.add_argument("--scenario-text", default=None, metavar="YAML",
                        help="YAML applied over the scenario, nested fields merged, e.g. "
                             "'{run: {solver: {max_iterations: 50}}}'")
    shorthands = parser.add_argument_group("short-hands for scenario fields (applied last)")
    for shorthand in (*GENERIC_SHORTHANDS, *(() if case is None else case.shorthands)):
        if shorthand.type is bool:
            shorthands.add_argument(f"--{shorthand.flag}", dest=f"set:{shorthand.field}",
                                    action="store_const", const=True, default=None,
                                    help=f"{shorthand.help} (sets {shorthand.field})")
        else:
            shorthands.add_argument(f"--{shorthand.flag}", dest=f"set:{shorthand.field}", type=shorthand.type,
                                    default=None, metavar=shorthand.flag.upper().replace("-", "_"),
                                    help=f"{shorthand.help} (sets {shorthand.field})")


def scenario_from_args(case: Case, args) -> object:
    """The case's scenario: the --scenario file (or the defaults), then --scenario-text,
    then the short-hands."""
    scenario = (case.scenario_type() if args.scenario is None
                else load_scenario(case.scenario_type, args.scenario))
    if args.scenario_text is not None:
        scenario = override_scenario(scenario, args.scenario_text)
    for key, value in sorted(vars(args).items()):
        if key.startswith("set:") and value is not None:
            scenario = with_field(scenario, key.removeprefix("set:"), value)
    return scenario


def _add_controllers(parser: argparse.ArgumentParser, choices, default_text: str) -> None:
    parser.add_argument("--controllers", "--controller", dest="controllers", nargs="+", choices=choices,
                        default=None, metavar="NAME",
                        help=f"registry names of the controllers to run (default: {default_text}); "
                             f"one of: {', '.join(choices)}")


def _add_meshcat(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--meshcat", action="store_true",
                        help=f"{what} in a live Meshcat on 127.0.0.1 (prints its URL)")


def _report(args) -> int:
    case = case_named(args.command)
    experiment = Experiment(case, scenario_from_args(case, args))
    meshcat = _live_meshcat(args)
    out_dir = report.default_out_dir(experiment) if args.out is None else pathlib.Path(args.out)
    report.run_and_report(
        experiment, out_dir=out_dir, controllers=args.controllers, check=args.reference,
        cache=None if args.cache is None else default_plan_cache(case, args.cache),
        replay=not args.no_replay, meshcat=meshcat, progress=not args.quiet, realtime=args.realtime,
        overwrite=args.overwrite)
    _wait_for_the_viewer(meshcat)
    return 0


def _live_meshcat(args):
    """A Meshcat on 127.0.0.1 when the job was asked for one (its URL printed), else None."""
    if not getattr(args, "meshcat", False):
        return None
    meshcat = start_meshcat(announce=False)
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
    names = args.case or [name for name, case in cases().items() if case.in_table1]
    experiments = [Experiment(case_named(name)) for name in names]
    meshcat = _live_meshcat(args)
    table1.run(pathlib.Path(args.out), experiments, steps=args.steps, progress=not args.quiet,
               slow=not args.quick, meshcat=meshcat)
    _wait_for_the_viewer(meshcat)
    return 0


def _appendix(args) -> int:
    jobs = {}
    for name in args.case:
        if name in ("lq", "lq-bounded"):
            jobs[name] = appendix.lq_appendix_case() if name == "lq" else appendix.bounded_appendix_case()
            continue
        experiment = Experiment(case_named(name))
        experiment.solve(progress=not args.quiet, check=False)
        jobs[name] = appendix.experiment_case(experiment, experiment.case.appendix_knots)
        pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
        save_scenario(experiment.scenario, pathlib.Path(args.out) / f"scenario_{name}.yaml")
    appendix.run(pathlib.Path(args.out), jobs, progress=not args.quiet)
    return 0


def _sweep(args) -> int:
    case = case_named(args.case)
    experiment = Experiment(case, scenario_from_args(case, args))
    controllers = None if args.controllers is None else tuple(args.controllers)
    if controllers is not None:
        sweep.check_controllers(experiment, controllers)
    if args.local_cluster and args.scheduler:
        raise ValueError("give --scheduler or --local-cluster, not both")
    if not args.local_cluster:
        return _sweep_on(args, experiment, controllers, args.scheduler)
    import distributed  # optional: the "cluster" extra

    # A Dask scheduler runs whatever pickled task it is sent: scheduler, workers and dashboard
    # listen on the loopback interface only, and the cluster speaks TLS with credentials made
    # for this run (security=True), so another local process cannot connect to it either.
    with distributed.LocalCluster(n_workers=args.local_cluster, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                  security=True) as cluster:
        print(f"local Dask cluster: scheduler {cluster.scheduler_address} (TLS, this run's credentials), "
              f"dashboard {cluster.dashboard_link}")
        return _sweep_on(args, experiment, controllers, cluster.scheduler_address, security=cluster.security)


def _sweep_on(args, experiment, controllers, scheduler, *, security=None) -> int:
    meshcat = _live_meshcat(args)
    sweep.run(pathlib.Path(args.out), experiment, runs=args.runs, seed=args.seed, controllers=controllers,
              scheduler=scheduler, workers=args.workers, progress=not args.quiet, force_new=args.force_new,
              adopt_records=args.adopt_records, meshcat=meshcat, security=security)
    _wait_for_the_viewer(meshcat)
    return 0


def _add_report(sub, name: str, case: Case) -> None:
    summary = _first_line(type(case).__doc__) or f"the {name} case"
    job = sub.add_parser(name, help=f"report: {summary}",
                         description=f"Solve, run and report the {name} case: {summary} Writes results.json, "
                                     f"{case.figure_name}, scenario.yaml and replay.html to --out.")
    job.add_argument("--out", default=None,
                     help=f"output directory (default: out/{name} for the default scenario, "
                          f"out/{name}-<8 hex digits of the scenario> for any other)")
    _add_scenario_options(job, case)
    controllers = Experiment(case).controllers
    _add_controllers(job, controllers, " ".join(case.default_controllers))
    job.add_argument("--reference", action=argparse.BooleanOptionalAction, default=True,
                     help="check each offline solution with the case's independent solver, where it has "
                          "one (default: on)")
    job.add_argument("--cache", default=None, metavar="DIR",
                     help="plan cache directory (default: ~/.cache/cofc-drake/plans for the cases that keep "
                          "their plans there, none for the others)")
    _add_meshcat(job, "replay the runs")
    job.add_argument("--no-replay", action="store_true", help="skip the static HTML replay")
    job.add_argument("--realtime", action="store_true",
                     help="also run CII paced to wall-clock time, its preparation on worker threads")
    job.add_argument("--overwrite", action="store_true",
                     help="replace the results of another configuration in --out")
    job.add_argument("--quiet", action="store_true", help="no progress (bars or per-stage lines)")
    job.set_defaults(func=_report)


def build_parser() -> argparse.ArgumentParser:
    """The ``cofc-drake`` parser: one report per registered case, then the other jobs."""
    known = cases()
    parser = argparse.ArgumentParser(prog="cofc-drake", description=_first_line(__doc__))
    parser.add_argument("--version", action="version", version=f"cofc-drake {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="JOB")
    for name, case_type in known.items():
        _add_report(sub, name, case_type())

    paper = [name for name, case in known.items() if case.in_table1]
    table = sub.add_parser("table1", help="online cost per step of CI, CII and RTI against nT (Table I)",
                           description="Times CI, CII and RTI against the window nT on each case's main "
                                       "problem and runs each case's closed loops (Table I).")
    table.add_argument("--out", default="out/table1", help="output directory (default: out/table1)")
    table.add_argument("--case", nargs="+", choices=tuple(known), default=None, metavar="CASE",
                       help=f"cases to measure (default: the paper's, {' '.join(paper)}); one of: "
                            f"{', '.join(known)}")
    table.add_argument("--steps", type=_positive_int, default=5, help="updates timed per point (default 5)")
    table.add_argument("--quick", action="store_true",
                       help="leave each case's slow closed loops out and print their estimated time "
                            "(by default every closed loop runs)")
    table.add_argument("--quiet", action="store_true", help="no progress (bars or per-stage lines)")
    _add_meshcat(table, "replay the closed loops")
    table.set_defaults(func=_table1)

    offered = ["lq", "lq-bounded", *(name for name, case in known.items() if case.appendix_knots)]
    appendix_job = sub.add_parser(
        "appendix", help="first corrections of (18), (37), (28) against a re-solve",
        description="Compares the first corrections of CI (18), the Riccati cQP (37) and the saturated "
                    "LQR (28) with a re-solve from perturbed states (the paper's Appendix).")
    appendix_job.add_argument("--out", default="out/appendix",
                              help="output directory (default: out/appendix)")
    appendix_job.add_argument("--case", nargs="+", choices=offered, default=offered, metavar="CASE",
                              help=f"problems (default: all; one of {', '.join(offered)}); a case's "
                                   "re-solves start from its offline plans (the UR10's shipped ones: "
                                   "seconds)")
    appendix_job.add_argument("--quiet", action="store_true", help="no progress (bars or per-stage lines)")
    appendix_job.set_defaults(func=_appendix)

    sweep_job = sub.add_parser(
        "sweep", help="Monte Carlo robustness sweep over seeded draws of a case's perturbations",
        description="Runs the case's controllers under seeded draws of its scenario's run.sweep pulses "
                    "(and what the case draws besides, e.g. the UR10's model error); resumable.")
    sweep_job.add_argument("--case", required=True, choices=tuple(known), metavar="CASE",
                           help=f"the case to sweep; one of: {', '.join(known)}")
    _add_scenario_options(sweep_job, None)
    sweep_job.add_argument("--runs", type=_positive_int, default=20, help="runs (default 20)")
    sweep_job.add_argument("--controllers", "--controller", dest="controllers", nargs="+", default=None,
                           metavar="NAME", help="registry names (default: the case's sweep controllers)")
    sweep_job.add_argument("--seed", type=_non_negative_int, default=0,
                           help="seed of the run seeds (default 0)")
    sweep_job.add_argument("--scheduler", default=None,
                           help="a Dask scheduler address (default: local processes)")
    sweep_job.add_argument("--local-cluster", type=_positive_int, default=None, metavar="N",
                           help="run on a Dask LocalCluster of N worker processes bound to 127.0.0.1")
    sweep_job.add_argument("--workers", type=_positive_int, default=2,
                           help="local worker processes (default 2)")
    sweep_job.add_argument("--out", default="out/sweep", help="output directory (default: out/sweep)")
    sweep_job.add_argument("--force-new", action="store_true",
                           help="start afresh in an --out that holds a sweep of another configuration "
                                "(its records and manifest are kept as runs.jsonl.replaced.N, "
                                "manifest.json.replaced.N)")
    sweep_job.add_argument("--adopt-records", action="store_true",
                           help="resume from an --out whose runs.jsonl has no manifest.json")
    sweep_job.add_argument("--quiet", action="store_true", help="no progress (bars or per-stage lines)")
    _add_meshcat(sweep_job, "after the sweep, replay run 0")
    sweep_job.set_defaults(func=_sweep)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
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
