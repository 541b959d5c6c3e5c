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
    config = dataclasses.replace(config, **overrides)
    results = run_and_report(config, out_dir=pathlib.Path(args.out), reference=args.reference,
                             replay=not args.no_replay, progress=not args.quiet)
    if args.quiet:
        return 0
    print(json.dumps(results["solver"], indent=2))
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
                     help="also solve with DirectCollocation + SNOPT (default: on)")
    vsa.add_argument("--no-replay", action="store_true", help="skip the Meshcat HTML replay")
    vsa.add_argument("--quiet", action="store_true", help="no progress bars")
    vsa.set_defaults(func=_vsa)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
