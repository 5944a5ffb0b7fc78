"""The native FMUs' FMI layer, one behaviour a test: value references, the state table, all-or-none sets, times a
step cannot take, FMU states, outputs that are not numbers (issue 22's fuzzer findings, each shown here on the
shipped binaries; ``test_native_fuzz`` runs the fuzzer itself)."""

import ctypes
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fmu_hinf.app.scenario_files import load_scenario
from fmu_hinf.core.errors import CosimulationError
from fmu_hinf.cosim.unit import Unit
from fmu_hinf.fmu import native
from fmu_hinf.fmu.build import build_fmus
from fmu_hinf.fmu.platforms import host_platform

pytestmark = pytest.mark.slow

ERROR, DISCARD = 3, 2
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def units(tmp_path_factory):
    """Example 1's native FMUs: {fmi: BuiltFmus}, and its Python-source FMUs as {"python": BuiltFmus}."""
    scenario = load_scenario("example1")
    built = {fmi: build_fmus(scenario, tmp_path_factory.mktemp(f"native-fmi{fmi}"), native=True, fmi=fmi, check=False,
                             platforms=[host_platform(fmi)])  # what runs here; test_platforms builds the others
             for fmi in native.FMI_VERSIONS}
    return {**built, "python": build_fmus(scenario, tmp_path_factory.mktemp("python"), check=False)}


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


def raw(unit: Unit, function: str, *args) -> int:
    """The status of one FMI call, unchecked."""
    return unit._functions[function](unit.component, *args)


def get_real(unit: Unit, name: str):
    """(status, values) of getting a Real variable, unchecked."""
    refs = unit.refs(name)
    size = len(refs) if unit.fmi == 2 else int(np.prod(unit.shape(name)))
    values = (ctypes.c_double * size)()
    references = (ctypes.c_uint * len(refs))(*refs)
    args = (references, len(refs), values) if unit.fmi == 2 else (references, len(refs), values, size)
    return raw(unit, f"fmi{unit.fmi}Get{'Real' if unit.fmi == 2 else 'Float64'}", *args), list(values)


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_getting_before_initialization_is_an_error_in_fmi2_and_the_start_value_in_fmi3(units, fmi):
    # FMI 2.0's state table allows fmi2GetXXX from initialization mode on; FMI 3.0's Instantiated state gives the
    # start values (the Reference-FMUs allow it since their PR 324)
    with Unit(units[fmi]["plant"], "early") as unit:
        status, values = get_real(unit, "x")
        if fmi == 2:
            assert status == ERROR
            assert unit.messages[-1].text == ("GetReal refused: it is allowed from EnterInitializationMode on, and the "
                                              "FMU is instantiated")
        else:
            assert status == 0 and values == [3.0]


def test_the_fmi2_status_functions_are_errors_before_initialization(units):
    with Unit(units[2]["plant"], "status") as unit:
        time, terminated = ctypes.c_double(), ctypes.c_int()
        assert raw(unit, "fmi2GetRealStatus", 2, ctypes.byref(time)) == ERROR  # fmi2LastSuccessfulTime
        assert "GetRealStatus refused: it is allowed after initialization only" in unit.messages[-1].text
        unit.reset()
        unit.enter_initialization(0.0)
        assert raw(unit, "fmi2GetBooleanStatus", 3, ctypes.byref(terminated)) == ERROR  # fmi2Terminated
        unit.reset()
        unit.initialize(0.0)
        assert raw(unit, "fmi2GetRealStatus", 2, ctypes.byref(time)) == 0 and time.value == 0.0
        assert raw(unit, "fmi2GetBooleanStatus", 3, ctypes.byref(terminated)) == 0 and terminated.value == 0


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_terminate_in_initialization_mode_is_an_error(units, fmi):
    with Unit(units[fmi]["plant"], "terminate") as unit:
        unit.enter_initialization(0.0)
        assert raw(unit, f"fmi{fmi}Terminate") == ERROR
        assert unit.messages[-1].text == ("Terminate refused: it is allowed after initialization only, and the FMU is "
                                          "in initialization mode")


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_after_an_error_the_fmu_gives_values_and_states_and_refuses_the_rest_until_restored_or_reset(units, fmi):
    # FMI 2.0: any fmi2Error leaves the FMU in its error state; FMI 3.0 section 2.3.1: in Terminated
    with Unit(units[fmi]["plant"], "after") as unit:
        unit.initialize(0.0)
        unit.set("dW", 0.01)
        good = unit.save_state()
        with pytest.raises(CosimulationError):
            unit.do_step(0.5, 0.01)  # out of order
        reason = unit.messages[-1].text
        assert reason.startswith("DoStep refused: the step starts at t = 0.5")
        assert raw(unit, f"fmi{fmi}Terminate") == ERROR
        assert unit.messages[-1].text == f"Terminate refused: the FMU failed earlier ({reason}); reset it"
        with pytest.raises(CosimulationError, match="failed earlier"):
            unit.do_step(0.0, 0.01)
        with pytest.raises(CosimulationError, match="failed earlier"):
            unit.set("u", [1.0])
        assert get_real(unit, "x") == (0, [3.0])  # the values of then, for debugging
        unit.restore_state(good)  # a state saved before the error: the run goes on from it
        unit.do_step(0.0, 0.01)
        with pytest.raises(CosimulationError):
            unit.do_step(0.5, 0.01)
        unit.reset()
        unit.initialize(0.0)
        unit.do_step(0.0, 0.01)


