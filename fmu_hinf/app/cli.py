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
from pathlib import Path

import numpy as np

from ..core import interrupts
from ..core.folders import removed_if_left_empty
from ..core.errors import EstimationWarning, FmuHinfError, InputError, PlatformWarning, SamplingWarning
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

    scenario = _scenario(args)
    design = design_scenario(scenario, rho=args.rho, method=args.method, estimator=args.estimator,
                             theorem3=args.theorem3, discount=args.discount)
    if args.json:
        print_json({"scenario": scenario.name, **design.to_dict()})
    else:
        print(format_design(design, f"{scenario.name}: {scenario.title}", scenario))
    return 0


def _scenario(args, scenario=None):
    """The scenario a command names (or ``scenario``), with its --seed and --adapt applied where the command has
    them."""
    scenario = load_scenario(args.scenario) if scenario is None else scenario
    if getattr(args, "seed", None) is not None:
        scenario = scenario.replace(seed=args.seed)
    if getattr(args, "adapt", False):
        scenario = scenario.replace(adapt=True)
    return scenario


def _connect(args) -> dict:
    """--connect CONNECTOR=NAME, repeated, as ``{connector: name}``."""
    connect = {}
    for item in args.connect or []:
        ours, _, theirs = item.partition("=")
        if not ours or not theirs:
            raise InputError("connect", f"expected CONNECTOR=NAME (such as x[1]=position), got {item!r}")
        connect[ours.strip()] = theirs.strip()
    if connect and not args.plant:
        raise InputError("connect", "renames the connectors of your own plant FMU; give it with --plant")
    return connect


def _loop(args, stack):
    """What `run` co-simulates: (scenario, FMUs or None when the scenario's are to be built or reused, a plant of
    one's own or None, parameters to set, where the noise comes from). An SSP package is opened in ``stack``."""
    from ..cosim.wiring import own_plant
    if not str(args.scenario).endswith(".ssp"):
        if args.scenario_of_package:
            raise InputError("scenario", "--scenario names the scenario of an SSP package run as `run FILE.ssp`")
        scenario = _scenario(args)
        connect = _connect(args)
        plant = own_plant(scenario, args.plant, connect) if args.plant else None
        return scenario, None, plant, {}, args.exogenous or "master"
    from dataclasses import replace
    from ..interop.ssp import SCENARIO_RESOURCE, open_package, package_loop
    from .scenario_files import scenario_from_dict
    for option, given in (("plant", args.plant), ("connect", args.connect), ("fmus", args.fmus),
                          ("native", args.native), ("fmi", args.fmi != 2)):
        if given:
            raise InputError(option, "applies to a scenario's own FMUs; an SSP package brings its FMUs and says how "
                                     "they connect")
    try:
        package = stack.enter_context(open_package(args.scenario))
        if args.scenario_of_package:
            scenario, origin = load_scenario(args.scenario_of_package), str(args.scenario_of_package)
        elif package.scenario_data is None:
            raise InputError("scenario", f"{package.path.name} does not carry the scenario it was made for "
                                         f"(export-ssp stores it as {SCENARIO_RESOURCE}); name it with --scenario FILE")
        else:
            scenario, origin = scenario_from_dict(package.scenario_data), f"the scenario it carries ({SCENARIO_RESOURCE})"
        # its results are the package's: results/STEM of the .ssp, and a folder of another's is refused
        scenario = _scenario(args, replace(scenario, source=str(package.path.resolve())))
        fmus, plant, parameters = package_loop(package, scenario, origin)
    except BaseException:
        stack.close()
        raise
    return scenario, fmus, plant, parameters, args.exogenous or "fmu"


def _platforms(args):
    """--platforms as build_fmus takes it: None (every platform the toolchain builds), "all" or a list; a command
    without the option (run, sweep) runs the FMUs here, so its native FMUs carry this machine's platform alone."""
    from ..fmu.platforms import host_platform
    if not args.native:
        if getattr(args, "platforms", None) is not None:
            raise InputError("platforms", "--platforms applies to native FMUs (--native)")
        return None
    if not hasattr(args, "platforms"):
        return [host_platform(args.fmi)]
    if args.platforms in (None, "all"):
        return args.platforms
    return [name.strip() for name in args.platforms.split(",") if name.strip()]


def _not_built(built) -> list[str]:
    return [f"{name}: not built, {reason}" for name, reason in built.missing_platforms.items()]


