"""The ``cofc-drake`` command: the paper's runs from the shell."""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys


def _vsa(args) -> int:
    from cofc_drake.diagrams.vsa_case_study import VsaCaseStudyConfig
    from cofc_drake.vsa_report import run_and_report

    config = VsaCaseStudyConfig()
    overrides = {}
    if args.horizon is not None:
        overrides["horizon"] = args.horizon
    if args.max_iterations is not None:
        overrides["max_iterations"] = args.max_iterations
    if args.cii_horizon_knots is not None:
        overrides["cii_max_horizon_knots"] = args.cii_horizon_knots
    config = dataclasses.replace(config, **overrides)
    results = run_and_report(config, out_dir=pathlib.Path(args.out), reference=args.reference,
                             replay=not args.no_replay, progress=not args.quiet,
                             realtime=args.realtime)
    if args.quiet:
        return 0
    print(json.dumps({k: v for k, v in results["solver"].items() if k != "starts"}, indent=2))
    return 0


def _ur10(args) -> int:
    from cofc_drake.diagrams.ur10_experiment import Ur10Config
    from cofc_drake.ur10_report import default_cache, run_and_report

    overrides = {"cycles": args.cycles}
    if args.max_iterations is not None:
        overrides["max_iterations"] = args.max_iterations
    if args.cii_horizon_knots is not None:
        overrides["cii_horizon_knots"] = args.cii_horizon_knots
    if args.perfect_model:
        overrides["model_error_seed"] = None
    elif args.model_error_seed is not None:
        overrides["model_error_seed"] = args.model_error_seed
    config = dataclasses.replace(Ur10Config(), **overrides)
    meshcat = None
    if args.meshcat:
        from cofc_drake.visualization.vsa_meshcat import start_meshcat

        meshcat = start_meshcat()
        print(f"Meshcat listening at {meshcat.web_url()}")
    run_and_report(config, out_dir=pathlib.Path(args.out), controllers=args.controller,
                   cache=default_cache(args.cache), replay=not args.no_replay, meshcat=meshcat,
                   progress=not args.quiet, realtime=args.realtime)
    if args.meshcat:
        try:
            input("the replay is in the Meshcat tab; press Enter to close it ")
        except EOFError:  # not interactive: nothing to wait for
            pass
    return 0


def _table1(args) -> int:
    from cofc_drake import table1

    table1.run(pathlib.Path(args.out), cases=tuple(args.case), steps=args.steps,
               progress=not args.quiet, slow=not args.skip_slow)
    return 0


def _appendix(args) -> int:
    from cofc_drake import appendix

    appendix.run(pathlib.Path(args.out), cases=tuple(args.case), progress=not args.quiet)
    return 0