def test_fmi3_values_must_be_as_many_as_the_variables_have(units):
    with Unit(units[3]["controller"], "counts") as unit:
        unit.initialize(0.0)
        values = (ctypes.c_double * 4)()
        for refs, count in (([0, 0], 1), ([0], 2), ([0], 0), ([unit.refs("K2")[0]], 1)):
            unit.reset()
            unit.initialize(0.0)
            references = (ctypes.c_uint * len(refs))(*refs)
            assert raw(unit, "fmi3GetFloat64", references, len(refs), values, count) == ERROR, (refs, count)
            assert "nValues" in unit.messages[-1].text



def _set_raw(unit: Unit, names_values: list) -> int:
    """The status of one set call of several (Real) variables: [(name, values)], in one array, unchecked."""
    refs, values = [], []
    for name, value in names_values:
        element_refs = unit.refs(name)
        value = np.ravel(value).tolist()
        refs += element_refs
        values += value
    references = (ctypes.c_uint * len(refs))(*refs)
    buffer = (ctypes.c_double * len(values))(*values)
    args = (references, len(refs), buffer) if unit.fmi == 2 else (references, len(refs), buffer, len(values))
    return raw(unit, f"fmi{unit.fmi}Set{'Real' if unit.fmi == 2 else 'Float64'}", *args)


@pytest.mark.parametrize("fmi", [*native.FMI_VERSIONS, "python"])
def test_a_set_with_one_value_refused_sets_none_of_them(units, fmi):
    # check all, then apply all: a Discard used to come back with t_obs[1..12] already changed (natively, and in
    # the Python-source FMUs, which set element by element)
    with Unit(units[fmi]["controller"], "all-or-none") as unit:
        unit.enter_initialization(0.0)
        before = unit.get("t_obs").copy()
        changed = before + 1e-3
        changed[12] = float("nan")
        assert _set_raw(unit, [("rho", 2.0), ("t_obs", changed)]) == DISCARD
        assert unit.messages[-1].text == ("t_obs[13] = nan rejected: values must be finite and at most 1e+50 in "
                                          "magnitude; %.17g is kept" % before[12])
        assert np.array_equal(unit.get("t_obs"), before) and unit.get("rho") == 0.9
        # and an error: T1 before tN is refused, so rho set in the same call is not
        assert _set_raw(unit, [("rho", 2.0), ("T1", 0.5)]) == ERROR
        assert "T1 = 0.5 rejected" in unit.messages[-1].text
        assert get_real(unit, "rho") == (0, [0.9])


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
@pytest.mark.parametrize("t", [float("inf"), float("-inf"), float("nan"), 1e9, 0.5])
def test_a_step_from_another_time_than_the_fmus_is_refused(units, fmi, t):
    # |inf - 0.01| <= 1e-9 * inf: a step from t = +-inf passed the "steps must follow each other" test
    with Unit(units[fmi]["plant"], "times") as unit:
        unit.initialize(0.0)
        unit.do_step(0.0, 0.01)
        with pytest.raises(CosimulationError) as info:
            unit.do_step(t, 0.01)
        assert info.value.status == ERROR
        assert "DoStep refused: the step starts at t = " in unit.messages[-1].text
        assert "but the FMU is at t = 0.01 (steps must follow each other)" in unit.messages[-1].text


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
@pytest.mark.parametrize("start, h, reason", [
    (1e308, 1e308, "DoStep refused: the step from t = 1e+308 by h = 1e+308 ends beyond the largest double"),
    (1e100, 1.0, "DoStep refused: the step size h = 1 is below the resolution of a double at t = 1e+100 (t + h == t)"),
], ids=["overflow", "no-advance"])
def test_a_step_whose_end_is_not_a_later_time_is_refused(units, fmi, start, h, reason):
    with Unit(units[fmi]["plant"], "far") as unit:
        unit.initialize(start)
        with pytest.raises(CosimulationError) as info:
            unit.do_step(start, h)
        assert info.value.status == ERROR and unit.messages[-1].text == reason


@pytest.mark.parametrize("fmi", [*native.FMI_VERSIONS, "python"])
@pytest.mark.parametrize("parameters", [{"h": 1e-300}, {"t_obs": np.append(np.linspace(0.0, 0.95, 20), 1e44)}],
                         ids=["h", "t_obs"])