def _fmus(scenario, folder, args, *, quiet: bool = False):
    """The scenario's FMUs of the variant the options ask for: reused when current, else built with progress."""
    from ..fmu.build import current_fmus, default_folder, ensure_fmus, variant_name
    folder = folder or default_folder(scenario, variant_name(native=args.native, fmi=args.fmi))
    options = dict(native=args.native, fmi=args.fmi, platforms=_platforms(args))
    if current_fmus(scenario, folder, **options) is not None:
        return ensure_fmus(scenario, folder, **options)
    with progress(4, "building the FMUs", "FMU", quiet=quiet) as advance:
        return ensure_fmus(scenario, folder, progress=advance, **options)


def _note(quiet: bool):
    """A function that says one line on stderr (nothing when quiet: --json keeps stderr quiet)."""
    return (lambda line: None) if quiet else (lambda line: print(f"montecarlo: {line}", file=sys.stderr, flush=True))


def _montecarlo(args) -> int:
    from ..analysis.comparison import monte_carlo_summary
    from ..analysis.montecarlo import run_monte_carlo
    from .reports import format_fork, in_unit, mixed_units_note, results_folder, write_montecarlo_results

    scenario = _scenario(args)
    if args.workers is not None and args.scheduler != "local":
        raise InputError("workers", "is the number of processes of a local cluster: give --scheduler local too")
    output = Path(args.output) if args.output else None
    with removed_if_left_empty(*([output] if output else [])):
        if output is not None:
            results_folder(output, scenario, command="montecarlo")  # before the work
        if args.fork:
            from ..analysis.forks import check_fork, run_fork
            check_fork(scenario)  # before the work
        with progress(args.paths * (2 if args.fork else 1), "montecarlo" + (" and its forks" if args.fork else ""),
                      "path", quiet=args.json) as advance:
            # the per-point second moments are the costliest statistic: kept only for the figure of |e| over time
            options = dict(scheme=args.scheme, antithetic=args.antithetic, chunk=args.chunk,
                           second_moments=output is not None, progress=advance, notify=_note(args.json))
            if args.scheduler is None:
                mc = run_monte_carlo(scenario, args.paths, **options)
            else:
                from .cluster import run_monte_carlo_on_cluster
                mc = run_monte_carlo_on_cluster(scenario, args.paths, scheduler=args.scheduler,
                                                workers=args.workers or os.cpu_count() or 1, **options)
            fork = run_fork(scenario, args.paths, scheme=args.scheme, antithetic=args.antithetic, chunk=args.chunk,
                            design=mc.design, progress=advance, notify=_note(args.json)) if args.fork else None
        summary = monte_carlo_summary(scenario, mc, scheme=args.scheme, antithetic=args.antithetic, fork=fork)
        if output is not None:
            from ..analysis.band import error_band
            band = error_band(scenario, args.paths, scheme=args.scheme, antithetic=args.antithetic, design=mc.design,
                              mc=mc)
            summary = write_montecarlo_results(output, scenario, summary, band, plots=not args.no_plots)
    if args.json:
        print_json(summary)
        return 0
    scheme, mean, rms = summary["scheme"], summary["stage_mean_e"], summary["stage_rms_e"]
    e = scenario.unit("e")
    print(f"{scenario.name}: {args.paths} paths, seed {scenario.seed}, {scheme}")
    print(f"stage   {in_unit('mean |e|', e and f'[{e}]')} ± se            {in_unit('RMS |e|', e and f'[{e}]')} ± se")
    for stage in range(3):
        print(f"  {stage + 1}     {mean[stage]:.6g} ± {summary['stage_mean_e_se'][stage]:.2g}      "
              f"{rms[stage]:.6g} ± {summary['stage_rms_e_se'][stage]:.2g}")
    fmt = lambda value: "—" if value is None else f"{value:.6g}"  # noqa: E731
    print(f"(★)       LHS (Monte Carlo)      RHS (Monte Carlo)      {scheme + ' exact':>13} LHS, RHS"
          "    continuous-time LHS, RHS")
    for index, stage in enumerate(summary["star_stages"]):
        column = lambda key: summary[key][index]  # noqa: E731
        print(f"  stage {stage}  {column('star_lhs_mc'):.6g} ± {column('star_lhs_mc_se'):.2g}    "
              f"{column('star_rhs_mc'):.6g} ± {column('star_rhs_mc_se'):.2g}    "
              f"{fmt(column('star_lhs_scheme')):>10}, {fmt(column('star_rhs_scheme')):<10}   "
              f"{fmt(column('star_lhs_exact')):>10}, {fmt(column('star_rhs_exact'))}")
    if summary["exact_note"]:
        print(f"  exact moments: {summary['exact_note']}")
    if summary["star_note"]:
        print(f"  {summary['star_note']}")
    if mc.adaptation is not None:
        a = mc.adaptation
        print(f"adaptation: per path {a['alarms']:.3g} alarms, {a['redesigns']:.3g} re-designs, {a['refused']:.3g} "
              f"refused; {a['paths_with_alarm']:.1%} of the paths raised an alarm")
    square = summary["units"]["E_x_Tf_squared"]
    print(f"{in_unit('E|x(Tf)|²', square and f'[{square}]')}: {summary['E_x_Tf_squared_mc']:.6g} ± "
          f"{summary['E_x_Tf_squared_mc_se']:.2g} (Monte Carlo), {fmt(summary['E_x_Tf_squared_scheme'])} ({scheme}, "
          f"exact), {fmt(summary['E_x_Tf_squared_exact'])} (continuous time)")
    if mixed_units_note(scenario):
        print(f"  {mixed_units_note(scenario)}")
    weak = summary["weak_error"]
    if weak:
        print(f"  the Monte Carlo estimates its scheme's moments; their distance to the continuous-time loop is the "
              f"weak error, not sampling error\n  (weak error of E|x(Tf)|²: {weak['E_x_Tf_squared']:.3g}, of RMS |e| "
              f"by stage: {', '.join(f'{value:.3g}' for value in weak['stage_rms_e'])})")
    if summary["fork"] is not None:
        print(format_fork(summary["fork"], scenario))
    for name, path in summary.get("files", {}).items():
        print(f"  {name:18s} {path}")
    return 0


