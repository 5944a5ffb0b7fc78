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


def _montecarlo(args) -> int:
    from tqdm import tqdm

    from .errors import InputError as _InputError
    from .moments import exact_moments
    from .montecarlo import run_monte_carlo
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    with tqdm(total=args.paths, desc="paths", unit="path", disable=args.json or not sys.stderr.isatty(),
              file=sys.stderr) as bar:
        mc = run_monte_carlo(scenario, args.paths, scheme=args.scheme, antithetic=args.antithetic,
                             chunk=args.chunk, progress=bar.update)
    effort = mc.design.stage3.objective == "effort"
    rho = scenario.rho
    star_mc = [mc.star(rho, stage, effort) for stage in (2, 3)]
    try:
        moments = exact_moments(scenario, mc.design)
        theorem = exact_moments(scenario, mc.design, model="design", control="continuous")
        star_exact = [moments.star(rho, stage, riemann=True) for stage in (2, 3)]
        star_theorem = [theorem.star(rho, stage) for stage in (2, 3)]
        final_exact = float(np.trace(moments.second[-1][:scenario.n, :scenario.n]))
        exact_note = None
    except _InputError as exc:
        star_exact = star_theorem = [(None, None), (None, None)]
        final_exact, exact_note = None, str(exc)
    rms, rms_se = mc.stage_rms_e()
    mean, mean_se = mc.stage_mean_e()
    final = mc.expectation(mc.final_x2)
    summary = {
        "scenario": scenario.name, "paths": args.paths, "seed": scenario.seed,
        "scheme": args.scheme or scenario.scheme, "antithetic": args.antithetic,
        "stage_mean_e": mean, "stage_mean_e_se": mean_se, "stage_rms_e": rms, "stage_rms_e_se": rms_se,
        "star_stages": [2, 3],
        "star_lhs_mc": [lhs[0] for lhs, _ in star_mc], "star_lhs_mc_se": [lhs[1] for lhs, _ in star_mc],
        "star_rhs_mc": [rhs[0] for _, rhs in star_mc], "star_rhs_mc_se": [rhs[1] for _, rhs in star_mc],
        "star_lhs_exact": [lhs for lhs, _ in star_exact], "star_rhs_exact": [rhs for _, rhs in star_exact],
        "star_lhs_theorem": [lhs for lhs, _ in star_theorem], "star_rhs_theorem": [rhs for _, rhs in star_theorem],
        "E_x_Tf_squared_mc": final[0], "E_x_Tf_squared_mc_se": final[1], "E_x_Tf_squared_exact": final_exact,
        "exact_note": exact_note,
    }
    if args.json:
        print_json(summary)
        return 0
    print(f"{scenario.name}: {args.paths} paths, seed {scenario.seed}, {summary['scheme']}")
    print("stage   mean |e| ± se            RMS |e| ± se")
    for stage in range(3):
        print(f"  {stage + 1}     {mean[stage]:.6g} ± {mean_se[stage]:.2g}      {rms[stage]:.6g} ± {rms_se[stage]:.2g}")
    print("(★)       LHS (Monte Carlo)        RHS (Monte Carlo)        LHS exact    RHS exact")
    for index, stage in enumerate((2, 3)):
        (lhs, lhs_se), (rhs, rhs_se) = star_mc[index]
        exact = star_exact[index]
        fmt = lambda value: "—" if value is None else f"{value:.6g}"  # noqa: E731
        print(f"  stage {stage}  {lhs:.6g} ± {lhs_se:.2g}    {rhs:.6g} ± {rhs_se:.2g}    "
              f"{fmt(exact[0]):>10}   {fmt(exact[1]):>10}")
    if exact_note:
        print(f"  exact moments: {exact_note}")
    print(f"E|x(Tf)|²: {final[0]:.6g} ± {final[1]:.2g} (Monte Carlo), "
          + ("—" if final_exact is None else f"{final_exact:.6g} (exact)"))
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

    montecarlo = commands.add_parser("montecarlo", help="many-path Monte Carlo: stage-wise errors and both sides of (★)")
    montecarlo.add_argument("scenario", help="built-in name or a TOML file")
    montecarlo.add_argument("--paths", type=int, required=True, help="number of paths")
    montecarlo.add_argument("--seed", type=int, help="override the scenario's seed")
    montecarlo.add_argument("--scheme", choices=("milstein", "em"), help="SDE scheme (default: the scenario's)")
    montecarlo.add_argument("--antithetic", action="store_true", help="antithetic Brownian pairs")
    montecarlo.add_argument("--chunk", type=int, default=2000, help="paths per chunk (bounds the memory)")
    montecarlo.add_argument("--json", action="store_true", help="print one JSON object")
    montecarlo.set_defaults(handler=_montecarlo)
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
