"""Adaptation study: tracking after a reference change with and without adaptation and with an oracle;
detection delays; the bumps of u; false alarms when nothing changes.

    python tools/bench_adaptation.py [--paths 1000] [--paths-example5 20] [--json]

For each built-in scenario whose reference changes (example4, …), the same paths (the same Brownian
and noise streams) run three ways: the tN design kept to the end, the adapting controller, and an
oracle told each change that switches at its time to the design for the true new Ar. For examples 1–3,
whose reference never changes, the adapting controller's false alarms are counted with the reference
disturbance v3 replaced by band-limited noise (0.05, 50 Hz): with their deterministic v3 every path
sees the same reference, and a rate over paths would mean nothing (docs/adaptation.md). example5
runs fewer paths: each of its paths re-designs three to six times, and the Theorem 3 (effort) design
takes seconds on its circling references. Nothing here is asserted; the tables in
docs/adaptation.md come from this script.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from fmu_hinf import load_scenario
from fmu_hinf.analysis.adaptation import adaptation_study, false_alarm_study
from fmu_hinf.app.scenario_files import builtin_scenarios
from fmu_hinf.core.signals import parse_signal
from fmu_hinf.core.threads import single_threaded

NOISE = {"kind": "noise", "intensity": 0.05, "bandwidth": 50.0}
SEEDS = (1, 2, 3, 4, 5)
"""The false-alarm study runs each example with these seeds: a 95 % interval misses one run in twenty."""


def with_noisy_reference(scenario):
    """The scenario with v3 replaced by band-limited noise, so that every path's reference differs."""
    v3 = parse_signal("v3", NOISE, scenario.B3.shape[1])
    return scenario.replace(disturbances={**scenario.disturbances, "v3": v3})


def note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


@single_threaded
def measure(paths: int, fewer: dict) -> dict:
    studies, alarms = [], []
    for name in builtin_scenarios():
        scenario = load_scenario(name)
        started = time.perf_counter()
        if scenario.changes:
            result = adaptation_study(scenario, fewer.get(name, paths), chunk=min(250, fewer.get(name, paths)),
                                      progress=lambda text: note(f"{name}: {text}"))
            studies.append({"scenario": name, **result, "seconds": time.perf_counter() - started})
        else:
            for seed in SEEDS:
                started = time.perf_counter()
                result = false_alarm_study(with_noisy_reference(scenario).replace(seed=seed), paths,
                                           progress=lambda text: note(f"{name} seed {seed} (false alarms): {text}"))
                alarms.append({**result, "seconds": time.perf_counter() - started})
    return {"paths": paths, "changes": studies, "false_alarms": alarms}


def _paths(study: dict) -> str:
    return f"{study['scenario']} ({study['paths']} paths)"


def print_tables(data: dict) -> None:
    print("Reference changes: RMS |e| from each change to the next (or Tf), ± one standard error")
    print()
    print("| scenario | after the change at | no adaptation | adaptation | oracle | no adaptation / adaptation | "
          "adaptation / oracle | detected | delay median | delay p90 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for study in data["changes"]:
        methods = study["methods"]
        for column, (start, end) in enumerate(study["segments"]):
            still, adapt, oracle = (methods[name]["rms"][column] for name in ("no adaptation", "adaptation", "oracle"))
            errors = {name: methods[name]["rms_se"][column] for name in methods}
            delay = study["delay"][column]
            fmt = lambda value: "—" if value is None else f"{value:.3g} s"  # noqa: E731
            print(f"| {_paths(study)} | t = {start:g} (to {end:g}) | {still:.4g} ± {errors['no adaptation']:.1g} | "
                  f"{adapt:.4g} ± {errors['adaptation']:.1g} | {oracle:.4g} ± {errors['oracle']:.1g} | "
                  f"{still / adapt:.2f} | {adapt / oracle:.3f} | {delay['detected']:.1%} | {fmt(delay['median'])} | "
                  f"{fmt(delay['p90'])} |")
    print()
    print("| scenario | alarms per path | re-designs per path | refused per path | largest step of u while a gain "
          "takes over (median, max) | transient of u under the new gain (median) | wall time |")
    print("|---|---|---|---|---|---|---|")
    for study in data["changes"]:
        jump, transient = study["jump_u"] or {}, study["transient_u"] or {}
        print(f"| {_paths(study)} | {study['alarms']:.3g} | {study['redesigns']:.3g} | {study['refused']:.3g} | "
              f"{jump.get('median', float('nan')):.3g}, {jump.get('max', float('nan')):.3g} | "
              f"{transient.get('median', float('nan')):.3g} | {study['seconds']:.0f} s |")
    print()
    print(f"False alarms with no change, {data['paths']} paths over [tN, Tf], v3 = band-limited noise: every window "
          "after the calibration tested against the tN model (redesign = false)")
    print()
    print("| scenario | seed | asked per window | measured | its 95 % interval | binomial 95 % interval | "
          "windows | alarms | inside | wall time |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in data["false_alarms"]:
        low, high = row["interval"]
        blow, bhigh = row["binomial_interval"]
        inside = "yes" if low <= row["rate"] <= high else "no"
        print(f"| {row['scenario']} | {row['seed']} | {row['asked']:g} | {row['rate']:.4f} | [{low:.4f}, {high:.4f}] | "
              f"[{blow:.4f}, {bhigh:.4f}] | {row['tests']} | {row['alarms']} | {inside} | {row['seconds']:.0f} s |")
    inside = sum(row["interval"][0] <= row["rate"] <= row["interval"][1] for row in data["false_alarms"])
    print(f"\n{inside} of {len(data['false_alarms'])} runs inside their 95 % interval.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=1000, help="paths per study (default 1000)")
    parser.add_argument("--paths-example5", type=int, default=20, help="paths of the example5 study (default 20)")
    parser.add_argument("--json", action="store_true", help="also print the results as JSON (to stderr)")
    args = parser.parse_args()
    data = measure(args.paths, {"example5": args.paths_example5})
    print_tables(data)
    if args.json:
        print(json.dumps(data, indent=2), file=sys.stderr)


if __name__ == "__main__":
    main()