def _build(args) -> int:
    from ..fmu.build import build_fmus

    scenario = _scenario(args)
    platforms = _platforms(args)
    with progress(4, "building the FMUs", "FMU") as advance:
        built = build_fmus(scenario, args.output, native=args.native, fmi=args.fmi, plain=args.plain,
                           progress=advance, platforms=platforms)
    for role, path in built.paths.items():  # the build refuses an FMU that does not validate or load
        print(f"{path}  ({role}; validate_fmu: no problems; loads and instantiates)")
    if args.native:
        from ..fmu.platforms import select_platforms
        print("platforms:")
        for line in select_platforms(args.fmi, platforms).lines():
            print(f"  {line}")
    return 0


def _run(args) -> int:
    from contextlib import ExitStack
    from ..cosim.master import run_cosimulation
    from .reports import results_folder, write_results

    stack = ExitStack()  # an SSP package's extracted FMUs, removed after the run
    scenario, fmus, plant, parameters, exogenous = _loop(args, stack)
    output = Path(args.output or f"results/{scenario.folder_name}")
    with stack, removed_if_left_empty(output):  # an interrupted or failed run leaves no empty folder behind
        folder = results_folder(output, scenario)  # before the work
        fmus = fmus or _fmus(scenario, args.fmus, args, quiet=args.json)
        times = scenario.grid()
        steps = times.size - 1
        fork = steps - int(np.searchsorted(times, scenario.T1))  # the fork re-runs [T1, Tf]
        with progress(steps + fork, f"co-simulation ({steps} steps, then {fork} of the fork at T1)", "step",
                      quiet=args.json) as advance:
            result = run_cosimulation(scenario, fmus, ordering=args.ordering, exogenous=exogenous, fork=True,
                                      logging_on=args.fmu_logging, progress=advance, plant=plant,
                                      parameters=parameters)
        data = write_results(folder, result, scenario, plots=not args.no_plots, error_scale=args.error_scale)
    if args.json:
        print_json(data)
        return 0
    from .reports import in_unit, mixed_units_note
    rms = data["stage_rms_e"]
    fork = data["fork"]
    e = scenario.unit("e")
    print(f"{scenario.name}: {scenario.title}")
    print(f"  {data['fmus']} FMUs, seed {data['seed']}, {data['ordering']}, "
          f"exogenous inputs from the {data['exogenous']}, "
          f"{data['steps']} steps in {data['wall_time']:.2f} s ({data['steps_per_second']:.0f} steps/s)")
    print("  stage switches: " + ", ".join(f"t = {s['time']:g} → {s['stage']}" for s in data["switches"]))
    print(f"  RMS |e| by stage: {in_unit(f'{rms[0]:.5g} | {rms[1]:.5g} | {rms[2]:.5g}', e)}")
    if mixed_units_note(scenario):
        print(f"    {mixed_units_note(scenario)}")
    if data["ordering"] == "jacobi":
        print("    (jacobi: the controller answers the previous point's inputs, so each stage and its RMS start\n"
              "     one step after the schedule; the fork below uses the schedule's [T1, Tf], hence its stage-3 RMS)")
    print(f"  Ar_hat = {np.round(np.array(data['Ar_hat']), 4).tolist()}")
    print(f"  certificates: max eig H1 = {data['cert2_max_eig']:.3g}, H2 = {data['cert3_max_eig']:.3g}")
    if "plant" in data:
        own = data["plant"]
        print(f"  plant: {own['fmu']} (FMI {own['fmi']}.0)" + (f", its own noise ({', '.join(own['own_noise'])} not "
                                                                 "connected)" if own["own_noise"] else ""))
    if fork is None:
        print(f"  {data['fork_note']}")
    else:
        switched, stayed = (in_unit(f"{fork[key]['rms_e']:.5g}", e) for key in ("stage3", "stay_in_stage2"))
        print(f"  fork at T1 = {fork['T1']:g} s (same noise): RMS |e| on [T1, Tf] with stage 3 {switched}, staying "
              f"in stage 2 {stayed} (ratio {fork['ratio_rms']:.3f})")
    for note in data["notes"]:
        print(f"  note: {note}")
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
    from ..interop.ssp import check_fmi_version, export_ssp, ssp_target

    from .scenario_files import scenario_to_dict
    scenario = _scenario(args)
    check_fmi_version(args.fmi)
    connect = _connect(args)
    with removed_if_left_empty(Path(args.output).parent):
        target = ssp_target(args.output)  # before the work
        fmus = _fmus(scenario, args.fmus, args)
        path = export_ssp(scenario, target, fmus, plant=args.plant, connect=connect,
                          scenario_data=scenario_to_dict(scenario))
    print(path)
    for line in _not_built(fmus):
        print(f"fmu-hinf: note: {line}", file=sys.stderr)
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

    reports = regress([load_scenario(name) for name in args.scenario or builtin_scenarios()], update=args.update,
                      native=args.native, fmi=args.fmi)
    print(format_reports(reports))
    return 1 if any(report.failures for report in reports) else 0