def _sweep(args) -> int:
    from cofc_drake import sweep

    default = ("feedforward,offline_gated_feedback,ci" if args.case == "vsa"
               else "feedforward,ci,saturated_lqr")
    controllers = tuple((args.controllers or default).split(","))
    sweep.run(pathlib.Path(args.out), case=args.case, runs=args.runs, seed=args.seed,
              controllers=controllers, config_file=args.config,
              scheduler=args.scheduler, workers=args.workers, progress=not args.quiet)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="cofc-drake", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    vsa = sub.add_parser("vsa", help="the variable-stiffness case study (paper Fig. 2)")
    vsa.add_argument("--out", default="out/vsa", help="output directory (default: out/vsa)")
    vsa.add_argument("--horizon", type=float, default=None,
                     help="override T [s] (default 10; shorter for a quick look)")
    vsa.add_argument("--max-iterations", type=int, default=None, help="solver iteration cap")
    vsa.add_argument("--reference", action=argparse.BooleanOptionalAction, default=True,
                     help="check the plan with SNOPT on the same discrete problem (default: on)")
    vsa.add_argument("--no-replay", action="store_true", help="skip the Meshcat HTML replay")
    vsa.add_argument("--quiet", action="store_true", help="no progress bars")
    vsa.add_argument("--cii-horizon-knots", type=int, default=None,
                     help="cap CII's re-optimised horizon (default: none, to T)")
    vsa.add_argument("--realtime", action="store_true",
                     help="also run CII paced to wall-clock time, its preparation on a worker thread")
    vsa.set_defaults(func=_vsa)

    from cofc_drake.diagrams.ur10_experiment import CONTROLLERS as UR10_CONTROLLERS
    from cofc_drake.diagrams.ur10_experiment import DEFAULT_CONTROLLERS as UR10_DEFAULT

    ur10 = sub.add_parser("ur10", help="the UR10 experiment in simulation (paper Fig. 3)")
    ur10.add_argument("--out", default="out/ur10", help="output directory (default: out/ur10)")
    ur10.add_argument("--cycles", type=int, default=3, help="A -> B -> A cycles (default 3)")
    ur10.add_argument("--controller", nargs="+", choices=UR10_CONTROLLERS,
                      default=list(UR10_DEFAULT),
                      help="responses to run (default: feedforward ci saturated_lqr; cii is slow)")
    ur10.add_argument("--cii-horizon-knots", type=int, default=None,
                      help="CII's horizon cap in knots (default 50)")
    ur10.add_argument("--max-iterations", type=int, default=None,
                      help="solver iteration cap on the 1 ms grid (default 100)")
    ur10.add_argument("--model-error-seed", type=int, default=None,
                      help="seed of the robot's model error (default 0)")
    ur10.add_argument("--perfect-model", action="store_true", help="robot equal to the model")
    ur10.add_argument("--cache", default=None,
                      help="plan cache directory (default ~/.cache/cofc-drake/plans)")
    ur10.add_argument("--meshcat", action="store_true",
                      help="replay the CI run in a live Meshcat session (prints its URL)")
    ur10.add_argument("--no-replay", action="store_true", help="skip the static HTML replay")
    ur10.add_argument("--realtime", action="store_true",
                      help="also run CII paced to wall-clock time (preparation on a worker thread)")
    ur10.add_argument("--quiet", action="store_true", help="no progress bars")
    ur10.set_defaults(func=_ur10)

    table1 = sub.add_parser("table1", help="online cost per step of CI, CII and RTI against nT (Table I)")
    table1.add_argument("--out", default="out/table1", help="output directory (default: out/table1)")
    table1.add_argument("--case", nargs="+", choices=("vsa", "ur10"), default=["vsa", "ur10"],
                        help="case studies to measure (default: both)")
    table1.add_argument("--steps", type=int, default=5, help="updates timed per point (default 5)")
    table1.add_argument("--skip-slow", action="store_true",
                        help="leave CII and RTI out of the UR10 closed loop (about 8 minutes)")
    table1.add_argument("--quiet", action="store_true", help="no progress bars")
    table1.set_defaults(func=_table1)

    appendix = sub.add_parser("appendix", help="first corrections of (18), (37), (28) against a re-solve")
    appendix.add_argument("--out", default="out/appendix", help="output directory (default: out/appendix)")
    appendix.add_argument("--case", nargs="+", choices=("lq", "ur10"), default=["lq", "ur10"],
                          help="problems (default: both; ur10 re-solves 1 ms plans, a few minutes)")
    appendix.add_argument("--quiet", action="store_true", help="no progress bars")
    appendix.set_defaults(func=_appendix)

    sweep = sub.add_parser(
        "sweep", help="Monte Carlo robustness sweep: seeded perturbations (and UR10 model errors)")
    sweep.add_argument("--case", choices=("vsa", "ur10"), default="vsa")
    sweep.add_argument("--runs", type=int, default=20)
    sweep.add_argument("--controllers", default=None,
                       help="comma-separated (default: feedforward,offline_gated_feedback,ci on the "
                            "joint, feedforward,ci,saturated_lqr on the UR10)")
    sweep.add_argument("--seed", type=int, default=0)
    sweep.add_argument("--config", default=None, help='JSON file: {"pulses": {"count": ..., '
                       '"start": [a, b], "duration": [a, b], "amplitude": [a, b], "scale": [...]}, '
                       '"model_error": {"mass_spread": ..., "payload_mass": ..., '
                       '"known_friction_fraction": ...}}')
    sweep.add_argument("--scheduler", default=None,
                       help="a Dask scheduler address (default: local processes)")
    sweep.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    sweep.add_argument("--out", default="out/sweep")
    sweep.add_argument("--quiet", action="store_true")
    sweep.set_defaults(func=_sweep)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
