"""Property-based tests (hypothesis): whatever a user writes or a host sets, the answer is a result or a named refusal.

- The scenario loader, given any value in any place of a valid file, returns a valid scenario or raises an
  InputError naming a field; a number written as text or as a boolean is never converted.
- An FMU setter, given any value for any variable in any phase, either applies exactly that value or refuses
  with a message naming the variable and changes nothing; it never answers Fatal.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmu_hinf.app.scenario_files import LAYOUT, load_scenario, scenario_from_dict, scenario_to_dict
from fmu_hinf.core.errors import CosimulationError, InputError
from fmu_hinf.core.scenario import Scenario
from fmu_hinf.cosim.unit import Unit
from fmu_hinf.fmu.interface import INTERFACES, dimensions, element_names

DISCARD, FATAL = 2, 4
SCALARS = st.one_of(st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=6))
JUNK = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                     st.dictionaries(st.text(max_size=4), inner, max_size=3)),
                    max_leaves=12)
PLACES = [(table, key) for table, keys in LAYOUT.items() for key in keys]
NUMBERS = [("", "rho"), ("stages", "T1"), ("stages", "Tf"), ("stages", "h"), ("", "seed")]


def _with(data: dict, table: str, key: str, value) -> dict:
    changed = {name: (dict(entry) if isinstance(entry, dict) else entry) for name, entry in data.items()}
    (changed.setdefault(table, {}) if table else changed)[key] = value
    return changed


@pytest.fixture(scope="module")
def files():
    return {name: scenario_to_dict(load_scenario(name)) for name in ("example1", "example2")}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(["example1", "example2"]), place=st.sampled_from(PLACES), value=JUNK)
def test_any_value_anywhere_gives_a_scenario_or_an_input_error_naming_a_field(files, name, place, value):
    table, key = place
    try:
        scenario = scenario_from_dict(_with(files[name], table, key, value))
    except InputError as error:
        assert error.field and str(error).startswith(error.field)
    else:
        assert isinstance(scenario, Scenario)
        assert all(np.all(np.isfinite(matrix)) for matrix in (scenario.plant.A, scenario.Q, scenario.R, scenario.Xr))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(place=st.sampled_from(NUMBERS), number=st.floats(0.5, 5.0), as_text=st.booleans())
def test_a_number_written_as_text_or_a_boolean_is_refused_never_converted(files, place, number, as_text):
    table, key = place
    value = str(number) if as_text else True
    with pytest.raises(InputError) as info:
        scenario_from_dict(_with(files["example1"], table, key, value))
    assert info.value.field == (f"{table}.{key}" if table else key)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(["example1", "example2"]), key=st.text(min_size=1, max_size=8),
       table=st.sampled_from([table for table in LAYOUT if table and table != "disturbances"]))
def test_an_unknown_key_is_refused_by_its_name(files, name, key, table):
    if key in LAYOUT[table]:
        return
    with pytest.raises(InputError) as info:
        scenario_from_dict(_with(files[name], table, key, 1.0))
    assert info.value.field == f"{table}.{key}" and "unknown key" in str(info.value)


def _value_of(variable):
    if variable.type == "Real":
        return st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-10, 10),
                         st.sampled_from([0.0, 1e50, -1e51, 1e300, 5e-324, 2.5]))
    if variable.type == "Integer":
        return st.one_of(st.integers(-3, 8), st.integers(-2**31, 2**31 - 1))
    return st.booleans()


@pytest.mark.slow
@pytest.mark.parametrize("role", tuple(INTERFACES))
def test_a_set_applies_exactly_its_value_or_refuses_by_name_and_changes_nothing(every_variant, scenarios, role):
    variables = INTERFACES[role].variables_for(dimensions(scenarios["example2"]))
    with Unit(every_variant["example2"][role], "property") as unit:

        # FMI 2.0's state table has no getting before initialization mode (the native FMUs hold to it, FMI 3.0
        # gives the start values): an instantiated FMU's values are read through initialization mode
        strict = every_variant["example2"].variant == "native-fmi2"

        def read(name, instantiated):
            if instantiated and strict:
                unit.enter_initialization(0.0)
            return np.atleast_1d(unit.get(name)).ravel()

        @settings(max_examples=40, deadline=None)
        @given(data=st.data())
        def check(data):
            unit.reset()
            phase = data.draw(st.sampled_from(["instantiated", "initialization", "stepping"]))
            if phase != "instantiated":
                unit.enter_initialization(0.0)
            if phase == "stepping":
                unit.call(f"{unit.prefix}ExitInitializationMode")
            variable = data.draw(st.sampled_from(variables))
            before = read(variable.name, phase == "instantiated")
            if phase == "instantiated" and strict:
                unit.reset()
            element = data.draw(st.integers(0, before.size - 1))
            value = data.draw(_value_of(variable))
            wanted = before.copy()
            wanted[element] = value
            try:
                unit.set(variable.name, wanted)
            except CosimulationError as error:
                assert error.status != FATAL
                text = unit.messages[-1].text
                names = [fmi_name for fmi_name, _ in element_names(variable.name, unit.shape(variable.name))]
                assert any(name in text for name in names + [variable.name]), text
                # after an error the FMU gives its values wherever it was; after a discard it is where it was
                after = read(variable.name, phase == "instantiated" and error.status == DISCARD)
                # the refused element kept its value (elements before it in the same call may have been taken)
                assert after[element] == before[element] or (np.isnan(after[element]) and np.isnan(before[element]))
            else:
                assert variable.causality != "output", "an output was set"
                if variable.type == "Real":
                    assert np.isfinite(value) and abs(value) <= 1e50
                after = read(variable.name, phase == "instantiated")
                assert after[element] == wanted[element]

        check()