def _sweep(args) -> int:
    from .reports import results_folder
    from .sweep import expand, parse_grid, run_sweep, summarise, write_plots, write_table

    scenario = _scenario(args)
    grid = parse_grid(args.grid or [])
    output = Path(args.output or f"results/sweep-{scenario.folder_name}")
    total = len(expand(grid, args.seeds))
    table = os.path.join(output, "sweep.csv")
    try:
        with removed_if_left_empty(output), progress(total, f"sweep ({args.backend})", "task",
                                                     quiet=args.json) as advance:
            results_folder(output, scenario)  # before the work
            rows = run_sweep(scenario, grid, args.seeds, backend=args.backend, scheduler=args.scheduler,
                             workers=args.workers, folder=args.fmus, native=args.native, fmi=args.fmi,
                             table=table, resume=args.resume, progress=advance, fork=args.fork)
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, interrupts.Interrupted) else signal.SIGINT
        raise interrupts.Interrupted(signum, f"the finished tasks are in {table}, --resume runs the others") from None
    table = write_table(rows, table)  # in task order
    plots = write_plots(rows, grid, str(output)) if grid and not args.no_plots else []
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
    if args.fork:
        from .reports import format_sweep_forks
        print(format_sweep_forks(summary, names, args.fork))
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


def _add_plant_options(parser: argparse.ArgumentParser, versions: str) -> None:
    parser.add_argument("--plant", help=f"your own plant FMU ({versions} co-simulation), driven by the controller in "
                                        "place of the scenario's StochasticPlant")
    parser.add_argument("--connect", action="append", metavar="CONNECTOR=NAME",
                        help="your plant's name for one of the plant's connectors, e.g. x[1]=position (repeatable); "
                             "noise inputs it does not have stay unconnected")


