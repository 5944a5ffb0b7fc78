"""The study of docs/stages.md: what each stage buys, as Markdown tables from fmu-hinf's own commands.

    python tools/stage_study.py forks [--paths 20000] [--paths-changing 1000] [--only NAME …]
    python tools/stage_study.py sweep SCENARIO … --grid NAME=V1,V2 … [--fork 4000] [--scheduler local]

``forks`` runs ``fmu-hinf montecarlo NAME --fork --paths N --json`` for each built-in scenario (the references that
change, example4 and example5, on ``--paths-changing`` paths: the numpy engine runs them) and prints the tables
of the forks; ``sweep`` runs ``fmu-hinf sweep SCENARIO --grid … --fork N --json`` (on Dask) for each scenario named and prints
their grid points' forks in one table. Each table is preceded by the commands that made it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

from fmu_hinf.analysis.performance import Z95
BUILT_IN = ("example1", "example2", "example3", "example4", "example5")
CHANGING = ("example4", "example5")
WINDOW_NAMES = {1: "stage 1 [t0, tN)", 2: "stage 2 [tN, T1)", 3: "stage 3 [T1, Tf]"}
ALTERNATIVES = ("hybrid", "stay2", "open", "oracle", "known_ar")
HEADERS = ("hybrid", "stays in stage 2", "stays in stage 1 (u = 0)", "oracle (true Ar, from t0)",
           "true Ar, hybrid schedule")


def command(*arguments: str) -> list[str]:
    return [sys.executable, "-m", "fmu_hinf", *arguments]


def run_json(arguments: list[str]) -> dict:
    done = subprocess.run(command(*arguments), capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"fmu-hinf {' '.join(arguments)} failed: {done.stderr.strip()}")
    return json.loads(done.stdout)


def significant(value: float, digits: int = 4) -> str:
    return f"{value:.{digits}g}"


def forks(args) -> None:
    names = args.only or BUILT_IN
    results = {}
    for name in names:
        paths = args.paths_changing if name in CHANGING else args.paths
        arguments = ["montecarlo", name, "--fork", "--paths", str(paths), "--json"]
        print(f"    fmu-hinf {' '.join(arguments)}")
        results[name] = run_json(arguments)["fork"]
    print()
    print("| scenario | window | " + " | ".join(HEADERS) + " |")
    print("|---|---|" + "---|" * len(HEADERS))
    for name, fork in results.items():
        for window in (1, 2, 3):
            cells = []
            for alternative in ALTERNATIVES:
                entry = fork["alternatives"].get(alternative)
                cells.append("—" if entry is None else
                             f"{significant(entry['rms_e'][window - 1])} ± {entry['rms_e_se'][window - 1]:.1g}")
            print(f"| {name} ({fork['paths']:,} paths) | {WINDOW_NAMES[window]} | " + " | ".join(cells) + " |")
    print()
    print("| scenario | fork | RMS ratio, paired 95 % | half-width paired / unpaired | P(hybrid better) | "
          "exact-moment ratio (MC − exact, in paired SE) | ‖K3‖ (Theorem 3 design) |")
    print("|---|---|---|---|---|---|---|")
    for name, fork in results.items():
        for row in fork["comparisons"]:
            if (row["comparison"], row["window"]) not in (("T1", 3), ("tN", 2), ("tN", 3)):
                continue
            half = Z95 * row["ratio_se"]
            exact = ("—" if row["ratio_scheme"] is None
                     else f"{row['ratio_scheme']:.5f} ({row['z_scheme']:+.2f})")
            k3 = f"{fork['K3_norm']:.3g} ({fork['theorem3']})"
            print(f"| {name} | {row['question']} | {row['ratio']:.5f} [{row['ratio'] - half:.5f}, "
                  f"{row['ratio'] + half:.5f}] | {Z95 * row['difference_se']:.2g} / "
                  f"{Z95 * row['difference_se_unpaired']:.2g} | {row['p_first_better']:.3f} "
                  f"[{row['p_interval'][0]:.3f}, {row['p_interval'][1]:.3f}] | {exact} | {k3} |")
    print()
    print("| scenario | learnt Âr / true Ar, stage 2 | stage 3 | hybrid / oracle, stage 1 | stage 2 | stage 3 |")
    print("|---|---|---|---|---|---|")
    for name, fork in results.items():
        ratios = {(row["comparison"], row["window"]): row for row in fork["comparisons"]}
        cells = []
        for key in (("learning", 2), ("learning", 3), ("oracle", 1), ("oracle", 2), ("oracle", 3)):
            row = ratios.get(key)
            cells.append("—" if row is None else f"{row['ratio']:.5f} ± {Z95 * row['ratio_se']:.1g}")
        print(f"| {name} | " + " | ".join(cells) + " |")


def sweep(args) -> None:
    tables = {}
    with tempfile.TemporaryDirectory() as folder:
        for scenario in args.scenario:
            arguments = ["sweep", scenario, *[item for spec in args.grid for item in ("--grid", spec)],
                         "--fork", str(args.fork), "--scheduler", args.scheduler, "--no-plots", "--json", "-o", folder]
            shown = [item for item in arguments if item not in ("--no-plots", "--json", "-o", folder)]
            print(f"    fmu-hinf {' '.join(shown)}")
            tables[scenario] = run_json(arguments)["points"]
    several = len(tables) > 1
    names = list(next(iter(tables.values()))[0]["parameters"])
    print()
    print("| " + ("scenario | " if several else "") + " | ".join(names) + " | ‖K3‖ | stage 3 / stay in stage 2 | "
          "P(stage 3 better) | stage 2 / stay in stage 1 | learnt Âr / true Ar (stage 3) | hybrid / oracle (stage 3) |")
    print("|" + "---|" * (len(names) + 6 + several))
    for scenario, points in tables.items():
        label = f"{scenario.rsplit('/', 1)[-1].removesuffix('.toml')} | " if several else ""
        for point in points:
            values = label + " | ".join(str(point["parameters"][name]) for name in names)
            fork = point.get("fork")
            if not point["feasible"] or fork is None:
                reason = point["reason"].split(" (")[0].removeprefix("InfeasibleRho: rho: ")
                print(f"| {values} | {reason} |" + " |" * 5)
                continue
            ratio = lambda key: (f"{fork[key]['ratio']:.5f} ± {Z95 * fork[key]['ratio_se']:.1g}")  # noqa: E731
            print(f"| {values} | {fork['k3_norm']:.3g} | {ratio('T1_3')} | {fork['T1_3']['p']:.2f} | "
                  f"{ratio('tN_2')} | {ratio('learning_3')} | {ratio('oracle_3')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="what", required=True)
    one = commands.add_parser("forks", help="the forks of the built-in scenarios")
    one.add_argument("--paths", type=int, default=20_000)
    one.add_argument("--paths-changing", type=int, default=1000)
    one.add_argument("--only", nargs="+", choices=BUILT_IN)
    one.set_defaults(handler=forks)
    two = commands.add_parser("sweep", help="a sweep's forks")
    two.add_argument("scenario", nargs="+")
    two.add_argument("--grid", action="append", required=True)
    two.add_argument("--fork", type=int, default=4000)
    two.add_argument("--scheduler", default="local")
    two.set_defaults(handler=sweep)
    args = parser.parse_args()
    args.handler(args)


if __name__ == "__main__":
    main()
