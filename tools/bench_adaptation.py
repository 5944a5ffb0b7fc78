"""Adaptation study: tracking after a reference change with and without adaptation and with an oracle;
detection delays; the bumps of u; false alarms when nothing changes.

    python tools/bench_adaptation.py [--paths 1000] [--paths-example5 100] [--seeds 200]
                                     [--only changes|false-alarms] [--bandwidth 50] [--json]

For each built-in scenario whose reference changes (example4, …), the same paths (the same Brownian
and noise streams) run three ways: the tN design kept to the end, the adapting controller, and an
oracle told each change that switches at its time to the design for the true new Ar. For examples 1–3,
whose reference never changes, the adapting controller's false alarms are counted with the reference
disturbance v3 replaced by band-limited noise (0.05, 50 Hz): with their deterministic v3 every path
sees the same reference, and a rate over paths would mean nothing (docs/adaptation.md); each example
runs with seeds 1 … 200, and the runs are also pooled. example5 runs 100 paths: each of its paths
re-designs five to six times, and the Theorem 3 (effort) design takes a second or more on its
circling references (about half an hour for the three runs). Nothing here is asserted; the tables in
docs/adaptation.md come from this script.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import scipy.stats

from fmu_hinf import load_scenario
from fmu_hinf.analysis.adaptation import adaptation_study, false_alarm_study, pooled_false_alarms
from fmu_hinf.app.scenario_files import builtin_scenarios
from fmu_hinf.core.signals import parse_signal
from fmu_hinf.core.threads import single_threaded

NOISE = {"kind": "noise", "intensity": 0.05, "bandwidth": 50.0}
SEEDS = 200
"""The false-alarm study runs each example with seeds 1 … SEEDS. A 95 % interval misses one run in twenty
even when the detector's rate is exactly right, so one run per example cannot tell a biased detector from
an unlucky seed, and twenty cannot tell a detector whose runs scatter too much from twenty unlucky ones
(twenty seeds once left 15 of example2's runs inside; seeds beyond them did not repeat it); two hundred
runs, their count inside and their pooled rate against the pooled interval, can."""


LISTED_SEEDS = 20
"""Up to this many runs per example the tables list every run's rate; with more, the runs outside."""


def with_noisy_reference(scenario, bandwidth: float = NOISE["bandwidth"]):
    """The scenario with v3 replaced by band-limited noise, so that every path's reference differs.

    With a bandwidth far above 1/h (1000 Hz: the noise forgets itself within a step) the detector's
    residuals of different periods are exactly independent, as its threshold assumes."""
    v3 = parse_signal("v3", {**NOISE, "bandwidth": bandwidth}, scenario.B3.shape[1])
    return scenario.replace(disturbances={**scenario.disturbances, "v3": v3})


def note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


@single_threaded
def measure(paths: int, fewer: dict, seeds: int = SEEDS, only: str | None = None,
            bandwidth: float = NOISE["bandwidth"]) -> dict:
    studies, alarms, pooled = [], [], []
    for name in builtin_scenarios():
        scenario = load_scenario(name)
        started = time.perf_counter()
        if scenario.changes and only != "false-alarms":
            result = adaptation_study(scenario, fewer.get(name, paths), chunk=min(250, fewer.get(name, paths)),
                                      progress=lambda text: note(f"{name}: {text}"))
            studies.append({"scenario": name, **result, "seconds": time.perf_counter() - started})
        elif not scenario.changes and only != "changes":
            runs = []
            for seed in range(1, seeds + 1):
                started = time.perf_counter()
                result = false_alarm_study(with_noisy_reference(scenario, bandwidth).replace(seed=seed), paths,
                                           progress=lambda text: note(f"{name} seed {seed} (false alarms): {text}"))
                runs.append({**result, "seconds": time.perf_counter() - started})
            alarms += runs
            pooled.append(pool(scenario, runs))
    return {"paths": paths, "seeds": seeds, "bandwidth": bandwidth, "changes": studies, "false_alarms": alarms,
            "pooled": pooled}


def pool(scenario, runs: list[dict]) -> dict:
    """All the runs of one example as one study: the pooled rate against the law of the pooled rate."""
    inside = sum(map(_inside, runs))
    pooled = pooled_false_alarms(scenario, runs)
    return {"scenario": scenario.name, "runs": len(runs), "inside": inside,
            # how often a detector whose rate is exactly right leaves this many runs or more outside
            "p_outside": float(scipy.stats.binom.sf(len(runs) - inside - 1, len(runs), 0.05)),
            "rate": pooled["rate"], "interval": pooled["interval"],
            "lowest": min(run["rate"] for run in runs), "highest": max(run["rate"] for run in runs)}


def _inside(run: dict) -> bool:
    """Whether a false-alarm run's rate lies in its own 95 % interval."""
    return run["interval"][0] <= run["rate"] <= run["interval"][1]


def _paths(study: dict) -> str:
    return f"{study['scenario']} ({study['paths']} paths)"


def print_tables(data: dict) -> None:
    if data["changes"]:
        print_changes(data)
    if data["false_alarms"]:
        print_false_alarms(data)


def print_changes(data: dict) -> None:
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


def print_false_alarms(data: dict) -> None:
    print(f"False alarms with no change, {data['paths']} paths per run over [tN, Tf], seeds 1–{data['seeds']}, "
          f"v3 = band-limited noise ({NOISE['intensity']:g}, {data['bandwidth']:g} Hz): every window after the "
          "calibration tested against the tN model (redesign = false)")
    print()
    print("| scenario | asked per window | seed 1 (the scenario's own) | its 95 % interval | runs inside their "
          "interval | P(this many outside) | lowest, highest run | pooled over all runs | pooled 95 % interval |")
    print("|---|---|---|---|---|---|---|---|---|")
    runs_of = {pooled["scenario"]: [row for row in data["false_alarms"] if row["scenario"] == pooled["scenario"]]
               for pooled in data["pooled"]}
    for pooled in data["pooled"]:
        own = next(row for row in runs_of[pooled["scenario"]] if row["seed"] == 1)
        low, high = pooled["interval"]
        print(f"| {pooled['scenario']} | {own['asked']:g} | {own['rate']:.4f} | [{own['interval'][0]:.4f}, "
              f"{own['interval'][1]:.4f}] | {pooled['inside']} of {pooled['runs']} | {pooled['p_outside']:.2g} | "
              f"{pooled['lowest']:.4f}, {pooled['highest']:.4f} | {pooled['rate']:.5f} | [{low:.5f}, {high:.5f}] |")
    print()
    for scenario, runs in runs_of.items():
        if len(runs) <= LISTED_SEEDS:
            listed = "by seed: " + ", ".join(f"{row['rate']:.4f}" + ("" if _inside(row) else " (outside)")
                                             for row in runs)
        else:
            listed = "outside: " + (", ".join(f"seed {row['seed']} {row['rate']:.4f}" for row in runs
                                              if not _inside(row)) or "none")
        print(f"* {scenario}, {listed}; {runs[0]['tests']} windows per run, {sum(r['seconds'] for r in runs):.0f} s")
    inside = sum(pooled["inside"] for pooled in data["pooled"])
    total = sum(pooled["runs"] for pooled in data["pooled"])
    print(f"\n{inside} of {total} runs inside their 95 % interval (a detector with exactly the asked rate: "
          f"{0.95 * total:.0f} on average).")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=1000, help="paths per study (default 1000)")
    parser.add_argument("--paths-example5", type=int, default=100,
                        help="paths of the example5 study (default 100)")
    parser.add_argument("--seeds", type=int, default=SEEDS, help=f"false-alarm runs per example (default {SEEDS})")
    parser.add_argument("--only", choices=("changes", "false-alarms"), help="run one of the two studies")
    parser.add_argument("--bandwidth", type=float, default=NOISE["bandwidth"],
                        help=f"of the false-alarm runs' v3 noise, in Hz (default {NOISE['bandwidth']:g})")
    parser.add_argument("--json", action="store_true", help="also print the results as JSON (to stderr)")
    args = parser.parse_args()
    data = measure(args.paths, {"example5": args.paths_example5}, args.seeds, args.only, args.bandwidth)
    print_tables(data)
    if args.json:
        print(json.dumps(data, indent=2), file=sys.stderr)


if __name__ == "__main__":
    main()