def _add_platform_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--platforms", metavar="LIST|all",
                        help="native FMUs: the binaries to build, comma-separated (FMI 2.0: linux64, win64, darwin64, "
                             "aarch64-linux; FMI 3.0: x86_64-linux, aarch64-linux, x86_64-windows, x86_64-darwin, "
                             "aarch64-darwin), or all; default: every platform the installed toolchain builds "
                             "(all with the cross toolchain: pip install 'fmu-hinf[cross]'), the others named")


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
    run.add_argument("scenario", help="built-in name or a TOML file, or an SSP package (FILE.ssp) that export-ssp "
                                      "wrote or that has its connections")
    _add_plant_options(run, "FMI 2.0 or 3.0")
    run.add_argument("--scenario", dest="scenario_of_package", metavar="SCENARIO",
                     help="the scenario of an SSP package that does not carry one (export-ssp stores it)")
    run.add_argument("-o", "--output", help="results folder (default: results/SCENARIO)")
    run.add_argument("--fmus", help="where the FMUs are built or reused (default: fmu-build/SCENARIO, "
                                    "fmu-build/SCENARIO-native-fmi2 and so on for native FMUs)")
    _add_variant_options(run)
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--ordering", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                     help="gauss-seidel: u(t) from x(t) (default); jacobi: every FMU on the previous outputs")
    run.add_argument("--exogenous", choices=("master", "fmu"),
                     help="dW and disturbances from the master's generator or from the ExogenousSource FMU "
                          "(default: master; for an SSP package, its source component)")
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
    _add_platform_option(build)
    build.set_defaults(handler=_build)

    ssp = commands.add_parser("export-ssp", help="the scenario's four FMUs as one SSP 1.0 package")
    ssp.add_argument("scenario", help="built-in name or a TOML file")
    ssp.add_argument("-o", "--output", required=True,
                     help="the .ssp file to write (its folder is created when it does not exist)")
    ssp.add_argument("--fmus", help="where the FMUs are built or reused (default: as for build)")
    _add_variant_options(ssp, "FMI version of the FMUs: 2 (SSP 1.0 connects FMI 2.0 units, so an SSP carries "
                              "FMI 2.0 FMUs; load FMI 3.0 ones into your tool one by one)")
    _add_platform_option(ssp)
    _add_plant_options(ssp, "FMI 2.0")
    ssp.set_defaults(handler=_export_ssp)

    check = commands.add_parser("check", help="validate_fmu, fmutool -check and a smoke run for .fmu/.ssp files")
    check.add_argument("paths", nargs="+", help=".fmu or .ssp files")
    check.set_defaults(handler=_check)

    regress = commands.add_parser("regress", help="run the built-in scenarios against the stored references")
    regress.add_argument("--update", action="store_true", help="re-baseline: overwrite the references")
    regress.add_argument("--scenario", action="append", help="only this built-in scenario (repeatable)")
    _add_variant_options(regress)
    regress.set_defaults(handler=_regress)

    sweep = commands.add_parser("sweep", help="grid × seeds on dask.distributed: one table row per task, plots")
    sweep.add_argument("scenario", help="built-in name or a TOML file")
    sweep.add_argument("--grid", action="append", metavar="NAME=V1,V2,…",
                       help="a swept field (repeatable): rho, T1, tN, samples (kept of those up to tN), "
                            "stage2_length (T1 − tN), noise (a factor on A1 and B2), h, discount, margin, estimator, "
                            "method, theorem3")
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
    sweep.add_argument("--fork", type=int, default=0, metavar="PATHS",
                       help="each task also runs the paired forks over PATHS paths of its seed (engine backend): "
                            "their ratios and intervals join the table (see docs/stages.md)")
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
    montecarlo.add_argument("--chunk", type=int, default=2000,
                            help="paths per chunk (bounds the memory; the unit of work on a cluster)")
    montecarlo.add_argument("--fork", action="store_true",
                            help="also run, on the same paths, staying in stage 2 after T1, staying in stage 1 after "
                                 "tN and the oracle designed from the true Ar: paired differences with 95 %% "
                                 "intervals, beside the exact moments (see docs/stages.md)")
    montecarlo.add_argument("-o", "--output", help="write summary.json, the per-stage CSV and figures into this folder")
    montecarlo.add_argument("--no-plots", action="store_true", help="with -o: skip the PNG figures")
    montecarlo.add_argument("--scheduler",
                            help="spread the chunks over dask workers: local (a LocalCluster of --workers processes) "
                                 "or a scheduler's address such as tcp://host:8786; the same numbers, bit for bit, as "
                                 "in this process (default: this process)")
    montecarlo.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the number of cores)")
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
            warnings.simplefilter("ignore", PlatformWarning)  # build and export-ssp say which platforms and why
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
