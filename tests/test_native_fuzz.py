"""The native FMUs under a fuzzer: seeded random FMI call sequences and corrupted FMU states, against an oracle of
the standard's state table, with AddressSanitizer and UndefinedBehaviorSanitizer.

Every unit's sources (both FMI versions) are compiled with the sanitizers next to a C host of our own
(``tests/native/fuzz_host.c``, no Python in its process), which runs the sequences and sweeps corrupted states
through the unit; the test fails on any report of the sanitizers or any disagreement with the oracle.
"""

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fmu_hinf.app.scenario_files import load_scenario
from fmu_hinf.core.options import CHOICES
from fmu_hinf.fmu import native
from fmu_hinf.fmu.interface import INTERFACES, dimensions

pytestmark = pytest.mark.slow
ROLES = tuple(INTERFACES)
SANITIZERS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=undefined", "-fno-omit-frame-pointer", "-g")
HOST = Path(__file__).parent / "native" / "fuzz_host.c"
SEQUENCES = 1000
"""Random sequences per unit and FMI version (8 of them): 8000 in all, a third of them long runs past tN, T1 and Tf."""


def _spec(role: str, fmi: int, scenario, token: str) -> str:
    """What the host knows of the FMU: its variables (value references, kinds, start values) and the grid."""
    interface = INTERFACES[role]
    starts = interface.start_values(scenario)
    grid = scenario.grid()
    lines = [f"fmi {fmi}", f"identifier {interface.model_identifier}", f"token {token}", f"tN {scenario.tN!r}",
             f"h {scenario.h!r}", f"grid {grid.size} " + " ".join(map(repr, grid.tolist()))]
    for slot in native.layout(interface, dimensions(scenario)):
        variable = slot.variable
        options = len(CHOICES[variable.option].values) if variable.option else 0
        values = np.ravel(np.broadcast_to(np.asarray(starts[variable.name], dtype=float), slot.shape or ()))
        lines.append(f"var {variable.name} {slot.first_vr if fmi == 2 else slot.vr} {variable.type[0]} "
                     f"{variable.causality[0]} {variable.fmi_variability[0]} {slot.count} {options} "
                     + " ".join(repr(float(value)) for value in values))
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def sanitized(tmp_path_factory):
    """Example 1's four units, FMI 2.0 and 3.0, built with the sanitizers, and the host: {(role, fmi): (spec, lib)}."""
    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    for runtime in ("libasan.so", "libubsan.so"):
        path = subprocess.run(["cc", f"-print-file-name={runtime}"], capture_output=True, text=True).stdout.strip()
        if not os.path.isabs(path):
            pytest.skip("the compiler has no sanitizer runtimes")
    folder = tmp_path_factory.mktemp("fuzz")
    scenario = load_scenario("example1")
    host = folder / "fuzz_host"
    subprocess.run(["cc", "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", *SANITIZERS,
                    f"-I{native.fmi_headers_folder()}", str(HOST), "-o", str(host), "-ldl", "-lm"],
                   check=True, capture_output=True, text=True)
    built = {}
    for role in ROLES:
        for fmi in native.FMI_VERSIONS:
            token = native.token_of(role, fmi, "fuzz")
            sources = folder / f"{role}-fmi{fmi}"
            files = native.write_sources(role, scenario, fmi, sources, token)
            library = sources / f"{role}.so"
            native.compile_binary(sources, files, library, flags=native.COMPILER_FLAGS + SANITIZERS)
            spec = sources / "spec.txt"
            spec.write_text(_spec(role, fmi, scenario, token), encoding="utf-8")
            built[role, fmi] = (spec, library)
    return host, built


def _run_host(sanitized, role: str, fmi: int, *arguments) -> str:
    """Run the host on one unit; fail on any report of the sanitizers or disagreement with the oracle."""
    host, built = sanitized
    spec, library = built[role, fmi]
    environment = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=1",
                       UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    result = subprocess.run([str(host), str(spec), str(library), *map(str, arguments)], capture_output=True,
                            text=True, timeout=300, env=environment)
    findings = [line for line in (result.stdout + result.stderr).splitlines()
                if line.startswith("DISAGREE") or "Sanitizer" in line or "runtime error" in line]
    assert result.returncode == 0 and not findings, "\n".join(findings[:30] or result.stderr.splitlines()[-30:])
    return result.stdout


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
@pytest.mark.parametrize("role", ROLES)
def test_random_call_sequences_agree_with_the_state_table_under_the_sanitizers(sanitized, role, fmi):
    output = _run_host(sanitized, role, fmi, 22, SEQUENCES)
    # and they went where a run goes: steps from tN on (the design, the switch at T1), errors and recoveries
    reached = re.search(r"(\d+) sequences, \d+ calls \((\d+) steps taken, (\d+) from tN on; (\d+) errors\)", output)
    assert reached and int(reached[1]) == SEQUENCES and int(reached[3]) > 1000 and int(reached[4]) > 1000, output


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
@pytest.mark.parametrize("role", ROLES)
def test_every_field_of_a_state_corrupted_is_refused_or_safe(sanitized, role, fmi):
    assert "corrupted states" in _run_host(sanitized, role, fmi, "sweep")
