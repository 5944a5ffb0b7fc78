"""Build time of the native FMUs for every platform: Example 3's four FMUs, cold, warm and cached, from one run.

    python tools/bench_platforms.py [--fmi 2] [--zig-cache DIR] [--json]

Each is ``fmu-hinf build example3 --native --platforms all`` in a fresh process (validation and the load check
included), with zig's cache and the binary cache in a temporary folder:

* cold: both caches empty. zig builds the C libraries of each target once per cache — for win64 the MinGW
  runtime, which is most of it;
* warm: zig's cache kept, the binary cache empty — what new sources cost (a new scenario, a changed model);
* cached: both kept — the same sources again, every binary from the binary cache.

The issue's budget is the warm build under 60 s on 2 cores. Nothing here is asserted; the machine's load
average is printed beside the times, since other work on the cores slows every build.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def build(fmi: int, zig: Path, binaries: Path, output: Path) -> dict:
    """One build in a process of its own: wall and CPU seconds (the children's, zig's included)."""
    environment = dict(os.environ, ZIG_GLOBAL_CACHE_DIR=str(zig), FMU_HINF_BINARY_CACHE=str(binaries))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fmu_hinf", "build", "example3", "--native", "--fmi", str(fmi),
                    "--platforms", "all", "-o", str(output)], env=environment, check=True, capture_output=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return {"wall": wall, "cpu": cpu, "load": os.getloadavg()[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmi", type=int, choices=(2, 3), default=2)
    parser.add_argument("--zig-cache", help="zig's cache to use, warm from earlier builds (default: a new one, so "
                                            "that the first build is cold: minutes)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_platforms_") as folder:
        zig = Path(args.zig_cache) if args.zig_cache else Path(folder) / "zig"
        binaries = Path(folder) / "binaries"
        for kind in ("warm", "cached") if args.zig_cache else ("cold", "warm", "cached"):
            if kind == "warm":  # new sources: nothing of theirs in the binary cache
                for path in binaries.glob("*"):
                    path.unlink()
            results[kind] = build(args.fmi, zig, binaries, Path(folder) / f"out-{kind}")
    if args.json:
        print(json.dumps({"fmi": args.fmi, "cores": os.cpu_count(), **results}, indent=2))
        return
    print(f"Example 3, four FMUs, FMI {args.fmi}.0, every platform ({os.cpu_count()} cores)")
    print("build     wall s    CPU s    load average")
    for kind, result in results.items():
        print(f"{kind:8s}  {result['wall']:6.1f}  {result['cpu']:7.1f}    {result['load']:.1f}")


if __name__ == "__main__":
    main()
