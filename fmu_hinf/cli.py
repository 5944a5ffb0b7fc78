"""The ``fmu-hinf`` command line: one subcommand per job, errors as one readable line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings

import numpy as np

from .errors import EstimationWarning, InputError


def json_safe(value):
    """Plain JSON data: arrays to lists, non-finite floats to None (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(key): json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def print_json(data) -> None:
    json.dump(json_safe(data), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def _design(args) -> int:
    from .design import design_scenario, format_design
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    design = design_scenario(scenario, rho=args.rho, method=args.method, estimator=args.estimator,
                             theorem3=args.theorem3, discount=args.discount)
    if args.json:
        print_json({"scenario": scenario.name, **design.to_dict()})
    else:
        print(format_design(design, f"{scenario.name}: {scenario.title}"))
    return 0


def _add_design_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rho", type=float, help="attenuation level (default: the scenario's)")
    parser.add_argument("--method", choices=("riccati", "lmi"), help="synthesis route (default: the scenario's)")
    parser.add_argument("--estimator", choices=("difference", "logm"), help="Theorem 1 estimator")
    parser.add_argument("--theorem3", choices=("min-norm", "effort"), help="Theorem 3 design objective")
    parser.add_argument("--discount", type=float, help="discount α ≥ 0 (for a non-Hurwitz Âr)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fmu-hinf", description=__doc__.splitlines()[0] if __doc__ else None)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    design = commands.add_parser("design", help="estimate Âr and design K2, K3 with their certificates")
    design.add_argument("scenario", help="built-in name (example1, example2, example3) or a TOML file")
    _add_design_options(design)
    design.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    design.set_defaults(handler=_design)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", EstimationWarning)
            return args.handler(args)
    except InputError as exc:
        print(f"fmu-hinf: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stdout = open(os.devnull, "w")
        return 0
    except KeyboardInterrupt:
        print("fmu-hinf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
