"""Build what the platform tests check, in a process of its own, so that it runs beside the other tests.

    python prepare_platforms.py FOLDER

writes into FOLDER

* ``hosts/``: ``tests/native/fmi_host.c`` compiled by zig for Linux, Windows and ARM64 Linux;
* ``example1-fmi2/`` … ``example3-fmi3/``: ``fmu-hinf build NAME --native --fmi K --platforms all`` of Examples 1
  and 3, dated by SOURCE_DATE_EPOCH;
* ``second/fmi2/``, ``second/fmi3/``: Example 1 built again, in a fresh process with no binary cache, so that
  every target is compiled anew, for the test that the two builds are the same bytes;
* ``prepared.json``, last: ``{"hosts": {target: path}, "fmus": {"NAME-fmiK": folder}, "second": {"K": folder}}``.

On a fresh machine most of the time goes into zig building each target's C libraries once (minutes for Windows,
its DLLs and its programs each); the rest of the test suite leaves the second core idle, so started at collection
(``tests/conftest.py``) and at a lower priority this costs the session little. It stops at the first failure,
with the failing command's output on stderr and exit status 1.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # this checkout's package, whatever is installed

from fmu_hinf.fmu.native import fmi_headers_folder  # noqa: E402
from fmu_hinf.fmu.platforms import zig_environment, zig_toolchain  # noqa: E402

HOST = ROOT / "tests" / "native" / "fmi_host.c"
HOST_TARGETS = ("x86_64-linux", "x86_64-windows", "aarch64-linux")
HOST_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wno-strict-prototypes")
EXAMPLES = ("example1", "example3")
EPOCH = "1577836800"
SECOND_BUILD = """
import sys
from fmu_hinf import load_scenario
from fmu_hinf.fmu.build import build_fmus
for fmi in (2, 3):
    build_fmus(load_scenario("example1"), f"{sys.argv[1]}/fmi{fmi}", native=True, fmi=fmi, check=False, platforms="all")
"""


def run(command: list, **options) -> None:
    result = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, **options)
    if result.returncode != 0:
        sys.exit(f"{' '.join(map(str, command))} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}")


def main(folder: Path) -> None:
    zig, reason = zig_toolchain()
    if zig is None:
        sys.exit(f"the FMI host cannot be compiled for Windows and ARM64 Linux: {reason}")
    prepared = {"hosts": {}, "fmus": {}, "second": {}}
    (folder / "hosts").mkdir(parents=True, exist_ok=True)
    for target in HOST_TARGETS:
        windows = target.endswith("windows")
        host = folder / "hosts" / ("fmi_host.exe" if windows else f"fmi_host-{target}")
        linked = [] if windows else ["-ldl"]  # dlopen is in libdl before glibc 2.34
        run([*zig.compiler(target), *HOST_FLAGS, f"-I{fmi_headers_folder()}", str(HOST), "-o", str(host), *linked],
            env=zig_environment(folder / "zig-cache"))
        prepared["hosts"][target] = str(host)
    dated = dict(os.environ, SOURCE_DATE_EPOCH=EPOCH)
    for name in EXAMPLES:
        for fmi in (2, 3):
            output = folder / f"{name}-fmi{fmi}"
            run([sys.executable, "-m", "fmu_hinf", "build", name, "--native", "--fmi", str(fmi), "--platforms", "all",
                 "-o", str(output)], env=dated)
            prepared["fmus"][f"{name}-fmi{fmi}"] = str(output)
    run([sys.executable, "-c", SECOND_BUILD, str(folder / "second")], env=dict(dated, FMU_HINF_BINARY_CACHE=""))
    prepared["second"] = {str(fmi): str(folder / "second" / f"fmi{fmi}") for fmi in (2, 3)}
    (folder / "prepared.json").write_text(json.dumps(prepared, indent=2), encoding="utf-8")


if __name__ == "__main__":
    os.nice(10)  # beside the other tests, not before them
    main(Path(sys.argv[1]))
