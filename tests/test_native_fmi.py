"""The native FMUs' FMI layer, one behaviour a test: value references, the state table, all-or-none sets, times a
step cannot take, FMU states, outputs that are not numbers (issue 22's fuzzer findings, each shown here on the
shipped binaries; ``test_native_fuzz`` runs the fuzzer itself)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fmu_hinf.app.scenario_files import load_scenario
from fmu_hinf.fmu import native
from fmu_hinf.fmu.build import build_fmus

pytestmark = pytest.mark.slow

ERROR, DISCARD = 3, 2
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def units(tmp_path_factory):
    """Example 1's native FMUs: {fmi: BuiltFmus}."""
    scenario = load_scenario("example1")
    return {fmi: build_fmus(scenario, tmp_path_factory.mktemp(f"native-fmi{fmi}"), native=True, fmi=fmi, check=False)
            for fmi in native.FMI_VERSIONS}


def _isolated(code: str, **values) -> dict:
    """Run ``code`` in a fresh interpreter (a call that crashes must not take the test run with it): it sees
    ``values`` as globals and prints its result as JSON on the last line."""
    script = "import json, ctypes\nfrom fmu_hinf.cosim.unit import Unit\n" + "".join(
        f"{name} = {value!r}\n" for name, value in values.items()) + textwrap.dedent(code)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert result.returncode == 0, f"the host died ({result.returncode}): {result.stderr[-1500:]}"
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_a_value_reference_of_2_to_the_31_or_more_is_refused_not_read(units, fmi):
    # (int)vr - 1 made 0x80000001 the index -2147483648 of the variable table: a segfault right after instantiate
    paths = {role: str(path) for role, path in units[fmi].paths.items()}
    found = _isolated("""
        found = {}
        for role, path in paths.items():
            for vr in (2**31, 2**31 + 1, 0xFFFFFFFE, 0xFFFFFFFF):
                for call in (("fmi2GetReal", "fmi2SetReal") if fmi == 2 else ("fmi3GetFloat64", "fmi3SetFloat64")):
                    with Unit(path, "hostile") as unit:
                        unit.initialize(0.0)
                        refs, values = (ctypes.c_uint * 1)(vr), (ctypes.c_double * 1)(0.5)
                        args = (refs, 1, values) if fmi == 2 else (refs, 1, values, 1)
                        status = unit._functions[call](unit.component, *args)
                        found[f"{role} {call} {vr:#x}"] = [status, unit.messages[-1].text if unit.messages else ""]
        print(json.dumps(found))
    """, paths=paths, fmi=fmi)
    for case, (status, message) in found.items():
        assert status == ERROR and f"{int(case.split()[-1], 16)} is not a value reference" in message, (case, message)
