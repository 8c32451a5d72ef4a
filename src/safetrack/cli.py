"""The ``safetrack`` command line (DESIGN section 4).

Exit status: 0 success, 2 bad input (one line on stderr, no traceback), 1 internal error.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback

import numpy as np

from safetrack.errors import InputError


def _plan(args: argparse.Namespace) -> int:
    from safetrack.config import load_problem
    from safetrack.planning import get_planner

    problem = load_problem(args.problem)
    if args.planner is not None:
        from safetrack.config import PlannerConfig, validate

        config = validate(
            PlannerConfig, {**problem.planner.model_dump(), "kind": args.planner}, "--planner"
        )
        problem = type(problem)(**{**problem.__dict__, "planner": config})
    result = get_planner(problem.planner).plan(problem, np.random.default_rng(problem.seed))
    if args.figure:
        from safetrack.viz.plots import plot_plan

        plot_plan(problem, result, args.figure)
    print(json.dumps(result.to_json(), indent=1))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from safetrack.experiments.bench import SECTIONS, run_bench

    sections = args.sections.split(",") if args.sections else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise InputError(f"--sections: unknown {', '.join(unknown)}; known: {', '.join(SECTIONS)}")
    print(run_bench(sections, quick=args.quick, out=args.out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safetrack",
        description="Multi-robot localization and target tracking with connectivity "
        "maintenance and collision avoidance.",
    )
    from safetrack import __version__

    parser.add_argument("--version", action="version", version=f"safetrack {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    plan = commands.add_parser(
        "plan",
        help="one planning decision from a belief snapshot (prints JSON)",
        description="Choose every robot's input for one step from a problem file "
        '{"robots": {"mean", "cov"}, "targets": {"mean", "cov"}, "model", "planner", '
        '"seed"} and print {"planner", "controls", "objective", "trace_robots", '
        '"trace_targets", "evaluations", "time_ms", "status"} as JSON.',
    )
    plan.add_argument("problem", metavar="PROBLEM.json", help="the planning problem")
    plan.add_argument("--planner", help="override the problem's planner.kind")
    plan.add_argument("--figure", metavar="PNG", help="also draw the decision to this file")
    plan.set_defaults(handler=_plan)

    bench = commands.add_parser(
        "bench",
        help="measure speed and greedy's gap; prints a table",
        description="Benchmarks: medians and spreads over repeated runs on this machine.",
    )
    bench.add_argument("--sections", help="comma-separated subset (default: all)")
    bench.add_argument("--quick", action="store_true", help="small sizes, few repeats")
    bench.add_argument("--out", metavar="JSON", help="also write the rows to this file")
    bench.set_defaults(handler=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except InputError as error:
        print(f"safetrack: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("safetrack: interrupted", file=sys.stderr)
        return 130
    except Exception:  # a bug: say so, with the traceback that helps fix it
        traceback.print_exc()
        print(
            "safetrack: internal error (please report it with the traceback above)", file=sys.stderr
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