def test_a_grid_of_more_steps_than_it_holds_is_refused_when_initialization_ends(units, fmi, parameters):
    # (long) of 1e300 steps between two events was undefined behaviour in timegrid.c; the Python-source source
    # tried to make the whole grid (and says now what the native one says)
    with Unit(units[fmi]["exogenous"], "grid") as unit:
        unit.enter_initialization(0.0)
        for name, value in parameters.items():
            unit.set(name, value)
        with pytest.raises(CosimulationError) as info:
            unit.call(f"fmi{unit.fmi}ExitInitializationMode")
        assert info.value.status == ERROR
        assert unit.messages[-1].text.startswith("h, t_obs, T1, Tf: the communication grid would have ")
        assert "; it holds at most 2147483647 steps between two events" in unit.messages[-1].text


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_a_source_started_far_beyond_its_grid_draws_for_a_step_of_h(units, fmi):
    # off the grid a time is itself and its step is h (fmu_hinf.core.grid.locate); the index of the grid point
    # near t = 1e100 was a (long) cast of 1e102
    with Unit(units[fmi]["exogenous"], "far") as unit:
        unit.initialize(1e100)
        assert np.isfinite(unit.get("dW"))
        unit.do_step(1e100, 1e91)
        assert np.isfinite(unit.get("dW"))


# -- FMU states: the serialized form is the header (magic, size, token: 72 bytes), the snapshot (time, then the
# phase as a 4-byte int, ...) and an FNV-1a checksum of all bytes before it, the last 8 (fmus/fmi/instance.h)

HEADER = 72


def seal(state: bytearray) -> bytes:
    """The state with its checksum made good again: a corrupted field the checksum does not catch."""
    value = 14695981039346656037
    for byte in state[:-8]:
        value = ((value ^ byte) * 1099511628211) % 2**64
    state[-8:] = value.to_bytes(8, sys.byteorder)
    return bytes(state)


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
@pytest.mark.parametrize("role", ["controller", "exogenous"])
def test_a_state_with_one_byte_flipped_is_refused(units, fmi, role):
    with Unit(units[fmi][role], "flipped") as unit:
        unit.initialize(0.0)
        unit.do_step(0.0, 0.01)
        state = bytearray(unit.save_state())
        for at in (HEADER + 3, len(state) // 2, len(state) - 9, len(state) - 1):
            corrupted = bytearray(state)
            corrupted[at] ^= 0x10
            with pytest.raises(CosimulationError):
                unit.restore_state(bytes(corrupted))
            assert "the FMU state is corrupted (its checksum does not match its bytes)" in unit.messages[-1].text
            unit.restore_state(bytes(state))  # and the good one is still taken
        unit.do_step(0.01, 0.01)


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
@pytest.mark.parametrize("at, value, reason", [
    (HEADER + 8, (0x7FFFFFFF).to_bytes(4, sys.byteorder), "its phase is 2147483647, not a phase (0 ... 4)"),
    (HEADER, np.float64("nan").tobytes(), "its time nan is not finite"),
], ids=["phase", "time"])
def test_a_state_with_a_bad_field_behind_a_good_checksum_is_refused_by_the_field(units, fmi, at, value, reason):
    # the phase indexed the phase names, and a NaN time reached the grid's casts (in a fresh interpreter: taken, such
    # a state crashes its host)
    with Unit(units[fmi]["plant"], "field") as unit:
        unit.initialize(0.0)
        state = bytearray(unit.save_state())
    state[at:at + len(value)] = value
    found = _isolated("""
        with Unit(path, "field") as unit:
            try:
                unit.restore_state(bytes.fromhex(state))
                unit.do_step(0.0, 0.01)
            except Exception:
                pass
            print(json.dumps(unit.messages[-1].text if unit.messages else ""))
    """, path=str(units[fmi]["plant"]), state=seal(state).hex())
    assert found == f"DeserializeFMUState refused: the FMU state is corrupted: {reason}"


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_the_size_of_no_state_is_an_error(units, fmi):
    with Unit(units[fmi]["plant"], "size") as unit:
        size = ctypes.c_size_t(0)
        name = "fmi2SerializedFMUstateSize" if fmi == 2 else "fmi3SerializedFMUStateSize"
        assert raw(unit, name, None, ctypes.byref(size)) == ERROR
        assert unit.messages[-1].text == "SerializedFMUStateSize refused: no state given"


@pytest.mark.parametrize("fmi", native.FMI_VERSIONS)
def test_a_failed_state_keeps_its_reason_through_a_reset_and_into_another_instance(units, fmi):
    with Unit(units[fmi]["plant"], "one") as one, Unit(units[fmi]["plant"], "two") as two:
        one.initialize(0.0)
        with pytest.raises(CosimulationError):
            one.do_step(0.5, 0.01)
        reason = one.messages[-1].text
        failed = one.save_state()
        one.reset()
        for unit in (one, two):
            unit.restore_state(failed)
            with pytest.raises(CosimulationError):
                unit.do_step(0.0, 0.01)
            assert unit.messages[-1].text == f"DoStep refused: the FMU failed earlier ({reason}); reset it"
