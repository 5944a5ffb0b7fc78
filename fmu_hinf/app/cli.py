"""fmu-hinf: hybrid, partially data-driven H-infinity tracking control of linear Ito systems, as FMUs.

One subcommand per job; errors are one readable line on stderr (exit status 2
for input a user can fix, 1 for other failures).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import warnings

import numpy as np

from ..core import interrupts
from ..core.errors import EstimationWarning, FmuHinfError, InputError, SamplingWarning
from ..core.jsonsafe import json_safe
from ..core.options import ESTIMATOR, METHOD, SCHEME, THEOREM3
from ..core.threads import single_threaded
from .figures import ERROR_SCALES
from .progress import progress
from .scenario_files import builtin_scenarios, load_scenario


def print_json(data) -> None:
    json.dump(json_safe(data), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def _design(args) -> int:
    from ..synthesis.pipeline import design_scenario
    from .reports import format_design

    scenario = load_scenario(args.scenario)
    design = design_scenario(scenario, rho=args.rho, method=args.method, estimator=args.estimator,
                             theorem3=args.theorem3, discount=args.discount)
    if args.json:
        print_json({"scenario": scenario.name, **design.to_dict()})
    else:
        print(format_design(design, f"{scenario.name}: {scenario.title}"))
    return 0


def _montecarlo(args) -> int:
    from ..analysis import kernel
    from ..analysis.moments import exact_moments, scheme_moments
    from ..analysis.montecarlo import run_monte_carlo

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    if args.adapt:
        scenario = scenario.replace(adapt=True)
    if scenario.deterministic and scenario.single_model and kernel.available() and not kernel.ready():
        print("montecarlo: loading the compiled kernel (the first run after an install compiles it, which takes "
              "up to a minute; it is cached for the runs after)", file=sys.stderr, flush=True)
    with progress(args.paths, "montecarlo", "path") as advance:
        # the per-point second moments are the costliest statistic, and nothing here prints them
        mc = run_monte_carlo(scenario, args.paths, scheme=args.scheme, antithetic=args.antithetic,
                             chunk=args.chunk, second_moments=False, progress=advance)
    effort = mc.design.stage3.objective == "effort"
    rho = scenario.rho
    star_mc = [mc.star(rho, stage, effort) for stage in (2, 3)]
    scheme = args.scheme or scenario.scheme
    n, durations = scenario.n, mc.durations
    try:
        # what the Monte Carlo estimates (its scheme's exact moments), the continuous-time loop it discretises,
        # and the loop of the theorems (feedback on x̃(t), the design model)
        of_scheme = scheme_moments(scenario, mc.design, scheme=scheme)
        moments = exact_moments(scenario, mc.design)
        theorem = exact_moments(scenario, mc.design, model="design", control="continuous")
        exact = {label: {"star": [m.star(rho, stage, riemann=True) for stage in (2, 3)],
                         "final": float(np.trace(m.second[-1][:n, :n])),
                         "rms": np.sqrt(m.integral("e2", riemann=True) / durations).tolist()}
                 for label, m in (("scheme", of_scheme), ("exact", moments))}
        star_theorem = [theorem.star(rho, stage) for stage in (2, 3)]
        weak = {"star_lhs": [a[0] - b[0] for a, b in zip(exact["scheme"]["star"], exact["exact"]["star"])],
                "star_rhs": [a[1] - b[1] for a, b in zip(exact["scheme"]["star"], exact["exact"]["star"])],
                "E_x_Tf_squared": exact["scheme"]["final"] - exact["exact"]["final"],
                "stage_rms_e": [a - b for a, b in zip(exact["scheme"]["rms"], exact["exact"]["rms"])]}
        exact_note = None
    except InputError as exc:
        unknown = {"star": [(None, None), (None, None)], "final": None, "rms": [None] * 3}
        exact, star_theorem, weak = {"scheme": unknown, "exact": unknown}, [(None, None), (None, None)], None
        exact_note = str(exc)
    star_exact, final_exact = exact["exact"]["star"], exact["exact"]["final"]
    redesigned = mc.adaptation["paths_redesigned"] if mc.adaptation is not None else 0.0
    # (★) is stated for one pair of gains; a path that re-designed ran others after its re-design
    star_note = None
    if redesigned:
        star_note = (f"{redesigned:.1%} of the paths re-designed: for them the Monte Carlo (★) columns, which weigh "
                     f"x̃ with the tN design's P2 and P3, are not the theorem's check"
                     + ("; the exact columns are the tN design's loop without re-designs" if exact_note is None
                        else ""))
    rms, rms_se = mc.stage_rms_e()
    mean, mean_se = mc.stage_mean_e()
    final = mc.final_x2()
    summary = {
        "scenario": scenario.name, "paths": args.paths, "seed": scenario.seed,
        "scheme": scheme, "antithetic": args.antithetic,
        "stage_mean_e": mean, "stage_mean_e_se": mean_se, "stage_rms_e": rms, "stage_rms_e_se": rms_se,
        "star_stages": [2, 3],
        "star_lhs_mc": [lhs[0] for lhs, _ in star_mc], "star_lhs_mc_se": [lhs[1] for lhs, _ in star_mc],
        "star_rhs_mc": [rhs[0] for _, rhs in star_mc], "star_rhs_mc_se": [rhs[1] for _, rhs in star_mc],
        "star_lhs_scheme": [lhs for lhs, _ in exact["scheme"]["star"]],
        "star_rhs_scheme": [rhs for _, rhs in exact["scheme"]["star"]],
        "star_lhs_exact": [lhs for lhs, _ in star_exact], "star_rhs_exact": [rhs for _, rhs in star_exact],
        "star_lhs_theorem": [lhs for lhs, _ in star_theorem], "star_rhs_theorem": [rhs for _, rhs in star_theorem],
        "stage_rms_e_scheme": exact["scheme"]["rms"], "stage_rms_e_exact": exact["exact"]["rms"],
        "E_x_Tf_squared_mc": final[0], "E_x_Tf_squared_mc_se": final[1],
        "E_x_Tf_squared_scheme": exact["scheme"]["final"], "E_x_Tf_squared_exact": final_exact,
        "weak_error": weak, "exact_note": exact_note, "star_note": star_note, "adaptation": mc.adaptation,
    }
    if args.json:
        print_json(summary)
        return 0
    print(f"{scenario.name}: {args.paths} paths, seed {scenario.seed}, {summary['scheme']}")
    print("stage   mean |e| ± se            RMS |e| ± se")
    for stage in range(3):
        print(f"  {stage + 1}     {mean[stage]:.6g} ± {mean_se[stage]:.2g}      {rms[stage]:.6g} ± {rms_se[stage]:.2g}")
    fmt = lambda value: "—" if value is None else f"{value:.6g}"  # noqa: E731
    print(f"(★)       LHS (Monte Carlo)      RHS (Monte Carlo)      {scheme + ' exact':>13} LHS, RHS"
          "    continuous-time LHS, RHS")
    for index, stage in enumerate((2, 3)):
        (lhs, lhs_se), (rhs, rhs_se) = star_mc[index]
        of_scheme, continuous = exact["scheme"]["star"][index], star_exact[index]
        print(f"  stage {stage}  {lhs:.6g} ± {lhs_se:.2g}    {rhs:.6g} ± {rhs_se:.2g}    "
              f"{fmt(of_scheme[0]):>10}, {fmt(of_scheme[1]):<10}   {fmt(continuous[0]):>10}, {fmt(continuous[1])}")
    if exact_note:
        print(f"  exact moments: {exact_note}")
    if star_note:
        print(f"  {star_note}")
    if mc.adaptation is not None:
        a = mc.adaptation
        print(f"adaptation: per path {a['alarms']:.3g} alarms, {a['redesigns']:.3g} re-designs, {a['refused']:.3g} "
              f"refused; {a['paths_with_alarm']:.1%} of the paths raised an alarm")
    print(f"E|x(Tf)|²: {final[0]:.6g} ± {final[1]:.2g} (Monte Carlo), {fmt(exact['scheme']['final'])} ({scheme}, "
          f"exact), {fmt(final_exact)} (continuous time)")
    if weak:
        print(f"  the Monte Carlo estimates its scheme's moments; their distance to the continuous-time loop is the "
              f"weak error, not sampling error\n  (weak error of E|x(Tf)|²: {weak['E_x_Tf_squared']:.3g}, of RMS |e| "
              f"by stage: {', '.join(f'{value:.3g}' for value in weak['stage_rms_e'])})")
    return 0


def _build(args) -> int:
    from ..fmu.build import build_fmus, validate

    scenario = load_scenario(args.scenario)
    built = build_fmus(scenario, args.output, native=args.native, fmi=args.fmi, plain=args.plain)
    for role, path in built.paths.items():
        problems = validate(path)
        print(f"{path}  ({role}; validate_fmu: {'no problems' if not problems else '; '.join(problems)})")
    return 0


def _run(args) -> int:
    from ..cosim.master import run_cosimulation
    from ..fmu.build import ensure_fmus
    from .reports import results_folder, write_results

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    if args.adapt:
        scenario = scenario.replace(adapt=True)
    folder = results_folder(args.output or f"results/{scenario.folder_name}", scenario)  # before the work
    fmus = ensure_fmus(scenario, args.fmus, native=args.native, fmi=args.fmi)
    times = scenario.grid()
    steps = 2 * (times.size - 1) - int(np.searchsorted(times, scenario.T1))  # the fork re-runs [T1, Tf]
    with progress(steps, "co-simulation", "step", quiet=args.json) as advance:
        result = run_cosimulation(scenario, fmus, ordering=args.ordering, exogenous=args.exogenous, fork=True,
                                  logging_on=args.fmu_logging, progress=advance)
    data = write_results(folder, result, scenario, plots=not args.no_plots, error_scale=args.error_scale)
    if args.json:
        print_json(data)
        return 0
    rms = data["stage_rms_e"]
    fork = data["fork"]
    print(f"{scenario.name}: {scenario.title}")
    print(f"  {data['fmus']} FMUs, seed {data['seed']}, {data['ordering']}, "
          f"exogenous inputs from the {data['exogenous']}, "
          f"{data['steps']} steps in {data['wall_time']:.2f} s ({data['steps_per_second']:.0f} steps/s)")
    print("  stage switches: " + ", ".join(f"t = {s['time']:g} → {s['stage']}" for s in data["switches"]))
    print(f"  RMS |e| by stage: {rms[0]:.5g} | {rms[1]:.5g} | {rms[2]:.5g}")
    if data["ordering"] == "jacobi":
        print("    (jacobi: the controller answers the previous point's inputs, so each stage and its RMS start\n"
              "     one step after the schedule; the fork below uses the schedule's [T1, Tf], hence its stage-3 RMS)")
    print(f"  Ar_hat = {np.round(np.array(data['Ar_hat']), 4).tolist()}")
    print(f"  certificates: max eig H1 = {data['cert2_max_eig']:.3g}, H2 = {data['cert3_max_eig']:.3g}")
    print(f"  fork at T1 = {fork['T1']:g} (same noise): RMS |e| on [T1, Tf] with stage 3 {fork['stage3']['rms_e']:.5g},"
          f" staying in stage 2 {fork['stay_in_stage2']['rms_e']:.5g} (ratio {fork['ratio_rms']:.3f})")
    if "adaptation" in data:
        adaptation = data["adaptation"]
        for entry in adaptation["log"]:
            print(f"  adaptation at t = {entry['time']:g}: alarms {entry['alarm_count']}, re-designs "
                  f"{entry['redesign_count']}, refused {entry['refused_count']} (gains in force designed at t = "
                  f"{entry['design_time']:g})")
        if not adaptation["log"]:
            print("  adaptation: no alarm")
        verdict = "the same as" if adaptation["agrees"] else "NOT the same as"
        print(f"  the re-designs are {verdict} the numpy engine's on this path (largest |x − x_engine| = "
              f"{adaptation['max_x_difference']:.2g})")
    for name, path in data["files"].items():
        print(f"  {name:12s} {path}")
    return 0


def _export_ssp(args) -> int:
    from ..fmu.build import ensure_fmus
    from ..interop.ssp import check_fmi_version, export_ssp, ssp_target

    scenario = load_scenario(args.scenario)
    check_fmi_version(args.fmi)
    target = ssp_target(args.output)  # before the work
    connect = {}
    for item in args.connect or []:
        ours, _, theirs = item.partition("=")
        if not ours or not theirs:
            raise InputError("connect", f"expected CONNECTOR=NAME (such as x[1]=position), got {item!r}")
        connect[ours.strip()] = theirs.strip()
    path = export_ssp(scenario, target, ensure_fmus(scenario, args.fmus, native=args.native, fmi=args.fmi),
                      plant=args.plant, connect=connect)
    print(path)
    return 0


def _check(args) -> int:
    from ..interop.conformance import check

    failed = 0
    for path in args.paths:
        for result in check(path):
            print(result.line())
            failed += not result.passed
    return 1 if failed else 0


def _regress(args) -> int:
    from ..interop.regress import format_reports, regress

    reports = regress([load_scenario(name) for name in args.scenario or builtin_scenarios()], update=args.update)
    print(format_reports(reports))
    return 1 if any(report.failures for report in reports) else 0


def _sweep(args) -> int:
    from .reports import results_folder
    from .sweep import expand, parse_grid, run_sweep, summarise, write_plots, write_table

    scenario = load_scenario(args.scenario)
    grid = parse_grid(args.grid or [])
    folder = str(results_folder(args.output or f"results/sweep-{scenario.folder_name}", scenario))
    total = len(expand(grid, args.seeds))
    table = os.path.join(folder, "sweep.csv")
    try:
        with progress(total, f"sweep ({args.backend})", "task", quiet=args.json) as advance:
            rows = run_sweep(scenario, grid, args.seeds, backend=args.backend, scheduler=args.scheduler,
                             workers=args.workers, folder=args.fmus, native=args.native, fmi=args.fmi,
                             table=table, resume=args.resume, progress=advance)
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, interrupts.Interrupted) else signal.SIGINT
        raise interrupts.Interrupted(signum, f"the finished tasks are in {table}, --resume runs the others") from None
    table = write_table(rows, table)  # in task order
    plots = write_plots(rows, grid, folder) if grid and not args.no_plots else []
    summary = summarise(rows, grid)
    if args.json:
        print_json({"table": str(table), "plots": plots, "points": summary})
        return 0
    from ..fmu.build import variant_name
    backend = args.backend + (f" ({variant_name(native=args.native, fmi=args.fmi)} FMUs)" if args.backend == "cosim"
                              else "")
    print(f"{scenario.name}: {len(rows)} tasks ({len(summary)} grid points × {args.seeds} seeds), "
          f"backend {backend}, scheduler {args.scheduler}")
    names = list(grid)
    print("  " + "".join(f"{name:>10}" for name in names) + "  feasible   mean RMS |e| by stage (1 | 2 | 3)")
    for point in summary:
        rms = " | ".join(f"{value:.4g}" for value in point["mean_rms_e"])
        line = "".join(f"{point['parameters'][name]!s:>10}" for name in names)
        print(f"  {line}  {point['feasible']:>3}/{point['tasks']:<4}  {rms if point['feasible'] else point['reason']}")
    print(f"  table      {table}")
    for path in plots:
        print(f"  figure     {path}")
    return 0


def _add_design_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rho", type=float, help="attenuation level (default: the scenario's)")
    parser.add_argument("--method", choices=METHOD.values, help="synthesis route (default: the scenario's)")
    parser.add_argument("--estimator", choices=ESTIMATOR.values, help="Theorem 1 estimator")
    parser.add_argument("--theorem3", choices=THEOREM3.values, help="Theorem 3 design objective")
    parser.add_argument("--discount", type=float, help="discount α ≥ 0 (for a non-Hurwitz Âr)")


def _add_adapt_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--adapt", action="store_true",
                        help="the controller watches its reference model after tN and re-designs when it changes "
                             "(the scenario's [adaptation] options; see docs/adaptation.md)")


def _add_variant_options(parser: argparse.ArgumentParser, fmi_help: str = "FMI version of the native FMUs "
                                                                           "(default 2)") -> None:
    parser.add_argument("--native", action="store_true",
                        help="native C FMUs, which run with no Python where they are loaded (default: Python-source)")
    parser.add_argument("--fmi", type=int, choices=(2, 3), default=2, help=fmi_help)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(prog="fmu-hinf", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--version", action="version", version=f"fmu-hinf {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    design = commands.add_parser("design", help="estimate Âr and design K2, K3 with their certificates")
    design.add_argument("scenario", help="built-in name (example1 … example5) or a TOML file")
    _add_design_options(design)
    design.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    design.set_defaults(handler=_design)

    run = commands.add_parser("run", help="build (when needed) and co-simulate the four FMUs; CSV, JSON, figures")
    run.add_argument("scenario", help="built-in name or a TOML file")
    run.add_argument("-o", "--output", help="results folder (default: results/SCENARIO)")
    run.add_argument("--fmus", help="where the FMUs are built or reused (default: fmu-build/SCENARIO, "
                                    "fmu-build/SCENARIO-native-fmi2 and so on for native FMUs)")
    _add_variant_options(run)
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--ordering", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                     help="gauss-seidel: u(t) from x(t) (default); jacobi: every FMU on the previous outputs")
    run.add_argument("--exogenous", choices=("master", "fmu"), default="master",
                     help="dW and disturbances from the master's generator or from the ExogenousSource FMU")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    run.add_argument("--error-scale", choices=ERROR_SCALES, default="linear",
                     help="vertical axis of the |e| figure: linear, with each stage's RMS drawn over it "
                          "(default), or log")
    run.add_argument("--fmu-logging", action="store_true", help="instantiate the FMUs with loggingOn")
    _add_adapt_option(run)
    run.add_argument("--json", action="store_true", help="print the JSON summary instead of the table")
    run.set_defaults(handler=_run)

    build = commands.add_parser("build", help="build the four FMUs of a scenario (plant, reference, source, controller)")
    build.add_argument("scenario", help="built-in name or a TOML file")
    build.add_argument("-o", "--output", help="output folder (default: fmu-build/SCENARIO, "
                                              "fmu-build/SCENARIO-native-fmi2 and so on for native FMUs)")
    _add_variant_options(build)
    build.add_argument("--plain", action="store_true",
                       help="pythonfmu's binary alone: no status shim, no libpython promotion for C hosts")
    build.set_defaults(handler=_build)

    ssp = commands.add_parser("export-ssp", help="the scenario's four FMUs as one SSP 1.0 package")
    ssp.add_argument("scenario", help="built-in name or a TOML file")
    ssp.add_argument("-o", "--output", required=True,
                     help="the .ssp file to write (its folder is created when it does not exist)")
    ssp.add_argument("--fmus", help="where the FMUs are built or reused (default: as for build)")
    _add_variant_options(ssp, "FMI version of the FMUs: 2 (SSP 1.0 connects FMI 2.0 units, so an SSP carries "
                              "FMI 2.0 FMUs; load FMI 3.0 ones into your tool one by one)")
    ssp.add_argument("--plant", help="your own FMI 2.0 plant FMU, driven by the controller in place of the "
                                     "scenario's StochasticPlant")
    ssp.add_argument("--connect", action="append", metavar="CONNECTOR=NAME",
                     help="your plant's name for one of the plant's connectors, e.g. x[1]=position (repeatable); "
                          "noise inputs it does not have stay unconnected")
    ssp.set_defaults(handler=_export_ssp)

    check = commands.add_parser("check", help="validate_fmu, fmutool -check and a smoke run for .fmu/.ssp files")
    check.add_argument("paths", nargs="+", help=".fmu or .ssp files")
    check.set_defaults(handler=_check)

    regress = commands.add_parser("regress", help="run the built-in scenarios against the stored references")
    regress.add_argument("--update", action="store_true", help="re-baseline: overwrite the references")
    regress.add_argument("--scenario", action="append", help="only this built-in scenario (repeatable)")
    regress.set_defaults(handler=_regress)

    sweep = commands.add_parser("sweep", help="grid × seeds on dask.distributed: one table row per task, plots")
    sweep.add_argument("scenario", help="built-in name or a TOML file")
    sweep.add_argument("--grid", action="append", metavar="NAME=V1,V2,…",
                       help="a swept field (repeatable): rho, T1, tN, h, discount, margin, estimator, method, theorem3")
    sweep.add_argument("--seeds", type=int, default=1, help="seeds per grid point, from the scenario's seed on")
    sweep.add_argument("--backend", choices=("engine", "cosim"), default="engine",
                       help="engine: the numpy engine; cosim: the four FMUs through the fmpy master")
    sweep.add_argument("--scheduler", default="local",
                       help="local (a LocalCluster, default), serial (this process) or a scheduler address "
                            "such as tcp://host:8786")
    sweep.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                       help="LocalCluster worker processes (default: the number of cores)")
    sweep.add_argument("-o", "--output", help="results folder (default: results/sweep-SCENARIO)")
    sweep.add_argument("--fmus", default="fmu-build/sweep", help="where the driver builds the FMU sets (cosim)")
    sweep.add_argument("--resume", action="store_true",
                       help="keep the rows the table already holds for this sweep and run only the other tasks")
    _add_variant_options(sweep)
    sweep.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    sweep.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    sweep.set_defaults(handler=_sweep)

    montecarlo = commands.add_parser("montecarlo", help="many-path Monte Carlo: stage-wise errors and both sides of (★)")
    montecarlo.add_argument("scenario", help="built-in name or a TOML file")
    montecarlo.add_argument("--paths", type=int, required=True, help="number of paths")
    montecarlo.add_argument("--seed", type=int, help="override the scenario's seed")
    montecarlo.add_argument("--scheme", choices=SCHEME.values, help="SDE scheme (default: the scenario's)")
    montecarlo.add_argument("--antithetic", action="store_true", help="antithetic Brownian pairs")
    montecarlo.add_argument("--chunk", type=int, default=2000, help="paths per chunk (bounds the memory)")
    _add_adapt_option(montecarlo)
    montecarlo.add_argument("--json", action="store_true", help="print one JSON object")
    montecarlo.set_defaults(handler=_montecarlo)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    interrupts.install()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", EstimationWarning)
            warnings.simplefilter("always", SamplingWarning)
            return single_threaded(args.handler)(args)
    except InputError as exc:
        print(f"fmu-hinf: error: {exc}", file=sys.stderr)
        return 2
    except FmuHinfError as exc:
        print(f"fmu-hinf: error: {type(exc).__name__}: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stdout = open(os.devnull, "w")
        return 0
    except KeyboardInterrupt as exc:
        stopped = exc if isinstance(exc, interrupts.Interrupted) else interrupts.Interrupted(signal.SIGINT)
        note = f"; {stopped.note}" if stopped.note else ""
        print(f"fmu-hinf: interrupted ({signal.Signals(stopped.signum).name}){note}", file=sys.stderr)
        return stopped.exit_status


if __name__ == "__main__":
    sys.exit(main())
